"""The world-simulator process: ground truth, sensing, the FCL audit and the run directory.

Per epoch k:
1. publish to every robot what it senses and what its drive is committed to
   (``obs/<id>``, Observation with tick k);
2. lockstep: wait until the coordinator's diagnostics of epoch k are in and every robot it
   commanded has handed its drive the window of epoch k (``applied/<id>``) or lost its
   agent; real time: wait until the epoch's wall-clock end;
3. integrate the drives' command windows over dt in substeps, auditing every substep with
   FCL (world.core);
4. append the epoch (ground truth before the step, what each drive executed, the
   coordinator's diagnostics of epoch k and nothing else, the audit) to
   ``DIR/epochs.jsonl``.
At the end it announces 'stop' on ``control``, writes ``DIR/summary.json`` and the figures.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import zenoh

from sdpteam import keys
from sdpteam.errors import InvalidInput
from sdpteam.messages import TERM_WINDOW, Applied, Control, Diagnostics, Observation, Sensed, encode
from sdpteam.node import Inbox, Liveliness, stop_on_signals
from sdpteam.protocol import OUTCOMES
from sdpteam.scenario import Scenario

from .core import DIAGNOSTICS_AHEAD, WorldCore, diagnostics_problem
from .record import RunWriter, hand_over, prepare_run_dir, stall_detail, timing_advice, write_progress

log = logging.getLogger(__name__)

RESEND_S = 1.0  # lockstep: a tick still waited for after this long is announced again


def _observation(core: WorldCore, i: int, tick: int) -> Observation:
    pose, obs, tgs, drive = core.observation(i)

    def conv(s):
        return Sensed(id=s.id, position=s.position, velocity=s.velocity, proximity=s.proximity,
                      max_speed=s.max_speed,
                      max_accel=None if s.max_accel == float("inf") else s.max_accel)

    return Observation(robot=core.world.robot_ids[i], tick=tick, t=core.world.t, pose=pose,
                       obstacles=tuple(conv(s) for s in obs), targets=tuple(conv(s) for s in tgs),
                       drive_epoch=drive.epoch if drive else -1,
                       drive_velocity=drive.velocity if drive else (0.0,) * core.world.dim,
                       drive_turn_rate=drive.turn_rate if drive else 0.0)


def main(config: zenoh.Config, scenario: Scenario, out: str | Path, prefix: str = keys.DEFAULT_PREFIX,
         stop: threading.Event | None = None, epochs: int | None = None,
         wait_timeout: float = 120.0, stall_timeout: float = 30.0, figures: bool = True,
         overwrite: bool = False, live: int | None = None,
         owner: tuple[int, int] | None = None) -> int:
    """Run the world until the scenario's epochs are done (or ``epochs``), SIGINT/SIGTERM, or a
    stall. Returns the outcome's code (sdpteam.protocol.OUTCOMES) on a completed run, 1 when
    stopped early or stalled, 3 when the team never came up. ``out`` is refused at once if
    it already holds a run, unless ``overwrite`` (world.record.prepare_run_dir). Every exit
    after the session opened announces stop, so no process waits for ever. With ``live`` (a
    port; 0: a free one), the run is served to Foxglove over its WebSocket protocol as it
    goes (world.recording; each epoch once the next has been integrated, for its step).
    At the end the run is also recorded as MCAP (run.mcap, with foxglove_layout.json), and
    with ``owner`` (uid, gid) the run directory and everything in it is handed to them."""
    out = prepare_run_dir(out, overwrite)  # before the team is waited for
    if epochs is not None and epochs < 1:
        raise InvalidInput(f"epochs must be >= 1, got {epochs}")
    stop = stop or threading.Event()
    core = WorldCore(scenario)
    ids = scenario.robot_ids
    n_epochs = epochs or scenario.epochs
    lock = threading.Condition()
    diags: dict[int, dict] = {}
    lost: set[str] = set()  # robots uncontrolled this epoch: agent gone, or not commanded
    ever_lost: set[str] = set()
    inbox = Inbox("world", ids)
    diag_inbox = Inbox("world diag")
    handovers: list[dict] = []

    def uncontrolled(diag: dict | None) -> set[str]:
        """Robots nothing commands: those whose agent is gone and those the coordinator's
        diagnostics list as lost."""
        gone = set(ids) - agents.snapshot()
        return gone | (set(diag.get("lost") or ()) & set(ids) if diag else set())

    def waiting_for(k: int) -> list[str]:
        """Lockstep: the robots epoch k still waits for (commanded, agent alive, no window of
        epoch k yet); call with the lock held and the diagnostics of k in."""
        held = uncontrolled(diags[k])
        active = set(diags[k].get("active") or ids)
        return sorted(r for r in ids if r in active and r not in held and not core.scheduled(r, k))

    def on_applied(a: Applied, _key: str) -> None:
        with lock:
            core.schedule(a.robot, a.epoch, a.velocity, a.turn_rate, a.reason,
                          (a.window_start, a.window_end), a.latency, a.then, a.then_windows)
            lock.notify_all()

    term = [0]  # the newest coordinator term heard of

    def on_diag(d: Diagnostics, key: str) -> None:
        with lock:
            if d.term < term[0]:
                diag_inbox.drop("diagnostics of an older term", key, f"term {d.term} < {term[0]}, epoch {d.epoch}")
                return
            if term[0] and d.term > term[0] + TERM_WINDOW:
                diag_inbox.drop("diagnostics of a term far ahead", key,
                                f"term {d.term} > {term[0]} + {TERM_WINDOW}, epoch {d.epoch}")
                return
            if d.term > term[0]:
                if term[0]:
                    log.warning("world: coordinator term %d took over from term %d at epoch %d", d.term,
                                term[0], d.epoch)
                handovers.append({"term": d.term, "epoch": d.epoch, "after_term": term[0] or None})
                term[0] = d.term
            # a record for an epoch already integrated is moot, and one for an epoch far
            # ahead cannot be the coordinator's (it solves the epoch the world observed)
            if len(core.epochs) <= d.epoch <= len(core.epochs) + DIAGNOSTICS_AHEAD:
                diags[d.epoch] = {**d.record, "epoch": d.epoch, "term": d.term}
            lock.notify_all()

    def notify():
        with lock:
            lock.notify_all()

    realtime = scenario.world.mode == "realtime"
    code = 0
    with stop_on_signals(stop, "world"), zenoh.open(config) as session:
        pubs = {rid: session.declare_publisher(keys.observation(rid, prefix)) for rid in ids}
        control = session.declare_publisher(keys.control(prefix))
        subs = [
            session.declare_subscriber(keys.applied_all(prefix), inbox.handler(Applied, on_applied, check_key=True)),
            session.declare_subscriber(keys.diagnostics(prefix), diag_inbox.handler(
                Diagnostics, on_diag, check=lambda d: diagnostics_problem(d.record, ids, scenario.dim))),
        ]
        agents = Liveliness(session, "agent", prefix, notify)
        coord = Liveliness(session, "coordinator", prefix, notify)
        token = session.liveliness().declare_token(keys.alive("world", "main", prefix))
        log.info("world: waiting for %d agents and the coordinator", len(ids))
        if not (agents.wait_for(ids, wait_timeout, stop) and coord.wait_for(["main"], wait_timeout, stop)):
            missing = sorted(set(ids) - agents.snapshot())
            log.error("world: team not up after %.0f s (missing agents: %s; coordinator %s)",
                      wait_timeout, ", ".join(missing) or "none",
                      "up" if coord.snapshot() else "missing")
            control.put(encode(Control(action="stop", epoch=0, t=core.world.t)))  # nobody waits for ever
            token.undeclare()
            return 3 if not stop.is_set() else 1
        viewer = None
        try:
            writer = RunWriter(out, scenario.header())
            if live is not None:
                from .recording import Recorder, write_layout
                viewer = Recorder(scenario.header(), port=live)
                layout_path = write_layout(out, scenario.header())  # to import while it runs
                log.info("world: Foxglove live view on ws://127.0.0.1:%d (layout: %s)", viewer.port,
                         layout_path)
        except BaseException:
            control.put(encode(Control(action="stop", epoch=0, t=core.world.t)))
            token.undeclare()
            raise
        log.info("world: team up; running %d epochs of %s (%s, latency allowance %.3f s), log in %s",
                 n_epochs, scenario.name, "real-time" if realtime else "lockstep", core.latency, out)
        t_wall = time.monotonic()
        try:
            def observe(k: int) -> None:
                with lock:
                    tick = encode(Control(action="tick", epoch=k, t=core.world.t))
                    observations = [encode(_observation(core, i, k)) for i in range(len(ids))]
                control.put(tick)  # first: the coordinator refuses reports of unannounced ticks
                for rid, payload in zip(ids, observations):
                    pubs[rid].put(payload)

            observe(0)
            for k in range(n_epochs):
                if stop.is_set():
                    code = 1
                    break
                with lock:
                    if realtime:
                        # the epoch runs in real time: the drives take whatever windows the
                        # agents hand them before its end
                        deadline = t_wall + (k + 1) * scenario.dt
                        while not stop.is_set() and time.monotonic() < deadline:
                            lock.wait(deadline - time.monotonic())
                        if stop.is_set():
                            code = 1
                            break
                    else:
                        deadline = time.monotonic() + stall_timeout
                        resend = time.monotonic() + RESEND_S
                        while not stop.is_set():
                            if k in diags and not waiting_for(k):
                                break
                            if time.monotonic() > deadline:
                                break
                            if time.monotonic() > resend:
                                # messages sent while a coordinator or the router was down
                                # are lost: say the tick again (a duplicate changes nothing)
                                lock.release()
                                try:
                                    observe(k)
                                finally:
                                    lock.acquire()
                                resend = time.monotonic() + RESEND_S
                            lock.wait(min(0.5, max(0.0, deadline - time.monotonic()), RESEND_S))
                        else:
                            code = 1
                            break
                        if k not in diags or waiting_for(k):
                            log.error("world: epoch %d stalled for %.0f s (waiting for %s)", k,
                                      stall_timeout, ", ".join(waiting_for(k)) if k in diags
                                      else "the coordinator's diagnostics")
                            code = 1
                            break
                    diag = diags.pop(k, None)  # the record of epoch k and no other
                    for old in [e for e in diags if e < k]:
                        del diags[old]
                    held = uncontrolled(diag)
                    for rid in sorted(held - lost):
                        log.warning("world: %s is uncontrolled from epoch %d (%s); its drive "
                                    "finishes its windows, then holds", rid, k,
                                    "its agent is gone" if rid not in agents.snapshot()
                                    else "the coordinator no longer commands it")
                    for rid in sorted(lost - held):
                        log.warning("world: %s is controlled again from epoch %d", rid, k)
                    lost = held
                    ever_lost |= held
                    rec = core.step(k, diag, held)
                if k + 1 < n_epochs and not stop.is_set():
                    observe(k + 1)  # before the log is written: sensing latency is the budget
                writer.write_epoch(rec)
                write_progress(out, k + 1, n_epochs, core.world.t, time.monotonic() - t_wall)
                if viewer is not None:
                    if len(core.epochs) >= 2:
                        viewer.log(core.epochs[-2], rec)  # the epoch before, with its step
                if rec["contacts"]:
                    log.error("world: %d FCL contact(s) in epoch %d", rec["contacts"], k)
                if rec["late"]:
                    log.warning("world: epoch %d: %s held for a late command", k, ", ".join(rec["late"]))
                if (k + 1) % max(1, n_epochs // 10) == 0 or k + 1 == n_epochs:
                    log.info("world: epoch %d/%d t=%.1f s status=%s contacts=%d", k + 1, n_epochs,
                             core.world.t, rec["status"], core.contacts)
        finally:
            control.put(encode(Control(action="stop", epoch=len(core.epochs), t=core.world.t)))
            with lock:
                summary = core.summary()
            summary["completed"] = code == 0 and len(core.epochs) == n_epochs
            summary["wall_s"] = time.monotonic() - t_wall
            summary["lost_robots"] = sorted(ever_lost)
            summary["coordinator_terms"] = handovers
            summary["dropped_messages"] = inbox.total_dropped + diag_inbox.total_dropped
            summary["dropped_by_reason"] = dict(sorted((inbox.dropped + diag_inbox.dropped).items()))
            writer.close(summary)
            if viewer is not None:
                if core.epochs:
                    viewer.log(core.epochs[-1])
                viewer.close()
            token.undeclare()
            for s in subs:
                s.undeclare()
            agents.undeclare()
            coord.undeclare()
    if figures:
        try:
            from .figures import plot_run
            plot_run(out)
        except Exception:  # figures are a convenience; the log and summary are already safe
            log.exception("world: figures failed")
    try:
        from .recording import write_mcap
        write_mcap(out)
    except Exception:  # so is the recording: `sdpteam export DIR --mcap` writes it again
        log.exception("world: the MCAP recording failed")
    if owner is not None:
        hand_over(out, *owner)
    log.info("world: done: %d epochs, %d contacts, certified %.0f%%, outcome %s%s", len(core.epochs),
             core.contacts, 100 * (summary.get("certified_fraction") or 0), summary.get("outcome"),
             f" ({stall_detail(summary)})" if summary.get("stalled") else "")
    advice = timing_advice(summary)
    if advice:
        log.warning("world: %s", advice)
    if code == 0:
        code = OUTCOMES[summary["outcome"]]
    return code
