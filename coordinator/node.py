"""The coordinator process: collect reports, solve the certified SDP, publish commands.

In both modes epoch k is solved as soon as every controlled robot has reported its
observation of world tick k (coordinator.core); in real time the world does not wait for it,
and a command that reaches its agent after its window started is refused there. Per epoch
it publishes one Diagnostics record for epoch k (``diag``) and then one Command per
controlled robot (``cmd/<id>``), valid for the window [t_k + L, t_k + L + dt]. The
coordinator never reads ground truth: it sees only the agents' reports.

Lost robots, and their return, are handled by coordinator.core.CoordinatorCore.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from sdpteam import keys
from sdpteam.messages import Command, Control, Diagnostics, Report, encode
from sdpteam.node import Inbox, Liveliness, stop_on_signals
from sdpteam.scenario import Scenario

from .core import CoordinatorCore, Order, Reported
from .fusion import SensedItem

log = logging.getLogger(__name__)


class WorldClock:
    """World time estimated from this process's clock (real time): the offset is the
    smallest difference seen between a report's arrival and its observation time (the
    fastest delivery), as the agents estimate it."""

    def __init__(self) -> None:
        self.offset: float | None = None

    def observe(self, t: float, now: float) -> None:
        off = now - t
        self.offset = off if self.offset is None else min(self.offset, off)

    def deadline(self, world_t: float, margin: float) -> float | None:
        """The perf_counter time at which world time reaches ``world_t`` - ``margin``."""
        return None if self.offset is None else world_t - margin + self.offset


def _reported(rep: Report) -> Reported:
    def items(seq, targets: bool):
        return tuple(SensedItem(x.id, x.position, x.velocity, 0.0 if targets else x.proximity,
                                x.max_speed, x.max_accel) for x in seq)

    return Reported(rep.robot, rep.seq, rep.tick, rep.t, rep.pose, items(rep.obstacles, False),
                    items(rep.targets, True), rep.drive_epoch, rep.drive_velocity, rep.drive_turn_rate)


def _command(o: Order) -> Command:
    return Command(robot=o.robot, epoch=o.epoch, seq=o.seq, t=o.t, velocity=o.velocity,
                   turn_rate=o.turn_rate, certified=o.certified, status=o.status,
                   window_start=o.window[0], window_end=o.window[1])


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

    clock = WorldClock()

    def on_report(rep: Report, _key: str) -> None:
        now = time.perf_counter()
        with lock:
            clock.observe(rep.t, now)
            core.offer(_reported(rep))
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
        try:
            while not stop.is_set():
                wake.wait(0.5)
                wake.clear()
                with lock:
                    if live_changed.is_set():  # before readiness: a loss can complete it
                        live_changed.clear()
                        core.set_live(agents.snapshot())
                    epoch = core.ready_tick()
                    if epoch is None:
                        continue
                    deadline = None
                    if realtime:  # the commands must reach the robots before their window
                        t_obs = core.reports[core.active[0]].t
                        deadline = clock.deadline(t_obs + core.latency, 0.1 * core.latency + 0.002)
                    orders, record = core.solve(epoch, deadline)
                if stop.is_set():
                    break
                for o in orders:  # commands first: their latency is what windows allow for
                    pubs[o.robot].put(encode(_command(o)))
                record["dropped_reports"] = inbox.total_dropped
                diag.put(encode(Diagnostics(epoch=epoch, t=orders[0].t if orders else 0.0, record=record)))
                if not record.get("certified", False):
                    log.warning("coordinator: epoch %d %s: %s", epoch, record.get("status"), record.get("message"))
        finally:
            token.undeclare()
            for s in subs:
                s.undeclare()
            agents.undeclare()
    return 0
