"""The world-simulator process: ground truth, sensing, the FCL audit and the run directory.

Per epoch k:
1. publish to every robot what it senses (``obs/<id>``, Observation with tick k);
2. lockstep: wait until every live robot's agent has applied its command for epoch k
   (``applied/<id>``); real-time: wait until the epoch's wall-clock deadline;
3. integrate the applied velocities over dt in substeps, auditing every substep with FCL;
4. append the epoch (ground truth before the step, the coordinator's diagnostics for k, the
   audit) to ``DIR/epochs.jsonl``.
At the end it announces 'stop' on ``control``, writes ``DIR/summary.json`` and the figures.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from sdpteam import keys
from sdpteam.messages import Applied, Control, Diagnostics, Observation, Sensed, encode
from sdpteam.node import Inbox, Liveliness, stop_on_signals
from sdpteam.scenario import Scenario

from .audit import CollisionAuditor
from .record import RunWriter, summarize
from .sim import World

log = logging.getLogger(__name__)


class WorldCore:
    """Transport-free world bookkeeping: ground truth, audit, records."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.world = World(scenario)
        self.auditor = CollisionAuditor(
            scenario.robot_ids, [r.proximity for r in scenario.robots],
            [o.id for o in scenario.obstacles], [o.proximity for o in scenario.obstacles],
            margin=scenario.world.audit_margin)
        self.contacts = 0
        self.contact_log: list[dict] = []
        self.min_sep = {"robot_robot": None, "robot_obstacle": None}
        self.epochs: list[dict] = []

    def _audit(self, w: World) -> None:
        res = self.auditor.audit(w.poses[:, :2], w.obstacles.positions)
        self.contacts += len(res.contacts)
        for c in res.contacts[:5]:
            if len(self.contact_log) < 100:
                self.contact_log.append({"t": w.t, "a": c.a, "b": c.b, "distance": c.distance,
                                         "tolerance": c.tolerance})
        for key, val in (("robot_robot", res.min_robot_robot), ("robot_obstacle", res.min_robot_obstacle)):
            if val is not None and np.isfinite(val):
                old = self.min_sep[key]
                self.min_sep[key] = val if old is None else min(old, val)

    def observation(self, i: int, tick: int) -> Observation:
        obs, tgs = self.world.sense(i)
        pose = tuple(float(v) for v in self.world.poses[i])
        conv = lambda s: Sensed(id=s.id, position=s.position, velocity=s.velocity, proximity=s.proximity)
        return Observation(robot=self.world.robot_ids[i], tick=tick, t=self.world.t, pose=pose,
                           obstacles=tuple(conv(s) for s in obs), targets=tuple(conv(s) for s in tgs))

    def step(self, k: int, applied: dict[str, Applied], diag: dict | None,
             lost: set[str] = frozenset()) -> dict:
        """Apply the commands, advance one epoch with the audit, return the epoch record.
        Robots in ``lost`` (agent gone, or not controlled by the coordinator) hold."""
        truth = self.world.snapshot()
        before = self.contacts
        reasons = {}
        for i, rid in enumerate(self.world.robot_ids):
            a = applied.get(rid)
            if rid in lost:
                self.world.apply(i, (0.0, 0.0), 0.0)
                reasons[rid] = "lost"
            elif a is None:
                self.world.apply(i, (0.0, 0.0), 0.0)
                reasons[rid] = "none"
            else:
                self.world.apply(i, a.velocity, a.turn_rate)
                reasons[rid] = a.reason
        self.world.advance(self.scenario.dt, self._audit)
        d = diag or {}
        rec = {
            "k": k, **truth,
            "lambda2": d.get("lambda2", {"proximity": None, "network": None, "coverage": None}),
            "status": d.get("status", "no_diagnostics"),
            "certified": bool(d.get("certified", False)),
            "solve_ms": d.get("solve_ms"),
            "epoch_ms": d.get("epoch_ms"),
            "terms": d.get("terms", {}),
            "certificates": d.get("certificates", {}),
            "contacts": self.contacts - before,
            "applied": [reasons[r] for r in self.world.robot_ids],
        }
        self.epochs.append(rec)
        return rec

    def summary(self) -> dict:
        s = summarize(self.scenario.header(), self.epochs, self.contacts, self.min_sep)
        s["contacts"] = self.contact_log
        return s


def main(config: zenoh.Config, scenario: Scenario, out: str | Path, prefix: str = keys.DEFAULT_PREFIX,
         stop: threading.Event | None = None, epochs: int | None = None,
         wait_timeout: float = 120.0, stall_timeout: float = 30.0, figures: bool = True) -> int:
    """Run the world until the scenario's epochs are done (or ``epochs``), SIGINT/SIGTERM, or a
    stall. Returns 0 on a completed run, 1 when stopped early or stalled, 3 when the team
    never came up."""
    stop = stop or threading.Event()
    core = WorldCore(scenario)
    ids = scenario.robot_ids
    n_epochs = epochs or scenario.epochs
    lock = threading.Condition()
    applied: dict[str, Applied] = {}
    ready: dict[str, int] = {}
    diags: dict[int, dict] = {}
    lost: set[str] = set()  # robots held this epoch: agent gone, or not controlled
    ever_lost: set[str] = set()
    inbox = Inbox("world", ids)

    def uncontrolled(diag: dict | None) -> set[str]:
        """Robots to hold: those whose agent is gone and those the coordinator's
        diagnostics list as lost (it commands neither)."""
        gone = set(ids) - agents.snapshot()
        return gone | (set(diag.get("lost") or ()) & set(ids) if diag else set())

    def waiting_for(k: int) -> list[str]:
        """Lockstep: the robots epoch k still waits for (commanded, agent alive, not yet
        applied); call with the lock held and the diagnostics of k in."""
        held = uncontrolled(diags[k])
        return sorted(r for r in ids if r not in held and ready.get(r, -1) < k)

    def on_applied(a: Applied, _key: str) -> None:
        with lock:
            applied[a.robot] = a
            if a.reason in ("command", "limit"):
                ready[a.robot] = max(ready.get(a.robot, -1), a.epoch)
            lock.notify_all()

    def on_diag(d: Diagnostics, _key: str) -> None:
        with lock:
            diags[d.epoch] = d.record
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
            session.declare_subscriber(keys.diagnostics(prefix), Inbox("world diag").handler(Diagnostics, on_diag)),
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
            token.undeclare()
            return 3 if not stop.is_set() else 1
        writer = RunWriter(out, scenario.header())
        log.info("world: team up; running %d epochs of %s (%s), log in %s", n_epochs, scenario.name,
                 "real-time" if realtime else "lockstep", out)
        t_wall = time.monotonic()
        try:
            for k in range(n_epochs):
                if stop.is_set():
                    code = 1
                    break
                for i, rid in enumerate(ids):
                    pubs[rid].put(encode(core.observation(i, k)))
                with lock:
                    if realtime:
                        deadline = t_wall + (k + 1) * scenario.dt
                        while not stop.is_set() and time.monotonic() < deadline:
                            lock.wait(deadline - time.monotonic())
                    else:
                        deadline = time.monotonic() + stall_timeout
                        while not stop.is_set():
                            if k in diags and not waiting_for(k):
                                break
                            if time.monotonic() > deadline:
                                break
                            lock.wait(min(0.5, max(0.0, deadline - time.monotonic())))
                        else:
                            code = 1
                            break
                        if k not in diags or waiting_for(k):
                            log.error("world: epoch %d stalled for %.0f s (waiting for %s)", k,
                                      stall_timeout, ", ".join(waiting_for(k)) if k in diags
                                      else "the coordinator's diagnostics")
                            code = 1
                            break
                    snap = dict(applied)
                    diag = diags.pop(k, None)
                    if realtime and diag is None and diags:
                        diag = diags[max(diags)]
                held = uncontrolled(diag)
                for rid in sorted(held - lost):
                    log.warning("world: %s is lost at epoch %d (%s); the robot holds", rid, k,
                                "its agent is gone" if rid not in agents.snapshot()
                                else "the coordinator no longer controls it")
                for rid in sorted(lost - held):
                    log.warning("world: %s is controlled again from epoch %d", rid, k)
                lost = held
                ever_lost |= held
                rec = core.step(k, snap, diag, held)
                writer.write_epoch(rec)
                if rec["contacts"]:
                    log.error("world: %d FCL contact(s) in epoch %d", rec["contacts"], k)
                if (k + 1) % max(1, n_epochs // 10) == 0 or k + 1 == n_epochs:
                    log.info("world: epoch %d/%d t=%.1f s status=%s contacts=%d", k + 1, n_epochs,
                             core.world.t, rec["status"], core.contacts)
        finally:
            control.put(encode(Control(action="stop", epoch=len(core.epochs), t=core.world.t)))
            summary = core.summary()
            summary["completed"] = code == 0 and len(core.epochs) == n_epochs
            summary["lost_robots"] = sorted(ever_lost)
            summary["dropped_messages"] = inbox.total_dropped
            writer.close(summary)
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
    log.info("world: done: %d epochs, %d contacts, certified %.0f%%", len(core.epochs), core.contacts,
             100 * (summary.get("certified_fraction") or 0))
    return code
