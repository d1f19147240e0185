"""The parameters of a scenario's ``[controller]`` and ``[liveness]`` tables: what the
coordinator's programs and its liveness layer are configured with.

They belong to the shared layer, beside the scenario format they are read from, so that
loading and checking a scenario needs no role. The coordinator imports them from here:
``sdpteam.coordinator.ControllerParams`` is this module's class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Literal

from sdpteam.errors import InvalidInput

Objective = Literal["none", "max_scale", "max_coverage"]
RELAX = ("shape", "none")
#: the most windows in a row a robot may hold with the certificates still covering it
#: ([world] late_windows; each grows a mover's reach by its speed times dt)
MAX_LATE_WINDOWS = 20


def positive(value: float, name: str, *, allow_zero: bool = False) -> float:
    """``value`` as a float, refused (InvalidInput naming ``name``) when NaN, negative or,
    unless ``allow_zero``, zero."""
    v = float(value)
    if math.isnan(v) or v < 0 or (v == 0 and not allow_zero):
        raise InvalidInput(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value}")
    return v


@dataclass(frozen=True)
class ControllerParams:
    """Gains and thresholds of the per-epoch program. Units in brackets.

    Sigmoid gains [1/m] (directional: [1/m] and [1/rad]) set how sharp the edge weights are.
    The network sigmoid is centred ``network_offset`` metres inside each pair's range and the
    coverage sigmoid ``coverage_offset_range`` metres / ``coverage_offset_angle`` radians
    inside the cone, so that their certificates mean real connectivity / coverage
    (DESIGN.md section 1.4); ``check_gain_rules`` states the rule.

    smoothing_gain: weight of sum_i ||dq_i|| (m) added to the objective (0: the paper's
    objective). A small value picks the shortest among equally good steps, which removes
    chattering when the objective is flat (e.g. a saturated lambda_2(G_D)).

    objective: Gamma, one of "none", "max_scale" (needs a fixed orientation), "max_coverage"
    (needs targets), or a callable ``f(v: DecisionVariables) -> cvxpy expression``.
    formulation: how the program is solved: "auto" (the default for the team's size, see
    coordinator.formulations.default_formulation), "cvxpy_dense" (the paper's form in
    cvxpy, the reference), "clarabel_dense" or "clarabel_sparse".
    standoff_time (s), standoff_gain (1/m): the nominal program pays standoff_gain for each
    metre a robot comes closer to a moving obstacle than its tolerance plus
    standoff_time * the obstacle's max_speed, so the team gives way early; a planning aid
    outside the certificate (0 turns it off).
    aim_gain (1/rad, 1/m): the nominal and re-acquisition programs pay aim_gain for each
    radian a robot's directional sensor points away from the target it can cover soonest
    (beyond the cone's certified half-width) and each metre it is out of that target's
    range (coordinator.aim); a planning aid outside the certificate (0 turns it off).
    threat_time (s): when a moving obstacle is within its tolerance plus threat_time times its
    max_speed of a robot, the nominal program drops its network LMI and a step failing only
    connectivity is taken (reported uncertified); 0 keeps connectivity always, with
    pincer_time 0.
    pincer_time (s): the same, earlier, when two such obstacles are within their tolerance
    plus pincer_time times their max_speed of one robot from directions more than the
    capture angle 2 acos(V / v) apart (V the faster one's max_speed, v the robot's): no
    direction then takes the robot away from both (0 turns it off).
    orientation: "free" (shape up to any rotation, Thm 4.1), "toward_goal" (fixed each epoch
    toward the waypoint, paper section VII), or a fixed angle in radians. Within
    ``orientation_hold_radius`` metres of the waypoint the toward-goal orientation is held
    at its last value (the direction to the goal is undefined at the goal).
    orientation_rate (rad/s): with a fixed orientation, how fast the shape's orientation may
    turn: each epoch it is the team's present best-fit orientation turned toward the one
    asked for by at most orientation_rate dt, so a team that must turn far turns as a body
    (robots on arcs around its centre) instead of robots crossing each other to their new
    places. inf (the default, the paper's): the orientation asked for at once.
    """

    shape_gain: float = 1.0
    goal_gain: float = 1.0
    scale_gain: float = 0.1
    coverage_objective_gain: float = 1.0
    smoothing_gain: float = 0.0
    objective: Objective | Callable = "none"
    orientation: str | float = "free"
    orientation_hold_radius: float = 1.0
    orientation_rate: float = math.inf
    proximity_gain: float = 10.0
    network_gain: float = 6.0
    network_offset: float = 1.0
    network_epsilon: float = 0.1
    coverage_gain: float = 10.0
    coverage_offset_range: float = 0.5
    coverage_offset_angle: float = 0.05
    coverage_epsilon: float = 0.05
    max_scale: float = math.inf
    # certified-step ladder: step scale factors tried in order, and the LMI margin added
    # on every retry (in units of the certificate's threshold)
    step_scales: tuple[float, ...] = (1.0, 0.5, 0.25, 0.1)
    retry_margin: float = 0.02
    # standoff from moving obstacles (s of each obstacle's declared max_speed; 0: none) and
    # the cost of each metre of intrusion into it (coordinator.separation.standoff)
    standoff_time: float = 2.0
    standoff_gain: float = 10.0
    # turning each directional sensor toward the target it can cover soonest (coordinator.aim)
    aim_gain: float = 1.0
    # safety before connectivity (coordinator.controller): within threat_time s of a mover's
    # max_speed of its tolerance, a robot may break the radio network to get away (0: never)
    threat_time: float = 0.25
    # ... and within pincer_time s of two movers that close in from opposite enough sides
    pincer_time: float = 1.0
    # exact checks the decision may spend on a searched step when no program's step
    # certifies (coordinator.controller.Controller._search; 0: no search)
    search_budget: int = 200
    formulation: str = "auto"
    solver_options: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in (
            "shape_gain", "goal_gain", "scale_gain", "coverage_objective_gain", "smoothing_gain",
            "network_offset", "coverage_offset_range", "orientation_hold_radius", "coverage_offset_angle", "retry_margin",
            "standoff_time", "standoff_gain", "aim_gain", "threat_time", "pincer_time",
        ):
            positive(getattr(self, name), f"controller.{name}", allow_zero=True)
        for name in ("proximity_gain", "network_gain", "network_epsilon", "coverage_gain",
                     "coverage_epsilon", "max_scale", "orientation_rate"):
            positive(getattr(self, name), f"controller.{name}")
        if not callable(self.objective) and self.objective not in ("none", "max_scale", "max_coverage"):
            raise InvalidInput(
                f"controller.objective: unknown {self.objective!r}; use none, max_scale, "
                "max_coverage or a callable"
            )
        if isinstance(self.orientation, str):
            if self.orientation not in ("free", "toward_goal"):
                raise InvalidInput(
                    f"controller.orientation: unknown {self.orientation!r}; use free, "
                    "toward_goal or an angle in radians"
                )
        elif not math.isfinite(float(self.orientation)):
            raise InvalidInput("controller.orientation: angle must be finite")
        if self.formulation not in ("auto", "cvxpy_dense", "clarabel_dense", "clarabel_sparse"):
            raise InvalidInput(f"controller.formulation: unknown {self.formulation!r}; use auto, "
                               "cvxpy_dense, clarabel_dense or clarabel_sparse")
        if isinstance(self.search_budget, bool) or not isinstance(self.search_budget, int) \
                or self.search_budget < 0:
            raise InvalidInput(f"controller.search_budget must be an integer >= 0, got {self.search_budget!r}")
        scales = tuple(float(s) for s in self.step_scales)
        if not scales or any(not 0 < s <= 1 for s in scales):
            raise InvalidInput("controller.step_scales: need a non-empty list of values in (0, 1]")
        object.__setattr__(self, "step_scales", scales)


@dataclass(frozen=True)
class LivenessParams:
    """The scenario's ``[liveness]`` section. Units in brackets.

    stall_time [s]: no progress for this long (goal not reached) is a stall.
    min_progress [m]: the drop of the objective J that counts as progress.
    shape_tolerance [1]: the largest shape error (relative residual) of a reached goal.
    route: plan the leader's waypoint around the static obstacles.
    lookahead [m]: how far along the route the waypoint may lie.
    resolution [m]: the route grid's cell size.
    relax: "shape" (the default: the column and lanes) or "none" (module docstring).
    """

    stall_time: float = 5.0
    min_progress: float = 0.25
    shape_tolerance: float = 0.1
    route: bool = True
    lookahead: float = 4.0
    resolution: float = 0.1
    relax: str = "shape"

    def __post_init__(self) -> None:
        for name in ("stall_time", "min_progress", "shape_tolerance", "lookahead", "resolution"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise InvalidInput(f"liveness.{name} must be a finite number > 0, got {v!r}")
        if not isinstance(self.route, bool):
            raise InvalidInput(f"liveness.route must be true or false, got {self.route!r}")
        if self.relax not in RELAX:
            raise InvalidInput(f"liveness.relax: unknown {self.relax!r}; use {' or '.join(RELAX)}")
