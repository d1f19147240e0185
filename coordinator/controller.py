"""The certified per-epoch controller: linearize, solve, check exactly, escape or hold.

``Controller.step`` never raises for a state it can read: infeasibility, an uncertified
step and the fallback are reported in :class:`EpochResult`. It raises
:class:`~sdpteam.errors.InvalidInput` only for input it cannot interpret (wrong sizes, NaN,
values beyond physical bounds).

Timing (DESIGN.md section 3): the state is observed at time 0; each robot's drive finishes
the motion it is committed to (``TeamState.velocities``, the previous command) until the
epoch's window starts at ``latency`` seconds, and executes this epoch's step over the window
[latency, latency + dt]. The controller plans from the poses at the window start, and every
check covers every obstacle and target motion within its declared bounds over the window
(coordinator.reach), with each robot-robot pair also safe if either robot holds instead.

The decision, in order (every candidate is checked by the same exact certificates):
1. the paper's program at each rung of :meth:`Controller.ladder` (the full step, then with
   tightened LMIs, then smaller steps; all of them: the rungs' feasible sets need not be
   nested), first certified wins: 'optimal' or 'reduced_step'; past the deadline (real
   time) the solver stops and its last iterate is checked like any step: 'deadline_step'
   when it certifies;
2. the safety program, which maximizes the smallest certified pairwise margin within the
   speed limits, keeping the LMIs where it can (all, then proximity only, then none), then
   re-linearized at its best step (sequential convex programming, the linearized LMIs
   being wrong far from the start): 'escape' when its step is certified;
3. holding, when that is certified: 'fallback_hold';
4. each robot that a body can reach while holding moved straight away from it at full
   speed (:meth:`Controller._straight_out`; no solver, so also past the deadline):
   'escape' when that certifies;
5. a bounded search over steps near the candidates and at random, checked exactly
   ('escape' when one certifies);
Between 1 and 2, when no rung kept the network and the team is already below its network
threshold at the window start (split or stretched: nothing can certify connectivity this
epoch), without a threat, the paper's program without its network LMI pulls the team back
together ('uncertified_step', 'reconnecting', failing only the connectivity certificates;
under a deadline this program comes before step 1, whose network LMI cannot hold);
when no rung kept the targets covered and holding is not certified either,
the program with a soft coverage LMI moves the team to regain them ('uncertified_step',
're-acquiring', failing only coverage; 'escape' where its step certifies after all, or
where the search, turning the robots as it does, finds a certified step;
coordinator.liveness);
6. nothing certified: the safest candidate (contact-free for every motion within the
   bounds first, then the fewest failed certificates, then the largest clearance),
   reported as 'uncertified_step' or 'uncertified_hold' with the failing certificates.
A state that is already inside a tolerance is a recovery: the safety program steers the
margins back up and the status is 'recovering', naming the pairs (where none solved in
time, the robots of those pairs move straight out, if that is safer than holding). A step is reported
certified only when every exact check holds for every motion within the bounds.

Safety before connectivity: when an obstacle that moves and may turn is at the window start within
``ControllerParams.threat_time`` seconds of its max_speed of a robot's tolerance, the paper's
program runs without its network LMI, and a step that fails only the connectivity
certificates (CONNECTIVITY) is taken as 'uncertified_step', the failing certificates named:
a team held together by its radio links can be cornered by movers that come at it from
two sides, while robots faster than the movers can always get away if they may spread.
The same holds earlier, within ``ControllerParams.pincer_time`` seconds, for a robot that
two such movers close in on from directions more than the capture angle 2 acos(V / v)
apart (a pincer, :meth:`Controller._pincer`): no direction takes it away from both, and
held in place by its links it cannot leave the line between them in time.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np
import scipy.sparse as sp

from . import certificates as cert
from .certificates import Certificate, TeamArrays, ValidationReport
from .graphs import cross_pairs_within, pairs_within, wrap_angle
from .model import ControllerParams, Goal, Obstacles, RobotSpec, Targets, TeamState, as_array
from .program import LMI, EpochProgram, ShapeTerm, Solution
from .reach import discs
from .aim import aim, aim_3d
from .separation import Separation, separation, standoff
from .shape import fixed_orientation_target, shape_operator_sparse, validate_shape
from sdpteam import limits
from sdpteam.errors import InvalidInput
from sdpteam.params import MAX_LATE_WINDOWS  # noqa: F401  (re-exported)
from sdpteam.protocol import STATUSES  # noqa: F401  (the protocol's list; documented here)

log = logging.getLogger(__name__)

CERTIFIED_STATUSES = ("optimal", "reduced_step", "deadline_step", "escape", "fallback_hold")
# the certificates that safety may give up when a mover threatens a robot (module docstring)
CONNECTIVITY = ("network", "range_links")
# the safety program's variants: which LMIs it keeps
ESCAPE_VARIANTS = (("all", None), ("proximity", ("proximity",)), ("clearance", ()))
ESCAPE_HORIZON = 0.5  # m: pairs within this much more than their reach enter the safety program
REFINE_ROUNDS = 2  # re-linearizations of the safety program at its best uncertified step
_NO_OBSTACLES = Obstacles()  # read-only arrays: safe to share
_NO_TARGETS = Targets()


def _no_obstacles(dim: int) -> Obstacles:
    return _NO_OBSTACLES if dim == 2 else Obstacles(positions=np.zeros((0, dim)))


def _no_targets(dim: int) -> Targets:
    return _NO_TARGETS if dim == 2 else Targets(positions=np.zeros((0, dim)))


def _search_directions(dim: int) -> np.ndarray:
    """The unit directions the search moves a robot in: 16 around the circle in 2-D, the 26
    of a cube's faces, edges and corners in 3-D."""
    if dim == 2:
        ang = 2 * np.pi * np.arange(16) / 16
        return np.column_stack([np.cos(ang), np.sin(ang)])
    g = np.array(np.meshgrid(*[(-1.0, 0.0, 1.0)] * dim, indexing="ij")).reshape(dim, -1).T
    g = g[(g != 0).any(axis=1)]
    return g / np.sqrt((g * g).sum(axis=1))[:, None]
_LIMIT_SHRINK = 1.0 - 1e-9  # solved steps are clipped this far inside the speed limits


@dataclass(frozen=True)
class Attempt:
    """One candidate of the decision: a rung of the ladder ('nominal'), a variant of the
    safety program ('escape:all', 'escape:proximity', 'escape:clearance'), 'hold', the
    straight step away from the bodies that can reach a robot, or out of a tolerance
    ('straight_out'), or the search ('search')."""

    kind: str
    step_scale: float
    margin: float
    solver_status: str
    failed: tuple[str, ...]
    iterations: int | None
    solve_ms: float
    clearance: float | None = None  # the exact clearance certificate of its step (m)

    # pragma: no mutate start (reporting: the record's serialization)
    def to_dict(self) -> dict:
        return {"kind": self.kind, "step_scale": self.step_scale, "margin": self.margin,
                "solver_status": self.solver_status, "failed": list(self.failed),
                "iterations": self.iterations, "solve_ms": round(self.solve_ms, 3),
                "clearance": _f(self.clearance)}
    # pragma: no mutate end


@dataclass(frozen=True)
class EpochResult:
    """The full record of one epoch.

    status: one of STATUSES (module docstring); certified: True exactly for the statuses
    of CERTIFIED_STATUSES, when every exact check of the chosen step passed.
    start: (n, dim) the positions the step starts from (the window start, see the module);
    positions/headings: the commanded next state; velocities (n, dim) m/s and turn_rates (n,)
    rad/s are the commands that reach it over the window of dt seconds.
    failed: the certificates the chosen step fails (empty when certified). inside: for a
    recovery, the pairs already within their tolerance and by how much (m, negative).
    margin: the safety program's smallest certified pair margin (m) where it was used.
    committed: the clearance over [0, latency] of the motion the drives were committed to
    before the window (decided by the previous epoch; None with no latency).
    hold_covered: the robots for which holding instead of stepping (a late command, an agent
    dying mid-epoch) is covered by this epoch's checks too: clear of every obstacle, and
    every robot-robot pair was checked with either robot holding.
    continues: the robots whose drive continues the step if the next command is late (its
    ``then``: 'continue'; the others hold), for as many windows as ``continue_windows``
    says (until a command arrives in time): that motion is clear of every obstacle and of
    wherever every other robot can be (an exact check of its own, so it is sent with any
    step; the world counts it certified after a certified step only).
    continue_windows: for each robot in ``continues``, the windows (1 to late_windows) of
    continuation certified.
    holds_after: how many windows each robot may then hold (after the step, or after its
    continuation) and stay clear of every obstacle (robots with none left out; continuation
    and holds together at most the controller's late_windows). With the hold-robust
    robot-robot checks of the epochs that follow, such holds stay certified.
    """

    status: str
    certified: bool
    program: str
    positions: np.ndarray
    headings: np.ndarray | None
    velocities: np.ndarray
    turn_rates: np.ndarray | None
    certificates: dict[str, Certificate]
    terms: dict[str, float]
    tight: tuple[str, ...]
    failed: tuple[str, ...]
    attempts: tuple[Attempt, ...]
    solver_status: str
    iterations: int
    build_ms: float
    solve_ms: float
    epoch_ms: float
    alpha: float | None = None
    orientation: float | None = None
    message: str = ""
    start: np.ndarray | None = None
    inside: tuple[tuple[str, float], ...] = ()
    margin: float | None = None
    committed: Certificate | None = None
    hold_covered: tuple[str, ...] = ()
    holds_after: dict[str, int] = field(default_factory=dict)
    continue_windows: dict[str, int] = field(default_factory=dict)

    @property
    def continues(self) -> tuple[str, ...]:
        """The robots whose contingency continues the step (the keys of continue_windows)."""
        return tuple(self.continue_windows)

    # pragma: no mutate start (reporting: the record's serialization)
    def to_dict(self) -> dict:
        """A JSON-ready record (lists and floats only)."""
        return {
            "status": self.status, "certified": self.certified, "program": self.program,
            "lambda2": {k: _f(self.certificates[k].value) if k in self.certificates else None
                        for k in ("proximity", "network", "coverage")},
            "certificates": {k: c.to_dict() for k, c in self.certificates.items()},
            "terms": {k: _f(v) for k, v in self.terms.items()},
            "tight": list(self.tight), "failed": list(self.failed),
            "attempts": [a.to_dict() for a in self.attempts],
            "solver_status": self.solver_status, "iterations": self.iterations,
            "build_ms": round(self.build_ms, 3), "solve_ms": round(self.solve_ms, 3),
            "epoch_ms": round(self.epoch_ms, 3), "alpha": _f(self.alpha),
            "orientation": _f(self.orientation), "message": self.message,
            "inside": [[pair, _f(m)] for pair, m in self.inside], "margin": _f(self.margin),
            "committed": None if self.committed is None else self.committed.to_dict(),
            "hold_covered": list(self.hold_covered),
            "holds_after": dict(self.holds_after), "continues": list(self.continues),
            "continue_windows": dict(self.continue_windows),
        }
    # pragma: no mutate end


# pragma: no mutate start (reporting: the record's serialization)
def _f(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None
# pragma: no mutate end


@dataclass(frozen=True)
class _Epoch:
    """What every candidate of one epoch shares: the window's start state, where obstacles
    and targets can be at its end, the graphs, thresholds and separation rows."""

    state: TeamState
    obstacles: Obstacles
    targets: Targets
    start: np.ndarray  # (n, dim) positions at the window start
    start_headings: np.ndarray | None
    obs_centre: np.ndarray  # (m, dim) centres of the obstacles' discs at the window end
    obs_radius: np.ndarray  # (m,) their radii
    tgt_centre: np.ndarray
    tgt_radius: np.ndarray
    graphs: dict
    thr: dict
    separation: Separation
    theta: float | None
    waypoint: np.ndarray | None
    committed: Certificate | None  # clearance of the committed motion before the window
    obs_sweep: np.ndarray  # (m,) how far each obstacle disc's centre moves over the window
    standoff: Separation | None  # the soft standoff rows of the nominal program
    formation: tuple | None  # (shape (n, 2), orientation rad, scale cap, floor) replacing the shape
    observed: Obstacles  # the obstacles as observed (``obstacles`` may be them grown, see step)
    aim: Separation | None = None  # the soft aiming rows (coordinator.aim), or None


class Controller:
    """The coordinator's per-epoch SDP controller for a fixed team.

    robots: the team, in the order of the rows of every state array.
    shape: desired shape (n, dim) in the shape frame (any units; only the shape matters, and
    for a fixed orientation alpha = 1 is the shape as written).
    dim: the team's dimension, 2 (the paper's planar team) or 3 (a team in space: positions,
    obstacles, targets and the waypoint have three coordinates; the certificates are the
    same with 3-D distances; a heading is a yaw, and a directional sensor sees an azimuth
    sector and an elevation band (graphs.directional_weights_3d); a free-orientation shape
    term keeps the shape up to translation, rotation about the vertical axis and the scales
    of coordinator.shape.shape_operator, a fixed orientation up to translation and scale).
    floor: for a 3-D team, the ground's height (m), or None: every robot's centre stays half
    its proximity tolerance above it, a constraint of every program (separation rows) and
    part of the clearance certificate (TeamArrays.floor_margin).
    dt: epoch length, seconds. goal: waypoint for the virtual leader, or None.
    formulation: a callable EpochProgram -> Solution (default: params.formulation).
    latency: seconds from the observation to the start of the window the step is executed
    in (the latency allowance; 0 in lockstep). Obstacles and targets are covered over
    [latency, latency + dt] after their observation.
    hold_robust: every robot-robot pair must also be safe with either robot holding
    instead of stepping (a late command or a lost agent makes a robot hold).
    late_windows: how many command windows after this step a robot may hold (its next
    commands late, or its agent lost) with the step still certified against obstacles: every
    obstacle's reachable disc is grown by max_speed * late_windows * dt, so the step's end
    stays clear of where the obstacle can be until those windows end (0: only this window).
    Robot-robot pairs need no growth: hold_robust covers a hold in any later epoch too.
    """

    def __init__(
        self,
        robots: Sequence[RobotSpec],
        shape: np.ndarray | None,
        params: ControllerParams,
        dt: float,
        goal: Goal | None = None,
        formulation: Callable[[EpochProgram], Solution] | None = None,
        latency: float = 0.0,
        hold_robust: bool = True,
        late_windows: int = 0,
        dim: int = 2,
        floor: float | None = None,
    ) -> None:
        self.robots = tuple(robots)
        if not self.robots:
            raise InvalidInput("the team needs at least one robot")
        if isinstance(dim, bool) or dim not in (2, 3):
            raise InvalidInput(f"dim must be 2 or 3, got {dim!r}")
        if floor is not None and dim != 3:
            raise InvalidInput("floor: a floor is for a 3-D team (the planar team moves on it)")
        banded = [r.id for r in self.robots if r.fov is not None and r.fov.elevation_limited]
        if dim == 2 and banded:
            raise InvalidInput(f"robot {banded[0]}: fov phi_min/phi_max (an elevation band) are for "
                               "a 3-D team; a planar team's sensor sees in its plane")
        self.dim = dim
        self.team = TeamArrays(self.robots, floor)
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0) or limits.beyond(dt, "time"):
            raise InvalidInput(f"dt must be a positive number of seconds, got {dt!r}")
        if not (isinstance(latency, (int, float)) and math.isfinite(latency) and 0 <= latency < dt):
            raise InvalidInput(f"latency must be in [0, dt) seconds, got {latency!r}")
        self.dt = float(dt)
        self.latency = float(latency)
        self.hold_robust = bool(hold_robust)
        if isinstance(late_windows, bool) or not isinstance(late_windows, int) or not 0 <= late_windows <= MAX_LATE_WINDOWS:
            raise InvalidInput(f"late_windows must be an integer in [0, {MAX_LATE_WINDOWS}], got {late_windows!r}")
        self.late_windows = late_windows
        self.params = params
        n = self.team.n
        self.shape = None if shape is None else validate_shape(shape, n, dim=dim)
        # the free-orientation shape term does not change from epoch to epoch
        self._free_shape = (ShapeTerm(free=True, A=shape_operator_sparse(self.shape))
                            if self.shape is not None and params.orientation == "free" else None)
        self.goal = goal
        if goal is not None and len(goal.waypoint) != dim:
            raise InvalidInput(f"goal.waypoint: {len(goal.waypoint)} coordinates, the team is {dim}-D")
        if goal is not None and goal.weights is not None and goal.weights.shape != (n,):
            raise InvalidInput(f"goal.weights: need {n} weights, got {goal.weights.shape[0]}")
        if params.orientation == "toward_goal" and goal is None:
            raise InvalidInput("controller.orientation=toward_goal needs a goal waypoint")
        if params.objective == "max_scale" and self.shape is None:
            raise InvalidInput("controller.objective=max_scale needs a shape")
        if formulation is None:
            from .formulations import FORMULATIONS, default_formulation
            name = params.formulation
            if name == "auto":
                name = default_formulation(n, params.objective)  # pragma: no mutate (n is documentation: every size gets the same)
            if callable(params.objective) and name != "cvxpy_dense":
                raise InvalidInput("a callable objective needs controller.formulation = cvxpy_dense")
            formulation = FORMULATIONS[name]()
        self.formulation = formulation
        self._theta: float | None = None  # last toward-goal orientation (held near the goal)

    # ------------------------------------------------------------------ inputs
    def _check(self, state: TeamState, obstacles: Obstacles | None, targets: Targets | None):
        if not isinstance(state, TeamState):
            raise InvalidInput("state must be a TeamState")
        if state.n != self.team.n:
            raise InvalidInput(f"state has {state.n} robots, the team has {self.team.n}")
        D = self.dim
        if state.positions.shape[1] != D:
            raise InvalidInput(f"state.positions: {state.positions.shape[1]} coordinates per robot, "
                               f"the team is {D}-D")
        obstacles = obstacles if obstacles is not None else _NO_OBSTACLES
        targets = targets if targets is not None else _NO_TARGETS
        if not isinstance(obstacles, Obstacles) or not isinstance(targets, Targets):
            raise InvalidInput("obstacles and targets must be Obstacles and Targets")
        if obstacles.positions.shape[1] != D:
            if len(obstacles):
                raise InvalidInput(f"obstacles.positions: {obstacles.positions.shape[1]} coordinates "
                                   f"per obstacle, the team is {D}-D")
            obstacles = _no_obstacles(D)
        if targets.positions.shape[1] != D:
            if len(targets):
                raise InvalidInput(f"targets.positions: {targets.positions.shape[1]} coordinates "
                                   f"per target, the team is {D}-D")
            targets = _no_targets(D)

        if len(targets) and state.headings is None:
            raise InvalidInput("targets need robot headings (state.headings) for directional coverage")
        speed = np.sqrt((state.velocities ** 2).sum(axis=1))
        limit = self.team.max_speed * (1 + 1e-6) + 1e-9  # rounding of a reported speed
        over = np.flatnonzero(speed > limit)  # pragma: no mutate (> vs >= at a rounding tolerance)
        if len(over):
            i = int(over[0])
            raise InvalidInput(f"state.velocities: robot {self.team.ids[i]} is committed to "
                               f"{speed[i]:.6g} m/s, above its max_speed {self.team.max_speed[i]:g}")
        return obstacles, targets

    def _nvar(self, headings) -> int:
        """The decision vector's length with (or without: None) headings."""
        return cert.decision_size(self.team.n, self.dim, headings is not None)

    def _weights(self) -> np.ndarray:
        n = self.team.n
        w = self.goal.weights if self.goal is not None and self.goal.weights is not None else np.ones(n)
        return w / w.sum()

    def _waypoint(self, waypoint) -> np.ndarray | None:
        if waypoint is not None:
            if self.goal is None:
                raise InvalidInput("a waypoint override needs a controller built with a goal")
            return as_array(waypoint, (self.dim,), "waypoint", "coordinate")
        return None if self.goal is None else self.goal.waypoint

    def orientation_at(self, positions: np.ndarray, waypoint=None) -> float | None:
        """The fixed shape orientation this epoch (rad), or None for a free orientation;
        with a finite orientation_rate, the team's best-fit orientation at ``positions``
        turned toward it by at most orientation_rate dt (a function of the positions only,
        so every call of one epoch agrees)."""
        o = self.params.orientation
        if o == "free":
            return None
        if o == "toward_goal":
            leader = self._weights() @ positions
            delta = self._waypoint(waypoint) - leader
            # (the horizontal distance: in 3-D the orientation is a yaw)
            if np.linalg.norm(delta[:2]) > self.params.orientation_hold_radius or self._theta is None:  # pragma: no mutate (> vs >= at exactly the radius)
                self._theta = float(math.atan2(delta[1], delta[0]))
            want = self._theta
        else:
            want = float(o)
        limit = self.params.orientation_rate * self.dt
        if not math.isfinite(limit) or self.shape is None or self.team.n < 2:
            return want
        now = self._fit_orientation(positions)
        if now is None:
            return want
        turn = float(wrap_angle(want - now))
        return float(wrap_angle(now + max(-limit, min(limit, turn))))

    def _fit_orientation(self, positions: np.ndarray) -> float | None:
        """The yaw (rad) of the shape's best fit to ``positions`` (rotation about the vertical
        axis and scale: the angle of sum conj(s_xy) q_xy over the centred x-y parts), None
        where it is undefined (a team or shape with no horizontal extent)."""
        s = self.shape - self.shape.mean(axis=0)
        q = positions - positions.mean(axis=0)
        a = np.vdot(s[:, 0] + 1j * s[:, 1], q[:, 0] + 1j * q[:, 1])
        return float(np.angle(a)) if abs(a) > 1e-12 else None

    def _shape_norm(self) -> float | None:
        if self.shape is None:
            return None
        return float(np.linalg.norm(self.shape - self.shape.mean(axis=0)))

    # ------------------------------------------------------------------ validation
    def validate(self, state: TeamState, obstacles: Obstacles | None = None,
                 targets: Targets | None = None) -> ValidationReport:
        """Check a configuration against every certificate and the gain rules.

        Obstacles and targets are taken where they are now. The report names each pair,
        robot or target that fails, with the numbers.
        """
        obstacles, targets = self._check(state, obstacles, targets)
        graphs = cert.build_graphs(self.team, self.params, state.positions, state.headings,
                                   obstacles.positions, obstacles.proximity, targets.positions,
                                   gradients=False)  # pragma: no mutate (speed only)
        certs = cert.exact_certificates(graphs, cert.thresholds(self.params, graphs))
        v = cert.check_gain_rules(self.team, self.params, len(targets), self._shape_norm())
        v += cert.configuration_violations(
            self.team, state.positions, state.headings, obstacles.ids,
            obstacles.positions, obstacles.proximity, targets.ids, targets.positions, graphs, certs,
        )
        return ValidationReport(tuple(v), certs)

    # ------------------------------------------------------------------ one epoch
    def window_start(self, state: TeamState) -> tuple[np.ndarray, np.ndarray | None]:
        """The poses each robot reaches at the window start: its observed pose moved by its
        committed motion for ``latency`` seconds. Positions (n, dim), headings (n,) or None."""
        start = state.positions + self.latency * state.velocities
        heads = (None if state.headings is None
                 else wrap_angle(state.headings + self.latency * state.turn_rates))
        return start, heads

    def _epoch(self, state: TeamState, obstacles: Obstacles, targets: Targets, waypoint,
               formation=None, grow: np.ndarray | None = None) -> _Epoch:
        p, team, dt = self.params, self.team, self.dt
        if formation is not None:
            pts, theta, cap, floor = (tuple(formation) + (None, None))[:4]
            pts = validate_shape(pts, team.n, dim=self.dim)
            if theta is None:
                theta = self.orientation_at(state.positions + self.latency * state.velocities, waypoint)
            if theta is None or not math.isfinite(theta):
                raise InvalidInput("formation: needs a finite orientation (the team's is free)")
            cap = p.max_scale if cap is None else min(float(cap), p.max_scale)
            if not cap > 0:
                raise InvalidInput(f"formation: the scale cap must be > 0, got {cap}")
            floor = 0.0 if floor is None else float(floor)
            if not 0 <= floor <= cap:
                raise InvalidInput(f"formation: the scale floor must be in [0, {cap:g}], got {floor}")
            formation = (pts, float(theta), cap, floor)
        start, heads = self.window_start(state)
        observed = obstacles
        if grow is not None:
            obstacles = replace(obstacles, radius=obstacles.radius + grow)
        end = self.latency + dt
        oc, orad, use_a = discs(obstacles.positions, obstacles.velocities, obstacles.max_speed,
                                obstacles.max_accel, obstacles.radius, end)
        tc, trad, _ = discs(targets.positions, targets.velocities, targets.max_speed,
                            targets.max_accel, np.zeros(len(targets)), end)
        # how far each disc's centre moves over the window (the speed disc's does not)
        obs_sweep = np.where(use_a, np.sqrt((obstacles.velocities ** 2).sum(axis=1)) * dt, 0.0)
        graphs = self._graphs(team, start, heads, oc, obstacles.proximity, tc, orad, trad,
                              obs_sweep, 1.0)
        sep = separation(team.ids, team.proximity, start, team.max_speed * dt, obstacles,
                         self.latency, dt, self._nvar(heads), self.hold_robust,
                         floor=team.floor)
        soft = standoff(team.ids, team.proximity, start, team.max_speed * dt, obstacles,  # pragma: no mutate (the step only pre-filters pairs; a larger one adds rows no step can reach)
                        self.latency, dt, self._nvar(heads), p.standoff_time, team.floor) if p.standoff_gain > 0 else None
        aiming = None
        if p.aim_gain > 0 and heads is not None:
            if self.dim == 2:
                aiming = aim(team.ids, start, heads, team.fov, team.max_speed, team.max_turn, tc, trad,
                             targets.ids, p.coverage_offset_range, p.coverage_offset_angle, 3 * team.n)
            else:
                aiming = aim_3d(team.ids, start, heads, team.fov, team.max_speed, team.max_turn, tc, trad,
                                targets.ids, p.coverage_offset_range, p.coverage_offset_angle)
        committed = None
        if self.latency > 0:
            # the motion the drives are committed to until the window starts: decided by the
            # previous epoch, checked here again against the newer observation (nothing to
            # check with no pair at all)
            swept = cert.swept_certificates(team, state.positions, start, observed, 0.0,
                                            self.latency, False).get("clearance")
            committed = Certificate("committed", swept.value if swept else np.inf, 0.0)
        return _Epoch(state, obstacles, targets, start, heads, oc, orad, tc, trad, graphs,
                      cert.thresholds(p, graphs), sep,
                      self.orientation_at(start, waypoint) if formation is None else formation[1],
                      self._waypoint(waypoint), committed, obs_sweep, soft, formation, observed,
                      aiming)

    def _graphs(self, team, start, heads, oc, oprox, tc, orad, trad, obs_sweep, scale):
        """The linearized graphs for steps of ``scale`` times the speed limits."""
        robot_sweep = team.max_speed * self.dt * scale
        return cert.build_graphs(team, self.params, start, heads, oc, oprox, tc,
                                 float(robot_sweep.max()), orad, trad,
                                 np.concatenate([robot_sweep, obs_sweep]))

    def _rung_graphs(self, ep: _Epoch, scale: float) -> dict:
        if scale == 1.0:  # pragma: no mutate (the full step's graphs are the epoch's; recomputing them gives the same)
            return ep.graphs
        return self._graphs(self.team, ep.start, ep.start_headings, ep.obs_centre,
                            ep.obstacles.proximity, ep.tgt_centre, ep.obs_radius, ep.tgt_radius,
                            ep.obs_sweep, scale)

    def program(self, state: TeamState, obstacles: Obstacles | None = None,
                targets: Targets | None = None, step_scale: float = 1.0,
                margin: float = 0.0, waypoint=None) -> EpochProgram:
        """Linearize at the window start (obstacles and targets at their discs' centres at
        the window end) and return the epoch's program. margin raises every LMI threshold
        (proximity by ``margin`` of its deficit budget of 1, the others by margin*threshold)."""
        obstacles, targets = self._check(state, obstacles, targets)
        ep = self._epoch(state, obstacles, targets, waypoint)
        return self._program(ep, step_scale, self._lmis(ep, margin, scale=step_scale))

    def ladder(self) -> list[tuple[float, float]]:
        """The nominal program's rungs, (step scale, LMI margin) in order: the full step, the
        full step with the LMIs tightened by retry_margin (a linearization error is usually
        cured without slowing down, which matters against an obstacle that follows a
        robot), then each smaller scale of step_scales with one more retry_margin."""
        p = self.params
        rungs = [(p.step_scales[0], 0.0)]
        if p.retry_margin > 0:
            rungs.append((p.step_scales[0], p.retry_margin))
        rungs += [(s, p.retry_margin * (k + 1)) for k, s in enumerate(p.step_scales[1:], 1)]
        return rungs

    def _threat(self, ep: _Epoch) -> str | None:
        """The closest robot-mover pair ('r0-c1') when an obstacle that moves and may turn is
        at the window start within its tolerance plus threat_time x its max_speed of a
        robot, else a pincer (_pincer) or None. With late_windows K the time is longer by K
        (latency + dt): the contingency a late command leaves a robot with needs that much
        more room."""
        o = ep.obstacles
        T = self.params.threat_time + (self.late_windows * (self.latency + self.dt) if self.params.threat_time > 0 else 0.0)
        # movers that may turn (a chaser, a patrol): a constant-velocity one is stepped around
        moving = np.flatnonzero((o.max_speed > 0) & (o.max_accel > 0))
        if not len(moving):
            return None
        if T <= 0:
            return self._pincer(ep, moving)
        i, k, slack = self._movers_within(ep, moving, T)
        if not len(slack):
            return self._pincer(ep, moving)
        a = int(np.argmin(slack))
        if slack[a] < 0:  # pragma: no mutate (< vs <= at exactly 0 m)
            return f"{self.team.ids[i[a]]}-{o.ids[k[a]]}"
        return self._pincer(ep, moving)

    def _movers_within(self, ep: _Epoch, moving: np.ndarray, T: float):
        """(robot indices, obstacle indices, slack (m)) of the robot-mover pairs (movers among
        ``moving``) whose centres are within the largest tolerance plus the fastest mover's
        reach over T seconds: slack = distance - the pair's tolerance - the mover's
        max_speed x T, negative where the mover can reach the robot's tolerance within T.
        Found by a KD-tree, not n x m: large teams."""
        o = ep.obstacles
        reach = max(float(self.team.proximity.max()), float(o.proximity[moving].max())) \
            + float(o.max_speed[moving].max()) * T
        pr = cross_pairs_within(ep.start, o.positions[moving], reach)
        if not len(pr):
            return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
        i, k = pr[:, 0], moving[pr[:, 1]]
        slack = (np.linalg.norm(ep.start[i] - o.positions[k], axis=1)
                 - np.maximum(self.team.proximity[i], o.proximity[k]) - o.max_speed[k] * T)
        return i, k, slack

    def _pincer(self, ep: _Epoch, moving: np.ndarray) -> str | None:
        """'r0 between c1 and c2' when two of the obstacles ``moving`` (indices: movers that may
        turn) are at the window start within their tolerance plus T x their max_speed of one
        robot (T = pincer_time, longer by K (latency + dt) with late_windows K, as in
        _threat), from directions more than the capture angle 2 acos(V / v) apart as seen
        from it (V the faster one's max_speed, v the robot's), else None. A robot moving at
        v gains distance on a mover at V only in directions within acos(V / v) of straight
        away from it, so past that angle no direction gains on both; and held in place by
        its radio links it cannot leave the line between them in time."""
        p = self.params
        if p.pincer_time <= 0 or len(moving) < 2:  # pragma: no mutate (one mover makes no pair: the same None)
            return None
        o = ep.obstacles
        i, k, slack = self._movers_within(ep, moving, p.pincer_time + self.late_windows * (self.latency + self.dt))
        near = slack < 0
        i, k = i[near], k[near]
        d = o.positions[k] - ep.start[i]
        dist = np.linalg.norm(d, axis=1)
        robots, count = np.unique(i, return_counts=True)
        for r in robots[count >= 2]:  # pragma: no mutate (a robot with one mover in reach has no pair: the same None)
            rows = np.flatnonzero(i == r)
            u = d[rows] / np.maximum(dist[rows], 1e-12)[:, None]
            ratio = min(1.0, float(o.max_speed[k[rows]].max()) / max(float(self.team.max_speed[r]), 1e-12))
            cos = u @ u.T
            a, b = np.unravel_index(int(np.argmin(cos)), cos.shape)
            if math.acos(min(1.0, max(-1.0, float(cos[a, b])))) > 2.0 * math.acos(ratio):  # pragma: no mutate (> vs >= at exactly the capture angle)
                return f"{self.team.ids[r]} between {o.ids[k[rows[a]]]} and {o.ids[k[rows[b]]]}"
        return None

    def _start_fiedler(self, ep: _Epoch) -> float | None:
        """lambda_2 of the network at the window start when it is below the network
        threshold (the team is split or stretched too far to certify this epoch), else
        None. Past SPARSE_FIEDLER_NODES a proof that it is above costs one factorization."""
        g = ep.graphs["network"]
        thr = ep.thr["network"]
        lam = cert.graph_value("network", g, threshold=thr)
        return float(lam) if lam < thr else None

    def _lmis(self, ep: _Epoch, margin: float, keep=None, variable: bool = True,
              scale: float = 1.0) -> tuple[LMI, ...]:
        p = self.params
        return tuple(
            LMI(k, g, (ep.thr[k] + margin if k == "proximity" else ep.thr[k] * (1.0 + margin)) + 1e-7,
                variable=variable and k == "coverage" and p.objective == "max_coverage")
            for k, g in self._rung_graphs(ep, scale).items() if keep is None or k in keep
        )

    def _program(self, ep: _Epoch, step_scale: float, lmis: tuple[LMI, ...]) -> EpochProgram:
        p, team, dt = self.params, self.team, self.dt
        shape_term = None
        if ep.formation is not None and team.n >= 2:
            pts, theta, cap, floor = ep.formation
            shape_term = ShapeTerm(free=False, c=fixed_orientation_target(pts, theta), theta=theta,
                                   max_scale=cap, min_scale=floor)
        elif self.shape is not None and team.n >= 2:
            if ep.theta is None:
                shape_term = self._free_shape
            else:
                shape_term = ShapeTerm(free=False, c=fixed_orientation_target(self.shape, ep.theta),
                                       theta=ep.theta, max_scale=p.max_scale)
        return EpochProgram(
            name=self._name_only(ep.obstacles, ep.targets),
            positions=ep.start,
            headings=ep.start_headings,
            step_radius=team.max_speed * dt * step_scale,
            turn_radius=(np.minimum(team.max_turn * dt, np.pi) * step_scale
                         if ep.start_headings is not None else None),
            shape=shape_term,
            shape_gain=p.shape_gain,
            goal_weights=self._weights() if ep.waypoint is not None else None,
            goal=ep.waypoint,
            goal_gain=p.goal_gain,
            objective=p.objective,
            scale_gain=p.scale_gain,
            coverage_objective_gain=p.coverage_objective_gain,
            smoothing_gain=p.smoothing_gain,
            lmis=lmis,
            solver_options=p.solver_options,
            separation=ep.separation,
            standoff=ep.standoff,
            standoff_gain=p.standoff_gain,
            aim=ep.aim,
            aim_gain=p.aim_gain,
        )

    def _escape_program(self, ep: _Epoch, keep) -> EpochProgram:
        """The safety program: maximize the smallest half-plane margin to the obstacles
        within reach (plus ESCAPE_HORIZON) inside the speed limits, robot-robot pairs kept
        apart (and, in a recovery of robots inside each other's tolerance, their margins
        maximized too), with the LMIs of ``keep`` (None: all) as constraints. The standoff
        rows enter with a tenth of their gain, so that robots the smallest margin does not
        involve still give way to movers; a small smoothing term keeps the others still."""
        team, dt, p = self.team, self.dt, self.params
        sep = separation(team.ids, team.proximity, ep.start, team.max_speed * dt, ep.obstacles,
                         self.latency, dt, self._nvar(ep.start_headings), self.hold_robust,
                         horizon=ESCAPE_HORIZON, floor=team.floor)
        base = self._program(ep, 1.0, self._lmis(ep, 0.0, keep, variable=False))
        return replace(base, shape=None, shape_gain=0.0, goal=None, goal_weights=None,
                       goal_gain=0.0, objective="none", smoothing_gain=1e-3, separation=sep, aim=None,
                       maximize_margin=True, margin_obstacles_only=not sep.robots_inside,
                       standoff_gain=0.1 * p.standoff_gain)

    def _reacquire_program(self, ep: _Epoch, threat) -> EpochProgram:
        """The paper's program with its coverage LMI soft: lambda_2 of the linearized
        coverage Laplacian >= t >= 0, t maximized (coverage_objective_gain), so the team
        turns and moves toward covering a target it has lost; the other LMIs stay (the
        network one only without a threat, see the module)."""
        keep = tuple(k for k in ep.graphs if k != "coverage" and (threat is None or k != "network"))
        lmis = self._lmis(ep, 0.0, keep) + (LMI("coverage", ep.graphs["coverage"], 0.0, variable=True),)
        return replace(self._program(ep, 1.0, lmis), objective="max_coverage")

    def _refined_program(self, ep: _Epoch, x0: np.ndarray, keep) -> tuple[EpochProgram, EpochProgram]:
        """The safety program re-linearized at the step x0: its graphs at start + x0, its
        decision the change from x0 (the speed and turn limits still bound the whole step,
        the separation rows still hold for it). Returns (program, the safety program from
        the start, which judges the combined step)."""
        team, n, D = self.team, self.team.n, self.dim
        centre = x0[: D * n].reshape(n, D)
        turn = x0[D * n:] if ep.start_headings is not None else None
        at = ep.start + centre
        heads = None if turn is None else wrap_angle(ep.start_headings + turn)
        graphs = self._graphs(team, at, heads, ep.obs_centre, ep.obstacles.proximity, ep.tgt_centre,
                              ep.obs_radius, ep.tgt_radius, ep.obs_sweep, 1.0)
        judge = self._escape_program(ep, keep)
        lmis = tuple(LMI(k, g, ep.thr[k] + 1e-7) for k, g in graphs.items() if keep is None or k in keep)
        sep, soft = judge.separation, judge.standoff
        prog = replace(judge, positions=at, headings=heads, lmis=lmis,
                       separation=replace(sep, h=sep.h - sep.G @ x0),
                       standoff=None if soft is None else replace(soft, h=soft.h - soft.G @ x0),
                       step_centre=centre, turn_centre=turn)
        return prog, judge

    def _exact(self, ep: _Epoch, positions, headings) -> dict[str, Certificate]:
        """Exact certificates at the end of the step plus the swept checks over it, all for
        every obstacle and target motion within the declared bounds."""
        graphs = cert.build_graphs(self.team, self.params, positions, headings, ep.obs_centre,
                                   ep.obstacles.proximity, ep.tgt_centre,
                                   obstacle_radius=ep.obs_radius, target_radius=ep.tgt_radius,
                                   gradients=False)  # pragma: no mutate (None is falsy too)
        out = cert.exact_certificates(graphs, ep.thr)
        out.update(cert.swept_certificates(self.team, ep.start, positions, ep.obstacles,
                                           self.latency, self.dt, self.hold_robust))
        return out

    def _clip(self, prog: EpochProgram, x: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
        """The solved step moved just inside the speed and turn limits (a solver meets them
        to its tolerance only; the agent would clip what the certificate did not see), and
        the limits it exceeded by more than that tolerance (such a step is refused)."""
        n, D = prog.n, prog.dim
        x = np.array(x, float)
        dq = x[: D * n].reshape(n, D)
        norm = np.sqrt((dq * dq).sum(axis=1))
        r = prog.step_radius
        within = (norm <= r + (1e-3 * r + 1e-6)).all() and np.isfinite(norm).all()
        broken = [] if within else ["speed_limit"]
        cap = r * _LIMIT_SHRINK
        if (norm > cap).any():  # pragma: no mutate (at norm == cap the scale is 1)
            over = norm > cap
            dq[over] *= (cap[over] / norm[over])[:, None]
        if prog.turn_radius is not None:
            th = x[D * n:]
            if (~np.isfinite(th) | (np.abs(th) > prog.turn_radius * (1 + 1e-3) + 1e-6)).any():
                broken.append("turn_limit")
            x[D * n:] = np.clip(th, -prog.turn_radius * _LIMIT_SHRINK, prog.turn_radius * _LIMIT_SHRINK)
        return (x if np.isfinite(x).all() else np.nan_to_num(x)), tuple(broken)

    def _candidate(self, ep: _Epoch, prog: EpochProgram, sol: Solution):
        """(x, next positions, next headings, certificates, failed) of a solved program."""
        n, D = self.team.n, self.dim
        x, broken = self._clip(prog, sol.x)
        if sol.status == "deadline":
            broken = ()  # a last iterate: moved inside the limits, then checked like any step
        pos_next = ep.start + x[: D * n].reshape(n, D)
        th_next = (wrap_angle(ep.start_headings + x[D * n:])
                   if ep.start_headings is not None else None)
        certs = self._exact(ep, pos_next, th_next)
        lin = {lmi.name: sol.linearized[lmi.name] if lmi.name in sol.linearized
               else _lin_fiedler(lmi, x) for lmi in prog.lmis}
        certs = {k: Certificate(k, c.value, c.threshold, lin.get(k)) for k, c in certs.items()}
        failed = broken + tuple(k for k, c in certs.items() if not c.passed)
        return x, pos_next, th_next, certs, failed

    def step(self, state: TeamState, obstacles: Obstacles | None = None,
             targets: Targets | None = None, waypoint=None,
             deadline: float | None = None, formation=None) -> EpochResult:
        """Decide one epoch (module docstring) and return the full record.

        waypoint (2,) m overrides the goal for this epoch (e.g. a followed target).
        deadline: a time.perf_counter() value (real time: when the commands must leave to
        reach the robots before their window starts). Past it no further candidate is
        tried beyond the first rung; the decision is made among those tried and holding
        (a late command would make the robots hold anyway). formation: (shape (n, dim),
        orientation rad or None for the controller's own, optionally a cap and a floor on
        the scale alpha) replacing the shape term for this epoch at that fixed orientation
        (coordinator.liveness: a shrunk formation or a column through a narrow passage);
        the certificates are the same.

        With late_windows K > 0 the step is first decided against the moving obstacles
        grown by as much of their reach over K windows of holding after it (max_speed K dt)
        as no robot's window start is already inside of: the margin each keeps for a late
        command's contingency never shrinks, and grows back to the full reach as the robots
        can. If that step is not certified, it is decided against the obstacles as observed
        (EpochResult.continues and holds_after say what the chosen step covers)."""
        t_start = time.perf_counter()
        obstacles, targets = self._check(state, obstacles, targets)
        grow = self._growth(state, obstacles)
        result = self._decide(state, obstacles, targets, waypoint, deadline, formation, grow)
        if not (grow is None or result.certified or (deadline is not None and time.perf_counter() > deadline)):
            result = self._decide(state, obstacles, targets, waypoint, deadline, formation, None)
        # the epoch's time is the whole step's: checks, both decisions
        return replace(result, epoch_ms=(time.perf_counter() - t_start) * 1e3)  # pragma: no mutate (a measured time, reported only)

    def _growth(self, state: TeamState, obstacles: Obstacles) -> np.ndarray | None:
        """How far (m,) each obstacle is grown for the contingency of a late command (see
        step), or None for none."""
        if not self.late_windows:  # (no obstacle, or none moving: start_room gives zeros)
            return None
        start, _ = self.window_start(state)
        grow = cert.start_room(self.team, start, obstacles, self.latency,
                               obstacles.max_speed * (self.late_windows * self.dt))
        return grow if grow.any() else None  # pragma: no mutate (zeros grow nothing: None only spares the retry)

    def _decide(self, state: TeamState, obstacles: Obstacles, targets: Targets, waypoint,
                deadline: float | None, formation, grow: np.ndarray | None) -> EpochResult:
        t_start = time.perf_counter()

        def expired() -> bool:
            return deadline is not None and time.perf_counter() > deadline  # pragma: no mutate (> vs >= at one clock tick)
        t0 = time.perf_counter()
        ep = self._epoch(state, obstacles, targets, waypoint, formation, grow)
        acc = {"build_ms": (time.perf_counter() - t0) * 1e3, "solve_ms": 0.0, "iterations": 0,  # pragma: no mutate (a measured time, reported only)
               "solver": "not_run"}
        attempts: list[Attempt] = []
        fallbacks = []  # uncertified candidates: (clearance, order, record)
        inside = ep.separation.inside

        def run(kind, prog, scale, margin, offset=None, judge=None):
            t1 = time.perf_counter()
            sol = self.formulation(prog if deadline is None else replace(prog, deadline=deadline))
            acc["build_ms"] += (time.perf_counter() - t1) * 1e3 - sol.solve_ms  # pragma: no mutate (a measured time, reported only)
            acc["solve_ms"] += sol.solve_ms
            acc["iterations"] += sol.iterations or 0
            acc["solver"] = sol.status
            if sol.x is None:
                attempts.append(Attempt(kind, scale, margin, sol.status, (), sol.iterations, sol.solve_ms))
                return None
            if offset is not None:  # a re-linearization solves for the change from offset
                sol = replace(sol, x=offset + sol.x)
                prog = judge
            x, pos_next, th_next, certs, failed = self._candidate(ep, prog, sol)
            clearance = certs["clearance"].value if "clearance" in certs else None
            attempts.append(Attempt(kind, scale, margin, sol.status, failed, sol.iterations,
                                    sol.solve_ms, clearance))
            return prog, sol, x, pos_next, th_next, certs, failed

        threat = self._threat(ep)
        keep_net = tuple(k for k in ep.graphs if k != "network")
        keep = None if threat is None else keep_net
        split = pre = None  # the team below its network threshold at the start; its reconnection
        if deadline is not None and not inside and threat is None and "network" in ep.graphs:
            # real time: a split team's reconnection (below) comes first, as under a deadline
            # the ladder, whose network LMI no step can meet, would leave it no time
            split = self._start_fiedler(ep)
            if split is not None:
                pre = run("reconnect", self._program(ep, 1.0, self._lmis(ep, 0.0, keep_net)), 1.0, 0.0)
                if pre is not None and not pre[6]:
                    return self._reconnected(ep, pre, split, attempts, acc, t_start)
        escapes = []
        early = None  # real time, under a threat: the safety program's variant run early
        if not inside:
            for k, (scale, margin) in enumerate(self.ladder()):
                if (k or split is not None) and expired():
                    break
                if k == 1 and deadline is not None and threat is not None:
                    # the full step failed with an obstacle closing in: under a deadline the
                    # further rungs could leave no time for the safety program, so it comes
                    # first (lockstep keeps the ladder's order), as its variant without LMIs:
                    # a crowd pressed by a chaser can make the linearized proximity LMI
                    # infeasible, and this one always solves
                    early = ESCAPE_VARIANTS[-1]
                    got = run(f"escape:{early[0]}", self._escape_program(ep, early[1]), 1.0, 0.0)
                    if got is not None:
                        if not got[6]:
                            return self._solved("escape", ep, got, attempts, acc, t_start)
                        escapes.append(got)
                    if expired():
                        break
                got = run("nominal", self._program(ep, scale, self._lmis(ep, margin, keep, scale=scale)),
                          scale, margin)
                if got is None:
                    continue
                if not got[6]:
                    if got[1].status == "deadline":
                        return self._solved("deadline_step", ep, got, attempts, acc, t_start,
                                            "the solve stopped at the deadline; its last iterate "
                                            "is certified")
                    status = "optimal" if k == 0 else "reduced_step"
                    return self._solved(status, ep, got, attempts, acc, t_start)
                if threat is not None and set(got[6]) <= set(CONNECTIVITY):
                    near = (f"within {self.params.pincer_time:g} s of a pincer" if " between " in threat
                            else f"within {self.params.threat_time:g} s of its tolerance")  # pragma: no mutate (message text)
                    msg = (f"safety before connectivity: {threat} {near}; the step fails "
                           f"{', '.join(got[6])}")  # pragma: no mutate (message text)
                    log.info(msg)
                    return self._solved("uncertified_step", ep, got, attempts, acc, t_start, msg)
                fallbacks.append(got)
        if not inside and threat is None and "network" in ep.graphs and (split is not None or not expired()) \
                and all(set(g[6]) & set(CONNECTIVITY) for g in fallbacks):
            # no rung kept the network (each failed it or was infeasible): if the team is
            # already below its network threshold at the start, no step can certify it this
            # epoch; reconnect by the paper's program without its network LMI (its formation
            # and goal terms pull the team back together), everything else certified
            lam = split if split is not None else self._start_fiedler(ep)
            if lam is not None:
                got = pre if split is not None else \
                    run("reconnect", self._program(ep, 1.0, self._lmis(ep, 0.0, keep_net)), 1.0, 0.0)
                if got is not None and not got[6]:  # it reconnects within this step
                    return self._reconnected(ep, got, lam, attempts, acc, t_start)
                if got is not None and set(got[6]) <= set(CONNECTIVITY):
                    msg = (f"reconnecting: the network's lambda_2 is {lam:.3g} at the start, below "
                           f"{ep.thr['network']:.3g}; the step keeps every other certificate "
                           f"(it fails {', '.join(got[6])})")
                    log.info(msg)
                    return self._solved("uncertified_step", ep, got, attempts, acc, t_start, msg)
                if got is not None:
                    fallbacks.append(got)
        if not inside and len(ep.targets) and "coverage" in ep.graphs \
                and all("coverage" in g[6] for g in fallbacks) and not expired():
            # no step of the paper's program keeps the targets covered (each failed coverage
            # or was infeasible): unless holding is certified, move to regain them, everything
            # else certified. Tried before the safety programs: under a deadline (real time)
            # the search would leave no time for it
            early_hold = self._exact(ep, ep.start.copy(),
                                     None if ep.start_headings is None else ep.start_headings.copy())  # pragma: no mutate (targets need headings: _check)
            if not all(c.passed for c in early_hold.values()):
                got = run("reacquire", self._reacquire_program(ep, threat), 1.0, 0.0)
                allowed = {"coverage"} | (set(CONNECTIVITY) if threat is not None else set())
                if got is not None and not got[6]:
                    # its step keeps the targets certifiably covered after all (the soft LMI
                    # maximizes coverage, where the ladder's hard one was infeasible): taken,
                    # rather than a safety program's, which does not look at the targets
                    return self._solved("escape", ep, got, attempts, acc, t_start,
                                        "re-acquiring: the step regaining the targets' coverage "
                                        "is certified")
                if got is not None and got[6] and set(got[6]) <= allowed:
                    # a certified step may still lie outside every program's feasible set
                    # (the linearized coverage LMI is conservative): the bounded search first,
                    # its own candidates led by this step scaled down
                    found = self._search(ep, [got] + fallbacks, attempts, deadline,
                                         None if ep.start_headings is None else got[2][self.dim * self.team.n:])
                    if found is not None:
                        return self._solved("escape", ep, found, attempts, acc, t_start,
                                            "re-acquiring: no program's step keeps the targets "
                                            "covered; a searched step does")
                    msg = (f"re-acquiring: no step keeps {', '.join(ep.targets.ids)} covered; moving "
                           f"to regain it (the step fails {', '.join(got[6])})")
                    log.info(msg)
                    return self._solved("uncertified_step", ep, got, attempts, acc, t_start, msg)
                if got is not None:
                    fallbacks.append(got)
        variants = ESCAPE_VARIANTS
        if inside and deadline is not None:
            # a recovery against a deadline: the variant without LMIs first, as it always
            # solves (the choice below still prefers more LMIs within a centimetre)
            variants = ESCAPE_VARIANTS[-1:] + ESCAPE_VARIANTS[:-1]
        for name, keep in variants:
            if keep is None and len(ep.graphs) <= 1 and "proximity" in ep.graphs:
                continue  # 'all' would be 'proximity'
            if (name, keep) == early:
                continue  # (already solved, above)
            if expired():
                break
            got = run(f"escape:{name}", self._escape_program(ep, keep), 1.0, 0.0)
            if got is None:
                continue
            if not got[6] and not inside:
                return self._solved("escape", ep, got, attempts, acc, t_start)
            escapes.append(got)
        if not inside and (fallbacks or escapes):
            # the linearized LMIs can be wrong far from the start: re-linearize the safety
            # program at its best uncertified step and solve again (sequential convex
            # programming), keeping all LMIs, then proximity only
            base = max(fallbacks + escapes, key=lambda g: _safety(g[5], g[6]))
            for name, keep in (("all", None), ("proximity", ("proximity",))):
                got = base
                for _ in range(REFINE_ROUNDS):
                    if expired():
                        break
                    prog, judge = self._refined_program(ep, got[2], keep)
                    got = run(f"refine:{name}", prog, 1.0, 0.0, offset=got[2], judge=judge)
                    if got is None:
                        break
                    if not got[6]:
                        return self._solved("escape", ep, got, attempts, acc, t_start)
                    escapes.append(got)
        # holding
        hold = ep.start.copy()
        hold_h = None if ep.start_headings is None else ep.start_headings.copy()
        hold_certs = self._exact(ep, hold, hold_h)
        hold_failed = tuple(k for k, c in hold_certs.items() if not c.passed)
        attempts.append(Attempt("hold", 0.0, 0.0, "not_run", hold_failed, 0, 0.0,
                                hold_certs["clearance"].value if "clearance" in hold_certs else None))
        if not hold_failed and not inside:
            return self._result("fallback_hold", True, ep, hold, hold_h, hold_certs, {}, (), (),
                                attempts, acc, t_start, None,
                                f"no step certified ({self._reasons(attempts)}); holding is certified")
        if not inside:  # holding is not safe either: straight away from what can reach it
            out = self._straight_out(ep, np.flatnonzero(ep.separation.h > 0), attempts)
            if out is not None:
                got, movers = out
                if not got[6]:
                    return self._solved("escape", ep, got, attempts, acc, t_start,
                                        f"no program's step certified, nor holding; moving "
                                        f"{', '.join(movers[:4])} straight away is")
                fallbacks.append(got)
        if not inside:  # then search for a certified step
            found = self._search(ep, fallbacks + escapes, attempts, deadline)
            if found is not None:
                return self._solved("escape", ep, found, attempts, acc, t_start,
                                    "no program's step certified, nor holding; a searched step is")
        if inside:
            # a recovery: the safety program's step with the best margin, preferring the
            # variant that keeps more LMIs unless that costs more than a centimetre
            pairs = ", ".join(f"{a} ({m:+.3f} m)" for a, m in inside[:4])
            solved = sorted((g for g in escapes if g[1].margin is not None),  # (not a deadline's iterate)
                            key=lambda g: -len(g[0].lmis))  # (stable: ties keep their order)
            if solved:
                best = max(g[1].margin for g in solved)
                got = next(g for g in solved if g[1].margin >= best - 0.01)  # pragma: no mutate (>= vs > only at exactly 1 cm)
                msg = (f"recovering: inside the tolerance of {pairs}; the safety program "
                       f"raises the smallest margin to {got[1].margin:+.3f} m")
                log.warning(msg)
                return self._solved("recovering", ep, got, attempts, acc, t_start, msg, inside)
            # no safety step solved (past the deadline, or none feasible): straight out, if
            # that is safer than holding (_safety), else hold
            names = {label for label, _ in inside}
            out = self._straight_out(ep, [k for k, label in enumerate(ep.separation.labels) if label in names],
                                     attempts)
            if out is not None:
                got, movers = out
                # (the swept checks cannot rank steps from inside a tolerance: their minimum
                # includes the start; the margins where the step ends can)
                if self._end_margin(ep, got[3]) > self._end_margin(ep, hold):  # pragma: no mutate (> vs >= only at a tie)
                    msg = (f"recovering: inside the tolerance of {pairs}; no safety step solved, "
                           f"moving {', '.join(movers[:4])} straight out")
                    log.warning(msg)
                    return self._solved("recovering", ep, got, attempts, acc, t_start, msg, inside)
            msg = f"recovering: inside the tolerance of {pairs}; no safety step solved, holding"
            log.warning(msg)
            return self._result("recovering", False, ep, hold, hold_h, hold_certs, {}, (), hold_failed,
                                attempts, acc, t_start, None, msg, inside)
        # nothing certified: the safest candidate (_safety)
        best_step = max(fallbacks + escapes, key=lambda g: _safety(g[5], g[6]), default=None)
        # (a tie of the key, equally safe, is held)
        if best_step is not None and _safety(best_step[5], best_step[6]) > _safety(hold_certs, hold_failed):  # pragma: no mutate (> vs >= only at a tie)
            got = best_step
            clear = _clearance(got[5])
            msg = (f"no step certified ({self._reasons(attempts)}); taking the safest step "
                   f"(clearance {clear:+.3f} m, failing {', '.join(got[6])})")
            log.warning(msg)
            return self._solved("uncertified_step", ep, got, attempts, acc, t_start, msg)
        msg = (f"no step certified ({self._reasons(attempts)}); holding fails "
               + ", ".join(f"{k} ({hold_certs[k].value:.4g} < {hold_certs[k].threshold:.4g})"
                           for k in hold_failed))
        log.warning(msg)
        return self._result("uncertified_hold", False, ep, hold, hold_h, hold_certs, {}, (),
                            hold_failed, attempts, acc, t_start, None, msg)

    def _straight_out(self, ep: _Epoch, rows, attempts: list):
        """The step that moves each robot of the given separation rows straight away from the
        other body at its full speed (along the row's normal; a robot of several rows along
        the sum of their normals), every other robot holding, as a candidate (no program),
        with its exact certificates; None where no robot has a direction. Needs no solver:
        the cheap candidate when no program solved in time (a recovery's rows: its pairs
        inside; a hold's: the rows holding violates, the pairs a body can reach). Recorded
        in ``attempts`` as 'straight_out'."""
        sep, n, D = ep.separation, self.team.n, self.dim
        if not len(rows):
            return None
        away = np.asarray(sep.G[np.asarray(rows)][:, : D * n].sum(axis=0)).reshape(n, D)
        norm = np.sqrt((away * away).sum(axis=1))
        moving = norm > 1e-9  # pragma: no mutate (> vs >= at a 1e-9 guard)
        if not moving.any():
            return None
        radius = self.team.max_speed * self.dt * _LIMIT_SHRINK
        dq = np.zeros((n, D))
        dq[moving] = away[moving] / norm[moving, None] * radius[moving, None]
        pos = ep.start + dq
        heads = None if ep.start_headings is None else ep.start_headings.copy()
        certs = self._exact(ep, pos, heads)
        failed = tuple(k for k, c in certs.items() if not c.passed)
        x = np.concatenate([dq.ravel(), np.zeros(n) if heads is not None else []])
        movers = tuple(self.team.ids[i] for i in np.flatnonzero(moving))
        attempts.append(Attempt("straight_out", 1.0, 0.0, "not_run", failed, 0, 0.0, _clearance(certs)))
        return (None, Solution("not_run", x, message=f"straight out: {', '.join(movers)}"), x, pos,
                heads, certs, failed), movers

    def _end_margin(self, ep: _Epoch, pos: np.ndarray) -> float:
        """The smallest margin (m) at the end of the window of the robots at ``pos``: each
        robot-robot pair's distance less its tolerance, each robot's distance to every
        place an obstacle can then be (its reach disc) less their tolerance, and its height
        above its floor tolerance; +inf with none."""
        team = self.team
        worst = float(team.floor_margin(pos).min(initial=np.inf))
        p = team.proximity
        reach = float(p.max(initial=0.0)) + 1.0
        if team.n >= 2:
            pr = pairs_within(pos, reach)
            if len(pr):
                i, j = pr[:, 0], pr[:, 1]
                d = np.sqrt(((pos[i] - pos[j]) ** 2).sum(axis=1))
                worst = min(worst, float((d - np.maximum(p[i], p[j])).min()))
        if len(ep.obs_centre):
            radius = reach + float(ep.obs_radius.max()) + float(ep.obstacles.proximity.max())
            pr = cross_pairs_within(pos, ep.obs_centre, radius)
            if len(pr):
                i, k = pr[:, 0], pr[:, 1]
                d = np.sqrt(((pos[i] - ep.obs_centre[k]) ** 2).sum(axis=1)) - ep.obs_radius[k]
                worst = min(worst, float((d - np.maximum(p[i], ep.obstacles.proximity[k])).min()))
        return worst

    def _reconnected(self, ep, got, lam, attempts, acc, t_start) -> EpochResult:
        """The record of a certified reconnection (the program without its network LMI)."""
        return self._solved("deadline_step" if got[1].status == "deadline" else "reduced_step", ep, got,
                            attempts, acc, t_start, f"reconnected: from lambda_2 = {lam:.3g} at the start, "
                            "by the paper's program without its network LMI")

    def search_candidates(self, ep: _Epoch, solved, seed: int):
        """The steps the search tries, (n, dim) each, in order: each program step scaled by
        0.75, 0.5 and 0.25; each robot of a separation row (one that could meet another body)
        moved alone in 16 directions (in 3-D, 26: those of a cube's faces, edges and corners)
        at the full and at half its step, first with the
        others as in the program step of the largest clearance, then with them holding;
        then random team steps inside the speed limits (seeded: decisions are
        reproducible), for ever."""
        n, team, D = self.team.n, self.team, self.dim
        radius = team.max_speed * self.dt * _LIMIT_SHRINK
        for g in solved:
            for f in (0.75, 0.5, 0.25):
                yield f * (g[3] - ep.start)
        bases = [np.zeros((n, D))]
        best = max(solved, key=lambda g: _clearance(g[5]), default=None)
        if best is not None:
            bases.insert(0, best[3] - ep.start)
        sep = ep.separation
        threatened = sorted(set(sep.robots.tolist())) if len(sep) else list(range(n))
        dirs = _search_directions(D)
        for base in bases:
            for i in threatened:
                for frac in (1.0, 0.5):
                    for d in dirs:
                        dq = base.copy()
                        dq[i] = frac * radius[i] * d
                        yield dq
        rng = np.random.default_rng(seed)
        while True:
            if D == 2:
                a = rng.uniform(0, 2 * np.pi, n)
                r = radius * np.sqrt(rng.uniform(0, 1, n))
                yield np.column_stack([r * np.cos(a), r * np.sin(a)])
                continue
            # uniform in each robot's ball: a uniform direction, a radius of density ~ r^(D-1)
            u = rng.standard_normal((n, D))
            u /= np.maximum(np.sqrt((u * u).sum(axis=1)), 1e-300)[:, None]
            yield u * (radius * rng.uniform(0, 1, n) ** (1.0 / D))[:, None]

    def _search(self, ep: _Epoch, solved, attempts: list, deadline: float | None = None,
                turn: np.ndarray | None = None):
        """When no program's step certifies (the linearized LMIs and the half-plane rows are
        conservative, so a certified step can lie outside every program's feasible set),
        check up to ``params.search_budget`` steps of :meth:`search_candidates` exactly;
        a step beyond the speed limits is never one of them. The certified one with the
        largest clearance wins; None if none certifies (or past the deadline). turn (n,):
        every candidate turns the robots by it (a re-acquisition's turn toward the targets;
        default: no turn)."""
        budget = self.params.search_budget
        if budget <= 0:
            return None
        t0 = time.perf_counter()
        n = self.team.n
        limit = self.team.max_speed * self.dt
        heads = ep.start_headings
        if turn is not None and heads is not None:
            heads = wrap_angle(heads + turn)
        best = None
        tried = 0
        for dq in self.search_candidates(ep, solved, seed=len(attempts) + n):
            if tried >= budget or (deadline is not None and time.perf_counter() > deadline):  # pragma: no mutate (> vs >= on a clock)
                break
            tried += 1
            if (np.sqrt((dq * dq).sum(axis=1)) > limit).any():
                continue  # never a step the robots cannot make
            pos = ep.start + dq
            certs = self._exact(ep, pos, heads)
            if all(c.passed for c in certs.values()):
                c = _clearance(certs)
                if best is None or c > best[0]:
                    best = (c, pos, certs)
        ms = (time.perf_counter() - t0) * 1e3  # pragma: no mutate (reporting: a duration)
        if best is None:
            attempts.append(Attempt("search", 1.0, 0.0, "not_found", (), tried, ms))
            return None
        _, pos, certs = best
        attempts.append(Attempt("search", 1.0, 0.0, "found", (), tried, ms,
                                certs["clearance"].value if "clearance" in certs else None))
        turned = np.zeros(n) if turn is None else np.asarray(turn, float)
        x = np.concatenate([(pos - ep.start).ravel(), turned if heads is not None else []])
        return (self._program(ep, 1.0, self._lmis(ep, 0.0)), Solution("optimal", x), x, pos, heads, certs, ())

    # pragma: no mutate start (reporting: the record's serialization)
    @staticmethod
    def _reasons(attempts) -> str:
        return ", ".join(f"{a.kind}:{a.solver_status}{'/' + '+'.join(a.failed) if a.failed else ''}"
                         for a in attempts if a.kind != "hold")
    # pragma: no mutate end

    def _solved(self, status, ep, got, attempts, acc, t_start, msg="", inside=()) -> EpochResult:
        """The record of a chosen candidate (prog None: a step no program produced)."""
        prog, sol, x, pos_next, th_next, certs, failed = got
        terms = dict(sol.terms)
        if sol.alpha is not None:
            terms["scale"] = sol.alpha
        if sol.coverage_t is not None:
            terms["coverage_t"] = sol.coverage_t
        return self._result(status, not failed and status in CERTIFIED_STATUSES, ep, pos_next,
                            th_next, certs, terms, () if prog is None else _tight(prog, x, certs), failed, attempts, acc,
                            t_start, sol.alpha, msg, inside, sol.margin)

    def _name_only(self, obstacles, targets) -> str:
        if len(targets):
            return "cor6.2"
        if self.goal is not None:
            return "cor6.1"
        return "thm5.1" if len(obstacles) else "thm4.2"

    def _result(self, status, certified, ep, pos_next, th_next, certs, terms, tight, failed,
                attempts, acc, t_start, alpha, msg, inside=(), margin=None) -> EpochResult:
        vel = (pos_next - ep.start) / self.dt
        turn = (wrap_angle(th_next - ep.start_headings) / self.dt) if th_next is not None else None
        start = ep.start.copy()
        observed = ep.observed
        held = cert.hold_clearance(self.team, ep.start, observed, self.latency, self.dt)
        clear = tuple(r for r, c in zip(self.team.ids, held) if c >= 0)  # pragma: no mutate (>= vs > at exactly 0 m)
        hold_covered = clear if self.hold_robust else ()
        windows, holds_after = (self._contingency(ep.start, pos_next, observed)
                                if self.late_windows and self.hold_robust else ({}, {}))
        for a in (pos_next, vel, start) + ((th_next, turn) if th_next is not None else ()):
            a.setflags(write=False)
        return EpochResult(
            status=status, certified=certified, program=self._name_only(ep.obstacles, ep.targets),
            positions=pos_next, headings=th_next, velocities=vel, turn_rates=turn,
            certificates=certs, terms=terms, tight=tight, failed=failed, attempts=tuple(attempts),
            solver_status=acc["solver"], iterations=acc["iterations"], build_ms=acc["build_ms"],
            solve_ms=acc["solve_ms"], epoch_ms=(time.perf_counter() - t_start) * 1e3,  # pragma: no mutate (a measured time, reported only)
            alpha=alpha, orientation=ep.theta, message=msg, start=start, inside=tuple(inside),
            margin=margin, committed=ep.committed, hold_covered=hold_covered,
            holds_after=holds_after, continue_windows=windows,
        )

    def _contingency(self, start: np.ndarray, end: np.ndarray,
                     obstacles: Obstacles) -> tuple[dict[str, int], dict[str, int]]:
        """What each robot's drive may do, certified, if the commands after this step come
        late (up to late_windows windows): for the robots that continue their step, how many
        of those windows they may (moving, and clear of every obstacle and of every other
        robot's reach all along, cert.extension_clearance), and for each robot how many
        windows it may then hold where that leaves it (the hold check from the observation
        over the windows after the step, or after its continuation); robots with none left
        out of each."""
        L, dt, K = self.latency, self.dt, self.late_windows
        move = end - start
        moving = np.linalg.norm(move, axis=1) > 1e-9  # pragma: no mutate (> vs >= at a 1e-9 m guard)
        # the windows of continuation each robot may run
        go = np.zeros(self.team.n, int)  # pragma: no mutate (any numeric dtype: the dicts below make them ints)
        for w in range(1, K + 1):
            clear = cert.extension_clearance(self.team, start, end, obstacles, L, dt, w) >= 0  # pragma: no mutate (>= vs > at exactly 0 m)
            more = moving & clear & (go == w - 1)
            if not more.any():
                break
            go[more] = w
        at = end + go[:, None] * move
        first = L + dt + go * dt  # when each robot's holding would start
        room = K - go
        out = np.zeros(self.team.n, int)  # pragma: no mutate (any numeric dtype: the dict below makes them ints)
        for lead in np.unique(first):
            rows = first == lead
            for h in range(1, int(room[rows].max()) + 1):  # pragma: no mutate (rows is never empty; h <= room guards the bound)
                c = cert.hold_clearance(self.team, at, obstacles, float(lead), h * dt)
                free = c >= 0  # pragma: no mutate (>= vs > at exactly 0 m)
                ok = rows & free & (out == h - 1) & (h <= room)
                if not ok.any():
                    break
                out[ok] = h
        ids = self.team.ids
        return ({r: int(w) for r, w in zip(ids, go) if w},
                {r: int(h) for r, h in zip(ids, out) if h})


def _safety(certs: dict[str, Certificate], failed: tuple[str, ...]) -> tuple[bool, int, float]:
    """How safe a candidate is, as a key to maximize: contact-free for every motion within
    the bounds (clearance >= 0) first, then the fewest failed certificates, then the
    largest clearance."""
    c = _clearance(certs)
    return (c >= 0, -len(failed), c)


def _clearance(certs: dict[str, Certificate]) -> float:
    """The clearance certificate's value (m); +inf with no pair to check."""
    return certs["clearance"].value if "clearance" in certs else np.inf


def _lin_fiedler(lmi: LMI, x: np.ndarray) -> float:
    g = lmi.graph
    return cert.graph_value(lmi.name, g, g.weights_at(x))


def _tight(prog: EpochProgram, x: np.ndarray, certs: dict[str, Certificate]) -> tuple[str, ...]:
    """Names of the constraints active at the solution (relative slack below 1e-4)."""
    n, D = prog.n, prog.dim
    dq = x[: D * n].reshape(n, D)
    steps = np.sqrt((dq * dq).sum(axis=1))
    at_limit = np.flatnonzero(steps >= prog.step_radius * (1 - 1e-4) - 1e-9)
    out = [f"speed[{i}]" for i in at_limit.tolist()]
    if prog.turn_radius is not None:
        dth = np.abs(x[D * n:])
        for i in np.flatnonzero((dth >= prog.turn_radius * (1 - 1e-4) - 1e-9) & (prog.turn_radius > 0)):
            out.append(f"turn[{i}]")
    for lmi in prog.lmis:
        lin = certs[lmi.name].linearized
        if lin is None or lmi.variable:
            continue
        if lin - lmi.threshold <= 1e-4 * max(1.0, lmi.threshold):  # pragma: no mutate (<= vs < at exactly the tolerance)
            out.append(lmi.name)
    sep = prog.separation
    if sep is not None and len(sep) and not prog.maximize_margin:
        slack = sep.G @ x - sep.h
        rows = np.flatnonzero(slack <= 1e-4)  # pragma: no mutate (<= vs < at exactly the tolerance)
        out += [f"separation[{sep.labels[k]}]" for k in rows[:20].tolist()]  # pragma: no mutate (20: a cap on the record's length)
    return tuple(out)
