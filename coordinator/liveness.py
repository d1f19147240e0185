"""Liveness: progress toward the objective, stall detection, the route and formation
relaxation; a layer above the paper's program, which is unchanged (docs/liveness.md).

Every epoch :meth:`Liveness.plan` turns the scenario's goal into this epoch's waypoint and
formation, and :meth:`Liveness.observe` measures progress from the epoch's state:

- **progress**: the route length from the virtual leader to the goal (coordinator.route;
  the straight distance without static obstacles) or the formation's residual in metres
  (the shape error against the formation asked for, times the team's RMS radius) drops by
  ``min_progress`` below its value at the last progress. The goal is *reached* when the
  leader is within the scenario's goal_tolerance and the shape error is at most
  ``shape_tolerance``.
- **stall**: no progress for ``stall_time`` seconds while the goal is not reached. The record then says since when, which constraints were tight and which
  pairs were within a step of their tolerance (the blocking ones).
- **route**: the leader's waypoint is the farthest point of the route around the static
  obstacles (the scenario's and any sensed obstacle declared static) that it sees, within
  ``lookahead`` metres; the goal itself when the straight line is clear. A stall re-plans
  with the place the team stalled at made costlier, so that another way is tried.
- **formation relaxation**: where the formation at its present scale is wider than the
  passage ahead, its scale is capped to fit (the paper's shrinking, Fig. 2(c)-(d)). With
  ``relax = "shape"`` (the default) the shape may change too: where even the smallest
  formation does not fit, it is a column along the route (robots in the order they have
  along it), at a fixed orientation, until the narrow part is behind the last robot; and
  where robots on straight lines to their places would meet (rows swapping head-on), each
  place is shifted to the right of its robot's way (lanes) with the scale held, until the
  ways are clear. ``relax = "none"`` keeps the shape always.

Only the waypoint and the shape term change; every certificate is checked as before.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from sdpteam.params import RELAX, LivenessParams  # noqa: F401  (re-exported)

from .route import Route
from .shape import shape_error

log = logging.getLogger(__name__)

LANE_WIDTH = 0.8  # m: how far right of its way a robot's place is shifted in lanes mode
LANE_FADE = 1.5  # m: the shift fades over this last stretch of a robot's way
LANE_HOLD = 1.0  # s: ways clear for this long end lanes mode
STRAGGLER_PULL = 1.0  # m: how far along its own route a robot left behind is asked to go
PREDICT_S = 3.0  # s: how far a lost target's last sighting is extrapolated
SHRINK_SPACING = 0.2  # m beyond the tolerance between the closest robots of a shrunk formation
BLOCK_SLACK = 0.15  # m: pairs this close to their tolerance are "blocking"


@dataclass(frozen=True)
class Plan:
    """This epoch's waypoint (2,) m or None (the controller's goal), and the formation
    override (shape (n, 2), orientation rad) or None (the scenario's shape)."""

    waypoint: np.ndarray | None
    formation: tuple[np.ndarray, float] | None
    mode: str  # "formation", "shrunk", "column" or "lanes"


@dataclass
class _Stall:
    best_route: float = math.inf  # the route length at the last progress (m)
    best_shape: float = math.inf  # the formation residual at the last progress (m)
    best_t: float = 0.0  # the time of the last progress (s)
    since: float | None = None  # when the current stall began (None: not stalled)
    react_t: float = -math.inf  # when the liveness layer last reacted to it (s)


def _rms_radius(q: np.ndarray) -> float:
    return float(np.sqrt(((q - q.mean(axis=0)) ** 2).sum(axis=1).mean())) if len(q) else 0.0


def shape_residual(q: np.ndarray, shape: np.ndarray) -> float:
    """The shape error of ``q`` (n, 2) against ``shape`` (n, 2) (coordinator.shape.shape_error:
    the best similarity fit's residual over the RMS radius, in [0, 1]); 0 for one robot."""
    return 0.0 if len(q) < 2 else shape_error(q, shape)


class Liveness:
    """Progress, stalls, the route and the relaxation of one team (module docstring).

    scenario: the loaded Scenario (its static obstacles, goal, tolerances and shape).
    """

    def __init__(self, scenario, params: LivenessParams | None = None) -> None:
        self.scenario = scenario
        self.params = params or scenario.liveness_params()
        self.goal = (np.array(scenario.goal.waypoint, float)
                     if scenario.goal is not None and scenario.goal.waypoint is not None else None)
        self.shape = None if scenario.shape is None else np.array(scenario.shape, float)
        self.robot_tol = max(r.proximity for r in scenario.robots)
        self._index = {rid: k for k, rid in enumerate(scenario.robot_ids)}
        self._cparams = scenario.controller_params()
        self._rows_key, self._rows_val = None, None
        self._static: dict[str, tuple[tuple[float, float], float]] = {
            o.id: (tuple(o.position), o.proximity) for o in scenario.obstacles if o.motion == "static"}
        self._avoid: list[tuple[np.ndarray, float]] = []  # (centre, radius) made costlier by stalls
        self._route: Route | None = None
        self._route_key = None
        self.mode = "formation"
        self._narrow_seen = False
        self.stall = _Stall()
        self.replans = 0
        self._formation: np.ndarray | None = None  # the column asked for this epoch, or None
        self.shrunk: float | None = None  # the scale cap of this epoch's shrunk formation
        self.unreachable = False  # no route from the leader to the goal
        self._clock = 0.0  # the time of the last observation (s)
        self._clear_since: float | None = None  # lanes: since when no two ways meet
        self._sighting = None  # (t, position, velocity) of the followed target's last sighting
        self._uncovered_since: float | None = None  # since when no step kept the targets covered
        self.stragglers: tuple[str, ...] = ()  # robots led along their own route this epoch
        self._reset = False  # the formation changed: its residual starts afresh

    # ------------------------------------------------------------------ the route
    def _rows(self, ids) -> np.ndarray:
        """The scenario shape's rows of the robots ``ids`` (kept for the last team asked)."""
        key = tuple(ids)
        if self._rows_key != key:
            self._rows_key = key
            self._rows_val = self.shape[[self._index[r] for r in key]]
        return self._rows_val

    def _shape_of(self, ids) -> np.ndarray:
        s = self._rows(ids)
        return s - s.mean(axis=0)

    def _min_scale(self, s: np.ndarray) -> float:
        """The smallest scale of the centred shape ``s`` its robots' tolerances allow: the
        closest pair SHRINK_SPACING beyond its tolerance."""
        d = np.linalg.norm(s[:, None] - s[None], axis=2)
        np.fill_diagonal(d, np.inf)
        return (self.robot_tol + SHRINK_SPACING) / max(float(d.min()), 1e-9)

    @staticmethod
    def _half_width(s: np.ndarray, direction=None) -> float:
        """The half-width of the centred points ``s`` across ``direction`` (a unit vector),
        or across their narrowest direction (None)."""
        if direction is not None:
            normal = np.array([-direction[1], direction[0]])
            return float(np.abs(s @ normal).max())
        ang = np.linspace(0.0, math.pi, 18, endpoint=False)
        normals = np.column_stack([np.cos(ang), np.sin(ang)])
        return float(np.abs(s @ normals.T).max(axis=0).min())

    def _footprint(self, ids, q: np.ndarray) -> float:
        """The formation's smallest half-width (m, robot centres from its centre line): the
        scenario shape at its smallest scale (the shape term is free in scale), across its
        narrowest direction (0 for one robot)."""
        if self.shape is None or len(q) < 2:
            return 0.0
        s = self._shape_of(ids)
        return self._half_width(s) * self._min_scale(s)

    def _statics(self, obstacles) -> tuple[np.ndarray, np.ndarray]:
        for k, oid in enumerate(obstacles.ids):
            if obstacles.max_speed[k] == 0 and obstacles.max_accel[k] == 0 and not oid.startswith("lost:"):
                self._static.setdefault(oid, (tuple(obstacles.positions[k]), float(obstacles.proximity[k])))
        if not self._static:
            return np.zeros((0, 2)), np.zeros(0)
        pos = np.array([p for p, _ in self._static.values()], float)
        tol = np.maximum(np.array([t for _, t in self._static.values()], float), self.robot_tol)
        return pos, tol

    def route(self, q: np.ndarray, footprint: float, obstacles) -> Route | None:
        """The route for the team at ``q`` keeping ``footprint`` metres from obstacles where
        there is room (rebuilt when the static obstacles change or a stall asks for another
        way), None without a goal or static obstacles."""
        if self.goal is None or not self.params.route:
            return None
        centres, tol = self._statics(obstacles)
        if not len(centres):
            return None
        key = (len(centres), self.replans, len(self._avoid))
        if self._route is None or key != self._route_key:
            # places a stall happened at are obstacles of the route, not of the certificate
            extra_c = [c for c, _ in self._avoid]
            extra_t = [r for _, r in self._avoid]
            cc = np.vstack([centres] + [np.reshape(extra_c, (-1, 2))]) if extra_c else centres
            tt = np.concatenate([tol, extra_t]) if extra_t else tol
            self._route = Route(cc, tt, self.goal, q, resolution=self.params.resolution,
                                footprint=footprint)
            self._route_key = key
        return self._route

    # ------------------------------------------------------------------ each epoch
    def plan(self, ids, q: np.ndarray, obstacles, weights=None) -> Plan:
        """This epoch's waypoint and formation for the robots ``ids`` at ``q`` (n, 2)."""
        p = self.params
        w = np.full(len(q), 1.0 / len(q)) if weights is None else weights / weights.sum()
        leader = w @ q
        formation, waypoint, self.shrunk = None, None, None
        if self.shape is not None and len(q) >= 2:
            # the route keeps the radius of the shape as written from obstacles where there is room
            radius = float(np.linalg.norm(self._shape_of(ids), axis=1).max())
        else:
            radius = 0.0
        route = self.route(q, radius + SHRINK_SPACING, obstacles)
        self.unreachable = route is not None and not route.reachable(leader)
        if route is not None and not self.unreachable:
            waypoint, formation = self._along_route(ids, q, leader, route)
        elif self.mode == "column":
            self._switch("formation", "no route to follow")
        if p.relax == "shape" and self.mode != "column" and self.shape is not None and len(q) >= 2:
            lanes = self._lanes(ids, q, leader, waypoint)
            if lanes is not None:
                formation, self.shrunk = lanes, None
        self.stragglers = ()
        if p.relax == "shape" and route is not None and not self.unreachable and self.shape is not None \
                and len(q) >= 2:
            formation = self._via_route(ids, q, leader, waypoint, route, formation)
        self._formation = formation[0] if formation is not None and self.mode == "column" else None
        return Plan(waypoint, formation, "shrunk" if self.shrunk is not None else self.mode)

    def _along_route(self, ids, q, leader, route):
        """(waypoint, formation or None) along the route: the shrunk formation or the column
        where the passage ahead is narrower than the formation."""
        p = self.params
        foot = self._footprint(ids, q)
        spread = float(np.linalg.norm(q - leader, axis=1).max()) if len(q) >= 2 else 0.0
        waypoint = route.waypoint(leader, p.lookahead, foot, keep=spread)
        width = route.width_ahead(leader, p.lookahead)
        if len(q) >= 2:
            # the narrowest passage still ahead of any robot: from the rearmost one on
            rear = q[int(np.argmax(np.where(np.isfinite(c := route.costs(q)), c, -1.0)))]
            behind = route.width_ahead(rear, p.lookahead + float(np.linalg.norm(rear - leader)))
        else:
            behind = width
        if p.relax == "shape" and len(q) >= 2 and self.mode != "lanes":
            if self.mode == "formation" and width < foot + SHRINK_SPACING:
                self._switch("column", f"the route ahead is {2 * width:.2f} m wide, the formation "
                             f"needs {2 * foot:.2f} m")
            elif self.mode == "column" and min(behind, width) >= foot + SHRINK_SPACING:
                self._switch("formation", "the narrow part is behind the team")
        u = route.direction_at(leader, 1.0)
        if self.mode == "column":
            order = np.argsort(-(q @ u), kind="stable")  # the front robot first
            column = np.zeros((len(q), 2))
            column[order, 0] = -np.arange(len(q), dtype=float)
            return waypoint, (column, float(math.atan2(u[1], u[0])))
        if self.mode == "formation" and self.shape is not None and len(q) >= 2:
            return waypoint, self._shrunk(ids, q, u, min(width, behind))
        return waypoint, None

    def _via_route(self, ids, q, leader, waypoint, route, formation):
        """Robots whose straight way to their place in this epoch's formation crosses a
        static obstacle (a robot left behind a wall) are given the point of their own
        route to the goal they see instead (within the lookahead), the others keep their
        places, the scale held at what it is: nobody is pulled into a wall. Returns the
        formation override (unchanged when every way is clear)."""
        if formation is not None:
            shape, theta, cap, floor = (tuple(formation) + (None, None))[:4]
            if theta is None:
                theta = self._orientation(self._shape_of(ids), q, leader, waypoint)
        else:
            shape, cap = self._shape_of(ids), None
            theta = self._orientation(shape, q, leader, waypoint)
        shape = np.asarray(shape, float)
        shape = shape - shape.mean(axis=0)
        rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
        # the scale the formation has now (within the override's cap)
        turned = shape @ rot.T
        fit = float(((q - q.mean(axis=0)) * turned).sum() / max((turned * turned).sum(), 1e-12))
        # the formation's present scale (within the caps)
        scale = min(max(fit, 1e-3), cap if cap is not None else math.inf,
                    self._cparams.max_scale)
        slots = q.mean(axis=0) + scale * turned
        blocked = np.flatnonzero(~route.visible_each(q, slots)).tolist()
        if not blocked:
            return formation
        target = slots.copy()
        apart = self.robot_tol + SHRINK_SPACING
        for i in blocked:
            # a metre along the way to the point of its route it sees; robots whose ways end
            # at one point (within a metre of the same vertex) go half as far, or stay, so that
            # no two places come within the tolerance of each other (nor coincide)
            way = route.waypoint(q[i], self.params.lookahead) - q[i]
            way = way * min(1.0, STRAGGLER_PULL / max(float(np.linalg.norm(way)), 1e-9))
            others = np.delete(target, i, axis=0)
            for f in (1.0, 0.5, 0.0):
                target[i] = q[i] + f * way
                if np.sqrt(((others - target[i]) ** 2).sum(axis=1)).min(initial=np.inf) >= apart:
                    break
        self.stragglers = tuple(ids[i] for i in blocked)
        return ((target - target.mean(axis=0)) @ rot / scale, theta, scale, scale)

    def _orientation(self, s: np.ndarray, q: np.ndarray, leader, waypoint) -> float:
        """The shape's orientation this epoch (rad), as the controller will fix it: toward
        the waypoint, the scenario's angle, or (free) the best fit to ``q``."""
        o = self._cparams.orientation
        if o == "toward_goal":
            to = (waypoint if waypoint is not None else self.goal) - leader
            if np.linalg.norm(to) > 1e-9:
                return float(math.atan2(to[1], to[0]))
            return 0.0
        if o != "free":
            return float(o)
        return float(np.angle(np.vdot(s[:, 0] + 1j * s[:, 1], (q - q.mean(axis=0)) @ [1, 1j])))

    def _lanes(self, ids, q: np.ndarray, leader, waypoint):
        """Lanes (relax = shape): when robots on straight lines to their places in the
        formation would meet (two rows swapping head-on), each robot's place is shifted to
        the right of its way by LANE_WIDTH, fading over the last LANE_FADE metres, and the
        scale is held at the formation's (the shape term would otherwise shrink it to a
        knot). Returns the formation override, or None outside lanes mode."""
        s = self._shape_of(ids)
        theta = self._orientation(s, q, leader, waypoint)
        cap = self._cparams.max_scale
        scale = min(1.0, cap)
        rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
        slots = q.mean(axis=0) + scale * s @ rot.T
        meet = self._meeting(ids, q, slots)
        if self.mode == "formation" and meet:
            self._switch("lanes", f"{meet} would meet on their ways to the formation")
            self._clear_since = None
        if self.mode != "lanes":
            return None
        if meet:
            self._clear_since = None
        elif self._clear_since is None:
            self._clear_since = self._clock
        if not meet and self._clock - self._clear_since >= LANE_HOLD:
            self._switch("formation", "the robots' ways to the formation are clear")
            return None
        v = slots - q
        d = np.linalg.norm(v, axis=1)
        right = np.column_stack([v[:, 1], -v[:, 0]]) / np.maximum(d, 1e-9)[:, None]
        target = slots + LANE_WIDTH * np.minimum(1.0, d / LANE_FADE)[:, None] * right
        shape = (target - target.mean(axis=0)) @ rot / scale  # back to the shape frame
        return (shape, theta, scale, scale)

    def _meeting(self, ids, q: np.ndarray, slots: np.ndarray) -> str | None:
        """The first pair ('r0-r5') of robots that, moving on straight lines to their
        ``slots`` and arriving together, would come within their tolerance plus 0.1 m of
        each other; None if no pair would."""
        v = slots - q
        n = len(q)
        i, j = np.triu_indices(n, 1)
        r0 = q[i] - q[j]
        dv = v[i] - v[j]
        tau = np.clip(-(r0 * dv).sum(axis=1) / np.maximum((dv * dv).sum(axis=1), 1e-12), 0.0, 1.0)
        closest = np.linalg.norm(r0 + tau[:, None] * dv, axis=1)
        tol = np.array([self.scenario.robot(r).proximity for r in ids])
        bad = np.flatnonzero((closest < np.maximum(tol[i], tol[j]) + 0.1) & (tau > 0) & (tau < 1))
        if not len(bad):
            return None
        k = bad[np.argmin(closest[bad])]
        return f"{ids[i[k]]}-{ids[j[k]]}"

    def _shrunk(self, ids, q: np.ndarray, u: np.ndarray, width: float):
        """The scenario's shape with its scale capped so that it fits the passage ahead
        (half-width ``width`` m along the route direction ``u``), or None when it fits as
        it is: the paper's shrinking formation (Fig. 2(c)-(d))."""
        s = self._shape_of(ids)
        o = self._cparams.orientation
        if o == "free":
            direction = None  # the narrowest direction: the formation turns to it
            theta = float(np.angle(np.vdot(s[:, 0] + 1j * s[:, 1], (q - q.mean(axis=0)) @ [1, 1j])))
        elif o == "toward_goal":
            direction, theta = np.array([1.0, 0.0]), None  # the shape frame's x points along the route
        else:
            c, si = math.cos(float(o)), math.sin(float(o))
            direction, theta = np.array([c * u[0] + si * u[1], -si * u[0] + c * u[1]]), None
        half = self._half_width(s, direction)
        now = _rms_radius(q) / max(_rms_radius(s), 1e-9)
        if width >= now * half:
            return None
        self.shrunk = max(width / max(half, 1e-9), self._min_scale(s))
        return (self._rows(ids), theta, self.shrunk)

    def follow(self, t: float, targets) -> np.ndarray | None:
        """This epoch's waypoint for a goal that follows a target: its predicted position
        while some robot senses it (Scenario.follow_waypoint), else where its last sighting
        predicts it (position + velocity x the time since, at most PREDICT_S): the team
        heads there to re-acquire it. None without a followed target or any sighting."""
        wp = self.scenario.follow_waypoint(targets)
        goal = self.scenario.goal
        if wp is not None:
            k = targets.ids.index(goal.follow)
            self._sighting = (t, np.array(targets.positions[k]), np.array(targets.velocities[k]))
            return wp
        if goal is None or goal.follow is None or self._sighting is None:
            return None
        t0, p, v = self._sighting
        ahead = min(t - t0 + self.scenario.latency + self.scenario.dt, PREDICT_S)
        return p + ahead * v + self.scenario.follow_offset

    def _switch(self, mode: str, why: str) -> None:
        log.info("liveness: %s -> %s: %s", self.mode, mode, why)
        self.mode = mode
        self._reset = True

    def objective(self, ids, q: np.ndarray, weights=None) -> tuple[float, float | None, float | None, float]:
        """(route length, goal distance, shape error, formation residual) of the team
        ``ids`` at ``q``: the route length (m) from the virtual leader to the goal (the
        straight distance without a route, 0 without a goal), its straight distance (None
        without a goal), the shape error against the scenario's shape (None without one) and
        the residual (m) against the formation the team is asked for this epoch (the shape,
        or the column)."""
        w = np.full(len(q), 1.0 / len(q)) if weights is None else weights / weights.sum()
        leader = w @ q
        dist = None if self.goal is None else float(np.linalg.norm(leader - self.goal))
        along = dist or 0.0
        if self._route is not None and dist is not None:
            c = self._route.cost(leader)
            along = c if math.isfinite(c) else dist
        err, resid = None, 0.0
        if self.shape is not None and len(q) >= 2:
            s = self._rows(ids)
            err = shape_residual(q, s)
            target = s if self._formation is None else self._formation
            resid = (err if self._formation is None else shape_residual(q, target)) * _rms_radius(q)
        return along, dist, err, resid

    def reached(self, dist, err) -> bool:
        """The goal is reached: the leader within goal_tolerance and the shape error at most
        shape_tolerance (False with neither a goal nor a shape)."""
        ok_goal = dist is None or dist <= self.scenario.goal_tolerance
        ok_shape = err is None or err <= self.params.shape_tolerance
        return ok_goal and ok_shape and (dist is not None or err is not None)

    def observe(self, t: float, ids, q: np.ndarray, result=None, obstacles=None, team=None,
                weights=None) -> dict:
        """Progress after the epoch decided at time ``t`` (s) from ``q``: the diagnostics'
        ``progress`` record. Progress is a drop by min_progress of the route length or of
        the formation residual below their best values so far. result: the controller's
        EpochResult (its tight constraints); obstacles, team (TeamArrays): to name the
        blocking pairs."""
        p, s = self.params, self.stall
        self._clock = t
        along, dist, err, resid = self.objective(ids, q, weights)
        reached = self.reached(dist, err)
        if self._reset:
            s.best_route, s.best_shape, self._reset = math.inf, math.inf, False
        better = along < s.best_route - p.min_progress or resid < s.best_shape - p.min_progress
        if better or reached or not math.isfinite(s.best_route):
            s.best_route, s.best_shape, s.best_t = along, resid, t
            if self._avoid and better:
                self._avoid.clear()  # moving again: the route is planned afresh
            if s.since is not None:
                log.info("liveness: progress again at t=%.2f s (stalled since %.2f s)", t, s.since)
            s.since = None
        cov = None if result is None else result.certificates.get("coverage")
        if cov is not None and not cov.passed:
            if self._uncovered_since is None:
                self._uncovered_since = t
                log.warning("liveness: coverage lost at t=%.2f s; re-acquiring", t)
        elif cov is not None and self._uncovered_since is not None:
            log.info("liveness: coverage regained at t=%.2f s after %.2f s", t, t - self._uncovered_since)
            self._uncovered_since = None
        record = {"coverage_lost_since": self._uncovered_since,
                  "route_cost": along if math.isfinite(along) else None, "goal_distance": dist,
                  "shape_error": err, "reached": reached, "mode": self.mode,
                  "shrunk": self.shrunk, "stragglers": list(self.stragglers),
                  "route": None if self._route is None else
                  ("unreachable" if self.unreachable else "planned"),
                  "stalled": False, "since": None}
        if not reached and (s.since is not None or t - s.best_t >= p.stall_time - 1e-9):
            if s.since is None:
                s.since = s.best_t
                s.react_t = -math.inf
                log.warning("liveness: stalled since t=%.2f s (goal %s m away, shape error %s)",
                            s.since, "-" if dist is None else f"{dist:.2f}",
                            "-" if err is None else f"{err:.3f}")
            record["stalled"] = True
            record["since"] = s.since
            record["tight"] = list(result.tight) if result is not None else []
            record["blocking"] = blocking_pairs(ids, q, obstacles, team)
            if t - s.react_t >= p.stall_time - 1e-9:  # each reaction gets stall_time to work
                s.react_t = t
                self._react(ids, q, weights, dist)
        return record

    def _react(self, ids, q, weights, dist) -> None:
        """A stall away from the goal: make the place the route leads the team to costlier
        and re-plan, so that another way is tried."""
        if self._route is None or self.unreachable or dist is None or dist <= self.scenario.goal_tolerance:
            return
        w = np.full(len(q), 1.0 / len(q)) if weights is None else weights / weights.sum()
        at = self._route.waypoint(w @ q, self.params.lookahead)
        if np.linalg.norm(at - self.goal) <= self.scenario.goal_tolerance:
            return
        self._avoid.append((at, 0.5))
        self.replans += 1
        log.info("liveness: stalled; re-planning the route around (%.2f, %.2f)", *at)


def blocking_pairs(ids, q: np.ndarray, obstacles, team, limit: int = 6) -> list[dict]:
    """Pairs within BLOCK_SLACK of their tolerance at ``q`` (n, 2), robot-robot and
    robot-obstacle, closest first: [{"pair": "r0-w3", "slack": m}, ...], at most ``limit``."""
    if team is None or not len(q):
        return []
    from scipy.spatial import cKDTree
    out = []
    tree = cKDTree(q)
    pairs = tree.query_pairs(float(team.proximity.max()) + BLOCK_SLACK, output_type="ndarray")
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        slack = np.linalg.norm(q[i] - q[j], axis=1) - np.maximum(team.proximity[i], team.proximity[j])
        out += [{"pair": f"{ids[a]}-{ids[b]}", "slack": float(c)}
                for a, b, c in zip(i, j, slack) if c <= BLOCK_SLACK]
    if obstacles is not None and len(obstacles):
        tol = np.maximum(team.proximity.max(), obstacles.proximity) + obstacles.radius
        near = tree.query_ball_point(obstacles.positions, tol + BLOCK_SLACK)
        for k, robots in enumerate(near):
            for a in robots:
                c = float(np.linalg.norm(q[a] - obstacles.positions[k])
                          - max(team.proximity[a], obstacles.proximity[k]) - obstacles.radius[k])
                if c <= BLOCK_SLACK:
                    out.append({"pair": f"{ids[a]}-{obstacles.ids[k]}", "slack": c})
    out.sort(key=lambda x: x["slack"])
    return out[:limit]
