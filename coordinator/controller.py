"""The certified per-epoch controller: linearize, solve, check exactly, shrink or fall back.

``Controller.step`` never raises for a state it can read: infeasibility, an uncertified
step and the fallback are reported in :class:`EpochResult`. It raises
:class:`~sdpteam.errors.InvalidInput` only for input it cannot interpret (wrong sizes, NaN).

The safe fallback is an explicit policy: hold (zero velocity, zero turn rate). It is reported
as certified when the exact certificates hold at the current positions against the obstacles'
and targets' predicted positions, and as uncertified otherwise (status 'uncertified_hold', with
the failing certificate named). A solved step is never returned unless every exact
certificate holds at the new state.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import scipy.sparse as sp

from . import certificates as cert
from .certificates import Certificate, TeamArrays, ValidationReport
from .graphs import wrap_angle
from .model import ControllerParams, Goal, Obstacles, RobotSpec, Targets, TeamState, as_array
from .program import LMI, EpochProgram, ShapeTerm, Solution
from .shape import fixed_orientation_target, shape_operator, validate_shape
from sdpteam.errors import InvalidInput

log = logging.getLogger(__name__)

STATUSES = ("optimal", "reduced_step", "fallback_hold", "uncertified_hold")
_NO_OBSTACLES = Obstacles()  # read-only arrays: safe to share
_NO_TARGETS = Targets()


@dataclass(frozen=True)
class Attempt:
    """One solve of the certified-step ladder."""

    step_scale: float
    margin: float
    solver_status: str
    failed: tuple[str, ...]
    iterations: int | None
    solve_ms: float

    def to_dict(self) -> dict:
        return {"step_scale": self.step_scale, "margin": self.margin,
                "solver_status": self.solver_status, "failed": list(self.failed),
                "iterations": self.iterations, "solve_ms": round(self.solve_ms, 3)}


@dataclass(frozen=True)
class EpochResult:
    """The full record of one epoch.

    status: 'optimal' (first solve certified), 'reduced_step' (certified after shrinking the
    step), 'fallback_hold' (no solved step certified; holding is certified) or
    'uncertified_hold' (nothing certifies, the robots are told to hold; ``failed`` names why).
    positions/headings: the commanded next state; velocities (n, 2) m/s and turn_rates (n,)
    rad/s are the commands that reach it over dt.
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
        }


def _f(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


class Controller:
    """The coordinator's per-epoch SDP controller for a fixed team.

    robots: the team, in the order of the rows of every state array.
    shape: desired shape (n, 2) in the shape frame (any units; only the shape matters, and
    for a fixed orientation alpha = 1 is the shape as written).
    dt: epoch length, seconds. goal: waypoint for the virtual leader, or None.
    formulation: a callable EpochProgram -> Solution (default: the cvxpy reference).
    """

    def __init__(
        self,
        robots: Sequence[RobotSpec],
        shape: np.ndarray | None,
        params: ControllerParams,
        dt: float,
        goal: Goal | None = None,
        formulation: Callable[[EpochProgram], Solution] | None = None,
    ) -> None:
        self.robots = tuple(robots)
        if not self.robots:
            raise InvalidInput("the team needs at least one robot")
        self.team = TeamArrays(self.robots)
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise InvalidInput(f"dt must be a positive number of seconds, got {dt!r}")
        self.dt = float(dt)
        self.params = params
        n = self.team.n
        self.shape = None if shape is None else validate_shape(shape, n)
        # the free-orientation shape term does not change from epoch to epoch
        self._free_shape = (ShapeTerm(free=True, A=sp.csr_matrix(shape_operator(self.shape)))
                            if self.shape is not None and params.orientation == "free" else None)
        self.goal = goal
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
                name = default_formulation(n, params.objective)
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
        obstacles = obstacles if obstacles is not None else _NO_OBSTACLES
        targets = targets if targets is not None else _NO_TARGETS
        if len(targets) and state.headings is None:
            raise InvalidInput("targets need robot headings (state.headings) for directional coverage")
        return obstacles, targets

    def _weights(self) -> np.ndarray:
        n = self.team.n
        w = self.goal.weights if self.goal is not None and self.goal.weights is not None else np.ones(n)
        return w / w.sum()

    def _waypoint(self, waypoint) -> np.ndarray | None:
        if waypoint is not None:
            if self.goal is None:
                raise InvalidInput("a waypoint override needs a controller built with a goal")
            return as_array(waypoint, (2,), "waypoint")
        return None if self.goal is None else self.goal.waypoint

    def orientation_at(self, positions: np.ndarray, waypoint=None) -> float | None:
        """The fixed shape orientation this epoch (rad), or None for a free orientation."""
        o = self.params.orientation
        if o == "free":
            return None
        if o == "toward_goal":
            leader = self._weights() @ positions
            delta = self._waypoint(waypoint) - leader
            if np.linalg.norm(delta) > self.params.orientation_hold_radius or self._theta is None:
                self._theta = float(math.atan2(delta[1], delta[0]))
            return self._theta
        return float(o)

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
                                   gradients=False)
        certs = cert.exact_certificates(graphs, cert.thresholds(self.params, graphs))
        v = cert.check_gain_rules(self.team, self.params, len(targets), self._shape_norm())
        v += cert.configuration_violations(
            self.team, self.params, state.positions, state.headings, obstacles.ids,
            obstacles.positions, obstacles.proximity, targets.ids, targets.positions, graphs, certs,
        )
        return ValidationReport(tuple(v), certs)

    # ------------------------------------------------------------------ one epoch
    def program(self, state: TeamState, obstacles: Obstacles | None = None,
                targets: Targets | None = None, step_scale: float = 1.0,
                margin: float = 0.0, waypoint=None) -> EpochProgram:
        """Linearize at the current state (obstacles/targets at predicted positions) and
        return the epoch's program. margin raises every LMI threshold by margin*threshold."""
        obstacles, targets = self._check(state, obstacles, targets)
        return self._program(state, obstacles, targets, step_scale, margin, waypoint)[0]

    def _program(self, state, obstacles, targets, step_scale, margin, waypoint=None):
        p, team, dt = self.params, self.team, self.dt
        obs_pred = obstacles.predicted(dt)
        tgt_pred = targets.predicted(dt)
        reach = float((team.max_speed * dt * step_scale).max())
        sweep = np.concatenate([team.max_speed * dt * step_scale,
                                np.linalg.norm(obstacles.velocities, axis=1) * dt])
        graphs = cert.build_graphs(team, p, state.positions, state.headings, obs_pred,
                                   obstacles.proximity, tgt_pred, reach, sweep)
        thr = cert.thresholds(p, graphs)
        # retries tighten every LMI: proximity by `margin` of its deficit budget of 1,
        # network and coverage by `margin` of their threshold
        lmis = tuple(
            LMI(k, g, (thr[k] + margin if k == "proximity" else thr[k] * (1.0 + margin)) + 1e-7,
                variable=(k == "coverage" and p.objective == "max_coverage"))
            for k, g in graphs.items()
        )
        theta = self.orientation_at(state.positions, waypoint)
        shape_term = None
        if self.shape is not None and team.n >= 2:
            if theta is None:
                shape_term = self._free_shape
            else:
                shape_term = ShapeTerm(free=False, c=fixed_orientation_target(self.shape, theta),
                                       theta=theta, max_scale=p.max_scale)
        goal = self._waypoint(waypoint)
        if len(targets):
            name = "cor6.2"
        elif goal is not None:
            name = "cor6.1"
        elif len(obstacles):
            name = "thm5.1"
        else:
            name = "thm4.2"
        prog = EpochProgram(
            name=name,
            positions=state.positions,
            headings=state.headings,
            step_radius=team.max_speed * dt * step_scale,
            turn_radius=(np.minimum(team.max_turn * dt, np.pi) * step_scale
                         if state.headings is not None else None),
            shape=shape_term,
            shape_gain=p.shape_gain,
            goal_weights=self._weights() if goal is not None else None,
            goal=goal,
            goal_gain=p.goal_gain,
            objective=p.objective,
            scale_gain=p.scale_gain,
            coverage_objective_gain=p.coverage_objective_gain,
            smoothing_gain=p.smoothing_gain,
            lmis=lmis,
            solver_options=p.solver_options,
        )
        return prog, graphs, thr, obs_pred, tgt_pred, theta

    def _exact(self, start, positions, headings, obstacles, obs_pred, tgt_pred, thr):
        """Exact certificates at the end of the step plus the swept checks over it."""
        graphs = cert.build_graphs(self.team, self.params, positions, headings, obs_pred,
                                   obstacles.proximity, tgt_pred, gradients=False)
        out = cert.exact_certificates(graphs, thr)
        out.update(cert.swept_certificates(self.team, start, positions, obstacles.positions,
                                           obs_pred, obstacles.proximity))
        return out

    def step(self, state: TeamState, obstacles: Obstacles | None = None,
             targets: Targets | None = None, waypoint=None) -> EpochResult:
        """Solve one epoch and return a certified next state (or the declared fallback).

        waypoint (2,) m overrides the goal for this epoch (e.g. a followed target)."""
        t_start = time.perf_counter()
        obstacles, targets = self._check(state, obstacles, targets)
        p, n = self.params, self.team.n
        attempts: list[Attempt] = []
        build_ms = solve_ms = 0.0
        iterations = 0
        last_solver = "not_run"
        chosen = None
        for k, scale in enumerate(p.step_scales):
            margin = p.retry_margin * k
            t0 = time.perf_counter()
            prog, graphs, thr, obs_pred, tgt_pred, theta = self._program(
                state, obstacles, targets, scale, margin, waypoint)
            lin_ms = (time.perf_counter() - t0) * 1e3
            sol = self.formulation(prog)
            build_ms += lin_ms + sol.build_ms
            solve_ms += sol.solve_ms
            iterations += sol.iterations or 0
            last_solver = sol.status
            if sol.x is None:
                attempts.append(Attempt(scale, margin, sol.status, (), sol.iterations, sol.solve_ms))
                if sol.status == "infeasible":
                    break  # a smaller step only shrinks the feasible set
                continue
            x = sol.x
            pos_next = state.positions + x[: 2 * n].reshape(n, 2)
            th_next = wrap_angle(state.headings + x[2 * n:]) if state.headings is not None else None
            certs = self._exact(state.positions, pos_next, th_next, obstacles, obs_pred,
                                tgt_pred, thr)
            lin = {lmi.name: sol.linearized[lmi.name] if lmi.name in sol.linearized
                   else _lin_fiedler(lmi, x) for lmi in prog.lmis}
            certs = {k2: Certificate(k2, c.value, c.threshold, lin.get(k2)) for k2, c in certs.items()}
            failed = tuple(k2 for k2, c in certs.items() if not c.passed)
            attempts.append(Attempt(scale, margin, sol.status, failed, sol.iterations, sol.solve_ms))
            if not failed:
                chosen = (prog, sol, pos_next, th_next, certs, theta)
                break
        if chosen is not None:
            prog, sol, pos_next, th_next, certs, theta = chosen
            status = "optimal" if len(attempts) == 1 else "reduced_step"
            tight = _tight(prog, sol.x, certs)
            terms = dict(sol.terms)
            if sol.alpha is not None:
                terms["scale"] = sol.alpha
            if sol.coverage_t is not None:
                terms["coverage_t"] = sol.coverage_t
            return self._result(status, True, prog.name, state, pos_next, th_next, certs, terms,
                                tight, (), attempts, last_solver, iterations, build_ms,
                                solve_ms, t_start, sol.alpha, theta, "")
        # fallback: hold
        _, graphs, thr, obs_pred, tgt_pred, theta = self._program(
            state, obstacles, targets, 1.0, 0.0, waypoint)
        certs = self._exact(state.positions, state.positions, state.headings, obstacles,
                            obs_pred, tgt_pred, thr)
        failed = tuple(k2 for k2, c in certs.items() if not c.passed)
        reason = ", ".join(f"{a.solver_status}{'/' + '+'.join(a.failed) if a.failed else ''}"
                           for a in attempts)
        if not failed:
            status, msg = "fallback_hold", f"no solved step certified ({reason}); holding is certified"
        else:
            status = "uncertified_hold"
            msg = (f"no solved step certified ({reason}); holding fails "
                   + ", ".join(f"{k2} (lambda2={certs[k2].value:.4g} < {certs[k2].threshold:.4g})"
                               for k2 in failed))
            log.warning(msg)
        return self._result(status, not failed, self._name_only(obstacles, targets), state,
                            state.positions, state.headings, certs, {}, (), failed, attempts,
                            last_solver, iterations, build_ms, solve_ms, t_start, None, theta, msg)

    def _name_only(self, obstacles, targets) -> str:
        if len(targets):
            return "cor6.2"
        if self.goal is not None:
            return "cor6.1"
        return "thm5.1" if len(obstacles) else "thm4.2"

    def _result(self, status, certified, name, state, pos_next, th_next, certs, terms, tight,
                failed, attempts, solver_status, iterations, build_ms, solve_ms, t_start,
                alpha, theta, msg) -> EpochResult:
        vel = (pos_next - state.positions) / self.dt
        turn = (wrap_angle(th_next - state.headings) / self.dt) if th_next is not None else None
        for a in (pos_next, vel) + ((th_next, turn) if th_next is not None else ()):
            a.setflags(write=False)
        return EpochResult(
            status=status, certified=certified, program=name, positions=pos_next,
            headings=th_next, velocities=vel, turn_rates=turn, certificates=certs,
            terms=terms, tight=tight, failed=failed, attempts=tuple(attempts),
            solver_status=solver_status, iterations=iterations, build_ms=build_ms,
            solve_ms=solve_ms, epoch_ms=(time.perf_counter() - t_start) * 1e3,
            alpha=alpha, orientation=theta, message=msg,
        )


def _lin_fiedler(lmi: LMI, x: np.ndarray) -> float:
    g = lmi.graph
    return cert.graph_value(lmi.name, g, g.weights_at(x))


def _tight(prog: EpochProgram, x: np.ndarray, certs: dict[str, Certificate]) -> tuple[str, ...]:
    """Names of the constraints active at the solution (relative slack below 1e-4)."""
    out = []
    n = prog.n
    dq = x[: 2 * n].reshape(n, 2)
    steps = np.sqrt((dq * dq).sum(axis=1))
    at_limit = np.flatnonzero(steps >= prog.step_radius * (1 - 1e-4) - 1e-9)
    out += [f"speed[{i}]" for i in at_limit.tolist()]
    if prog.turn_radius is not None:
        dth = np.abs(x[2 * n:])
        for i in np.flatnonzero((dth >= prog.turn_radius * (1 - 1e-4) - 1e-9) & (prog.turn_radius > 0)):
            out.append(f"turn[{i}]")
    for lmi in prog.lmis:
        lin = certs[lmi.name].linearized
        if lin is not None and not lmi.variable and lin - lmi.threshold <= 1e-4 * max(1.0, lmi.threshold):
            out.append(lmi.name)
    return tuple(out)
