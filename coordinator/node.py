"""The coordinator process: collect reports, solve the certified SDP, publish commands.

Lockstep: epoch k is solved as soon as every live robot has reported its observation of
world tick k. Real-time: an epoch is solved every dt with the latest reports. Per epoch it
publishes one Diagnostics record (``diag``) and then one Command per live robot
(``cmd/<id>``). The coordinator never reads ground truth: it sees only the agents' reports.

A robot whose agent's liveliness token goes away is *lost*: it can no longer be commanded,
so the controller is rebuilt for the others and the lost robot becomes a static obstacle at
its last reported pose (with its own proximity tolerance). Each diagnostics record lists the
lost robots; the world holds exactly those. In lockstep, when the agent is back and the
robot has reported a current observation, it rejoins, but only if every certificate holds
with it in the team at that state; until then it stays an obstacle. In real time a lost
robot stays lost: the world could apply its first command an epoch later than planned.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import zenoh

from sdpteam import keys
from sdpteam.errors import InvalidInput
from sdpteam.messages import Command, Control, Diagnostics, Report, encode
from sdpteam.node import Inbox, Liveliness, stop_on_signals
from sdpteam.scenario import Scenario

from .fusion import RobotReport, SensedItem, fuse
from .model import Obstacles

log = logging.getLogger(__name__)


class CoordinatorCore:
    """Transport-free coordinator logic: latest reports -> certified commands."""

    def __init__(self, scenario: Scenario, formulation=None) -> None:
        self.scenario = scenario
        self.ids = scenario.robot_ids
        self._formulation = formulation
        self.active: tuple[str, ...] = self.ids  # robots under control, scenario order
        self.lost: set[str] = set()
        self._seen: set[str] = set()  # robots whose agents have been alive
        self._live: set[str] = set()
        self._lost_tick: dict[str, int] = {}  # newest tick a robot reported before its loss
        self._refused: dict[str, str] = {}  # why a returning robot could not rejoin (logged once)
        # rejoining needs the world to apply the robot's first command in the epoch it was
        # planned for: lockstep guarantees that, real time does not (lost stays lost there)
        self._lockstep = scenario.world.mode != "realtime"
        self.controller = scenario.make_controller(formulation)
        self.reports: dict[str, Report] = {}
        self.epoch = -1
        # sequence numbers start from the clock so a restarted coordinator outranks its past
        self._seq = time.time_ns() // 1000

    def offer(self, rep: Report) -> bool:
        """Keep the newest report per robot; False if it is older than the one held."""
        old = self.reports.get(rep.robot)
        if old is not None and (rep.tick, rep.seq) <= (old.tick, old.seq):
            return False
        self.reports[rep.robot] = rep
        return True

    def set_live(self, live: set[str]) -> bool:
        """The robots whose agents are alive now. A robot seen alive before and not now is
        lost (one never seen is not up yet). Returns True when robots were lost: the
        controller is then rebuilt for the others. A lost robot whose agent is back
        rejoins in :meth:`solve`, once it has reported and the team certifies with it."""
        self._live = set(live) & set(self.ids)
        self._seen |= self._live
        gone = sorted(r for r in self._seen if r not in live and r not in self.lost)
        if not gone:
            return False
        for r in gone:
            self._lost_tick[r] = self.reports[r].tick if r in self.reports else -1
        self.lost |= set(gone)
        self._control(tuple(r for r in self.ids if r not in self.lost))
        log.warning("coordinator: lost %s; controlling %d of %d robots", ", ".join(gone),
                    len(self.active), len(self.ids))
        return True

    def _control(self, team: tuple[str, ...], controller=None) -> None:
        self.active = team
        if team:
            self.controller = controller or self.scenario.make_controller(self._formulation, team)

    def _rejoin(self) -> None:
        """Let back lost robots whose agent is alive again and which have reported an
        observation at least as new as the team's, when every certificate holds with them
        in the team at the current state (else they stay obstacles and are tried again)."""
        now = max(self.reports[r].tick for r in self.active)
        for r in sorted(self.lost & self._live):
            rep = self.reports.get(r)
            if rep is None or rep.tick < now or rep.tick <= self._lost_tick[r]:
                continue
            team = tuple(x for x in self.ids if x in self.active or x == r)
            try:
                ctrl = self.scenario.make_controller(self._formulation, team)
                state, obstacles, targets = self._fused(team, self.lost - {r})
                report = ctrl.validate(state, obstacles, targets)
            except InvalidInput as exc:
                report = None
                why = str(exc)
            else:
                why = "; ".join(map(str, report.violations[:3]))
            if report is not None and report.ok:
                self.lost.discard(r)
                self._refused.pop(r, None)
                self._control(team, ctrl)
                log.warning("coordinator: %s is back and rejoins; controlling %d of %d robots",
                            r, len(self.active), len(self.ids))
            elif self._refused.get(r) != why:
                self._refused[r] = why
                log.warning("coordinator: %s is back but cannot rejoin yet: %s", r, why)

    def ready_tick(self) -> int | None:
        """The world tick every live robot has reported, when they agree and it is unsolved."""
        if not self.active or any(r not in self.reports for r in self.active):
            return None
        ticks = {self.reports[r].tick for r in self.active}
        if len(ticks) == 1:
            t = ticks.pop()
            if t > self.epoch:
                return t
        return None

    def ready_realtime(self) -> bool:
        """Real-time: every live robot has reported at least once."""
        return bool(self.active) and all(r in self.reports for r in self.active)

    def _lost_obstacles(self, lost) -> Obstacles:
        """Lost robots as static obstacles at their last reported pose (the scenario's start
        if one never reported)."""
        ids, pos, prox = [], [], []
        for r in self.scenario.robots:
            if r.id in lost:
                rep = self.reports.get(r.id)
                ids.append(f"lost:{r.id}")
                pos.append(rep.pose[:2] if rep is not None else r.position)
                prox.append(r.proximity)
        return Obstacles(tuple(ids), np.array(pos, float).reshape(-1, 2), None, prox)

    def _fused(self, team, lost):
        """(TeamState, Obstacles, Targets) from the reports of ``team``, with the robots
        ``lost`` added as static obstacles."""
        reports = {
            rid: RobotReport(
                self.reports[rid].pose,
                tuple(SensedItem(s.id, s.position, s.velocity, s.proximity) for s in self.reports[rid].obstacles),
                tuple(SensedItem(s.id, s.position, s.velocity, 0.0) for s in self.reports[rid].targets),
            )
            for rid in team
        }
        state, obstacles, targets = fuse(team, reports, self.scenario.directional)
        if lost:
            obstacles = obstacles.joined(self._lost_obstacles(lost))
        return state, obstacles, targets

    def solve(self, epoch: int) -> tuple[list[Command], dict]:
        if self.lost & self._live and self._lockstep:
            self._rejoin()
        t = max(self.reports[r].t for r in self.active)
        lost = sorted(self.lost)
        try:
            state, obstacles, targets = self._fused(self.active, self.lost)
            res = self.controller.step(state, obstacles, targets, self.scenario.follow_waypoint(targets))
        except InvalidInput as exc:  # e.g. reports that make no sense together: hold
            log.error("coordinator: epoch %d refused: %s; commanding a hold", epoch, exc)
            record = {"status": "invalid_input", "certified": False, "message": str(exc),
                      "lambda2": {"proximity": None, "network": None, "coverage": None},
                      "lost": lost}
            cmds = [self._cmd(rid, epoch, t, (0.0, 0.0), 0.0, False, "invalid_input") for rid in self.active]
            self.epoch = epoch
            return cmds, record
        record = res.to_dict()
        record["obstacles_sensed"] = list(obstacles.ids)
        record["lost"] = lost
        cmds = []
        for i, rid in enumerate(self.active):
            turn = float(res.turn_rates[i]) if res.turn_rates is not None else 0.0
            v = res.velocities[i]
            cmds.append(self._cmd(rid, epoch, t, (float(v[0]), float(v[1])), turn, res.certified, res.status))
        self.epoch = epoch
        return cmds, record

    def _cmd(self, rid, epoch, t, v, turn, certified, status) -> Command:
        self._seq += 1
        return Command(robot=rid, epoch=epoch, seq=self._seq, t=t, velocity=v, turn_rate=turn,
                       certified=certified, status=status)


def main(config: zenoh.Config, scenario: Scenario, prefix: str = keys.DEFAULT_PREFIX,
         stop: threading.Event | None = None, formulation=None) -> int:
    """Run the coordinator until SIGINT/SIGTERM or the world's stop. Returns 0, or 2 when the
    scenario's initial state fails validation."""
    report = scenario.validate()
    if not report.ok:
        log.error("coordinator: scenario %s refused:\n%s", scenario.name, report)
        return 2
    core = CoordinatorCore(scenario, formulation)
    stop = stop or threading.Event()
    wake = threading.Event()
    lock = threading.Lock()
    inbox = Inbox("coordinator", scenario.robot_ids)

    def on_report(rep: Report, _key: str) -> None:
        with lock:
            core.offer(rep)
        wake.set()

    def on_control(msg: Control, _key: str) -> None:
        if msg.action == "stop":
            log.info("coordinator: world announced stop")
            stop.set()
            wake.set()

    live_changed = threading.Event()

    def on_liveliness() -> None:
        live_changed.set()
        wake.set()

    realtime = scenario.world.mode == "realtime"
    with stop_on_signals(stop, "coordinator"), zenoh.open(config) as session:
        agents = Liveliness(session, "agent", prefix, on_liveliness)
        pubs = {rid: session.declare_publisher(keys.command(rid, prefix)) for rid in scenario.robot_ids}
        diag = session.declare_publisher(keys.diagnostics(prefix))
        subs = [
            session.declare_subscriber(keys.reports_all(prefix), inbox.handler(Report, on_report, check_key=True)),
            session.declare_subscriber(keys.control(prefix), Inbox("coordinator control").handler(Control, on_control)),
        ]
        token = session.liveliness().declare_token(keys.alive("coordinator", "main", prefix))
        log.info("coordinator up for %s (%d robots, %s)", scenario.name, len(scenario.robot_ids),
                 "real-time" if realtime else "lockstep")
        next_deadline = time.monotonic()
        try:
            while not stop.is_set():
                if realtime:
                    stop.wait(max(0.0, next_deadline - time.monotonic()))
                    next_deadline += scenario.dt
                    with lock:
                        if live_changed.is_set():
                            live_changed.clear()
                            core.set_live(agents.snapshot())
                        if not core.ready_realtime():
                            continue
                        epoch = core.epoch + 1
                        cmds, record = core.solve(epoch)
                else:
                    wake.wait(0.5)
                    wake.clear()
                    with lock:
                        if live_changed.is_set():  # before readiness: a loss can complete it
                            live_changed.clear()
                            core.set_live(agents.snapshot())
                        epoch = core.ready_tick()
                        if epoch is None:
                            continue
                        cmds, record = core.solve(epoch)
                if stop.is_set():
                    break
                record["dropped_reports"] = inbox.total_dropped
                diag.put(encode(Diagnostics(epoch=epoch, t=cmds[0].t, record=record)))
                for c in cmds:
                    pubs[c.robot].put(encode(c))
                if not record.get("certified", False):
                    log.warning("coordinator: epoch %d %s: %s", epoch, record.get("status"), record.get("message"))
        finally:
            token.undeclare()
            for s in subs:
                s.undeclare()
            agents.undeclare()
    return 0
