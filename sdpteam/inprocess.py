"""The whole team in one process, without transport: world, agent cores and controller.

Used by the closed-loop tests and the benchmarks. It goes through the same pieces as the
distributed system (sensing, reports fused by the coordinator, agent limits and watchdog),
only the messages are direct calls.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable

from agents.core import AgentCore
from coordinator.fusion import RobotReport, SensedItem, fuse
from world.sim import World

from .scenario import Scenario

log = logging.getLogger(__name__)


@dataclass
class EpochLog:
    k: int
    truth: dict
    result: object  # coordinator.EpochResult
    substep_truth: list = field(default_factory=list)  # (robots (n,3), obstacles (m,2)) per substep


def reports_from_world(world: World) -> dict[str, RobotReport]:
    out = {}
    for i, rid in enumerate(world.robot_ids):
        obs, tgs = world.sense(i)
        out[rid] = RobotReport(
            tuple(float(v) for v in world.poses[i]),
            tuple(SensedItem(s.id, s.position, s.velocity, s.proximity) for s in obs),
            tuple(SensedItem(s.id, s.position, s.velocity, 0.0) for s in tgs),
        )
    return out


def run(scenario: Scenario, epochs: int | None = None, formulation=None,
        on_epoch: Callable[[EpochLog], None] | None = None, keep_substeps: bool = False):
    """Run ``epochs`` (default: the scenario's) epochs; return the list of EpochLog."""
    world = World(scenario)
    ctrl = scenario.make_controller(formulation)
    agents = [AgentCore(r.id, r.max_speed, r.max_turn_rate, scenario.agent.watchdog)
              for r in scenario.robots]
    logs = []
    seq = 0
    for k in range(epochs or scenario.epochs):
        truth = world.snapshot()
        state, obstacles, targets = fuse(world.robot_ids, reports_from_world(world), scenario.directional)
        res = ctrl.step(state, obstacles, targets, scenario.follow_waypoint(targets))
        for i, ag in enumerate(agents):
            seq += 1
            turn = float(res.turn_rates[i]) if res.turn_rates is not None else 0.0
            ag.on_command(ag.robot_id, k, seq, res.velocities[i], turn, world.t)
            a = ag.applied(world.t)
            world.apply(i, a.velocity, a.turn_rate)
        entry = EpochLog(k, truth, res)
        if keep_substeps:
            world.advance(scenario.dt, lambda w: entry.substep_truth.append(
                (w.poses.copy(), w.obstacles.positions.copy(), w.targets.positions.copy())))
        else:
            world.advance(scenario.dt)
        logs.append(entry)
        if on_epoch is not None:
            on_epoch(entry)
    return logs
