"""The coordinator's logic without transport: latest reports in, certified commands out.

Pure: it imports neither zenoh nor msgpack. ``coordinator.node`` feeds it decoded reports and
liveliness changes and publishes what :meth:`CoordinatorCore.solve` returns.

Timing (docs/safety.md, "Time: command windows and the latency allowance"): epoch k is solved from every controlled robot's report of
world tick k (time t_k). Its commands are valid for the window [t_k + L, t_k + L + dt], L the
latency allowance; each report says what the robot's drive is committed to until then, and
the controller plans from the poses that motion reaches.

A robot whose agent's liveliness token goes away is *lost*: nothing commands it any more,
and its drive finishes the command windows it already has (a command's contingency
included, Order.then), then holds (the world does exactly that). From its last report (tick
j, pose q, committed velocity v until t_j + L) and the last commands sent to it, it ends at
A = q + v L, at B = A + (1 + c_j) v_j dt if its drive took the command of epoch j (c_j: the
windows that command's contingency continues it, 0 for a hold), or at A + m v dt if the
next never came, m the windows of continuation the motion it executes has left (the most
any command sent for its window or before leaves; a coordinator that restarted mid-run
does not know the commands of the epochs before its first, and allows the newest of them,
epoch f - 1, what late_windows leaves it: late_windows - max(0, e - f + 1) in the window of
epoch e): it is modelled as a static obstacle
covering every segment from A to those ends (the disc through the corners of their
bounding box) with its own proximity tolerance. The others' plans are also safe with any
robot holding instead of moving (the controller's hold-robust checks) or continuing (a
continuation clears every other robot's reach), so the epoch in which an agent dies is
covered too. A robot lost before it ever reported to this coordinator is at its scenario
start if nobody can have moved it (this coordinator commanded the team from the run's first
epoch, or the run has not passed its first tick). A coordinator that restarted mid-run
knows nothing of such a robot: it solves no tick and commands nobody until the robot
reports (the drives finish their windows and hold). Commanding the others
around the disc of everywhere it could be was tried: with the disc over the whole block,
the recovery from inside it moved robots into each other.

A lost robot whose agent is back rejoins once it has reported an observation of the team's
tick, if every certificate holds with it in the team at that state; until then it stays an
obstacle and the reason is logged once.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from sdpteam.errors import InvalidInput

from .controller import MAX_LATE_WINDOWS
from .configure import arc_allowance, body_allowance, control_points, initial_state, make_controller
from .fusion import RobotReport, SensedItem, fuse
from .liveness import Liveness
from .model import Obstacles

log = logging.getLogger(__name__)

# the commands remembered per robot: a contingency can still run late_windows - 1 windows
# after its command (at most MAX_LATE_WINDOWS - 1), and the report's own epoch comes after
# the drive's window (test_the_coordinator_remembers_every_command_whose_contingency_can_still_run)
SENT_MEMORY = MAX_LATE_WINDOWS + 2


@dataclass(frozen=True)
class Reported:
    """One robot's report, as the coordinator keeps it (the Report message's fields)."""

    robot: str
    seq: int
    tick: int
    t: float
    pose: tuple[float, ...]  # (x, y[, z], theta)
    obstacles: tuple[SensedItem, ...]
    targets: tuple[SensedItem, ...]
    drive_epoch: int = -1
    drive_velocity: tuple[float, ...] = (0.0, 0.0)
    drive_turn_rate: float = 0.0
    term: int = 0


@dataclass(frozen=True)
class Order:
    """One command to send: robot, epoch, seq, observation time t (s), velocity (m/s),
    turn rate (rad/s), certified, status, the world-time window [start, end) (s), and
    what the drive does for the next windows if the next commands are late: 'hold' or
    'continue' (this command again, for then_windows windows until one arrives in time;
    only where the controller certified it)."""

    robot: str
    epoch: int
    seq: int
    t: float
    velocity: tuple[float, ...]
    turn_rate: float
    certified: bool
    status: str
    window: tuple[float, float]
    then: str = "hold"
    then_windows: int = 0  # windows the contingency continues this command (0 with 'hold')


class CoordinatorCore:
    """Transport-free coordinator logic: latest reports -> certified commands."""

    def __init__(self, scenario, formulation=None) -> None:
        self.scenario = scenario
        self.ids = scenario.robot_ids
        self._formulation = formulation
        self.latency = scenario.latency
        self.active: tuple[str, ...] = self.ids  # robots under control, scenario order
        self.lost: set[str] = set()
        self._seen: set[str] = set()  # robots whose agents have been alive
        self._live: set[str] = set()
        self._lost_tick: dict[str, int] = {}  # newest tick a robot reported before its loss
        self._refused: dict[str, str] = {}  # why a returning robot could not rejoin (logged once)
        # the last commands sent to each robot, newest last: (epoch, velocity, windows of
        # continuation its contingency allows, 0 for a hold)
        self._sent: dict[str, deque] = {}
        self._first: int | None = None  # the epoch of this coordinator's first command
        self.controller = make_controller(scenario, formulation)
        self.reports: dict[str, Reported] = {}
        self.epoch = -1
        self.last_result = None  # the controller's EpochResult of the last solve
        self.last_inputs = None  # (controller, state, obstacles, targets, waypoint, formation) of it
        # sequence numbers start from the clock so a restarted coordinator outranks its past
        self._seq = time.time_ns() // 1000
        self.term = 1  # this coordinator's authority (coordinator.node raises it on takeover)
        self.world_tick: int | None = None  # the latest tick the world announced
        self._early: dict[str, Reported] = {}  # reports of the next tick, before its announcement
        self._max_speed = {r.id: r.speed_limit for r in scenario.robots}
        self._grow = body_allowance(scenario)  # unicycles (coordinator.configure)
        self.implausible: str | None = None  # why the last report was refused as implausible
        self.liveness = Liveness(scenario)  # progress, stalls, the route and the relaxation
        # plan the route now, before the first epoch's deadline (a grid search takes 0.1-0.4 s)
        self.liveness.plan(self.ids, initial_state(scenario).positions, Obstacles())

    def announce(self, tick: int) -> None:
        """The world announced tick ``tick``: reports of later ticks are refused, any held
        report of a later tick (none the world sent) is dropped, and a report of this tick
        that came before the announcement is taken."""
        self.world_tick = tick if self.world_tick is None else max(self.world_tick, tick)
        for r in [r for r, rep in self.reports.items() if rep.tick > self.world_tick]:
            del self.reports[r]
        early = [rep for rep in self._early.values() if rep.tick <= self.world_tick]
        self._early = {r: rep for r, rep in self._early.items() if rep.tick > self.world_tick}
        for rep in early:
            self.offer(rep)

    def offer(self, rep: Reported) -> str | None:
        """Keep the newest report per robot. Returns None when kept, else why not: 'old'
        (not newer than the one held), 'early' (of the tick after the one the world
        announced: held, one per robot, until it is announced; messages on different keys
        may overtake each other), 'ahead' (of the tick the world announced, by more), 'time'
        (its time is not its tick's), 'dimension' (its pose, drive or sensed objects are not of
        the team's dimension: dropped, the robot keeps its last report), 'implausible' (its
        pose is farther from the robot's last report than it can drive: the robot is then
        lost, see :meth:`_distrust`)."""
        if abs(rep.t - rep.tick * self.scenario.dt) > 1e-6 * max(1.0, rep.t):  # pragma: no mutate (> vs >= at the tolerance)
            return "time"
        D = self.scenario.dim
        if len(rep.pose) != D + 1 or len(rep.drive_velocity) != D or any(
                len(s.position) != D or len(s.velocity) != D for s in rep.obstacles + rep.targets):
            self.implausible = (f"{rep.robot} reported a pose, drive or sensed object of other than "
                                f"{D} coordinates in a {D}-D team (pose {len(rep.pose) - 1} + heading)")
            return "dimension"
        if self.world_tick is not None and rep.tick > self.world_tick:
            if rep.tick > self.world_tick + 1:
                return "ahead"
            held = self._early.get(rep.robot)
            if held is None or rep.seq > held.seq:  # pragma: no mutate (an equal seq is the same report)
                self._early[rep.robot] = rep
            return "early"
        old = self.reports.get(rep.robot)
        if old is not None and (rep.tick, rep.seq) <= (old.tick, old.seq):
            return "old"
        why = self._implausible(rep, old)
        if why is not None:
            self.implausible = why
            if old is not None:  # (with none, the robot waits for a report that makes sense)
                self._distrust(rep.robot, old.tick, why)
            return "implausible"
        self.reports[rep.robot] = rep
        return None

    def _implausible(self, rep: Reported, old: Reported | None) -> str | None:
        """Why ``rep``'s pose cannot follow ``old``'s (None if it can): no robot moves faster
        than its max_speed (the world executes nothing beyond it), whatever its agent says."""
        if old is None:
            return None
        v = self._max_speed[rep.robot]
        D = self.scenario.dim
        moved = math.dist(rep.pose[:D], old.pose[:D])
        elapsed = max(rep.t - old.t, 0.0)  # a second report of the same tick must agree
        if moved > v * elapsed * (1 + 1e-6) + 1e-6:  # pragma: no mutate (a 1e-6 rounding allowance)
            return (f"{rep.robot} reported a move of {moved:.4g} m in {elapsed:.4g} s (ticks {old.tick} to "
                    f"{rep.tick}), beyond its {v:g} m/s")
        robot = self.scenario.robot(rep.robot)
        if robot.unicycle:  # its controlled point moves at most point_speed, whatever it turns
            a, b = control_points(self.scenario, (rep.robot,) * 2, [old.pose, rep.pose])
            moved = float(np.hypot(*(b - a)))
            if moved > robot.point_speed * elapsed * (1 + 1e-6) + 1e-6:  # pragma: no mutate (a 1e-6 rounding allowance)
                return (f"{rep.robot} reported its controlled point moving {moved:.4g} m in {elapsed:.4g} s "
                        f"(ticks {old.tick} to {rep.tick}; heading {old.pose[2]:.3g} to {rep.pose[2]:.3g} rad), "
                        f"beyond its {robot.point_speed:g} m/s")
        return None

    def _distrust(self, r: str, tick: int, why: str) -> None:
        """A robot whose report breaks physics is controlled no more: it is lost (an obstacle
        from its last plausible report on), and rejoins like any returning robot once its
        reports are plausible again and the team certifies with it."""
        if r in self.lost:
            return
        self._lost_tick[r] = tick
        self.lost.add(r)
        self._control(tuple(x for x in self.ids if x not in self.lost))
        log.warning("coordinator: %s; it is treated as lost (controlling %d of %d robots)", why,
                    len(self.active), len(self.ids))

    def set_live(self, live: set[str], warn: bool = True) -> bool:
        """The robots whose agents are alive now. A robot seen alive before and not now is
        lost (one never seen is not up yet). Returns True when robots were lost: the
        controller is then rebuilt for the others (and, with ``warn``, a warning logged). A lost robot whose agent is back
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
        if warn:  # (the node warns itself, once it knows the run is not ending: LOSS_WARN_S)
            log.warning("coordinator: lost %s; controlling %d of %d robots", ", ".join(gone),
                        len(self.active), len(self.ids))
        return True

    def _placed(self, rid: str) -> bool:
        """Whether this coordinator knows where ``rid`` can be: it reported, or nobody
        can have moved it since the run's start (this coordinator commanded from epoch 0,
        or the run has not passed its first tick). A lost robot whose agent went before a
        restarted coordinator heard from it is not placed: no tick is solved until it is
        (ready_tick)."""
        if rid in self.reports or self._first == 0:
            return True
        return self._first is None and not ((self.world_tick or 0) > 0
                                            or any(rep.tick > 0 for rep in self.reports.values()))

    def _control(self, team: tuple[str, ...], controller=None) -> None:
        self.active = team
        if team:
            self.controller = controller or make_controller(self.scenario, self._formulation, team)

    def _rejoin(self) -> None:
        """Let back lost robots whose agent is alive again and which have reported an
        observation at least as new as the team's, when every certificate holds with them
        in the team at the current state (else they stay obstacles and are tried again)."""
        back = [r for r in self.active or self.lost & self._live if r in self.reports]  # pragma: no mutate (with no robot active every live robot is lost)
        if not back:
            return
        # with every robot lost (a router outage) the returning robots form the team anew
        now = max(self.reports[r].tick for r in back)
        for r in sorted(self.lost & self._live):
            rep = self.reports.get(r)
            if rep is None or rep.tick < now or rep.tick <= self._lost_tick[r]:
                continue
            team = tuple(x for x in self.ids if x in self.active or x == r)
            try:
                ctrl = make_controller(self.scenario, self._formulation, team)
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
                self._control(team, ctrl)  # pragma: no mutate (None: the same controller rebuilt)
                log.warning("coordinator: %s is back and rejoins; controlling %d of %d robots",
                            r, len(self.active), len(self.ids))
            elif self._refused.get(r) != why:
                self._refused[r] = why
                log.warning("coordinator: %s is back but cannot rejoin yet: %s", r, why)

    def ready_tick(self) -> int | None:
        """The world tick every controlled robot has reported, when they agree and it is
        unsolved; with no robot under control, the tick every returning robot (lost, its
        agent alive again) has reported, so that they can rejoin."""
        team = self.active or tuple(r for r in self.ids if r in self.lost & self._live)
        if not team or any(r not in self.reports for r in team):
            return None
        if not all(self._placed(r) for r in self.lost):  # nothing says where it can be: wait
            return None
        ticks = {self.reports[r].tick for r in team}
        if len(ticks) == 1:
            t = ticks.pop()
            if t > self.epoch:
                return t
        return None

    def lost_obstacles(self, lost) -> Obstacles:
        """Lost robots as static obstacles covering every place they can stop at (module
        docstring). A lost robot that never reported to this coordinator is at its scenario
        start: nobody can have moved it (no tick is solved otherwise, _placed)."""
        ids, pos, rad, prox = [], [], [], []
        L, dt = self.latency, self.scenario.dt
        for r in self.scenario.robots:
            if r.id not in lost:
                continue
            rep = self.reports.get(r.id)
            if rep is None:
                ends = [control_points(self.scenario, (r.id,), [(*r.position, r.heading)])[0]]
            else:
                a = control_points(self.scenario, (r.id,), [rep.pose])[0] + L * np.array(rep.drive_velocity)
                ends = [a]
                sent = self._sent.get(r.id, ())
                for epoch, v, windows in sent:
                    if epoch == rep.tick:  # the command it may have received, and its continuation
                        ends.append(a + dt * (1 + windows) * np.array(v))
                # if that command never arrived, the drive goes on with the motion it executes
                # now for as many windows as a contingency left it (that of the window's own
                # command, or what remains of an older one's, whichever it runs), then holds
                left = [w - (rep.drive_epoch - e) for e, _, w in sent if e <= rep.drive_epoch]
                if rep.drive_epoch >= 0:
                    left.append(self._unknown_windows(rep.drive_epoch))
                more = max(left, default=0)  # pragma: no mutate (left is empty only for a holding drive, drive_epoch -1, whose velocity is 0)
                if more > 0:  # pragma: no mutate (a continuation of 0 windows ends at a, already there)
                    ends.append(a + dt * more * np.array(rep.drive_velocity))
            # every stop lies on a segment from a to one of the ends: the disc around the
            # bounding box's centre through its corners holds them all
            pts = np.array(ends)
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            ids.append(f"lost:{r.id}")
            pos.append(0.5 * (lo + hi))
            # (a unicycle's axle centre: its axle_offset from those stops)
            rad.append(0.5 * float(np.linalg.norm(hi - lo)) + arc_allowance(r))
            prox.append(r.proximity)
        # static (no velocity, speed or acceleration): the disc already covers every stop
        return Obstacles(tuple(ids), np.reshape(pos, (len(ids), self.scenario.dim)), proximity=prox, radius=rad)  # pragma: no mutate (Obstacles shapes an empty list)

    def _unknown_windows(self, window: int) -> int:
        """The most windows of continuation a command this coordinator has no record of
        leaves a drive in the window of epoch ``window``. Those are the commands of the
        epochs before its first (a coordinator that restarted mid-run, or started after the
        world's first ticks); the newest of them, epoch first - 1, may have continued for
        late_windows windows. None exist when its first command was for epoch 0."""
        first = window + 1 if self._first is None else min(self._first, window + 1)  # pragma: no mutate (any first above the window gives late_windows: max(0, .) clamps)
        if first <= 0:
            return 0
        return self.scenario.late_windows - max(0, window - first + 1)

    def _fused(self, team, lost):
        """(TeamState, Obstacles, Targets) from the reports of ``team``, with the robots
        ``lost`` added as obstacles."""
        reports = {
            rid: RobotReport(self.reports[rid].pose, self.reports[rid].obstacles,
                             self.reports[rid].targets, self.reports[rid].drive_velocity,
                             self.reports[rid].drive_turn_rate)
            for rid in team
        }
        state, obstacles, targets = fuse(team, reports, self.scenario.directional,
                                         [self.scenario.robot(r).axle_offset for r in team],
                                         self.scenario.dim)
        if lost:
            obstacles = obstacles.joined(self.lost_obstacles(lost))
        if self._grow > 0:  # unicycles: every obstacle E farther from the controlled points
            obstacles = replace(obstacles, radius=obstacles.radius + self._grow)
        return state, obstacles, targets

    def solve(self, epoch: int, deadline: float | None = None) -> tuple[list[Order], dict]:
        """Solve epoch ``epoch`` (a world tick every controlled robot has reported) and
        return one order per controlled robot and the diagnostics record. deadline: a
        time.perf_counter() value by which the decision must be made (Controller.step)."""
        if self.lost & self._live:  # pragma: no mutate (_rejoin looks at lost & live only)
            self._rejoin()
        if not self.active:  # every robot lost, and none can rejoin yet: nothing to command
            self.epoch = epoch
            self.last_result = None
            rep_t = max(self.reports[r].t for r in self.lost & self._live)  # pragma: no mutate (a recorded window: no order is sent)
            return [], {"status": "uncertified_hold", "certified": False, "lost": sorted(self.lost),
                        "active": [], "message": "no robot under control",
                        "lambda2": {"proximity": None, "network": None, "coverage": None},
                        "window": [rep_t + self.latency, rep_t + self.latency + self.scenario.dt]}
        t = max(self.reports[r].t for r in self.active)
        lost = sorted(self.lost)
        window = (t + self.latency, t + self.latency + self.scenario.dt)
        base = {"lost": lost, "active": list(self.active), "window": list(window)}
        try:
            state, obstacles, targets = self._fused(self.active, self.lost)
            waypoint = self.liveness.follow(t, targets)
            ctrl = self.controller
            start = ctrl.window_start(state)[0]
            weights = ctrl._weights()
            plan = self.liveness.plan(self.active, start, obstacles, weights)
            if waypoint is None and plan.waypoint is not None:
                waypoint = plan.waypoint
            self.last_inputs = (ctrl, state, obstacles, targets, waypoint, plan.formation)
            try:
                res = ctrl.step(state, obstacles, targets, waypoint, deadline, plan.formation)
            except InvalidInput as exc:
                if plan.formation is None:
                    raise
                # the liveness layer's formation is a planning aid: never a reason to hold
                log.warning("coordinator: epoch %d: liveness formation refused (%s); the "
                            "scenario's shape is used", epoch, exc)
                self.last_inputs = (ctrl, state, obstacles, targets, waypoint, None)
                res = ctrl.step(state, obstacles, targets, waypoint, deadline)
        except InvalidInput as exc:  # reports that make no sense together: hold
            log.error("coordinator: epoch %d refused: %s; commanding a hold", epoch, exc)
            record = {"status": "invalid_input", "certified": False, "message": str(exc),
                      "lambda2": {"proximity": None, "network": None, "coverage": None}, **base}
            orders = [self._order(rid, epoch, t, (0.0,) * self.scenario.dim, 0.0, False, "invalid_input", window)
                      for rid in self.active]
            self.epoch = epoch
            self.last_result = None
            return orders, record
        record = res.to_dict()
        record["obstacles_sensed"] = list(obstacles.ids)
        record["waypoint"] = None if waypoint is None else [float(v) for v in waypoint]
        record["progress"] = self.liveness.observe(t, self.active, start, res, obstacles,
                                                   self.controller.team, weights)
        record.update(base)
        orders = []
        windows = dict(res.continue_windows)
        for i, rid in enumerate(self.active):
            turn = float(res.turn_rates[i]) if res.turn_rates is not None else 0.0
            v = res.velocities[i]
            orders.append(self._order(rid, epoch, t, tuple(float(x) for x in v), turn,
                                      res.certified, res.status, window, windows.get(rid, 0)))
        self.epoch = epoch
        self.last_result = res
        return orders, record

    def _order(self, rid, epoch, t, v, turn, certified, status, window, windows=0) -> Order:
        """The next order to ``rid``: its contingency continues it ``windows`` windows (0: hold)."""
        self._seq += 1
        sent = self._sent.setdefault(rid, deque(maxlen=SENT_MEMORY))  # pragma: no mutate (an unbounded memory only adds commands whose contingency is over)
        sent.append((epoch, v, windows))
        if self._first is None:
            self._first = epoch
        return Order(rid, epoch, self._seq, t, v, turn, certified, status, window,
                     "continue" if windows else "hold", windows)
