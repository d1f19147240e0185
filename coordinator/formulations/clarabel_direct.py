"""Formulations that build Clarabel's conic data directly (no cvxpy compile).

Clarabel solves  min c^T z  s.t.  A z + s = b, s in K.  The decision vector is
z = (x, extra scalars), x = (dq_1, ..., dq_n, [dtheta]) as in the EpochProgram.

- ``ClarabelDense``: the paper's form, every LMI as one dense J-projected PSD cone, exactly as
  the cvxpy reference but without cvxpy's compile.
- ``ClarabelSparse``: the same program, written for large teams (DESIGN.md section 1.5):
  * proximity in deficit form, (N - threshold) I - D(x) PSD, with deficits that cannot
    matter this step dropped and charged as a Gershgorin margin (2 x the largest row sum
    of their worst case over the step), and D split into the connected components of the
    remaining pairs: single pairs become linear constraints, larger components lazy
    eigenvalue cuts; a large component (``inner_nodes``) whose cuts do not converge becomes
    a restriction: its light pairs left out and charged to its cap, the blocks left as exact
    cones when small and scaled diagonally dominant (one small second-order cone per pair)
    when not, accepted when its cost is proven within ``inner_gap`` of the optimum, else its
    exact PSD cone;
  * network and coverage LMIs as one small PSD cone when the graph is small, otherwise
    lazy eigenvalue cuts v^T L(x) v >= threshold from the eigenvectors of the violated
    eigenvalues at the current solution (an outer approximation, refined until the
    linearized LMI holds; cuts are carried over to the next epoch). A network LMI too
    large for its cone whose cuts do not converge is solved in-out: from a point of the
    program at which it holds, each relaxed point is pulled back along the segment to where
    the LMI stops holding, which is a point of the program; it is returned when its cost is
    proven within ``inner_gap`` of the relaxation's, and the cuts taken there (supporting
    hyperplanes) converge where cuts at the relaxed points zigzag;
  * sparse rows throughout (the fixed-orientation shape term uses a centroid variable
    instead of a dense centring matrix).
Whatever the formulation, the controller's exact check certifies the step.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from functools import lru_cache
from types import SimpleNamespace

import clarabel
import numpy as np
import scipy.linalg
import scipy.sparse as sp

from ..graphs import (LinearGraph, droppable_edges, edge_components, fiedler, fiedler_lower_bound, gershgorin, laplacian,
                      light_edges, sparse_laplacian)
from ..certificates import TRUNCATION
from ..program import MARGIN_CAP, EpochProgram, LMI, Solution
from ..separation import triplets
from .projection import projected_affine, projection_basis

log = logging.getLogger(__name__)

_S = clarabel.SolverStatus
STATUS_MAP = {
    _S.Solved: "optimal",
    _S.AlmostSolved: "inaccurate",
    _S.PrimalInfeasible: "infeasible",
    _S.AlmostPrimalInfeasible: "infeasible",
    _S.DualInfeasible: "unbounded",
    _S.AlmostDualInfeasible: "unbounded",
    _S.CallbackTerminated: "deadline",  # stopped at the decision's deadline (real time)
}
SQRT2 = math.sqrt(2.0)
# a Laplacian cut LMI past this many nodes is first proven slack by a sparse factorization
# (graphs.fiedler_lower_bound, in ClarabelSparse._violations); its lambda_2 is then reported
# as the level proven, CLEAR (relative, at least absolute) above its threshold: twice what
# _tight counts as active
PROVEN_NODES = 500
CLEAR = 2e-4
# the largest Laplacian LMI (nodes - 1) solved in-out when its cuts do not converge (its
# line searches are dense eigenvalue problems)
INOUT_NODES = 400
INTERIOR_TRIES = 3  # searches for an interior point per solve, at most
# a cut is dropped (ClarabelSparse._prune) where its slack at the round's point is above
# PRUNE_SLACK x max(1, |level|): far from binding (an interior-point solution's binding rows
# have slacks near its tolerance, 1e-8), so its dual is near zero there (1e-5 to 1e-7 were
# measured alike on 64-robot chaser programs; 1e-3 dropped too few)
PRUNE_SLACK = 1e-5
PRUNE_AFTER = 2  # ... in that many rounds in a row (one: the cuts carried over from the last
# epoch that do not bind at once are dropped, and re-added rounds later)
DEEP_CUT = 1.0  # how far past the level deep cuts ask (x the relaxed point's violation)


def svec_index(K: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, scale) of Clarabel's PSD triangle: upper triangle, column-major,
    off-diagonals scaled by sqrt(2)."""
    cols, rows = [], []
    for j in range(K):
        for i in range(j + 1):
            rows.append(i)
            cols.append(j)
    r, c = np.array(rows), np.array(cols)
    return r, c, np.where(r == c, 1.0, SQRT2)


class Builder:
    """Accumulates cones as (A rows, b) blocks in COO form."""

    def __init__(self, nvar: int) -> None:
        self.nvar = nvar  # x variables; extras are appended with add_var
        self.names: dict[str, int] = {}
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []
        self.b: list[np.ndarray] = []
        self.cones: list = []
        self.m = 0
        self.n_total = nvar
        self.c: dict[int, float] = {}

    def add_var(self, name: str, size: int = 1) -> int:
        self.names[name] = self.n_total
        self.n_total += size
        return self.names[name]

    def cost(self, col: int, value: float) -> None:
        self.c[col] = self.c.get(col, 0.0) + value

    def block(self, cone, A: sp.spmatrix | tuple, b: np.ndarray) -> int:
        """Append rows s = b - A z in ``cone``; A as a sparse matrix (k, *) or (r, c, v).
        Returns the block's index (for drop_rows)."""
        if isinstance(A, tuple):
            r, c, v = A
        else:
            A = sp.coo_matrix(A)
            r, c, v = A.row, A.col, A.data
        self.rows.append(np.asarray(r) + self.m)
        self.cols.append(np.asarray(c))
        self.vals.append(np.asarray(v, float))
        self.b.append(np.asarray(b, float))
        self.m += len(b)
        self.cones.append(cone)
        return len(self.b) - 1

    def start(self, index: int) -> int:
        """The first row of block ``index``."""
        return sum(len(b) for b in self.b[:index])

    def drop_rows(self, index: int, keep: np.ndarray) -> None:
        """Remove the rows of block ``index`` (one NonnegativeConeT) where ``keep`` is False;
        the rows after it move up. A block left with no rows stays, with no cone."""
        keep = np.asarray(keep, bool)
        gone = int((~keep).sum())
        if not gone:
            return
        first = self.start(index)
        new_row = np.cumsum(keep) - 1  # the row's position among those kept
        local = self.rows[index] - first
        on = keep[local]
        self.rows[index] = first + new_row[local[on]]
        self.cols[index] = self.cols[index][on]
        self.vals[index] = self.vals[index][on]
        self.b[index] = self.b[index][keep]
        self.cones[index] = clarabel.NonnegativeConeT(len(self.b[index])) if keep.any() else []
        for k in range(index + 1, len(self.rows)):
            self.rows[k] = self.rows[k] - gone
        self.m -= gone

    def matrices(self):
        # CSC assembled directly (sum of duplicates, sorted indices): scipy's COO path costs
        # more than the solve itself for small teams. The sort depends on the entries'
        # positions only, which repeat from epoch to epoch: it is kept (_pattern).
        v = np.concatenate(self.vals) if self.vals else np.zeros(0)
        r = np.concatenate(self.rows).astype(np.int64) if self.rows else np.zeros(0, np.int64)
        c = np.concatenate(self.cols).astype(np.int64) if self.cols else np.zeros(0, np.int64)
        order, starts, rows, indptr = _pattern(self.m, self.n_total, r, c)
        v = v[order]
        if starts is not None:
            v = np.add.reduceat(v, starts)
        A = sp.csc_matrix((v, rows, indptr), shape=(self.m, self.n_total))
        q = np.zeros(self.n_total)
        for k, val in self.c.items():
            q[k] = val
        return _zero_P(self.n_total), q, A, np.concatenate(self.b) if self.b else np.zeros(0)


_PATTERNS: dict = {}  # (m, columns, row and column bytes) -> _pattern's result, newest last
_PATTERNS_KEPT = 16
_PATTERN_ENTRIES = 20_000  # larger programs change pattern every epoch: theirs are not kept


def _pattern(m: int, n_total: int, r: np.ndarray, c: np.ndarray):
    """How COO entries at rows r, columns c (int64) become CSC: (the order that sorts them by
    column then row, where runs of a repeated position start (None: no repeats), the row of
    each stored entry, the column pointers), the index arrays read-only (shared by every
    matrix with this pattern)."""
    keep = len(r) <= _PATTERN_ENTRIES
    key = (m, n_total, r.tobytes(), c.tobytes()) if keep else None
    got = _PATTERNS.pop(key, None) if keep else None
    if got is None:
        pos = c * max(m, 1) + r
        order = np.argsort(pos, kind="stable")
        pos = pos[order]
        first = np.ones(len(pos), bool)
        first[1:] = pos[1:] != pos[:-1]
        starts = None if first.all() else np.flatnonzero(first)
        pos = pos[first]
        cols, rows = np.divmod(pos, max(m, 1))
        indptr = np.zeros(n_total + 1, np.int64)
        np.cumsum(np.bincount(cols, minlength=n_total), out=indptr[1:])
        index = np.int32 if max(m, len(pos)) < 2**31 - 1 else np.int64
        got = (order, starts, rows.astype(index), indptr.astype(index))
        for a in got:
            if a is not None:
                a.setflags(write=False)
    if not keep:
        return got
    _PATTERNS[key] = got
    while len(_PATTERNS) > _PATTERNS_KEPT:
        _PATTERNS.pop(next(iter(_PATTERNS)))
    return got


@lru_cache(maxsize=64)
def _zero_P(n: int) -> sp.csc_matrix:
    """The (empty) quadratic cost of every program here: all objectives are linear."""
    P = sp.csc_matrix((np.zeros(0), np.zeros(0, np.int32), np.zeros(n + 1, np.int32)), shape=(n, n))
    for a in (P.data, P.indices, P.indptr):
        a.setflags(write=False)  # shared by every program of this size
    return P


@lru_cache(maxsize=64)
def _speed_rows(n: int, dim: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The speed limits' entries (rows, columns, values) without smoothing: one SOC(dim + 1)
    per robot, (r_i, c_i + dq_i), rows (dim + 1) i .. (dim + 1) i + dim (read-only, shared)."""
    idx, w = np.arange(n), dim + 1
    out = (np.concatenate([w * idx + 1 + a for a in range(dim)]),
           np.concatenate([dim * idx + a for a in range(dim)]), -np.ones(dim * n))
    for a in out:
        a.setflags(write=False)
    return out


@lru_cache(maxsize=64)
def _goal_rows(n: int, dim: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """The goal cone's rows and the columns after its variable's (read-only, shared)."""
    idx = np.arange(n)
    out = (np.concatenate([[0]] + [np.full(n, 1 + a) for a in range(dim)]),
           np.concatenate([dim * idx + a for a in range(dim)]))
    for a in out:
        a.setflags(write=False)
    return out


def _base(prog: EpochProgram, B: Builder) -> dict:
    """Everything but the LMIs: speed and turn limits, shape, goal, scale, smoothing."""
    n, D = prog.n, prog.dim
    q0 = prog.positions.reshape(-1)
    idx = np.arange(n)
    smoothing = prog.smoothing_gain > 0
    # the step is centre + dq (centre 0 unless the program is a re-linearization)
    centre = np.zeros((n, D)) if prog.step_centre is None else prog.step_centre
    if smoothing:
        u = B.add_var("u", n)
        # ||c_i + dq_i|| <= u_i  (SOC (u_i, c_i + dq_i)),  u_i <= r_i
        r = np.repeat((D + 1) * idx, D + 1) + np.tile(np.arange(D + 1), n)
        c = np.column_stack([u + idx] + [D * idx + a for a in range(D)]).ravel()
        v = -np.ones((D + 1) * n)
        b = np.column_stack([np.zeros(n), centre]).ravel()
        B.block(None, (r, c, v), b)
        B.cones[-1] = [clarabel.SecondOrderConeT(D + 1)] * n
        B.block(clarabel.NonnegativeConeT(n), (idx, u + idx, np.ones(n)), prog.step_radius)
        for i in range(n):
            B.cost(u + i, prog.smoothing_gain)
    else:
        r, c, v = _speed_rows(n, D)
        # (t_i, c_i + dq_i) per robot: b = (r_i, c_i) interleaved
        b = np.column_stack([prog.step_radius, centre]).ravel()
        B.block(None, (r, c, v), b)
        B.cones[-1] = [clarabel.SecondOrderConeT(D + 1)] * n
    if prog.headings is not None:
        th = D * n + idx
        tc = np.zeros(n) if prog.turn_centre is None else prog.turn_centre
        B.block(clarabel.NonnegativeConeT(2 * n),
                (np.arange(2 * n), np.concatenate([th, th]), np.concatenate([np.ones(n), -np.ones(n)])),
                np.concatenate([prog.turn_radius - tc, prog.turn_radius + tc]))
    out = {}
    sep = prog.separation
    if prog.maximize_margin:
        sv = B.add_var("s")
        out["s"] = sv
        B.cost(sv, -1.0)
        B.block(clarabel.NonnegativeConeT(1), ([0], [sv], [1.0]), [MARGIN_CAP])
    if sep is not None and len(sep):
        # G x (- s) >= h:  slack = G x - s - h = b - A z  with A = [-G, +1], b = -h
        gr, gc, gv = triplets(sep.G)
        r, c, v = [gr], [gc], [-gv]
        if prog.maximize_margin:
            rows_s = sep.margin_rows(prog.margin_obstacles_only)
            r.append(rows_s)
            c.append(np.full(len(rows_s), out["s"]))
            v.append(np.ones(len(rows_s)))
        B.block(clarabel.NonnegativeConeT(len(sep)),
                (np.concatenate(r), np.concatenate(c), np.concatenate(v)), -sep.h)
    for name, soft, gain in prog.soft_rows():
        # G x + sigma >= h, sigma >= 0: slack = G x + sigma - h = b - A z
        k = len(soft)
        sig = B.add_var(f"soft_{name}", k)
        out[f"soft_{name}"] = (sig, k)
        gr, gc, gv = triplets(soft.G)
        idx_k = np.arange(k)
        B.block(clarabel.NonnegativeConeT(k),
                (np.concatenate([gr, idx_k]), np.concatenate([gc, sig + idx_k]),
                 np.concatenate([-gv, -np.ones(k)])), -soft.h)
        B.block(clarabel.NonnegativeConeT(k), (idx_k, sig + idx_k, -np.ones(k)), np.zeros(k))
        for j in range(k):
            B.cost(sig + j, gain)
    if prog.shape is not None and prog.shape_gain > 0:
        zs = B.add_var("z_s")
        B.cost(zs, prog.shape_gain)
        if prog.shape.free:
            k = prog.shape.A.shape[0]
            if k:
                ar, ac, av = prog.shape.triplets
                rows = np.concatenate([[0], ar + 1])
                cols = np.concatenate([[zs], ac])
                vals = np.concatenate([[-1.0], -av])
                B.block(clarabel.SecondOrderConeT(k + 1), (rows, cols, vals),
                        np.concatenate([[0.0], prog.shape.disparity(q0)]))
            else:
                B.block(clarabel.NonnegativeConeT(1), ([0], [zs], [-1.0]), [0.0])
        else:
            # centroid m = mean(q0 + dq) as a variable; disparity q0_i + dq_i - m - alpha c_i
            mvar = B.add_var("m", D)
            al = B.add_var("alpha")
            out["alpha"] = al
            rows_z = np.concatenate([np.full(n, a) for a in range(D)] + [np.arange(D)])
            cols_z = np.concatenate([D * idx + a for a in range(D)] + [mvar + np.arange(D)])
            vals_z = np.concatenate([np.full(D * n, 1.0 / n), -np.ones(D)])
            mean0 = prog.positions.mean(axis=0)
            B.block(clarabel.ZeroConeT(D), (rows_z, cols_z, vals_z), -mean0)
            c = prog.shape.c
            k = D * n
            rows = np.concatenate([[0], 1 + np.arange(k), 1 + np.arange(k), 1 + np.arange(k)])
            cols = np.concatenate([[zs], np.arange(k), mvar + np.tile(np.arange(D), n), np.full(k, al)])
            vals = np.concatenate([[-1.0], -np.ones(k), np.ones(k), c])
            B.block(clarabel.SecondOrderConeT(k + 1), (rows, cols, vals), np.concatenate([[0.0], q0]))
            hi, lo = prog.shape.max_scale, prog.shape.min_scale
            if np.isfinite(hi):
                B.block(clarabel.NonnegativeConeT(2), ([0, 1], [al, al], [-1.0, 1.0]), [-lo, hi])
            else:
                B.block(clarabel.NonnegativeConeT(1), ([0], [al], [-1.0]), [-lo])
        out["shape"] = zs
    if prog.goal is not None and prog.goal_gain > 0:
        zg = B.add_var("z_g")
        B.cost(zg, prog.goal_gain)
        w = prog.goal_weights
        rows, cols = _goal_rows(n, D)
        B.block(clarabel.SecondOrderConeT(D + 1), (rows, np.concatenate([[zg], cols]),
                                                    np.concatenate([[-1.0]] + [-w] * D)),
                np.concatenate([[0.0], w @ prog.positions - prog.goal]))
        out["goal"] = zg
    if prog.objective == "max_scale" and "alpha" in out:
        B.cost(out["alpha"], -prog.scale_gain)
    return out


def _dense_lmi(B: Builder, lmi: LMI, tvar: int | None) -> None:
    """J^T L(x) J - threshold I in one PSD cone (for proximity: N I - J^T D(x) J)."""
    c0, Avec, K = projected_affine(lmi, B.nvar)
    r, c, s = svec_index(K)
    flat = c * K + r  # column-major position of (r, c)
    b = (c0[flat] - np.where(r == c, lmi.threshold if tvar is None else 0.0, 0.0)) * s
    Asv = -(Avec[flat] * s[:, None])
    A = sp.coo_matrix(Asv)
    rows, cols, vals = [A.row], [A.col], [A.data]
    if tvar is not None:
        diag = np.flatnonzero(r == c)
        rows.append(diag)
        cols.append(np.full(len(diag), tvar))
        vals.append(np.ones(len(diag)))
    B.block(clarabel.PSDTriangleConeT(K), (np.concatenate(rows), np.concatenate(cols),
                                          np.concatenate(vals)), b)


# Clarabel's chordal decomposition of PSD cones (on by default) never returns from the
# setup of some of our programs (Clarabel 0.11.1: a 439 x 79 program with one 23 x 23 PSD
# cone, tests/data/clarabel_chordal_hang.npz; memory grows past 6 GB). Our PSD cones are
# small and dense, so it has nothing to gain there: it is off unless asked for.
DEFAULTS = {"chordal_decomposition_enable": False}


def _settings(options: dict) -> clarabel.DefaultSettings:
    s = clarabel.DefaultSettings()
    s.verbose = False
    for k, v in DEFAULTS.items():
        setattr(s, k, v)
    for k, v in options.items():
        setattr(s, k, v)
    return s


def _cones(B: Builder) -> list:
    cones = []
    for c in B.cones:
        cones.extend(c if isinstance(c, list) else [c])
    return cones


def _solve(B: Builder, options: dict, cache: "SolverCache | None" = None,
           deadline: float | None = None):
    """Solve the builder's program; past ``deadline`` (a time.perf_counter() value) the
    interior-point iterations stop (status CallbackTerminated, no point)."""
    P, q, A, b = B.matrices()
    if cache is not None:
        return cache.solve(P, q, A, b, _cones(B), options, deadline)
    return _run_solver(clarabel.DefaultSolver(P, q, A, b, _cones(B), _settings(options)), deadline)


def _run_solver(solver, deadline: float | None):
    """solver.solve(), stopped by Clarabel's termination callback (checked every iteration)
    once time.perf_counter() passes ``deadline``. The callback is not a setting, so a kept
    solver is re-used whatever the deadline."""
    if deadline is None:
        return solver.solve()
    solver.set_termination_callback(lambda info: time.perf_counter() > deadline)
    try:
        return solver.solve()
    finally:
        solver.unset_termination_callback()


class SolverCache:
    """Clarabel solvers kept for re-use across epochs.

    A program whose sparsity pattern, cones and settings match a kept solver's is handed to
    it by Clarabel's data update (new values of q, A and b) instead of a new solver, which
    skips the setup (symbolic factorization of the KKT system). Clarabel starts every solve
    from its own initial point, but the update keeps the equilibration (scaling) computed at
    setup, for an earlier epoch's data: the result agrees with a fresh solve to the solver's
    tolerance, not bit for bit. Any status but Solved is therefore confirmed by a fresh
    setup before it is returned, so a stale scaling can never turn an epoch infeasible.
    Data updates need the presolver off; our programs have no infinite bounds for it to
    remove. If the user's options turn it back on (and it acts), every solve is fresh.
    Programs with a quadratic cost are refused: the key and the update leave P out.
    """

    def __init__(self, size: int = 4) -> None:
        self.size = size
        self._kept: dict[bytes, object] = {}  # structure key -> solver, oldest first
        self.updates = 0
        self.setups = 0
        self.refreshed = 0  # non-Solved updates confirmed by a fresh setup

    def solve(self, P, q, A, b, cones, options: dict, deadline: float | None = None):
        if P.nnz:
            raise ValueError("SolverCache: programs with a quadratic cost are not supported "
                             "(the update would keep the first P)")
        key = b"|".join([repr((A.shape, sorted(options.items()), [repr(c) for c in cones])).encode(),
                         A.indptr.tobytes(), A.indices.tobytes()])
        solver = self._kept.pop(key, None)
        if solver is not None:
            solver.update(q=q, A=A.data, b=b)
            self.updates += 1
            sol = _run_solver(solver, deadline)
            if sol.status in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.CallbackTerminated):
                self._keep(key, solver)  # (stopped at the deadline: nothing to confirm)
                return sol
            # anything else is confirmed by a fresh setup: the kept solver's equilibration
            # was computed for an earlier epoch's data
            self.refreshed += 1
        solver = clarabel.DefaultSolver(P, q, A, b, cones,
                                        _settings({"presolve_enable": False, **options}))
        self.setups += 1
        if not solver.is_data_update_allowed():
            return _run_solver(solver, deadline)
        self._keep(key, solver)
        return _run_solver(solver, deadline)

    def _keep(self, key: bytes, solver) -> None:
        self._kept[key] = solver  # most recent last
        while len(self._kept) > self.size:
            self._kept.pop(next(iter(self._kept)))


def _solution(prog, B, sol, extras, build_ms, solve_ms, iterations, message="",
              linearized=None) -> Solution:
    status = STATUS_MAP.get(sol.status, "error")
    ok = status in ("optimal", "inaccurate")
    z = np.array(sol.x) if ok else None
    if status == "deadline":
        # stopped at the decision's deadline: the interior-point method's last iterate, a
        # point that satisfies nothing in particular; only the exact check can certify it
        last = np.asarray(sol.x, float)[: prog.nvar]
        return Solution(status=status, x=last if len(last) == prog.nvar and np.isfinite(last).all() else None,
                        iterations=iterations, build_ms=build_ms, solve_ms=solve_ms,
                        message=message or str(sol.status))
    terms = {}
    if ok:
        for name in ("shape", "goal"):
            if name in extras:
                terms[name] = float(z[extras[name]])
        if "u" in B.names:
            terms["step"] = float(z[B.names["u"]: B.names["u"] + prog.n].sum())
        if prog.objective == "max_scale" and "alpha" in extras:
            terms["gamma"] = -prog.scale_gain * float(z[extras["alpha"]])
        if prog.objective == "max_coverage" and "t" in B.names:
            terms["gamma"] = -prog.coverage_objective_gain * float(z[B.names["t"]])
        for name, _, _ in prog.soft_rows():
            start, k = extras[f"soft_{name}"]
            terms[name] = float(z[start: start + k].sum())
    return Solution(
        status=status, x=z[: prog.nvar] if ok else None,
        alpha=float(z[extras["alpha"]]) if ok and "alpha" in extras else None,
        coverage_t=float(z[B.names["t"]]) if ok and "t" in B.names else None,
        terms=terms, iterations=iterations, build_ms=build_ms, solve_ms=solve_ms,
        message=message or str(sol.status), linearized=(linearized or {}) if ok else {},
        margin=float(z[extras["s"]]) if ok and "s" in extras else None,
        standoff_violation=terms.get("standoff") if ok and "soft_standoff" in extras else None,
    )


def _redundant_laplacian(lmi: LMI, prog: EpochProgram) -> float | None:
    """A lower bound on lambda_2(L(x)) for every step within the speed limits (Weyl:
    lambda_2(L0 + dL) >= lambda_2(L0) - ||dL||, ||dL|| <= Gershgorin of the worst weight
    changes) when it meets the threshold, so that the LMI can be left out without changing
    the optimum; else None."""
    if lmi.variable:
        return None
    g = lmi.graph
    change = gershgorin(g.n_nodes, g.edges, g.worst_change(prog.step_radius, prog.turn_radius))
    if len(g.weight) and (g.weight >= 0).all():
        # lambda_2 <= N / (N - 1) x the smallest weighted degree (Fiedler; nonnegative
        # weights): when even that bound falls short, no eigenvalue is needed to say no
        degree = np.bincount(g.edges.ravel(), np.repeat(g.weight, 2), minlength=g.n_nodes)
        if g.n_nodes / (g.n_nodes - 1) * float(degree.min()) - change < lmi.threshold:
            return None
    bound = fiedler(g.laplacian()) - change
    return bound if bound >= lmi.threshold else None


def _clear_of(level: float) -> float:
    """The value a proven lower bound must reach to be CLEAR of what _tight counts as active."""
    return level + CLEAR * max(1.0, abs(level))


def _proven(lmi: LMI, bound: float | None, out: dict) -> None:
    """Report a left-out LMI's proven bound as its linearized lambda_2 (as the proven
    Laplacian LMIs past PROVEN_NODES are) when it is CLEAR of what counts as active; the
    controller computes the value itself otherwise."""
    if bound is not None and bound >= _clear_of(lmi.threshold):
        out[lmi.name] = float(bound)


def _coverage_var(prog: EpochProgram, B: Builder) -> int | None:
    for lmi in prog.lmis:
        if lmi.variable:
            t = B.add_var("t")
            # threshold <= t <= 2 N (lambda_2 of N nodes with weights near 1 is at most N;
            # the cap keeps a cut-only model bounded before its first cuts)
            B.block(clarabel.NonnegativeConeT(2), ([0, 1], [t, t], [-1.0, 1.0]),
                    [-lmi.threshold, 2.0 * lmi.graph.n_nodes])
            B.cost(t, -prog.coverage_objective_gain)
            return t
    return None


def _start(prog: EpochProgram):
    """The builder with everything but the LMIs, its extra variables, and t (coverage)."""
    if callable(prog.objective):
        raise NotImplementedError("custom objectives need the cvxpy formulation")
    B = Builder(prog.nvar)
    extras = _base(prog, B)
    return B, extras, _coverage_var(prog, B)


class ClarabelDense:
    """The paper's dense J-projected LMIs, handed to Clarabel without cvxpy."""

    name = "clarabel_dense"

    def __init__(self, **solver_options) -> None:
        self.solver_options = solver_options

    def __call__(self, prog: EpochProgram) -> Solution:
        t0 = time.perf_counter()
        B, extras, t = _start(prog)
        for lmi in prog.lmis:
            _dense_lmi(B, lmi, t if lmi.variable else None)
        build_ms = (time.perf_counter() - t0) * 1e3
        sol = _solve(B, {**self.solver_options, **prog.solver_options})
        return _solution(prog, B, sol, extras, build_ms, sol.solve_time * 1e3, sol.iterations)


@dataclass
class _CutLMI:
    """An LMI handled by eigenvalue cuts: lambda_min-type condition on a matrix M(x).

    kind 'laplacian': v^T L(x) v >= thr (v unit, orthogonal to ones), on ``nodes``.
    kind 'deficit':   v^T D(x) v <= cap (v unit).
    """

    name: str
    kind: str
    graph: LinearGraph  # edges in local node numbering
    level: float  # thr (laplacian) or cap (deficit)
    tvar: int | None = None
    cuts: list = field(default_factory=list)
    blocks: list = field(default_factory=list)  # [builder block, rows] of the cuts, in order
    idle: list = field(default_factory=list)  # per cut: rounds in a row it did not bind
    source: LMI | None = None  # the LMI itself (laplacian), to write it as one PSD cone


def _without_ones(vals: np.ndarray, vecs: np.ndarray):
    """Eigenpairs of a Laplacian (ascending) without the ones vector's: the LMI lives on its
    complement. Its eigenvalue is 0, but it is not always the smallest: a linearized
    Laplacian can have negative weights and a negative eigenvalue."""
    k = int(np.argmax(np.abs(vecs.sum(axis=0))))
    keep = np.arange(len(vals)) != k
    return vals[keep], vecs[:, keep]


@lru_cache(maxsize=8)
def _lanczos_start(n: int) -> np.ndarray:
    v = np.random.default_rng(0).standard_normal(n)
    v.setflags(write=False)
    return v


def _shifted_solver(L: sp.spmatrix, shift: float):
    """qdldl's factorization of L + shift I, or None where it breaks down (eigsh then
    factors it itself)."""
    import qdldl

    A = (L + shift * sp.identity(L.shape[0], format="csc")).tocsc()
    try:
        return qdldl.Solver(sp.triu(A, format="csc"), upper=True)
    except Exception:  # pragma: no cover (L + shift I is positive definite)
        return None


@dataclass
class _Retry:
    """A cut loop whose SDD restriction cannot stand: solve again, ``names`` (those of at most
    ``switch_limit`` nodes) as their PSD cones at once. ``inner``: whether the others may be
    restricted again (a missed gap) or must be cut (an infeasible restriction)."""

    names: list
    reason: str
    build_ms: float
    solve_ms: float
    iterations: int
    inner: bool = False


def light_pairs(g: LinearGraph, step_radius: np.ndarray, budget: float) -> tuple[np.ndarray, float, np.ndarray]:
    """The pairs (E,) bool of a deficit graph that a restriction may leave out: those whose
    worst cases over the step set (each robot within ``step_radius``) fit in ``budget``
    (graphs.droppable_edges); their charge, the Gershgorin bound of those worst cases, at
    least lambda_max of their deficit Laplacian at every step of the set; and the worst
    cases (E,)."""
    worst = g.weight + g.worst_change(step_radius, None)
    light = droppable_edges(g.n_nodes, g.edges, worst, budget)
    return light, (gershgorin(g.n_nodes, g.edges[light], worst[light]) if light.any() else 0.0), worst


def _pair_row(B: Builder, sub: LinearGraph, cap: float) -> None:
    """cap I - D(x) PSD for a two-node block: its eigenvalues are 0 and 2 delta(x), so the
    one linear row 2 delta0 + 2 g.x <= cap."""
    coeff = sub.grad_dot(np.ones(len(sub.weight)))
    nz = np.flatnonzero(coeff)
    B.block(clarabel.NonnegativeConeT(1), (np.zeros(len(nz), int), nz, 2.0 * coeff[nz]),
            [cap - 2.0 * float(sub.weight.sum())])


class ClarabelSparse:
    """The paper's program, scalable (see the module docstring): its optimum, or with
    ``inner_gap`` a point within that gap of it that satisfies every LMI.

    dense_limit: largest PSD cone always written explicitly; bigger LMIs (and deficit
    components) get lazy cuts. truncation_budget: deficit mass (in units of the budget of 1)
    that may be dropped per step and charged as a margin. max_rounds: cutting-plane rounds
    per solve. inner_gap: the relative cost gap a deficit component's SDD restriction may
    leave (default 1e-2; None: exact cones instead, the optimum to solver tolerance).
    inner_nodes: the smallest component restricted (default 16); smaller ones, whose exact
    cone is cheap, take it as before. restrict_share, restrict_cone_nodes: how a restricted
    component's light pairs are left out and its small blocks written (below).

    Cuts are cheap when an LMI is slack or its binding eigenvectors change slowly (one or
    two rounds, with the cuts carried over); near degenerate binding eigenvalues they can
    take many rounds, each a full solve. An LMI of at most ``switch_limit`` nodes whose cuts
    have not converged after ``switch_rounds`` rounds is therefore written as its exact PSD
    cone (the cuts already added are implied by it, so the optimum is unchanged), and stays a
    cone for the next ``switch_calls`` solves before cuts are tried again.

    A deficit component of at least ``inner_nodes`` nodes is restricted instead (``inner_gap``
    not None, however large), by ``_restrict``: its pairs whose worst case over the step set
    fits in ``restrict_share`` (default 0.05) of its cap at both ends are left out and their
    Gershgorin bound charged to the cap, and the blocks left are written exactly up to
    ``restrict_cone_nodes`` (default 8) nodes and as their SDD restriction (``_deficit_sdd``)
    beyond, which costs Clarabel one three-dimensional second-order cone per pair where a
    PSD cone of N nodes costs O(N^6) per iteration. A lattice whose neighbours are far from
    contact is one component only through its light pairs: on a 100-robot lattice the
    103-node component fell apart into blocks of at most 5 nodes, and its restricted solve
    took 8 ms instead of 52 (restrict_share 0 and restrict_cone_nodes 0 give the plain SDD
    restriction of the whole component). Either implies the LMI, so the point returned
    satisfies the linearized LMI, and its cost is at most ``inner_gap`` (relative, at least
    1 absolute) above the optimum, proven by
    the cost of the last round that only relaxed the LMIs (a lower bound). A restriction that
    misses that gap, or is infeasible (which proves nothing about the LMI), is solved again
    exactly, once: the component as its PSD cone (at most ``switch_limit`` nodes) or by cuts.
    A component restricted in the last ``switch_calls`` solves is restricted after its first
    round.

    A fixed-level Laplacian LMI (the network's) of more than ``switch_limit`` + 1 and at most
    INOUT_NODES + 1 nodes whose cuts have not converged after ``switch_rounds`` rounds is
    solved in-out (Veinott's supporting-hyperplane method, inside the cut loop): an interior
    point zi, a point of the program at which the LMI holds (``_interior``), and for each
    relaxed point z the largest theta with the LMI holding at zi + theta (z - zi)
    (``_segment``). Every row and cone holds at both ends, so the point is one of the
    program, and every other LMI is checked there. Its cost is an upper bound, the relaxed
    cost a lower one: the cheapest such point is returned once they are within ``inner_gap``
    (message ``inout=... gap=``), or at the round limit or the deadline, over the gap
    (``over_gap``), where the relaxed point would violate the LMI. The cuts at those boundary
    points are supporting hyperplanes of the LMI: on a 64-robot lattice whose network two
    chasers stretch they took 2-8 rounds where cuts at the relaxed points ran to their
    30-round limit (1-7 s).

    A cut that has not bound at the round's point in PRUNE_AFTER rounds in a row is dropped
    once its LMI has more than ``cuts_per_round`` cuts (``_prune``; message ``pruned=``), and
    a component's cuts are dropped once its restriction or exact cone implies them: each cut
    is a dense row over every robot of its LMI, and Clarabel's time per iteration grows with
    their number.

    Measured on star_24's 57 slowest programs (24 robots, 3 crossers): 7 ms median
    and 12 ms at most, against 31 and 68 ms with the exact cone; the proven gaps were at most
    2.5e-3 and the true ones 1.4e-3 (relative).
    """

    name = "clarabel_sparse"

    def __init__(self, dense_limit: int = 0, truncation_budget: float = 1e-4,
                 max_rounds: int = 30, cuts_per_round: int = 6, switch_limit: int = 24,
                 switch_rounds: int = 2, switch_calls: int = 50, inner_gap: float | None = 1e-2,
                 inner_nodes: int = 16, restrict_share: float = 0.05, restrict_cone_nodes: int = 8,
                 **solver_options) -> None:
        if inner_gap is not None and not inner_gap >= 0:
            raise ValueError(f"inner_gap must be >= 0 or None, got {inner_gap!r}")
        self.dense_limit = dense_limit
        self.inner_gap = inner_gap
        self.inner_nodes = inner_nodes
        if not 0.0 <= restrict_share < 1.0:
            raise ValueError(f"restrict_share must be in [0, 1), got {restrict_share!r}")
        self.restrict_share = restrict_share
        self.restrict_cone_nodes = restrict_cone_nodes
        self._inner: dict[str, int] = {}  # deficit component -> solves left restricted at once
        self.switch_limit = switch_limit
        self.switch_rounds = switch_rounds
        self.switch_calls = switch_calls
        self._as_cone: dict[str, int] = {}  # LMI name -> solves left written as a PSD cone
        self.truncation_budget = truncation_budget
        self.max_rounds = max_rounds
        self.cuts_per_round = cuts_per_round
        self.pool_size = 3 * cuts_per_round  # cut vectors carried over per LMI
        self.solver_options = solver_options
        self._pool: dict[tuple, list[np.ndarray]] = {}  # carried-over cut vectors
        self._solvers = SolverCache()
        self.solves = 0  # calls so far, and those whose cut loop stopped at max_rounds
        self.limit_hits = 0  # (counted for sdpteam bench)
        self.deadline_hits = 0  # calls whose cut loop stopped at the decision's deadline
        self.inner_accepted = 0  # calls that returned a point of the SDD restriction
        self.inner_fallbacks = 0  # restrictions that missed the gap or were infeasible: solved again
        self.inner_over = 0  # restricted points returned over the gap (no exact cone possible)
        self.inout_accepted = 0  # calls that returned an in-out point of a large Laplacian LMI
        self.inout_over = 0  # of those, returned over the gap (at the round limit or deadline)
        self.pruned = 0  # cuts dropped for not binding (_prune), over all calls

    # -------------------------------------------------------------- proximity
    def _proximity(self, B: Builder, prog: EpochProgram, lmi: LMI, cut_lmis: list,
                   proven: dict) -> dict:
        g = lmi.graph
        N = g.n_nodes
        cap = N - lmi.threshold
        info = {"dropped": 0, "charge": 0.0, "blocks": 0, "redundant": 0}
        if len(g.weight) == 0:
            return info
        # worst case of each linearized deficit over the step set: d0 + sum |g_i| r_i
        worst = g.weight + g.worst_change(prog.step_radius, None)
        bound = gershgorin(N, g.edges, worst)
        if bound <= cap:
            info["redundant"] = 1  # the whole LMI holds for every step: exact to omit
            # lambda_2 = N - lambda_max(D) - the truncation charge (certificates.graph_value)
            _proven(lmi, N - bound - 2.0 * N * TRUNCATION, proven)
            return info
        degree = np.bincount(g.edges.ravel(), minlength=N).max()
        tau = self.truncation_budget / (2.0 * max(degree, 1))
        keep = worst > tau
        if (~keep).any():
            info["charge"] = gershgorin(N, g.edges[~keep], worst[~keep])
            info["dropped"] = int((~keep).sum())
        cap -= info["charge"]
        kept = np.flatnonzero(keep)
        for sel in edge_components(N, g.edges[keep]):
            sub = g.subgraph(kept[sel])
            if gershgorin(sub.n_nodes, sub.edges, worst[kept[sel]]) <= cap:
                info["redundant"] = info.get("redundant", 0) + 1
                continue  # holds for every step in the speed limits: exact to omit
            info["blocks"] += 1
            if sub.n_nodes == 2:
                _pair_row(B, sub, cap)
            else:
                name = f"proximity:{int(g.edges[kept[sel]].min())}:{sub.n_nodes}"
                if sub.n_nodes <= self.dense_limit or name in self._as_cone:
                    self._deficit_cone(B, sub, cap)
                else:
                    cut_lmis.append(_CutLMI(name, "deficit", sub, cap))
        return info

    def _deficit_cone(self, B: Builder, g: LinearGraph, cap: float) -> None:
        """cap I - D(x) PSD for a small block."""
        K = g.n_nodes
        r, c, s = svec_index(K)
        pos = {(int(a), int(b_)): k for k, (a, b_) in enumerate(zip(r, c))}
        D0 = laplacian(K, g.edges, g.weight)
        b = (np.where(r == c, cap, 0.0) - D0[r, c]) * s
        er, ec, ev = g._cols()
        rows, cols, vals = [], [], []
        for e_idx, var, val in zip(er, ec, ev):
            i, j = sorted(g.edges[e_idx])
            # D gains val * x * (E_ii + E_jj - E_ij - E_ji); s = b - A z, s = svec(cap I - D)
            for (a, bb), sign in (((i, i), 1.0), ((j, j), 1.0), ((i, j), -1.0)):
                k = pos[(a, bb)]
                rows.append(k)
                cols.append(var)
                vals.append(sign * val * s[k])
        B.block(clarabel.PSDTriangleConeT(K), (np.array(rows, int), np.array(cols, int),
                                              np.array(vals)), b)

    def _restrict(self, B: Builder, g: LinearGraph, cap: float, step_radius: np.ndarray) -> tuple[int, int]:
        """A restriction of cap I - D(x) PSD for a large deficit component: its pairs whose
        worst case over the step set fits in ``restrict_share`` x cap at both ends are left
        out and charged to the cap (graphs.droppable_edges: D of those pairs is at most their
        Gershgorin bound, whatever the step), and what is left splits into components:
        a pair is one linear row, up to ``restrict_cone_nodes`` nodes an exact PSD cone, larger
        ones their SDD restriction (``_deficit_sdd``). A lattice whose neighbours are all
        far from contact is held together only by such light pairs: left out, it falls apart
        into the few bodies near each other. Returns (pairs left out, nodes of the largest
        block written; message ``light=`` and ``largest=``)."""
        light, charge, worst = light_pairs(g, step_radius, self.restrict_share * max(cap, 0.0))
        cap = cap - charge
        kept = np.flatnonzero(~light)
        largest = 0
        for sel in edge_components(g.n_nodes, g.edges[kept]):
            sub = g.subgraph(kept[sel])
            if gershgorin(sub.n_nodes, sub.edges, worst[kept[sel]]) <= cap:
                continue  # holds for every step in the speed limits
            largest = max(largest, sub.n_nodes)
            if sub.n_nodes == 2:
                _pair_row(B, sub, cap)
            elif sub.n_nodes <= self.restrict_cone_nodes:
                self._deficit_cone(B, sub, cap)
            else:
                self._deficit_sdd(B, sub, cap)
        return int(light.sum()), largest

    def _deficit_sdd(self, B: Builder, g: LinearGraph, cap: float) -> None:
        """cap I - D(x) scaled diagonally dominant: a sufficient condition for PSD.

        M = cap I - D(x) has M_ij = delta_e(x) on each edge e = (i, j) and
        M_ii = cap - sum_{e at i} delta_e(x). It is PSD if it splits as a sum of one 2 x 2 PSD
        block per edge, [[a_e^i, delta_e], [delta_e, a_e^j]] (a_e^i a_e^j >= delta_e^2, one
        three-dimensional second-order cone), plus a nonnegative diagonal: for every node,
        M_ii - sum_{e at i} a_e^i >= 0. Linear in x and the 2E new variables, and cheap for
        Clarabel at any size, where an N-node PSD cone costs O(N^6) per iteration.
        Restrictive only by little for deficits: the worst case, a clique of equal deficits,
        needs 2 (N - 1) delta <= cap against N delta for the cone, and a deficit halves
        within ln 2 / proximity_gain metres."""
        E = len(g.weight)
        if E == 0:
            return
        a = B.add_var(f"sdd{B.n_total}", 2 * E)
        ai, aj = a + 2 * np.arange(E), a + 2 * np.arange(E) + 1
        er, ec, ev = g._cols()
        e3 = 3 * np.arange(E)
        # per edge s = (a_i + a_j, 2 delta, a_i - a_j) in SOC(3); s = b - A z
        rows = np.concatenate([e3, e3, e3 + 2, e3 + 2, 3 * er + 1])
        cols = np.concatenate([ai, aj, ai, aj, ec])
        vals = np.concatenate([-np.ones(2 * E), -np.ones(E), np.ones(E), -2.0 * ev])
        b = np.zeros(3 * E)
        b[e3 + 1] = 2.0 * g.weight
        B.block(None, (rows, cols, vals), b)
        B.cones[-1] = [clarabel.SecondOrderConeT(3)] * E
        # per node: cap - sum_e delta_e(x) - sum_e a_e^node >= 0
        i, j = g.edges[:, 0], g.edges[:, 1]
        bn = cap - np.bincount(i, g.weight, g.n_nodes) - np.bincount(j, g.weight, g.n_nodes)
        rows = np.concatenate([i, j, g.edges[er, 0], g.edges[er, 1]])
        cols = np.concatenate([ai, aj, ec, ec])
        vals = np.concatenate([np.ones(2 * E), ev, ev])
        B.block(clarabel.NonnegativeConeT(g.n_nodes), (rows, cols, vals), bn)

    # -------------------------------------------------------------- cuts
    def _add_cuts(self, B: Builder, cl: _CutLMI, vectors) -> None:
        """One block of linear cuts v^T M(x) v >= level (laplacian) or <= cap (deficit)."""
        V = np.array(vectors, float).reshape(-1, cl.graph.n_nodes).T  # (N, k)
        if V.size == 0:
            return
        if cl.kind == "laplacian":  # the condition is on the complement of the ones vector
            V = V - V.mean(axis=0)
        norms = np.linalg.norm(V, axis=0)
        V = V[:, norms > 1e-12] / norms[norms > 1e-12]
        k = V.shape[1]
        if k == 0:
            return
        g = cl.graph
        dv2 = (V[g.edges[:, 0]] - V[g.edges[:, 1]]) ** 2  # (E, k)
        const = g.weight @ dv2  # v^T M(0) v
        coeff = g.grad_dot(dv2)  # (k, nvar)
        rr, cc = np.nonzero(coeff)
        vals = coeff[rr, cc]
        if cl.kind == "laplacian":
            # const + coeff.x - level >= 0 (or - t): s = b - A z
            if cl.tvar is None:
                index = B.block(clarabel.NonnegativeConeT(k), (rr, cc, -vals), const - cl.level)
            else:
                index = B.block(clarabel.NonnegativeConeT(k),
                                (np.concatenate([rr, np.arange(k)]), np.concatenate([cc, np.full(k, cl.tvar)]),
                                 np.concatenate([-vals, np.ones(k)])), const)
        else:  # deficit: cap - const - coeff.x >= 0
            index = B.block(clarabel.NonnegativeConeT(k), (rr, cc, vals), cl.level - const)
        cl.cuts.extend(V.T)
        cl.idle.extend([0] * k)
        cl.blocks.append([index, k])

    @staticmethod
    def _drop_cuts(B: Builder, cl: _CutLMI) -> None:
        """Remove every cut row of ``cl`` from the program (its vectors stay, for the pool)."""
        for index, k in cl.blocks:
            B.drop_rows(index, np.zeros(k, bool))
        cl.blocks = []

    def _prune(self, B: Builder, cl: _CutLMI, sol) -> int:
        """Drop the cuts of ``cl`` that have not bound at the round's point (slack above
        PRUNE_SLACK x max(1, |level|)) in PRUNE_AFTER rounds in a row, once it has more than
        ``cuts_per_round`` of them. Returns how many were dropped.

        Removing constraints that do not bind keeps the round's point optimal for what is
        left (to the solver's tolerance: a dual is near zero, not zero, at a slack above
        PRUNE_SLACK), and every cut left is implied by the LMI, so each round's relaxed cost
        is still a lower bound. What it buys:
        each cut is a dense row over every robot of the LMI, and Clarabel's factorization
        time grows with their number (a 64-robot network with 70 cuts: 2.1 ms an iteration,
        against 0.8 with 5 of them)."""
        if not cl.blocks:
            return 0
        s = np.asarray(sol.s)
        first = [B.start(index) for index, _ in cl.blocks]
        slack = np.concatenate([s[a: a + k] for a, (_, k) in zip(first, cl.blocks)])
        idle = np.where(slack > PRUNE_SLACK * max(1.0, abs(cl.level)), np.asarray(cl.idle) + 1, 0)
        cl.idle = list(idle)
        keep = idle < PRUNE_AFTER
        if len(cl.cuts) <= self.cuts_per_round or keep.all():
            return 0
        at = 0
        for block in cl.blocks:
            index, k = block
            B.drop_rows(index, keep[at: at + k])
            block[1] = int(keep[at: at + k].sum())
            at += k
        cl.cuts = [v for v, kept in zip(cl.cuts, keep) if kept]
        cl.idle = [n for n, kept in zip(cl.idle, keep) if kept]
        cl.blocks = [b for b in cl.blocks if b[1]]
        return int((~keep).sum())

    @staticmethod
    def _extreme(cl: _CutLMI, x: np.ndarray, count: int = 8):
        """Eigenpairs of M(x), most constraining first: the smallest non-trivial ones of a
        Laplacian (lambda_2 up), the largest ones of a deficit Laplacian. Dense for small
        graphs; for large ones the ``count`` extreme pairs by sparse Lanczos (shift-invert
        near 0 for a Laplacian). Any vector gives a valid cut, and the exact check after the
        solve does not rely on these, so an approximate pair costs at most a cut."""
        g = cl.graph
        w = g.weights_at(x)
        N = g.n_nodes
        if N <= 300:
            vals, vecs = np.linalg.eigh(laplacian(N, g.edges, w))
            if cl.kind == "laplacian":
                return _without_ones(vals, vecs)
            return vals[::-1], vecs[:, ::-1]
        from scipy.sparse.linalg import LinearOperator, eigsh
        L = sparse_laplacian(N, g.edges, w)
        # a fixed start: ARPACK's own advances with every call in the process, so its cuts
        # (and the optimum to the cut loop's tolerance) would depend on what ran before
        v0 = _lanczos_start(N)
        if cl.kind == "laplacian":
            # shift-invert about sigma = -1e-3 with a sparse LDL^T of L + 1e-3 I (qdldl,
            # a fill-reducing order): about half of what eigsh's own LU costs
            inv = _shifted_solver(L, 1e-3)
            op = None if inv is None else LinearOperator((N, N), matvec=inv.solve, dtype=float)
            vals, vecs = eigsh(L, k=min(count + 1, N - 2), sigma=-1e-3, which="LM", OPinv=op, v0=v0)
            order = np.argsort(vals)
            return _without_ones(vals[order], vecs[:, order])
        else:
            vals, vecs = eigsh(L, k=min(count, N - 2), which="LA", v0=v0)
            order = np.argsort(vals)[::-1]
        return vals[order], vecs[:, order]

    def _violations(self, cl: _CutLMI, x: np.ndarray, t_val: float | None, count: int, tol: float):
        """Eigenvectors of the violated eigenvalues of M(x) (most violated first), and the
        most constraining eigenvalue (lambda_2 of a Laplacian, lambda_max of a deficit one).

        A Laplacian LMI of more than PROVEN_NODES nodes with a fixed level is first proven
        to hold CLEAR above its level (graphs.fiedler_lower_bound: a sparse factorization):
        then nothing is violated, and that proven lower bound on lambda_2 is returned as
        the constraining value (clear of the tolerance _tight counts as active).
        Only when that fails are its eigenpairs computed (Lanczos, a factorization and
        some fifty solves)."""
        g = cl.graph
        if cl.kind == "laplacian" and cl.tvar is None and g.n_nodes > PROVEN_NODES:
            clear = _clear_of(cl.level)
            if fiedler_lower_bound(g.n_nodes, g.edges, g.weights_at(x), clear) is not None:
                return [], clear
        if cl.kind == "laplacian" and cl.tvar is None and g.n_nodes <= 300:
            # the eigenvalues first, the vectors only when a cut is needed (rarely, once the
            # pool's cuts are in). The ones vector's eigenvalue is 0 to rounding: with every
            # other eigenvalue at least the level, above that rounding, it is the smallest,
            # and lambda_2 on the complement is the second
            vals = np.linalg.eigvalsh(g.laplacian(g.weights_at(x)))
            if vals[1] >= cl.level - tol > 1e-9 * max(1.0, abs(vals[-1])):
                return [], float(vals[1])
        vals, vecs = self._extreme(cl, x)
        if cl.kind == "laplacian":
            level = cl.level if cl.tvar is None else t_val
            bad = np.flatnonzero(vals < level - tol)
        else:
            bad = np.flatnonzero(vals > cl.level + tol)
        return [vecs[:, k] for k in bad[:count]], float(vals[0])

    def _to_cone(self, B: Builder, cl: _CutLMI) -> bool:
        """Write a small cut LMI as its exact PSD cone from now on (see the class doc)."""
        size = cl.graph.n_nodes - (cl.kind == "laplacian")
        if size > self.switch_limit:
            return False
        if cl.kind == "laplacian":
            _dense_lmi(B, cl.source, cl.tvar)
        else:
            self._deficit_cone(B, cl.graph, cl.level)
        self._as_cone[cl.name] = self.switch_calls
        return True


    # -------------------------------------------------------------- in-out (network)
    def _interior(self, B: Builder, prog: EpochProgram, lmis: list, x_out: np.ndarray, opts: dict):
        """A point of the builder's program at which every Laplacian LMI of ``lmis`` holds (or
        None: none found), the solves' (ms, iterations) and the way it was found
        ('dominated', 'deep', 'deeper'). Two ways, the first that works:

        - where lambda_2 >= level now, a linear restriction: L(x) dominates the Laplacian
          L_c of lower bounds of its weights, w_e(x) >= c_e = beta w_e(0) imposed on each
          edge heavier than fiedler_lower_bound's light ones, every other weight at least
          its worst case over the step set (w_e(0) - max change, possibly negative).
          Removing PSD terms only lowers eigenvalues, so lambda_2(L(x)) >= lambda_2(L_c),
          and beta is the smallest (bisection) with lambda_2(L_c) >= level, checked densely:
          each heavy weight may drop by the fraction 1 - beta. Sparse rows, four nonzeros
          each;
        - deep cuts: every cut so far and those at the relaxed point x_out, asked to hold
          DEEP_CUT x (level - lambda_2(L(x_out))) above the level (at least 1 % of it),
          twice as deep a second time; the point is taken where the LMIs hold at it.
        The extra rows are removed again after each solve."""
        mark = (len(B.rows), len(B.cols), len(B.vals), len(B.b), len(B.cones), B.m)
        spent = [0.0, 0]

        def attempt(add_rows) -> np.ndarray | None:
            ok = add_rows()
            sol = _solve(B, opts, self._solvers, prog.deadline) if ok else None
            self._truncate(B, mark)
            if sol is None:
                return None
            spent[0] += sol.solve_time * 1e3
            spent[1] += sol.iterations
            if STATUS_MAP.get(sol.status) not in ("optimal", "inaccurate"):
                return None
            z = np.array(sol.x)
            holds = all(fiedler(cl.graph.laplacian(cl.graph.weights_at(z[: B.nvar]))) >= cl.level
                        for cl in lmis)
            return z if holds else None

        def dominated() -> bool:
            for cl in lmis:
                g = cl.graph
                w0 = g.weight
                low = w0 - g.worst_change(prog.step_radius, prog.turn_radius)
                heavy = ~light_edges(g.n_nodes, g.edges, w0, cl.level)
                need = cl.level + 1e-9 * max(1.0, abs(cl.level)) * g.n_nodes

                def bound_at(beta: float) -> np.ndarray:
                    return np.where(heavy, np.maximum(beta * w0, low), low)

                if fiedler(g.laplacian(bound_at(1.0))) < need:
                    return False
                lo, hi = 0.0, 1.0  # hi holds; lambda_2(L_beta) is nondecreasing in beta
                for _ in range(12):
                    mid = 0.5 * (lo + hi)
                    lo, hi = (lo, mid) if fiedler(g.laplacian(bound_at(mid))) >= need else (mid, hi)
                c = bound_at(hi)
                rows = np.flatnonzero(heavy & (c > low))
                if len(rows):
                    er, ec, ev = g._cols()
                    keep = np.isin(er, rows)
                    # w_e(0) - c_e + grad_e . x >= 0: s = b - A z
                    B.block(clarabel.NonnegativeConeT(len(rows)),
                            (np.searchsorted(rows, er[keep]), ec[keep], -ev[keep]), w0[rows] - c[rows])
            return True

        def deep(factor: float):
            def add() -> bool:
                for cl in lmis:
                    vals, vecs = self._extreme(cl, x_out)
                    gap = max(cl.level - float(vals[0]), 0.01 * abs(cl.level))
                    tmp = replace(cl, level=cl.level + factor * gap, cuts=[], blocks=[], idle=[])
                    self._add_cuts(B, tmp, list(cl.cuts) + list(vecs[:, :self.cuts_per_round].T))
                return True
            return add

        for how, add in (("dominated", dominated), ("deep", deep(DEEP_CUT)), ("deeper", deep(2.0 * DEEP_CUT))):
            z = attempt(add)
            if z is not None:
                return z, tuple(spent), how
        return None, tuple(spent), None

    def _inout_step(self, B: Builder, cut_lmis: list, inout: list, zi: np.ndarray,
                    z: np.ndarray, t: int | None):
        """One in-out step: the point zb where the segment from the interior point zi to the
        relaxed point z leaves the Laplacian LMIs ``inout``, the supporting cuts there, and
        whether every other LMI handled by cuts holds at zb (then zb is a point of the whole
        program: it satisfies every row both ends satisfy, being their convex combination,
        and every LMI). Returns (zb, its cost, ok)."""
        theta = self._segment(inout, zi[: B.nvar], z[: B.nvar])
        zb = zi + theta * (z - zi)
        xb = zb[: B.nvar]
        for cl in inout:  # the eigenvectors of lambda_2 at the boundary: supporting hyperplanes
            _, vecs = self._extreme(cl, xb)
            self._add_cuts(B, cl, list(vecs[:, :2].T))
        tb = float(zb[t]) if t is not None else None
        ok = all(not self._violations(cl, xb, tb, 1, 1e-7 * max(1.0, abs(cl.level)))[0]
                 for cl in cut_lmis if cl not in inout)
        cost = sum(v * float(zb[k]) for k, v in B.c.items())
        return zb, cost, ok

    @staticmethod
    def _truncate(B: Builder, mark: tuple) -> None:
        nr, nc, nv, nb, nk, m = mark
        del B.rows[nr:], B.cols[nc:], B.vals[nv:], B.b[nb:], B.cones[nk:]
        B.m = m

    @staticmethod
    def _segment(lmis: list, x_in: np.ndarray, x_out: np.ndarray) -> float:
        """The largest theta in [0, 1] at which every Laplacian LMI of ``lmis`` holds at
        x_in + theta (x_out - x_in); x_in satisfies them. The weights are affine in x, so
        along the segment J^T L J - level I = S + theta D, and with S = R R^T (Cholesky) the
        largest theta is 1 / max(0, -lambda_min(R^-1 D R^-T)): one dense eigenproblem. The
        theta is then checked by lambda_2 itself, and halved toward 0 where rounding put it
        past the boundary (bisection to 2^-14, lambda_2 being concave along the segment)."""
        ends = [(cl, cl.graph.weights_at(x_in), cl.graph.weights_at(x_out)) for cl in lmis]

        def holds(theta: float) -> bool:
            return all(fiedler(cl.graph.laplacian(a + theta * (b - a))) >= cl.level for cl, a, b in ends)

        theta = 1.0
        for cl, a, b in ends:
            J = projection_basis(cl.graph.n_nodes)
            La = cl.graph.laplacian(a)
            S = J.T @ La @ J - cl.level * np.eye(J.shape[1])
            D = J.T @ (cl.graph.laplacian(b) - La) @ J
            try:
                R = np.linalg.cholesky(S)
            except np.linalg.LinAlgError:  # x_in on the boundary (to rounding)
                theta = 0.0
                break
            M = scipy.linalg.solve_triangular(R, scipy.linalg.solve_triangular(R, D, lower=True).T, lower=True)
            low = float(np.linalg.eigvalsh(0.5 * (M + M.T))[0])
            if low < 0.0:
                theta = min(theta, -(1.0 - 1e-9) / low)  # (just inside: rounding)
        if holds(theta):
            return theta
        lo, hi = 0.0, theta
        for _ in range(14):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if holds(mid) else (lo, mid)
        return lo

    # -------------------------------------------------------------- solve
    def __call__(self, prog: EpochProgram) -> Solution:
        self.solves += 1
        self._as_cone = {k: v - 1 for k, v in self._as_cone.items() if v > 1}
        self._inner = {k: v - 1 for k, v in self._inner.items() if v > 1}
        sol = self._run(prog, self.inner_gap is not None)
        spent: list[_Retry] = []
        while isinstance(sol, _Retry):
            # the restriction missed its gap (solve again with the components that can take
            # their exact cone as that cone, the others restricted again), or was infeasible,
            # which proves nothing (solve again with none restricted); at most twice
            self.inner_fallbacks += 1
            for name in sol.names:
                self._as_cone.setdefault(name, 1)  # their cone at once, for this solve only
            spent.append(sol)
            sol = self._run(prog, sol.inner and len(spent) < 2)
        if spent:
            sol = replace(sol, build_ms=sol.build_ms + sum(r.build_ms for r in spent),
                          solve_ms=sol.solve_ms + sum(r.solve_ms for r in spent),
                          iterations=sol.iterations + sum(r.iterations for r in spent),
                          message=f"{sol.message}; inner_fallback={'; '.join(r.reason for r in spent)}")
        return sol

    def _run(self, prog: EpochProgram, inner: bool):
        """One cut loop. inner: a deficit component whose cuts have not converged after
        ``switch_rounds`` rounds (at once, if it was restricted in the last ``switch_calls``
        solves) is written as its SDD restriction (``_deficit_sdd``), if it has at least
        ``inner_nodes`` nodes. The restricted components then hold at the point returned,
        and its cost is within ``inner_gap`` (relative) of the optimum, by the bound of the
        last round in which every LMI was exact or an outer approximation; or a _Retry is
        returned."""
        t0 = time.perf_counter()
        B, extras, t = _start(prog)
        cut_lmis: list[_CutLMI] = []
        info: dict = {}
        proven: dict[str, float] = {}  # lower bounds of the LMIs left out as redundant
        for lmi in prog.lmis:
            if lmi.name == "proximity":
                info.update(self._proximity(B, prog, lmi, cut_lmis, proven))
            elif lmi.graph.n_nodes <= 400 and (bound := _redundant_laplacian(lmi, prog)) is not None:
                info[f"{lmi.name}_redundant"] = True
                _proven(lmi, bound, proven)
            elif lmi.graph.n_nodes - 1 <= self.dense_limit or lmi.name in self._as_cone:
                _dense_lmi(B, lmi, t if lmi.variable else None)
            else:
                cut_lmis.append(_CutLMI(lmi.name, "laplacian", lmi.graph, lmi.threshold,
                                        t if lmi.variable else None, source=lmi))
        for cl in cut_lmis:
            key = (cl.name, cl.graph.n_nodes)
            pool = self._pool.get(key, [])
            if pool:
                self._add_cuts(B, cl, pool)
            if cl.tvar is not None or not pool:
                # seed with the extreme eigenvectors at the linearization point
                _, vecs = self._extreme(cl, np.zeros(prog.nvar))
                self._add_cuts(B, cl, list(vecs[:, :2].T))
        build_ms = (time.perf_counter() - t0) * 1e3
        solve_ms, iterations, rounds, switched, pruned = 0.0, 0, 0, 0, 0
        opts = {**self.solver_options, **prog.solver_options}
        linearized: dict[str, float] = {}
        restricted: list[_CutLMI] = []  # deficit components written as their SDD restriction
        bound = -math.inf  # cost of the last round in which every LMI was exact or relaxed
        late = False
        version = 0  # restrictions and cones added so far (an interior point is for one version)
        interior = None  # (z, version, how): a point of the program at which the in-out LMIs hold
        best = None  # (cost, z): the cheapest point found that satisfies every LMI (in-out)
        accepted = False
        tries = 0  # searches for an interior point
        while True:
            rounds += 1
            sol = _solve(B, opts, self._solvers, prog.deadline)
            if sol.status == _S.CallbackTerminated:
                # past the decision's deadline inside the solve: the in-out point found so
                # far stands; without one there is no point to return
                self.deadline_hits += 1
                if best is not None:
                    late = True
                    break
                return _solution(prog, B, sol, extras, build_ms, solve_ms + sol.solve_time * 1e3,
                                 iterations + sol.iterations, f"{sol.status}; past the deadline; rounds={rounds}")
            solve_ms += sol.solve_time * 1e3
            iterations += sol.iterations
            status = STATUS_MAP.get(sol.status, "error")
            if status not in ("optimal", "inaccurate") or not cut_lmis:
                break
            if not restricted:
                bound = float(sol.obj_val)
            z = np.array(sol.x)
            x = z[: prog.nvar]
            t_val = float(z[t]) if t is not None else None
            tc = time.perf_counter()
            for cl in cut_lmis:
                dropped = self._prune(B, cl, sol)
                pruned += dropped
                self.pruned += dropped
            added = 0
            linearized = {}  # values at this round's x, the one returned if it is the last
            solved_version = version
            inout = []  # violated Laplacian LMIs too large for their cone: in-out below
            for cl in list(cut_lmis):
                tol = 1e-7 * max(1.0, abs(cl.level))
                vecs, top = self._violations(cl, x, t_val, self.cuts_per_round, tol)
                if (vecs and inner and cl.kind == "deficit" and cl.graph.n_nodes >= self.inner_nodes
                        and (rounds >= self.switch_rounds or cl.name in self._inner)):
                    light, largest = self._restrict(B, cl.graph, cl.level, prog.step_radius)
                    info["light"] = info.get("light", 0) + light
                    info["largest"] = max(info.get("largest", 0), largest)
                    self._drop_cuts(B, cl)  # the restriction implies them
                    cut_lmis.remove(cl)
                    restricted.append(cl)
                    added += 1
                    version += 1
                elif vecs and rounds >= self.switch_rounds and self._to_cone(B, cl):
                    self._drop_cuts(B, cl)  # the cone implies them
                    cut_lmis.remove(cl)
                    switched += 1
                    added += 1
                    version += 1
                elif vecs:
                    self._add_cuts(B, cl, vecs)
                    added += len(vecs)
                    if (cl.kind == "laplacian" and cl.tvar is None
                            and self.switch_limit < cl.graph.n_nodes - 1 <= INOUT_NODES):
                        inout.append(cl)
                elif cl.kind == "laplacian":
                    # dense eigenvalues, or Lanczos run to convergence (tol=0): exact to
                    # rounding, as the report needs
                    linearized[cl.name] = top
            if inout and inner and rounds >= self.switch_rounds and version == solved_version:
                if (interior is None or interior[1] != version) and tries < INTERIOR_TRIES:
                    tries += 1
                    zi, (ms, its), how = self._interior(B, prog, inout, x, opts)
                    solve_ms += ms
                    iterations += its
                    interior = None if zi is None else (zi, version, how)
                if interior is not None and interior[1] == version:
                    zb, cost, ok = self._inout_step(B, cut_lmis, inout, interior[0], z, t)
                    added += len(inout)
                    if ok and (best is None or cost < best[0]):
                        best = (cost, zb)
                    # this round's relaxed cost bounds the program as it stands (its
                    # restrictions included) from below
                    relaxed = float(sol.obj_val)
                    if best is not None and best[0] - relaxed <= self.inner_gap * max(1.0, abs(relaxed)):
                        accepted = True
                        build_ms += (time.perf_counter() - tc) * 1e3
                        break
            build_ms += (time.perf_counter() - tc) * 1e3
            if not added or rounds >= self.max_rounds:
                if added:
                    self.limit_hits += 1
                    log.warning("cutting planes: %d rounds without convergence", rounds)
                break
            if prog.deadline is not None and time.perf_counter() > prog.deadline:
                # past the decision's deadline (real time): this point, cuts still violated,
                # goes to the exact check like any other (it fails there unless it holds),
                # or the in-out point, where one was found
                self.deadline_hits += 1
                late = True
                break
        for cl in cut_lmis + restricted:  # keep the most recent cuts for the next epoch
            self._pool[(cl.name, cl.graph.n_nodes)] = cl.cuts[-self.pool_size:]
        inout_gap = None
        if best is not None and (accepted or late or added):
            # the in-out point: every LMI holds there (the last relaxed point violates some)
            cost, zb = best
            inout_gap = max(0.0, cost - bound)
            sol = SimpleNamespace(status=_S.Solved, x=zb, obj_val=cost)
            status = "optimal"
            xb = zb[: prog.nvar]
            tb = float(zb[t]) if t is not None else None
            linearized = {cl.name: self._violations(cl, xb, tb, 1, 0.0)[1]
                          for cl in cut_lmis if cl.kind == "laplacian"}
            self.inout_accepted += 1
            self.inout_over += not accepted
        msg = f"{sol.status}; rounds={rounds}; cuts={sum(len(c.cuts) for c in cut_lmis)}"
        if inout_gap is not None:
            msg += f"; inout={interior[2]} gap={inout_gap:.2g}" + (" over_gap" if not accepted else "")
        if restricted:
            names = [cl.name for cl in restricted]
            exact = [cl.name for cl in restricted if cl.graph.n_nodes <= self.switch_limit]
            if status not in ("optimal", "inaccurate"):
                return _Retry(exact, status, build_ms, solve_ms, iterations)
            gap = max(0.0, float(sol.obj_val) - bound)
            over = gap > self.inner_gap * max(1.0, abs(bound))
            if over:
                for name in names:
                    self._inner.pop(name, None)
            if over and exact and not late:
                return _Retry(exact, f"gap {gap:.2g}", build_ms, solve_ms, iterations, inner=True)
            # within the gap; or past the deadline; or no restricted component can take its
            # exact cone (more than switch_limit nodes), where cuts were measured to run to
            # their round limit for seconds (a 64-robot team with chasers: 1-8 s) and end
            # on a point that violates the LMI: the restricted point stands, it satisfies
            # every LMI, and the message reports its proven gap
            self.inner_accepted += 1
            self.inner_over += over
            for name in names:  # restricted at once for the next switch_calls solves
                if not over:
                    self._inner.setdefault(name, self.switch_calls)
            msg += f"; inner={len(restricted)} gap={gap:.2g}" + (" over_gap" if over else "")
        if switched:
            msg += f"; to_cone={switched}"
        if pruned:
            msg += f"; pruned={pruned}"
        if info:
            msg += "; " + " ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                                   for k, v in info.items())
        return _solution(prog, B, sol, extras, build_ms, solve_ms, iterations, msg, {**proven, **linearized})
