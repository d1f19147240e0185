"""The coordinator process: collect reports, solve the certified SDP, publish commands.

In both modes epoch k is solved as soon as every controlled robot has reported its
observation of world tick k (coordinator.core); in real time the world does not wait for it,
and a command that reaches its agent after its window started is refused there. Per epoch
it publishes one Diagnostics record for epoch k (``diag``) and then one Command per
controlled robot (``cmd/<id>``), valid for the window [t_k + L, t_k + L + dt]. The
coordinator never reads ground truth: it sees only the agents' reports.

Lost robots, and their return, are handled by coordinator.core.CoordinatorCore.

Authority comes from a term number, as a Raft leader's: every command and diagnostics record
carries the coordinator's term, agents follow the newest term (within a small window above
theirs), and a coordinator that hears another's diagnostics of a higher term steps down. A
coordinator that starts, restarts or takes over mid-run asks every agent for its latest
report (the agents' ``state/report/<id>`` queryables), so it need not wait for messages
sent once, and takes the term after the highest it hears of. A standby
(``sdpteam coordinator --standby``) waits for the primary's liveliness token to go and then
takes over in this way; in between, the robots are stopped by their agents' watchdogs.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

import zenoh

from sdpteam import keys
from sdpteam.errors import InvalidInput, ProtocolError
from sdpteam.messages import Command, Control, Diagnostics, Report, decode, encode
from sdpteam.node import Inbox, Liveliness, stop_on_signals
from sdpteam.scenario import Scenario

from .core import CoordinatorCore, Order, Reported
from .configure import validate
from .fusion import SensedItem

log = logging.getLogger(__name__)

# A robot whose agent goes is controlled as lost at once, but warned about only this many
# seconds later: agents leave when the world announces the end, and their liveliness can
# reach the coordinator before that announcement does (a clean run is not a loss). The
# warnings still pending at the end are dropped; the world's summary lists real losses.
LOSS_WARN_S = 1.0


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


class DeadlineMargin:
    """How long before the window starts the decision must end (real time), in seconds.

    The base is what the commands need to reach the agents once sent (0.1 x the latency
    allowance + 2 ms). The decision's deadline stops further candidates and the solver, but
    what follows it (the exact checks of the last candidate, the contingency, the record of
    the epoch, encoding and sending) runs past it: measured with 64 robots and two chasers,
    the commands left 17 ms after the deadline at p90, and late windows ran longer than the
    contingency covers. So the margin also holds the p90 of how far the last ``window``
    epochs' commands left after their deadline, at most ``cap`` x the allowance."""

    def __init__(self, latency: float, window: int = 20, cap: float = 0.4) -> None:
        self.latency = latency
        self.cap = cap
        self._overruns: deque = deque(maxlen=window)

    def margin(self) -> float:
        base = 0.1 * self.latency + 0.002
        if not self._overruns:
            return base
        ordered = sorted(self._overruns)
        late = ordered[min(len(ordered) - 1, int(0.9 * len(ordered)))]
        return base + min(max(late, 0.0), self.cap * self.latency)

    def record(self, deadline: float, sent: float) -> None:
        """The epoch's deadline and when its commands were sent (time.perf_counter())."""
        self._overruns.append(sent - deadline)


def _reported(rep: Report) -> Reported:
    def items(seq, targets: bool):
        return tuple(SensedItem(x.id, x.position, x.velocity, 0.0 if targets else x.proximity,
                                x.max_speed, x.max_accel) for x in seq)

    return Reported(rep.robot, rep.seq, rep.tick, rep.t, rep.pose, items(rep.obstacles, False),
                    items(rep.targets, True), rep.drive_epoch, rep.drive_velocity, rep.drive_turn_rate,
                    rep.term)


def _command(o: Order, term: int) -> Command:
    return Command(robot=o.robot, epoch=o.epoch, seq=o.seq, t=o.t, velocity=o.velocity,
                   turn_rate=o.turn_rate, certified=o.certified, status=o.status,
                   window_start=o.window[0], window_end=o.window[1], term=term, then=o.then,
                   then_windows=o.then_windows)


def current_reports(session: zenoh.Session, prefix: str, ids, timeout: float = 0.5) -> list[Report]:
    """Every agent's latest report, asked of their queryables (those that answer within
    ``timeout`` s); replies that do not decode, or name another robot than their key, are
    skipped."""
    out = []
    for reply in session.get(keys.state_reports_all(prefix), timeout=timeout):
        if reply.ok is None:
            continue
        try:
            rep = decode(reply.ok.payload.to_bytes(), Report)
            if rep.robot not in ids or str(reply.ok.key_expr) != keys.state_report(rep.robot, prefix):
                continue
        except (ProtocolError, InvalidInput):
            continue
        out.append(rep)
    return out


def wait_for_primary_to_go(session: zenoh.Session, prefix: str, stop: threading.Event,
                           wake: threading.Event) -> bool:
    """A standby's wait: until the primary's token (``alive/coordinator/main``), once seen,
    is gone (True), or until ``stop`` (False)."""
    primary = Liveliness(session, "coordinator", prefix, wake.set)
    try:
        seen = False
        while not stop.is_set():
            up = "main" in primary.snapshot()
            seen |= up
            if seen and not up:
                return True
            wake.wait(0.5)
            wake.clear()
        return False
    finally:
        primary.undeclare()


def main(config: zenoh.Config, scenario: Scenario, prefix: str = keys.DEFAULT_PREFIX,
         stop: threading.Event | None = None, formulation=None, standby: bool = False) -> int:
    """Run the coordinator until SIGINT/SIGTERM, the world's stop, or a coordinator of a
    newer term taking over. standby: wait for the primary's liveliness token to go first
    (module docstring). Returns 0, or 2 when the scenario's initial state fails validation."""
    report = validate(scenario)
    if not report.ok:
        log.error("coordinator: scenario %s refused:\n%s", scenario.name, report)
        return 2
    core = CoordinatorCore(scenario, formulation)
    stop = stop or threading.Event()
    wake = threading.Event()
    lock = threading.Lock()
    inbox = Inbox("coordinator", scenario.robot_ids)

    clock = WorldClock()
    margin = DeadlineMargin(scenario.latency)

    seen_term = [0]  # the highest term heard of in diagnostics
    active = [False]  # commanding (a standby is not until it takes over)
    repeat = threading.Event()  # a solved tick was reported again
    last_sent: list = []  # the last epoch's (key, payload) messages, commands then diagnostics

    # Reports and tick announcements are queued by the callbacks, in arrival order, and taken
    # by whoever holds the lock next: the callback itself when the lock is free (a standby's
    # queue stays short), else the main loop just before it looks for a ready tick. A callback
    # never waits for a solve. (It used to: zenoh then held every later sample back while the
    # coordinator solved, and after one slow solve the loop kept solving ticks already past
    # their window, two ticks behind the world for the rest of the run; measured with star_24
    # in real time, 49 of 150 epochs without a decision and 29 contacts.)
    intake: deque = deque()

    def queue(item) -> None:
        intake.append(item)
        if lock.acquire(blocking=False):
            try:
                take_intake()
            finally:
                lock.release()
        wake.set()

    def on_report(rep: Report, key: str) -> None:
        queue(("report", rep, key, time.perf_counter()))

    def take_report(rep: Report, key: str, now: float) -> None:  # under lock
        why = core.offer(_reported(rep))
        if why is None:
            clock.observe(rep.t, now)
            if not realtime and rep.tick == core.epoch:  # lockstep: the world said the solved tick again
                repeat.set()
        if why in ("implausible", "dimension"):
            inbox.drop(f"report {why}", key, core.implausible)
        elif why in ("ahead", "time"):
            inbox.drop(f"report {why}", key, f"{rep.robot}: tick {rep.tick} at t={rep.t:.6g} s "
                       f"({'ahead of the world tick ' + str(core.world_tick) if why == 'ahead' else 'not its tick time'})")

    def take_intake() -> None:  # under lock: everything the callbacks queued, in order
        while intake:
            item = intake.popleft()
            if item[0] == "report":
                take_report(*item[1:])
            else:
                core.announce(item[1])

    def on_control(msg: Control, _key: str) -> None:
        if msg.action == "stop":
            log.info("coordinator: world announced stop")
            stop.set()
            wake.set()
        elif msg.action == "tick":
            queue(("tick", msg.epoch))  # reports held until this announcement may complete the tick

    def on_diag(d: Diagnostics, _key: str) -> None:
        with lock:
            seen_term[0] = max(seen_term[0], d.term)
            if active[0] and d.term > core.term:
                log.warning("coordinator: a coordinator of term %d took over (epoch %d); term %d "
                            "steps down", d.term, d.epoch, core.term)
                stop.set()
                wake.set()

    def take_over(session: zenoh.Session) -> None:
        """Ask the agents for their latest reports and take the term after any heard of."""
        reps = current_reports(session, prefix, scenario.robot_ids)
        with lock:
            take_intake()
            for rep in reps:
                core.offer(_reported(rep))
            core.term = max([seen_term[0], *(r.term for r in reps)]) + 1
            active[0] = True
        log.info("coordinator: term %d, %d of %d agents answered with their latest report%s", core.term,
                 len(reps), len(scenario.robot_ids),
                 f" (tick {max(r.tick for r in reps)})" if reps else "")

    live_changed = threading.Event()
    losses: list[tuple[float, list[str]]] = []  # (when to warn, robots), see LOSS_WARN_S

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
            # other coordinators' diagnostics only (a newer term): its own, as large as the
            # team, cost it a decode each epoch (with 100 robots, 4 % of its time)
            session.declare_subscriber(keys.diagnostics(prefix), Inbox("coordinator diag").handler(Diagnostics, on_diag),
                                       allowed_origin=zenoh.Locality.REMOTE),
        ]
        token = None
        try:
            if standby:
                token = session.liveliness().declare_token(keys.alive("coordinator", "standby", prefix))
                log.info("coordinator: standby for %s, waiting for the primary to go", scenario.name)
                if not wait_for_primary_to_go(session, prefix, stop, wake):
                    return 0
                token.undeclare()
                token = None
                log.warning("coordinator: the primary is gone; the standby takes over")
            take_over(session)
            token = session.liveliness().declare_token(keys.alive("coordinator", "main", prefix))
            log.info("coordinator up for %s (%d robots, %s, term %d)", scenario.name, len(scenario.robot_ids),
                     "real-time" if realtime else "lockstep", core.term)
            live_changed.set()
            wake.set()
            while not stop.is_set():
                wake.wait(0.5)
                wake.clear()
                with lock:
                    if stop.is_set():
                        break  # the world announced the end: agents leaving now are not lost
                    take_intake()
                    if live_changed.is_set():  # before readiness: a loss can complete it
                        live_changed.clear()
                        before = set(core.lost)
                        if core.set_live(agents.snapshot(), warn=False):  # controlled without them at once
                            losses.append((time.monotonic() + LOSS_WARN_S, sorted(core.lost - before)))
                    while losses and time.monotonic() >= losses[0][0]:  # not the run's end: warn
                        log.warning("coordinator: lost %s; controlling %d of %d robots",
                                    ", ".join(losses.pop(0)[1]), len(core.active), len(core.ids))
                    epoch = core.ready_tick()
                    if epoch is None:
                        if repeat.is_set() and last_sent:
                            # messages sent while the router was down are lost: send the
                            # solved epoch again (agents drop what they already have)
                            repeat.clear()
                            for pub, payload in last_sent:
                                pub.put(payload)
                            log.info("coordinator: epoch %d sent again (its tick was announced again)", core.epoch)
                        continue
                    deadline = None
                    if realtime:  # the commands must reach the robots before their window
                        t_obs = epoch * scenario.dt  # the tick's world time
                        deadline = clock.deadline(t_obs + core.latency, margin.margin())
                    orders, record = core.solve(epoch, deadline)
                if stop.is_set():
                    break
                record["dropped_reports"] = inbox.total_dropped
                sent = [(pubs[o.robot], encode(_command(o, core.term))) for o in orders]
                for pub, payload in sent:  # commands first: their latency is what windows allow for
                    pub.put(payload)
                if deadline is not None:
                    margin.record(deadline, time.perf_counter())
                # then the record, built and checked after the commands left (as large as the
                # team: with 100 robots 3 ms in process, more under load)
                payload = encode(Diagnostics(epoch=epoch, t=orders[0].t if orders else 0.0,
                                             record=record, term=core.term))
                diag.put(payload)
                last_sent[:] = [*sent, (diag, payload)]
                repeat.clear()
                if not record.get("certified", False):
                    log.warning("coordinator: epoch %d %s: %s", epoch, record.get("status"), record.get("message"))
        finally:
            if token is not None:
                token.undeclare()
            for s in subs:
                s.undeclare()
            agents.undeclare()
    return 0
