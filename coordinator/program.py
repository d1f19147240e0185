"""One epoch's program as plain data, independent of how it is solved.

:class:`EpochProgram` holds everything the SDP of Thm 4.2 / Thm 5.1 / Cor 6.1 / Cor 6.2 needs
after linearization: the current state, the per-robot step and turn radii, the shape term,
the goal term, the objective and the linear matrix inequalities as :class:`LinearGraph`
models with their thresholds. A formulation (see ``coordinator.formulations``) turns it into
a solver call; the reference one writes it in cvxpy as the paper does.

Decision vector x = (dq_1x, dq_1y, ..., dq_nx, dq_ny, [dtheta_1..dtheta_n]); for a 3-D team
(positions of three coordinates) x = (dq_1x, dq_1y, dq_1z, ..., dq_nz), without headings.

Besides the paper's LMIs a program may carry half-plane rows G x >= h (coordinator.separation)
that certify pairwise clearance over the step for every obstacle motion within its bounds,
and may be the safety program: maximize the smallest of those margins instead of the
objective.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

import numpy as np
import scipy.sparse as sp

from .graphs import LinearGraph
from .separation import Separation

MARGIN_CAP = 10.0  # m: the safety program's margin variable is bounded by this


@dataclass(frozen=True)
class LMI:
    """lambda_2(L(k+1)) >= threshold for the linearized Laplacian of ``graph``.

    For 'proximity' the graph holds the *deficits* 1 - f_P over robot-robot and
    robot-obstacle pairs, and lambda_2(L_P) = N - lambda_max(D) (DESIGN.md 1.3).
    ``variable`` marks the coverage LMI when lambda_2(G_D) is maximized: the threshold is
    then a decision variable t >= threshold.
    """

    name: str
    graph: LinearGraph
    threshold: float
    variable: bool = False


@dataclass(frozen=True)
class ShapeTerm:
    """Free orientation: disparity A q (A from Thm 4.1, sparse). Fixed orientation:
    (q - mean(q)) - alpha c, with c the centred shape rotated by theta (flattened)."""

    free: bool
    A: object | None = None
    c: np.ndarray | None = None
    theta: float | None = None
    max_scale: float = np.inf
    min_scale: float = 0.0  # a floor on alpha (coordinator.liveness: lanes keep the formation's size)

    @cached_property
    def triplets(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(row, col, value) of A's nonzeros (free orientation), computed once per term."""
        A = sp.coo_matrix(self.A)
        return A.row, A.col, A.data

    def disparity(self, q: np.ndarray) -> np.ndarray:
        """A q (free orientation) from the triplets: scipy's product costs more at small sizes."""
        r, c, v = self.triplets
        return np.bincount(r, v * q[c], minlength=self.A.shape[0])


@dataclass(frozen=True)
class EpochProgram:
    """The linearized program of one epoch (all arrays read as described in the module)."""

    name: str
    positions: np.ndarray  # (n, dim) current, dim 2 or 3
    headings: np.ndarray | None  # (n,) current or None
    step_radius: np.ndarray  # (n,) metres: max ||dq_i||
    turn_radius: np.ndarray | None  # (n,) radians: max |dtheta_i|
    shape: ShapeTerm | None
    shape_gain: float
    goal_weights: np.ndarray | None  # (n,) normalized to sum 1
    goal: np.ndarray | None  # (dim,)
    goal_gain: float
    objective: str | Callable
    scale_gain: float
    coverage_objective_gain: float
    smoothing_gain: float
    lmis: tuple[LMI, ...]
    solver_options: dict = field(default_factory=dict)
    # pairwise clearance rows G x >= h (coordinator.separation), or None
    separation: Separation | None = None
    # soft standoff rows G x + slack >= h, slack >= 0, each metre of slack costing
    # standoff_gain (coordinator.separation.standoff), or None
    standoff: Separation | None = None
    standoff_gain: float = 0.0
    # soft aiming rows G x + slack >= h, slack >= 0, each radian or metre of slack costing
    # aim_gain (coordinator.aim: sensors turned toward a target), or None
    aim: Separation | None = None
    aim_gain: float = 0.0
    # the safety program: maximize s with G x - s >= h (s <= MARGIN_CAP) instead of the
    # objective, on the robot-obstacle rows only when margin_obstacles_only (the robot-robot
    # rows stay G x >= h: both robots obey, only obstacles need the margin); the LMIs stay
    # constraints
    maximize_margin: bool = False
    margin_obstacles_only: bool = False
    # a re-linearization (sequential convex programming): ``positions`` is then the point
    # start + c the graphs were linearized at, the decision is the change from it, and the
    # speed and turn limits bound the whole step, |c_i + dq_i| <= step_radius_i
    step_centre: np.ndarray | None = None  # (n, dim) m
    turn_centre: np.ndarray | None = None  # (n,) rad
    # a time.perf_counter() value (real time: when the decision must be made): a formulation
    # that iterates (the cutting planes) returns its current point once it is past, and the
    # exact check judges that point as it judges any
    deadline: float | None = None

    @property
    def n(self) -> int:
        return self.positions.shape[0]

    @property
    def dim(self) -> int:
        return self.positions.shape[1]

    @property
    def nvar(self) -> int:
        return (self.dim + (1 if self.headings is not None else 0)) * self.n

    def soft_rows(self) -> tuple[tuple[str, Separation, float], ...]:
        """(term name, rows, gain) of every soft row set in the objective: G x + slack >= h,
        slack >= 0, gain per unit of slack."""
        sets = (("standoff", self.standoff, self.standoff_gain), ("aim", self.aim, self.aim_gain))
        return tuple((k, rows, g) for k, rows, g in sets if rows is not None and len(rows) and g > 0)


@dataclass(frozen=True)
class Solution:
    """What a formulation returns. ``x`` is None unless status is 'optimal', 'inaccurate'
    or 'deadline'.

    status: 'optimal', 'inaccurate' (solved to reduced accuracy), 'infeasible', 'unbounded',
    'error', or 'deadline' (stopped at the decision's deadline; ``x``, where the solver had
    one, is its last iterate: it need satisfy no constraint of the program and has no
    terms, only the exact check can certify its step). Terms: the objective's parts at the
    solution.
    """

    status: str
    x: np.ndarray | None
    alpha: float | None = None
    coverage_t: float | None = None
    terms: dict = field(default_factory=dict)
    iterations: int | None = None
    build_ms: float = 0.0
    solve_ms: float = 0.0
    message: str = ""
    # lambda_2 of linearized Laplacians at x that the formulation computed anyway, or a
    # lower bound it proved, clear of the active tolerance (by LMI name); the controller
    # computes the others
    linearized: dict = field(default_factory=dict)
    margin: float | None = None  # the safety program's s at the solution
    # (metres) by which the standoff rows are violated at the solution, summed
    standoff_violation: float | None = None


@dataclass
class DecisionVariables:
    """Handed to a user-supplied objective: cvxpy expressions of the next state.

    positions: (n, dim) expression of q(k+1); headings: (n,) or None; alpha: the formation
    scale (fixed orientation) or None; coverage: t (when maximizing lambda_2(G_D)) or None.
    """

    positions: object
    headings: object | None
    alpha: object | None
    coverage: object | None
    step: object
