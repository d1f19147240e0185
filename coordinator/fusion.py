"""Turn the robots' reports (own pose plus relative observations) into the controller's input.

Each robot reports its pose and what it senses within its radius (A2), positions relative to
itself. The coordinator never reads ground truth: obstacles and targets are placed at
robot pose + relative position, averaged over the robots that see them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from .model import Obstacles, Targets, TeamState
from sdpteam.errors import InvalidInput


@dataclass(frozen=True)
class SensedItem:
    id: str
    position: tuple[float, float]  # relative to the reporting robot, m
    velocity: tuple[float, float]  # m/s
    proximity: float = 0.0


@dataclass(frozen=True)
class RobotReport:
    pose: tuple[float, float, float]  # x, y m; theta rad
    obstacles: Sequence[SensedItem] = ()
    targets: Sequence[SensedItem] = ()


def _merge(reports: Mapping[str, RobotReport], kind: str):
    acc: dict[str, list] = {}
    for rep in reports.values():
        for s in getattr(rep, kind):
            acc.setdefault(s.id, []).append(
                (rep.pose[0] + s.position[0], rep.pose[1] + s.position[1], s.velocity[0],
                 s.velocity[1], s.proximity))
    ids = tuple(sorted(acc))
    vals = np.array([np.mean(acc[i], axis=0) for i in ids]).reshape(-1, 5)
    prox = np.array([max(v[4] for v in acc[i]) for i in ids])
    return ids, vals[:, 0:2], vals[:, 2:4], prox


def fuse(robot_ids: Sequence[str], reports: Mapping[str, RobotReport], directional: bool):
    """Return (TeamState, Obstacles, Targets) from one report per robot, in robot_ids order."""
    missing = [r for r in robot_ids if r not in reports]
    if missing:
        raise InvalidInput(f"no report from robot(s) {', '.join(missing)}")
    poses = np.array([reports[r].pose for r in robot_ids], float).reshape(-1, 3)
    state = TeamState(poses[:, :2], poses[:, 2] if directional else None)
    oid, opos, ovel, oprox = _merge(reports, "obstacles")
    tid, tpos, tvel, _ = _merge(reports, "targets")
    return state, Obstacles(oid, opos, ovel, oprox), Targets(tid, tpos, tvel)
