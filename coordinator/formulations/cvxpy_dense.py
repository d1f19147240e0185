"""The reference formulation: the paper's programs in cvxpy with dense projected LMIs.

For each LMI, with J an orthonormal basis of the complement of the ones vector,
J^T L(k+1) J - threshold I is PSD, where L(k+1) = L(k) + sum_e (grad_e . x) u_e u_e^T is the
first-order Laplacian (u_e = e_i - e_j). Solved with Clarabel through cvxpy.
"""

from __future__ import annotations

import logging
import time

import cvxpy as cp
import numpy as np

from ..program import MARGIN_CAP, DecisionVariables, EpochProgram, Solution
from .clarabel_direct import DEFAULTS as CLARABEL_DEFAULTS  # the same settings as the direct formulation
from .projection import projected_affine

log = logging.getLogger(__name__)

# cvxpy status -> ours (one table, as cvxpy's STATUS_MAP)
STATUS_MAP = {
    cp.OPTIMAL: "optimal",
    cp.OPTIMAL_INACCURATE: "inaccurate",
    cp.INFEASIBLE: "infeasible",
    cp.INFEASIBLE_INACCURATE: "infeasible",
    cp.UNBOUNDED: "unbounded",
    cp.UNBOUNDED_INACCURATE: "unbounded",
}


class CvxpyDense:
    """The paper's form, rebuilt each epoch (the coefficients multiply the variables, so
    cvxpy's DPP would not help: DESIGN.md section 1.7)."""

    name = "cvxpy_dense"

    def __init__(self, solver: str = "CLARABEL", **solver_options) -> None:
        self.solver = solver
        self.solver_options = solver_options

    def __call__(self, prog: EpochProgram) -> Solution:
        t0 = time.perf_counter()
        n, nvar, D = prog.n, prog.nvar, prog.dim
        x = cp.Variable(nvar, name="x")
        q_next = prog.positions.reshape(-1) + x[: D * n]
        cons = []
        steps = cp.reshape(x[: D * n], (n, D), order="C")
        if prog.step_centre is not None:  # a re-linearization: the step is centre + dq
            steps = steps + prog.step_centre
        step_norms = cp.norm(steps, 2, axis=1)
        cons.append(step_norms <= prog.step_radius)
        th_next = None
        if prog.headings is not None:
            dth = x[D * n:]
            turn = dth if prog.turn_centre is None else dth + prog.turn_centre
            cons.append(cp.abs(turn) <= prog.turn_radius)
            th_next = prog.headings + dth
        terms = {}
        obj = 0
        margin = None
        sep = prog.separation
        if prog.maximize_margin:
            margin = cp.Variable(name="s")
            cons.append(margin <= MARGIN_CAP)
            obj = obj - margin
        if sep is not None and len(sep):
            lhs = sep.G @ x
            if margin is not None:
                mask = np.zeros(len(sep))
                mask[sep.margin_rows(prog.margin_obstacles_only)] = 1.0
                lhs = lhs - margin * mask
            cons.append(lhs >= sep.h)
        slack = {}
        for name, rows, gain in prog.soft_rows():
            slack[name] = cp.Variable(len(rows), nonneg=True, name=name)
            cons.append(rows.G @ x + slack[name] >= rows.h)
            obj = obj + gain * cp.sum(slack[name])
            terms[name] = cp.sum(slack[name])
        if prog.smoothing_gain > 0:
            z_step = cp.Variable(name="z_step")
            cons.append(cp.sum(step_norms) <= z_step)
            obj = obj + prog.smoothing_gain * z_step
            terms["step"] = z_step
        alpha = None
        if prog.shape is not None and prog.shape_gain > 0:
            z_s = cp.Variable(name="z_s")
            if prog.shape.free:
                if prog.shape.A.shape[0]:
                    cons.append(cp.norm(prog.shape.A @ q_next) <= z_s)
                else:
                    cons.append(z_s >= 0)
            else:
                alpha = cp.Variable(name="alpha", nonneg=True)
                Q = cp.reshape(q_next, (n, D), order="C")
                centred = Q - np.ones((n, 1)) @ (cp.sum(Q, axis=0, keepdims=True) / n)
                cons.append(cp.norm(cp.vec(centred, order="C") - alpha * prog.shape.c) <= z_s)
                if np.isfinite(prog.shape.max_scale):
                    cons.append(alpha <= prog.shape.max_scale)
                if prog.shape.min_scale > 0:
                    cons.append(alpha >= prog.shape.min_scale)
            obj = obj + prog.shape_gain * z_s
            terms["shape"] = z_s
        if prog.goal is not None and prog.goal_gain > 0:
            z_g = cp.Variable(name="z_g")
            leader = cp.reshape(q_next, (n, D), order="C").T @ prog.goal_weights
            cons.append(cp.norm(leader - prog.goal) <= z_g)
            obj = obj + prog.goal_gain * z_g
            terms["goal"] = z_g
        t_cov = None
        for lmi in prog.lmis:
            c0, A, K = projected_affine(lmi, nvar)
            M = cp.reshape(c0 + A @ x, (K, K), order="F")
            if lmi.variable:
                t_cov = cp.Variable(name="t_coverage")
                cons += [M - t_cov * np.eye(K) >> 0, t_cov >= lmi.threshold]
            else:
                cons.append(M - lmi.threshold * np.eye(K) >> 0)
        gamma = 0
        if prog.objective == "max_scale":
            if alpha is None:
                alpha = cp.Variable(name="alpha", nonneg=True)  # unreachable via Controller
            gamma = -prog.scale_gain * alpha
        elif prog.objective == "max_coverage":
            if t_cov is not None:
                gamma = -prog.coverage_objective_gain * t_cov
        elif callable(prog.objective):
            dv = DecisionVariables(
                positions=cp.reshape(q_next, (n, D), order="C"), headings=th_next,
                alpha=alpha, coverage=t_cov, step=x,
            )
            gamma = prog.objective(dv)
        if not isinstance(gamma, (int, float)):
            terms["gamma"] = gamma
        problem = cp.Problem(cp.Minimize(obj + gamma), cons)
        build_ms = (time.perf_counter() - t0) * 1e3
        opts = dict(CLARABEL_DEFAULTS) if self.solver == "CLARABEL" else {}
        opts.update(self.solver_options)
        opts.update(prog.solver_options)
        try:
            problem.solve(solver=self.solver, **opts)
        except cp.error.SolverError as exc:
            log.warning("solver error: %s", exc)
            return Solution("error", None, build_ms=build_ms, message=str(exc),
                            solve_ms=(time.perf_counter() - t0) * 1e3 - build_ms)
        total_ms = (time.perf_counter() - t0) * 1e3
        stats = problem.solver_stats
        solver_ms = (stats.solve_time or 0.0) * 1e3
        build_ms = total_ms - solver_ms
        status = STATUS_MAP.get(problem.status, "error")
        if status == "inaccurate":
            log.warning("solver returned %s", problem.status)
        ok = status in ("optimal", "inaccurate") and x.value is not None
        return Solution(
            status=status,
            x=np.array(x.value) if ok else None,
            alpha=float(alpha.value) if ok and alpha is not None else None,
            coverage_t=float(t_cov.value) if ok and t_cov is not None else None,
            terms={k: float(v.value) for k, v in terms.items()} if ok else {},
            iterations=getattr(stats, "num_iters", None),
            build_ms=build_ms,
            solve_ms=solver_ms,
            message=str(problem.status),
            margin=float(margin.value) if ok and margin is not None else None,
            standoff_violation=float(slack["standoff"].value.sum()) if ok and "standoff" in slack else None,
        )
