"""The whole team in one process, without transport: the world's, the agents' and the
coordinator's pure cores, wired as the distributed system wires them.

Used by the closed-loop tests and the benchmarks. Each epoch goes through the same steps as
over zenoh: the world observes, each live agent reports, the coordinator solves from the
reports, each live agent accepts (or refuses) its command and hands it to its robot's drive,
and the world integrates the epoch with the drives' windows and audits it. Only the messages
are direct calls, and time is the world's (lockstep): a latency allowance in the scenario is
reproduced exactly, deterministically.

Faults can be injected at each step of an epoch (:class:`Fault`): an agent that dies before
reporting, after the coordinator sent its command but before receiving it, or after handing
it to the drive. A command can be made late (``late``: (robot, epoch) pairs): its agent
refuses it as a real-time agent refuses one that arrives after its window started, and the
robot holds for that window.
"""

from __future__ import annotations

import logging
import random
from dataclasses import dataclass, field
from typing import Callable

from sdpteam.agents.core import AgentCore
from sdpteam.coordinator.core import CoordinatorCore, Reported
from sdpteam.coordinator.fusion import SensedItem
from sdpteam.world.core import WorldCore

from .scenario import Scenario

log = logging.getLogger(__name__)

PHASES = ("before_report", "before_command", "after_command")


@dataclass(frozen=True)
class Fault:
    """Robot ``robot``'s agent dies in epoch ``epoch`` at ``phase`` (one of PHASES);
    ``back``: the epoch in which it is started again (None: never)."""

    robot: str
    epoch: int
    phase: str = "before_report"
    back: int | None = None

    def __post_init__(self) -> None:
        if self.phase not in PHASES:
            raise ValueError(f"fault phase must be one of {PHASES}, got {self.phase!r}")


@dataclass
class EpochLog:
    k: int
    truth: dict
    result: object  # coordinator.EpochResult, or None when the coordinator did not solve
    record: dict  # the world's record of the epoch (what the run directory holds)
    inputs: tuple | None = None  # (controller, state, obstacles, targets, waypoint, formation) it solved
    substep_truth: list = field(default_factory=list)  # (robots (n,3), obstacles (m,2), targets) per substep


def _item(s) -> SensedItem:
    return SensedItem(s.id, s.position, s.velocity, s.proximity, s.max_speed,
                      None if s.max_accel == float("inf") else s.max_accel)


class Team:
    """The three cores of a scenario's team, stepped one epoch at a time."""

    def __init__(self, scenario: Scenario, formulation=None) -> None:
        self.scenario = scenario
        self.world = WorldCore(scenario)
        self.coordinator = CoordinatorCore(scenario, formulation)
        self.agents = {r.id: self._agent(r.id) for r in scenario.robots}
        self.alive = set(self.agents)
        self.coordinator.set_live(self.alive)
        self._seq = 0

    def _agent(self, rid: str) -> AgentCore:
        r = self.scenario.robot(rid)
        return AgentCore(r.id, *r.command_limits, self.scenario.agent.watchdog, dim=self.scenario.dim)

    def kill(self, rid: str) -> None:
        """The agent of ``rid`` dies (its liveliness token goes at once)."""
        self.alive.discard(rid)
        self.coordinator.set_live(set(self.alive))

    def restart(self, rid: str) -> None:
        """A new agent for ``rid`` (a fresh process: it remembers nothing)."""
        self.agents[rid] = self._agent(rid)
        self.alive.add(rid)
        self.coordinator.set_live(set(self.alive))

    def _faults(self, faults, k: int, phase: str) -> None:
        for f in faults:
            if f.epoch == k and f.phase == phase and f.robot in self.alive:
                self.kill(f.robot)
            if f.back == k and phase == "before_report" and f.robot not in self.alive:
                self.restart(f.robot)

    def epoch(self, k: int, faults=(), keep_substeps: bool = False, late=frozenset()) -> EpochLog:
        w = self.world
        t = w.world.t
        self._faults(faults, k, "before_report")
        self.coordinator.announce(k)  # the world's tick announcement, as over zenoh
        for i, rid in enumerate(w.world.robot_ids):
            if rid not in self.alive:
                continue
            pose, obs, tgs, drive = w.observation(i)
            self.agents[rid].on_observation(t, t, k)
            self._seq += 1
            self.coordinator.offer(Reported(
                rid, self._seq, k, t, pose, tuple(_item(s) for s in obs), tuple(_item(s) for s in tgs),
                drive.epoch if drive else -1, drive.velocity if drive else (0.0,) * self.scenario.dim,
                drive.turn_rate if drive else 0.0))
        diag, result, inputs = None, None, None
        if self.coordinator.ready_tick() == k:
            orders, diag = self.coordinator.solve(k)
            result = self.coordinator.last_result
            inputs = self.coordinator.last_inputs
            self._faults(faults, k, "before_command")
            for o in orders:
                if o.robot not in self.alive:
                    continue
                if (o.robot, o.epoch) in late:  # arrives after its window started: refused, hold
                    w.schedule(o.robot, o.epoch, (0.0,) * self.scenario.dim, 0.0, "late", o.window,
                               self.scenario.latency)
                    continue
                verdict, applied = self.agents[o.robot].on_command(
                    o.robot, o.epoch, o.seq, o.velocity, o.turn_rate, o.t, o.window, t, self.coordinator.term,
                    o.then, o.then_windows)
                if applied is not None:
                    w.schedule(o.robot, applied.epoch, applied.velocity, applied.turn_rate,
                               applied.reason, (applied.window_start, applied.window_end),
                               applied.latency, applied.then, applied.then_windows)
            self._faults(faults, k, "after_command")
        lost = (set(w.world.robot_ids) - self.alive) | set(self.coordinator.lost)
        log_entry = EpochLog(k, w.world.snapshot(), result, {}, inputs=inputs)
        if keep_substeps:
            orig = w._audit

            def audit_and_keep(world):
                orig(world)
                log_entry.substep_truth.append((world.poses.copy(), world.obstacles.positions.copy(),
                                                world.targets.positions.copy()))
            w._audit = audit_and_keep
            try:
                log_entry.record = w.step(k, diag, lost)
            finally:
                w._audit = orig
        else:
            log_entry.record = w.step(k, diag, lost)
        return log_entry


def late_commands(scenario: Scenario, p: float, seed: int, epochs: int | None = None,
                  run: int = 1, team: bool = False) -> set[tuple[str, int]]:
    """(robot, epoch) pairs for :func:`run`'s ``late``: each epoch, with probability p, a run
    of ``run`` late commands of a robot starts, and a timely one follows each run; drawn
    from ``seed``. team: the runs are drawn once and every robot's commands are late in
    them (a loaded machine: the coordinator, not one agent, is what is late)."""
    if run < 1:
        raise ValueError(f"run must be at least 1, got {run}")
    rng = random.Random(seed)
    out = set()
    for r in scenario.robots[:1] if team else scenario.robots:
        k = 0
        while k < (epochs or scenario.epochs):
            if rng.random() < p:
                out.update((x.id, k + j) for x in (scenario.robots if team else (r,)) for j in range(run))
                k += run
            k += 1
    return out


def run(scenario: Scenario, epochs: int | None = None, formulation=None,
        on_epoch: Callable[[EpochLog], None] | None = None, keep_substeps: bool = False,
        faults=(), late=()) -> list[EpochLog]:
    """Run ``epochs`` (default: the scenario's) epochs; return the list of EpochLog.
    late: (robot, epoch) pairs whose command arrives late (the robot holds that window)."""
    late = frozenset(late)
    team = Team(scenario, formulation)
    logs = []
    for k in range(epochs or scenario.epochs):
        entry = team.epoch(k, faults, keep_substeps, late)
        logs.append(entry)
        if on_epoch is not None:
            on_epoch(entry)
    return logs
