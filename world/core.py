"""The world's bookkeeping without transport: ground truth, drives, audit and records.

Pure: it imports neither zenoh nor msgpack; ``world.node`` feeds it the agents' command
windows and the coordinator's diagnostics, and publishes its observations.

Each epoch k covers world time [t_k, t_k + dt]. With a latency allowance L the robots'
drives execute the window of epoch k - 1 over [t_k, t_k + L) and the window of epoch k over
[t_k + L, t_k + dt) (L = 0: only epoch k's). The record of epoch k says which command each
robot's drive executed, and it is logged ``certified`` only when the world executed what the
coordinator certified: the coordinator certified epoch k, every robot it commanded executed
epoch k's command as sent (not clipped), or held where the coordinator's checks covered it
holding (``hold_covered``: a late command, an agent that died mid-epoch) or it holds where a
certified step of its own left it, within the windows of holding that step covers
(``holds_after``, at most the scenario's ``late_windows``), and the same held
for the part of the previous window that falls into this epoch (for epoch 0, the committed
motion the coordinator checked). An epoch with an FCL contact that is logged certified would be a
wrong certificate: it is logged as an error.
"""

from __future__ import annotations

import logging
import math
from collections import Counter, deque

import numpy as np

from sdpteam.logs import Throttle
from sdpteam.protocol import DIAGNOSTIC_STATUSES
from sdpteam.scenario import Scenario

from .audit import CollisionAuditor
from .record import LATE_ADVICE, NO_PLAN, failed_kind, merged_cause, outcome, summarize
from .sim import Window, World

log = logging.getLogger(__name__)

DIAGNOSTICS_AHEAD = 2  # epochs ahead of the world a diagnostics record or window may be for
AS_CERTIFIED = ("command",)  # drive reasons that execute the certified step as planned
HELD = ("late", "lost", "none")  # the drive held for the window instead
RECENT_EPOCHS = 20  # the live late-window rate is over this many epochs
CONTINUED = "continue"  # the drive ran an earlier command's contingency: that command again


def _finite_number(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and x == x and abs(x) != float("inf")  # pragma: no mutate (float("INF") is inf)


def diagnostics_problem(record: dict, robot_ids, dim: int = 2) -> str | None:
    """What is wrong with a coordinator's diagnostics record for the world's bookkeeping
    (None if nothing): the fields the world acts on must have their types and name known
    robots, a waypoint the world's dimension ``dim``; everything else is only logged."""
    ids = set(robot_ids)
    for name in ("lost", "active", "hold_covered", "continues"):
        v = record.get(name)
        if v is None:
            continue
        if not isinstance(v, list) or not all(isinstance(r, str) for r in v):
            return f"field '{name}' must be a list of robot ids, got {type(v).__name__}"
        unknown = sorted(set(v) - ids)
        if unknown:
            return f"field '{name}' names unknown robot(s) {', '.join(map(repr, unknown[:3]))}"
    for name, least in (("holds_after", 0), ("continue_windows", 1)):
        windows = record.get(name)
        if windows is None:
            continue
        if not isinstance(windows, dict) or not all(
                isinstance(r, str) and isinstance(h, int) and not isinstance(h, bool) and h >= least
                for r, h in windows.items()):
            return f"field '{name}' must map robot ids to whole numbers of windows >= {least}"
        unknown = sorted(set(windows) - ids)
        if unknown:
            return f"field '{name}' names unknown robot(s) {', '.join(map(repr, unknown[:3]))}"
    if "certified" in record and not isinstance(record["certified"], bool):
        return f"field 'certified' must be a bool, got {type(record['certified']).__name__}"
    status = record.get("status")
    if status is not None and status not in DIAGNOSTIC_STATUSES:
        return f"field 'status': unknown status {str(status)[:40]!r}"
    committed = record.get("committed")
    if committed is not None and not (isinstance(committed, dict) and isinstance(committed.get("passed", False), bool)):
        return "field 'committed' must be a map with a boolean 'passed'"
    l2 = record.get("lambda2")
    if l2 is not None and not (isinstance(l2, dict) and all(v is None or _finite_number(v) for v in l2.values())):
        return "field 'lambda2' must map certificates to finite numbers or null"
    for name in ("solve_ms", "epoch_ms"):
        v = record.get(name)
        if v is not None and not (_finite_number(v) and v >= 0):
            return f"field '{name}' must be a finite number >= 0"
    progress = record.get("progress")
    if progress is not None and not (isinstance(progress, dict)
                                     and isinstance(progress.get("stalled", False), bool)):
        return "field 'progress' must be a map with a boolean 'stalled'"
    if progress is not None:
        tight, blocking = progress.get("tight"), progress.get("blocking")
        if tight is not None and not (isinstance(tight, list) and all(isinstance(t, str) for t in tight)):
            return "field 'progress.tight' must be a list of constraint names"
        if blocking is not None and not (isinstance(blocking, list) and all(
                isinstance(b, dict) and isinstance(b.get("pair"), str) for b in blocking)):
            return "field 'progress.blocking' must be a list of maps with a 'pair'"
    waypoint = record.get("waypoint")
    if waypoint is not None and not (isinstance(waypoint, list) and len(waypoint) == dim
                                     and all(_finite_number(v) for v in waypoint)):
        return (f"field 'waypoint' must be [{', '.join('xyz'[:dim])}] of finite numbers or null")
    return None


class WorldCore:
    """Transport-free world bookkeeping: ground truth, drives, audit, records."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.world = World(scenario)
        self.latency = scenario.latency
        self.late_windows = scenario.late_windows
        # robot -> (what its last certified step covers next: 'continue' or 'hold', and the
        # windows of holding it covers after that)
        self._cover: dict[str, tuple[str, int]] = {}
        self._last_active: set[str] = set()  # the robots the last diagnostics record commanded
        self.uncovered: Counter = Counter()  # robot -> windows it held with no certificate covering it
        self._recent: deque = deque(maxlen=RECENT_EPOCHS)  # (late windows, windows) of the last epochs
        self.auditor = CollisionAuditor(
            scenario.robot_ids, [r.proximity for r in scenario.robots],
            [o.id for o in scenario.obstacles], [o.proximity for o in scenario.obstacles],
            margin=scenario.world.audit_margin, floor=scenario.world.floor)
        self.contacts = 0
        self.contact_log: list[dict] = []
        self.min_sep = {"robot_robot": None, "robot_obstacle": None}
        self.epochs: list[dict] = []
        self._window_ok: dict[int, bool] = {}  # epoch -> its window executed as certified
        self._cause: dict[int, str | None] = {}  # epoch -> why it was not (record.UNCERTIFIED_CAUSES)
        self.late: Counter = Counter()  # robot -> windows whose command came late (held, or continued)
        self._late_on: set[tuple[str, int]] = set()  # (robot, epoch): late, the contingency ran on
        self.latencies: list[float] = []  # of every command delivered (late ones too), s
        self.wrong_certificates = 0  # epochs with a contact logged certified (must stay 0)
        self.refused: Counter = Counter()  # robot -> command windows refused as implausible
        self.clamped: Counter = Counter()  # robot -> windows the world cut to physics
        self._throttle = Throttle()

    # ------------------------------------------------------------------ inputs
    def schedule(self, robot: str, epoch: int, velocity, turn_rate: float, reason: str,
                 window: tuple[float, float], latency: float, then: str = "hold",  # pragma: no mutate (any value but 'continue' is a hold)
                 then_windows: int = 1) -> Window | None:
        """An agent hands its robot's drive a command window (reason, ``then`` and
        ``then_windows`` as in Applied). A 'watchdog' stop cancels the windows that have not
        started; a command whose window has started already is refused like a 'late' one. A
        late command leaves the drive with what it has for the window: an earlier command's
        contingency ('continue': that command again) or nothing (it holds). Returns the
        window as the drive executes it (None for a stop)."""
        i = self.world.index(robot)
        if reason == "watchdog":
            self.world.drives[i] = [w for w in self.world.drives[i] if w.start <= self.world.t]
            return None
        if len(velocity) != self.world.dim:
            # the world trusts physics: a velocity of another dimension moves nothing
            self.refused[robot] += 1
            if self._throttle(("dimension", robot)) is not None:  # pragma: no mutate (a log throttle key)
                log.warning("world: refused %s's window of epoch %d: a velocity of %d components in a "
                            "%d-D world (%d refused)", robot, epoch, len(velocity), self.world.dim,
                            self.refused[robot])
            return None
        if reason in ("command", "limit") and float(window[0]) < self.world.t - 1e-9:  # pragma: no mutate (> vs >= at a 1e-9 rounding guard)
            reason = "late"  # it arrived after its window started (by the world's clock)
        if reason == "late":
            kept = next((w for w in self.world.drives[i] if w.epoch == epoch and w.reason == CONTINUED), None)
            if kept is not None:  # the contingency runs on
                self.latencies.append(float(latency))
                self._late_on.add((robot, epoch))
                return kept
            velocity, turn_rate, then, then_windows = (0.0,) * self.world.dim, 0.0, "hold", 0  # pragma: no mutate (any value but 'continue' is a hold)
        # the world trusts physics, not agents: a window for an epoch that is not near, or
        # one that starts far ahead, is refused; one longer than an epoch ends after dt
        current, dt = len(self.epochs), self.scenario.dt
        start, end = float(window[0]), float(window[1])
        if not (current - 1 <= epoch <= current + DIAGNOSTICS_AHEAD
                and start <= self.world.t + (DIAGNOSTICS_AHEAD + 1) * dt + self.latency):
            self.refused[robot] += 1
            if self._throttle(("refused", robot)) is not None:  # pragma: no mutate (a log throttle key)
                log.warning("world: refused %s's window of epoch %d over [%.3f, %.3f) s at epoch %d, "
                            "t=%.3f s: not a window of a near epoch (%d refused)", robot, epoch, start, end,
                            current, self.world.t, self.refused[robot])
            return None
        if end - start > dt * (1 + 1e-9):  # pragma: no mutate (> vs >= at a 1e-9 guard)
            self.clamped[robot] += 1
            if self._throttle(("long", robot)) is not None:  # pragma: no mutate (a log throttle key)
                log.warning("world: %s's window of epoch %d lasts %.3g s, longer than an epoch: it "
                            "ends after dt = %.3f s", robot, epoch, end - start, dt)
            end = start + dt
        win = self.world.schedule(i, Window(epoch, start, end, tuple(float(v) for v in velocity),
                                            float(turn_rate), reason))
        if win.reason == "limit" and reason == "command":
            self.clamped[robot] += 1
            if self._throttle(("limit", robot)) is not None:  # pragma: no mutate (a log throttle key)
                log.warning("world: %s's window of epoch %d asked for %.3g m/s, %.3g rad/s: executed "
                            "within the robot's limits", robot, epoch, math.hypot(*velocity), turn_rate)
        if win.reason in ("command", "limit", "late"):  # every command that reached its agent
            self.latencies.append(float(latency))
        if win.reason in ("command", "limit"):
            # a command in time voids what older commands left for later windows: its own
            # contingency takes over (this command again, for then_windows windows until one
            # arrives in time, or a hold)
            self.world.drives[i] = [w for w in self.world.drives[i]
                                    if not (w.reason == CONTINUED and w.epoch > epoch)]  # pragma: no mutate (> vs >=: the command replaced its own epoch's window already)
            for c in range(1, then_windows + 1 if then == "continue" else 1):
                if any(w.epoch == epoch + c for w in self.world.drives[i]):
                    break  # the command of that window came first
                self.world.schedule(i, Window(epoch + c, win.end + (c - 1) * dt, win.end + c * dt,
                                              win.velocity, win.turn_rate, CONTINUED))
        return win

    def scheduled(self, robot: str, epoch: int) -> bool:
        """Whether robot's drive has a window for ``epoch`` from its agent (commanded or
        refused late; a contingency is not one)."""
        i = self.world.index(robot)
        return any(w.epoch == epoch and w.reason != CONTINUED for w in self.world.drives[i])

    # ------------------------------------------------------------------ outputs
    def observation(self, i: int):
        """What robot i senses now: (pose (x, y[, z], theta), obstacles, targets, drive), drive
        being the window its drive executes now (until the next epoch's window starts) or
        None when it holds."""
        obs, tgs = self.world.sense(i)
        pose = tuple(float(v) for v in self.world.poses[i])
        return pose, obs, tgs, self.world.drive_at(i, self.world.t)

    def _audit(self, w: World) -> None:
        res = self.auditor.audit(w.positions, w.obstacles.positions)
        self.contacts += len(res.contacts)
        for c in res.contacts[:5]:
            if len(self.contact_log) < 100:
                self.contact_log.append({"t": w.t, "a": c.a, "b": c.b, "distance": c.distance,
                                         "tolerance": c.tolerance})
        for key, val in (("robot_robot", res.min_robot_robot), ("robot_obstacle", res.min_robot_obstacle)):
            if val is not None and np.isfinite(val):
                old = self.min_sep[key]
                self.min_sep[key] = val if old is None else min(old, val)

    def step(self, k: int, diag: dict | None, lost: set[str] = frozenset()) -> dict:
        """Advance epoch k with the audit and return its record. ``diag`` is the
        coordinator's record of epoch k (None if it never came); ``lost``: robots whose
        agent is gone or which the coordinator does not control."""
        w = self.world
        truth = w.snapshot()
        before = self.contacts
        dt, L = self.scenario.dt, self.latency
        t0 = w.tick * dt
        w.advance(dt, self._audit)
        reasons, late, executed = [], [], []
        for i, rid in enumerate(w.robot_ids):
            runs = w.executed(i, t0, t0 + dt)
            executed.append([[e, r] for e, r, _ in runs])
            ran = {e: r for e, r, _ in runs}
            if k in ran:
                reasons.append(ran[k])
                if ran[k] == "late" or (rid, k) in self._late_on:
                    self._late_on.discard((rid, k))  # pragma: no mutate (memory only: the end of step drops it too)
                    late.append(rid)
                    self.late[rid] += 1
            elif rid in lost:
                reasons.append("lost")
            else:
                reasons.append("none")
        self._warn_if_late(k, len(late), len(w.robot_ids))
        d = diag or {}
        if diag is None:  # no decision for this epoch: what the last one commanded runs its contingency
            active = set(self._last_active)
        else:
            active = set(d.get("active") or ())
            self._last_active = active
        covered = set(d.get("hold_covered") or ())
        claimed = d.get("certified") is True
        holds_after = d.get("holds_after") or {}
        continues = set(d.get("continues") or ())
        cont_windows = d.get("continue_windows") or {}
        uncovered = []
        for i, rid in enumerate(w.robot_ids):
            # (windows of continuation, then windows of holding) the last certified step covers
            go, left = self._cover.get(rid, (0, 0))  # pragma: no mutate (every epoch sets every robot's cover: the default is read in the first only, where no drive continues)
            if reasons[i] == CONTINUED:  # covered only where the step before certified it
                self._cover[rid] = (go - 1, left) if go > 0 else (0, 0)  # pragma: no mutate (go >= 0, or always: a negative go covers nothing, as 0 does; the else's (0, 0) is pinned by test_continuations_no_certificate_listed_stay_uncovered_window_after_window)
                if rid in active and go <= 0:
                    uncovered.append(rid)
            elif reasons[i] in HELD:
                prior = go == 0 and left > 0
                self._cover[rid] = (0, left - 1 if prior else 0)
                if rid in active and rid not in covered and not prior:
                    uncovered.append(rid)
            elif claimed and reasons[i] in AS_CERTIFIED and rid in active:
                # a certified step of its own covers the contingency that may follow it
                c = min(int(cont_windows.get(rid, 1)), self.late_windows) if rid in continues else 0
                self._cover[rid] = (c, max(0, min(holds_after.get(rid, 0), self.late_windows - c)))
            else:
                self._cover[rid] = (0, 0)
        for rid in uncovered:
            self.uncovered[rid] += 1
            if self._throttle(("uncovered", rid)) is not None:  # pragma: no mutate (a log throttle key)
                why = reasons[w.robot_ids.index(rid)]  # pragma: no mutate (the log line's text only)
                log.warning("world: %s %s in epoch %d (%s) where no certificate covered it: neither "
                            "this epoch's hold check nor its last certified step (which covers its "
                            "contingency for at most %d window(s), [world] late_windows); %d such "
                            "window(s)", rid, "continued" if why == CONTINUED else "held", k, why,
                            self.late_windows, self.uncovered[rid])
        if diag is None:
            # certified only if every robot the last decision commanded runs a contingency
            # that decision's certificates covered (nothing else was decided)
            ok = bool(active) and not uncovered and all(
                reasons[i] in HELD or reasons[i] == CONTINUED
                for i, rid in enumerate(w.robot_ids) if rid in active)
        else:
            ok = claimed and not uncovered and all(
                reasons[i] in AS_CERTIFIED or reasons[i] in HELD or reasons[i] == CONTINUED
                for i, rid in enumerate(w.robot_ids) if rid in active)
        self._window_ok[k] = ok
        if L == 0:
            head_ok = True
        elif k == 0:
            head_ok = (d.get("committed") or {}).get("passed") is True
        else:
            head_ok = self._window_ok.get(k - 1) is True
        certified = ok and head_ok
        # why not: this window's own step, and its head (the window before it, or at k = 0
        # the motion committed before), whichever is worse
        own = None if ok else (failed_kind(d.get("certificates")) if diag is not None and not claimed
                               else "execution")
        head = None if head_ok else (self._cause.get(k - 1) or ("execution" if k else "safety"))
        cause = merged_cause(own, head)
        self._cause[k] = own
        self._late_on = {x for x in self._late_on if x[1] > k}  # pragma: no mutate (memory only)
        self._window_ok.pop(k - 2, None)  # pragma: no mutate (memory only: k - 1 is all a later epoch reads)
        self._cause.pop(k - 2, None)  # pragma: no mutate (memory only)
        contacts = self.contacts - before
        if contacts and certified:
            self.wrong_certificates += 1
            log.error("world: epoch %d had %d contact(s) although it was executed as "
                      "certified: a certificate was wrong", k, contacts)
        rec = {
            "k": k, **truth,
            "lambda2": d.get("lambda2", {"proximity": None, "network": None, "coverage": None}),
            "status": d.get("status", NO_PLAN),
            "certified": certified,
            "claimed_certified": claimed,
            "uncertified": cause,
            "solve_ms": d.get("solve_ms"),
            "epoch_ms": d.get("epoch_ms"),
            "terms": d.get("terms", {}),
            "certificates": d.get("certificates", {}),
            "contacts": contacts,
            "applied": reasons,
            "executed": executed,
            "late": late,
            "uncovered": uncovered,
            "commanded": sorted(d.get("active") or ()),
            "diagnostics_epoch": d.get("epoch", k if diag is not None else None),
            # the coordinator's liveness record and waypoint (its claims; the summary judges
            # progress from the ground truth)
            "progress": d.get("progress"),
            "waypoint": d.get("waypoint"),
        }
        self.epochs.append(rec)
        return rec

    def _warn_if_late(self, k: int, late: int, windows: int) -> None:
        """Say so while the run goes on when LATE_ADVICE or more of the windows of the last
        RECENT_EPOCHS epochs were late: the machine does not meet the latency allowance, and
        the certificates cover at most late_windows late windows in a row."""
        self._recent.append((late, windows))
        if len(self._recent) < RECENT_EPOCHS:
            return
        frac = sum(a for a, _ in self._recent) / max(sum(b for _, b in self._recent), 1)
        if frac < LATE_ADVICE or self._throttle("late rate") is None:  # pragma: no mutate (a log throttle key)
            return
        recent = np.array(self.latencies[-RECENT_EPOCHS * windows:])
        p90 = f"{1e3 * float(np.percentile(recent, 90)):.0f} ms" if len(recent) else "not measured"
        log.warning("world: %.0f%% of the windows of epochs %d-%d were late (command latency p90 %s "
                    "against an allowance of %.0f ms); the certificates cover at most %d late "
                    "window(s) in a row ([world] late_windows): raise [world] latency or "
                    "late_windows, or lighten the machine", 100 * frac, k - RECENT_EPOCHS + 1, k,
                    p90, 1e3 * self.latency, self.late_windows)

    def summary(self) -> dict:
        s = summarize(self.scenario.header(), self.epochs, self.contacts, self.min_sep)
        s["contacts"] = self.contact_log
        lat = np.array(self.latencies)
        s["latency_s"] = {
            "allowance": self.latency,
            "median": float(np.median(lat)) if len(lat) else None,
            "p90": float(np.percentile(lat, 90)) if len(lat) else None,
            "max": float(lat.max()) if len(lat) else None,
        }
        s["late_windows"] = dict(sorted(self.late.items()))
        s["uncovered_windows"] = dict(sorted(self.uncovered.items()))
        slots = len(self.epochs) * len(self.world.robot_ids)  # (epoch, robot) windows
        s["late_fraction"] = sum(self.late.values()) / slots if slots else 0.0
        s["wrong_certificates"] = self.wrong_certificates
        s["outcome"] = outcome(s)
        s["refused_windows"] = dict(sorted(self.refused.items()))
        s["clamped_windows"] = dict(sorted(self.clamped.items()))
        return s
