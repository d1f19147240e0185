"""Turn the robots' reports (own pose plus relative observations) into the controller's input.

Each robot reports its pose, its drive's committed motion and what it senses within its
radius (A2), positions relative to itself. The coordinator never reads ground truth:
obstacles and targets are placed at robot pose + relative position, averaged over the robots
that see them, with the loosest of the motion bounds they report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from .model import Obstacles, Targets, TeamState
from sdpteam.errors import InvalidInput


@dataclass(frozen=True)
class SensedItem:
    id: str
    position: tuple[float, ...]  # relative to the reporting robot, m: (x, y) or (x, y, z)
    velocity: tuple[float, ...]  # m/s
    proximity: float = 0.0
    max_speed: float | None = None  # m/s; None: the speed of the velocity estimate
    max_accel: float | None = None  # m/s^2; None: no bound (inf)


@dataclass(frozen=True)
class RobotReport:
    pose: tuple[float, ...]  # x, y[, z] m; theta rad
    obstacles: Sequence[SensedItem] = ()
    targets: Sequence[SensedItem] = ()
    drive_velocity: tuple[float, ...] = (0.0, 0.0)  # m/s until the epoch's window starts
    drive_turn_rate: float = 0.0  # rad/s


def _merge(reports: Mapping[str, RobotReport], kind: str, D: int):
    acc: dict[str, list] = {}
    for rep in reports.values():
        for s in getattr(rep, kind):
            if len(s.position) != D or len(s.velocity) != D:
                raise InvalidInput(f"{kind} {s.id}: sensed with {len(s.position)} coordinates, the "
                                   f"team is {D}-D")
            speed = math.hypot(*s.velocity) if s.max_speed is None else s.max_speed
            accel = math.inf if s.max_accel is None else s.max_accel
            acc.setdefault(s.id, []).append(
                (*(p + q for p, q in zip(rep.pose[:D], s.position)), *s.velocity,
                 s.proximity, speed, accel))
    ids = tuple(sorted(acc))
    vals = np.array([np.mean([v[: 2 * D] for v in acc[i]], axis=0) for i in ids]).reshape(-1, 2 * D)
    loosest = np.array([np.max([v[2 * D:] for v in acc[i]], axis=0) for i in ids]).reshape(-1, 3)
    return ids, vals[:, :D], vals[:, D:], loosest[:, 0], loosest[:, 1], loosest[:, 2]


def fuse(robot_ids: Sequence[str], reports: Mapping[str, RobotReport], directional: bool,
         ahead: Sequence[float] | None = None, dim: int = 2):
    """Return (TeamState, Obstacles, Targets) from one report per robot, in robot_ids order.

    ahead: per robot, how far ahead of the reported position along its heading the point
    the controller moves lies (a unicycle's axle_offset; None: 0 for all). The sensed
    objects are placed from the reported positions, where the sensors are. dim: the team's
    dimension (poses (x, y, theta) or (x, y, z, theta)); a report of another is refused,
    naming the robot."""
    missing = [r for r in robot_ids if r not in reports]
    if missing:
        raise InvalidInput(f"no report from robot(s) {', '.join(missing)}")
    D = dim
    for r in robot_ids:
        rep = reports[r]
        if len(rep.pose) != D + 1 or len(rep.drive_velocity) != D:
            raise InvalidInput(f"robot {r}: a report of {len(rep.pose) - 1} coordinates, the team "
                               f"is {D}-D")
    poses = np.array([reports[r].pose for r in robot_ids], float).reshape(-1, D + 1)
    drive = np.array([reports[r].drive_velocity for r in robot_ids], float).reshape(-1, D)
    turn = np.array([reports[r].drive_turn_rate for r in robot_ids], float)
    points = poses[:, :D]
    if ahead is not None and np.any(ahead):  # (unicycles: planar teams only)
        points = points + np.asarray(ahead, float)[:, None] * np.column_stack(
            [np.cos(poses[:, D]), np.sin(poses[:, D])])
    state = TeamState(points, poses[:, D] if directional else None, drive,
                      turn if directional else None)
    oid, opos, ovel, oprox, ospeed, oaccel = _merge(reports, "obstacles", D)
    tid, tpos, tvel, _, tspeed, taccel = _merge(reports, "targets", D)
    return (state, Obstacles(oid, opos, ovel, oprox, ospeed, oaccel),
            Targets(tid, tpos, tvel, tspeed, taccel))
