"""Exact (non-linearized) certificates, initial-state validation and gain rules.

The certificates (DESIGN.md sections 1.3, 1.4):
- proximity: lambda_2(G_P) >= N - 1 over N = n + m robots and obstacles. It implies every
  robot-robot and robot-obstacle pair is at least max(p_i, p_j) apart;
- network: lambda_2(G_N) >= eps_N over robots; with eps_N > n f_N(range) (the gain rule)
  it implies the true range graph (edge iff d_ij <= min(b_i, b_j)) is connected;
- coverage: lambda_2(G_D) >= eps_D over robots and targets; with the coverage gain rule it
  implies every target lies in some robot's cone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .graphs import (
    LinearGraph,
    count_components,
    cross_index,
    directional_graph,
    component_labels,
    fiedler,
    fiedler_lower_bound,
    gershgorin,
    laplacian,
    cross_pairs_within,
    node_components,
    network_graph,
    pair_index,
    pairs_within,
    proximity_deficits,
    sigmoid,
    wrap_angle,
)

# Pairs whose weight (network) or deficit (proximity) is certainly below TRUNCATION at the
# evaluated state are left out of the graphs. For the network this only lowers lambda_2; for
# proximity their deficits, at most N * TRUNCATION per node, are charged to the certificate
# (2 N TRUNCATION, by Gershgorin), so the certificate stays sound.
TRUNCATION = 1e-12
_LOG_TRUNC = float(np.log(1.0 / TRUNCATION))
DENSE_EIG_LIMIT = 400  # exact dense eigenvalues up to this many nodes; certified bounds beyond
# network and coverage lambda_2 past this many nodes: proven >= the threshold by a sparse
# LDL^T (graphs.fiedler_at_least) rather than computed densely (docs/performance.md, "How cost grows")
SPARSE_FIEDLER_NODES = 500
from .model import ControllerParams, RobotSpec
from .reach import obstacle_clearance, segment_min_distance, start_margin
from sdpteam.errors import InvalidInput


@dataclass(frozen=True)
class Certificate:
    """One certificate's exact value at a state. ``linearized`` is the value the solver's
    first-order model predicted for the same state (None where no solve took place), or a
    proven lower bound on it, clear of what counts as active, where the formulation proved
    it instead (an LMI left out as redundant, or a large slack network LMI)."""

    name: str
    value: float
    threshold: float
    linearized: float | None = None

    @property
    def margin(self) -> float:
        return self.value - self.threshold

    @property
    def passed(self) -> bool:
        return self.value >= self.threshold

    # pragma: no mutate start (reporting: the record's serialization)
    def to_dict(self) -> dict:
        return {
            "value": _num(self.value), "threshold": _num(self.threshold),
            "margin": _num(self.margin), "linearized": _num(self.linearized),
            "passed": self.passed,
        }
    # pragma: no mutate end


# pragma: no mutate start (reporting: the record's serialization)
def _num(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None
# pragma: no mutate end


@dataclass(frozen=True)
class Violation:
    """A reason a configuration or parameter set is refused. ``subject`` names the field,
    robot, pair or target ('r1', 'r1-o2', 'network_epsilon')."""

    kind: str
    subject: str
    message: str

    def __str__(self) -> str:
        return f"{self.kind} [{self.subject}]: {self.message}"


@dataclass(frozen=True)
class ValidationReport:
    violations: tuple[Violation, ...]
    certificates: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.violations

    def raise_if_invalid(self) -> None:
        if self.violations:
            raise InvalidInput("configuration refused:\n  " + "\n  ".join(map(str, self.violations)))

    def __str__(self) -> str:
        if self.ok:
            return "configuration valid: " + ", ".join(
                f"{c.name} lambda2={c.value:.4g} >= {c.threshold:.4g}" for c in self.certificates.values()
            )
        return "\n".join(map(str, self.violations))


class TeamArrays:
    """Per-robot parameters as arrays, built once from the RobotSpecs.

    floor: for a 3-D team, the height (m) of the ground it flies above, or None for none:
    each robot's centre must stay floor_tolerance = p_i / 2 above it (its body: the sphere
    of half its proximity tolerance, which two robots' bodies keep apart at their tolerance).
    """

    def __init__(self, robots: tuple[RobotSpec, ...], floor: float | None = None) -> None:
        self.ids = tuple(r.id for r in robots)
        if len(set(self.ids)) != len(self.ids):
            dup = next(i for i in self.ids if self.ids.count(i) > 1)
            raise InvalidInput(f"robot id {dup!r} appears twice")
        self.n = len(robots)
        self.proximity = np.array([r.proximity for r in robots])
        self.comm_range = np.array([r.comm_range for r in robots])
        self.max_speed = np.array([r.max_speed for r in robots])
        self.max_turn = np.array([r.max_turn_rate for r in robots])
        # (range, theta_min, theta_max, phi_min, phi_max) per robot, NaN rows without a sensor
        self.fov = np.array(
            [[r.fov.range, r.fov.theta_min, r.fov.theta_max, r.fov.phi_min, r.fov.phi_max]
             if r.fov else [np.nan] * 5 for r in robots]
        ).reshape(self.n, 5)
        # any robot with a cone, whatever its range (an unlimited range is a cone too)
        self.directional = any(r.fov is not None for r in robots)
        # each pair's squared radio range, min(b_i, b_j)^2 (n, n), for small teams' link checks
        self.range2 = (np.minimum(self.comm_range[:, None], self.comm_range[None]) ** 2
                       if self.n <= 64 else None)
        if floor is not None and not (isinstance(floor, (int, float)) and math.isfinite(floor)):
            raise InvalidInput(f"floor must be a finite height in metres or None, got {floor!r}")
        self.floor = None if floor is None else float(floor)
        self.floor_tolerance = 0.5 * self.proximity

    def floor_margin(self, positions: np.ndarray) -> np.ndarray:
        """Each robot's height above its floor tolerance (n,) m at ``positions`` (n, 3); +inf
        with no floor."""
        if self.floor is None:
            return np.full(len(positions), np.inf)
        return positions[:, 2] - self.floor - self.floor_tolerance


def decision_size(n: int, dim: int, headings: bool) -> int:
    """The length of the decision vector x = (dq_1, ..., dq_n, [dtheta_1..n]) of n robots
    in ``dim`` dimensions (2 or 3), with or without headings."""
    return dim * n + (n if headings else 0)


def build_graphs(
    team: TeamArrays,
    params: ControllerParams,
    positions: np.ndarray,
    headings: np.ndarray | None,
    obstacles: np.ndarray,
    obstacle_prox: np.ndarray,
    targets: np.ndarray,
    reach: float = 0.0,
    obstacle_radius: np.ndarray | None = None,
    target_radius: np.ndarray | None = None,
    sweep: np.ndarray | None = None,
    gradients: bool = True,
) -> dict[str, LinearGraph]:
    """The state-dependent graphs at a state (obstacles and targets as given: pass the
    centres of their discs at the end of the step). Keys: 'proximity' (the deficit graph,
    if n + m >= 2), 'network' (if n >= 2), 'coverage' (if there are targets).

    reach (m): how far any robot may move before the graphs are used again (the step radius
    for a linearization, 0 for an exact check); pairs are kept that could come within the
    truncation distance after such moves. obstacle_radius (m,), target_radius (u,): the
    radii of their discs (coordinator.reach): an obstacle's tolerance is raised by its
    radius, a target's cone shrunk by it, so a certificate that passes holds for every
    point of the discs. sweep (n + m,): per-body movement during the step, to raise the
    proximity tolerances of a linearization (graphs.proximity_deficits); None for the exact
    certificates, which use the true tolerances. gradients=False skips the first-order
    models of the proximity and network weights (exact evaluation only)."""
    n = positions.shape[0]
    nvar = decision_size(n, positions.shape[1], headings is not None)
    out = {}
    if n + obstacles.shape[0] >= 2:
        p_max = max(team.proximity.max(), obstacle_prox.max() if len(obstacle_prox) else 0.0)
        if obstacle_radius is not None and len(obstacle_radius):
            p_max += float(obstacle_radius.max())
        if sweep is not None:
            p_max += 2 * float(sweep.max())
        cutoff = p_max + 2 * reach + _LOG_TRUNC / params.proximity_gain
        out["proximity"] = proximity_deficits(
            positions, team.proximity, obstacles, obstacle_prox, params.proximity_gain, nvar,
            cutoff, obstacle_radius, sweep, gradients)
    if n >= 2:
        cutoff = (team.comm_range.max() - params.network_offset + 2 * reach
                  + _LOG_TRUNC / params.network_gain)
        out["network"] = network_graph(
            positions, team.comm_range, params.network_gain, params.network_offset, nvar, cutoff,
            gradients)
    if targets.shape[0]:
        out["coverage"] = directional_graph(
            positions, headings, team.fov, targets, params.coverage_gain,
            params.coverage_offset_range, params.coverage_offset_angle, nvar, target_radius,
        )
    return out


def thresholds(params: ControllerParams, graphs: dict[str, LinearGraph]) -> dict[str, float]:
    out = {}
    if "proximity" in graphs:
        out["proximity"] = graphs["proximity"].n_nodes - 1.0
    if "network" in graphs:
        out["network"] = params.network_epsilon
    if "coverage" in graphs:
        out["coverage"] = params.coverage_epsilon
    return out


def deficit_lambda_max(g: LinearGraph, deficits: np.ndarray | None = None,
                       split: float = 1e-3) -> float:
    """An upper bound on lambda_max of the full deficit Laplacian, exact up to the
    truncation charge 2 N TRUNCATION for up to DENSE_EIG_LIMIT nodes.

    Beyond that: deficits above ``split`` form blocks (connected components) whose
    lambda_max is computed densely; the rest is bounded by Gershgorin (2 x its largest row
    sum); Weyl's inequality adds the two. A sound bound, never an estimate.
    """
    w = g.weight if deficits is None else deficits
    N = g.n_nodes
    charge = 2.0 * N * TRUNCATION
    if N <= DENSE_EIG_LIMIT or len(w) == 0:
        if len(w) == 0:
            return charge
        return float(np.linalg.eigvalsh(laplacian(N, g.edges, w))[-1]) + charge
    big = w > split  # pragma: no mutate (> vs >= at the split: either side is exact or bounded)
    rest = gershgorin(N, g.edges[~big], w[~big])
    return _blocks_lambda_max(N, g.edges[big], w[big]) + rest + charge


def _blocks_lambda_max(N: int, edges: np.ndarray, w: np.ndarray) -> float:
    """lambda_max of the Laplacian of (edges, w), exactly: the largest of its connected
    components'. Each component's Gershgorin bound (2 x its largest weighted degree) is an
    upper bound on its lambda_max, so components are solved largest bound first and the
    search stops once no bound left exceeds the largest value found: the result is that of
    solving every component. Two-node components are 2 w, without an eigensolve."""
    if len(w) == 0:
        return 0.0
    labels = component_labels(N, edges)
    comp = labels[edges[:, 0]]
    degree = np.bincount(edges.ravel(), np.repeat(w, 2), minlength=N)
    bound = np.zeros(labels.max() + 1)
    np.maximum.at(bound, labels, 2.0 * degree)
    top = 0.0
    order = np.argsort(comp, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(comp[order])) + 1)
    for c in np.argsort(-bound[comp[[grp[0] for grp in groups]]], kind="stable"):
        sel = groups[c]
        if bound[comp[sel[0]]] <= top:
            break  # no component left can have a larger lambda_max
        sub = edges[sel]
        if len(sel) == 1:
            top = max(top, 2.0 * float(w[sel[0]]))
            continue
        nodes, local = np.unique(sub.ravel(), return_inverse=True)
        L = laplacian(len(nodes), local.reshape(-1, 2), w[sel])
        top = max(top, float(np.linalg.eigvalsh(L)[-1]))
    return top


def graph_value(name: str, g: LinearGraph, weights: np.ndarray | None = None,
                threshold: float | None = None) -> float:
    """lambda_2 of the graph's Laplacian (for proximity: N - the deficit bound).

    Past SPARSE_FIEDLER_NODES nodes, with the certificate's ``threshold`` given: the
    threshold itself, proven a lower bound by one sparse factorization
    (graphs.fiedler_lower_bound), instead of the dense O(N^3) eigenvalues; those are
    computed only when it cannot be proven."""
    if name == "proximity":
        return g.n_nodes - deficit_lambda_max(g, weights)
    if threshold is not None and g.n_nodes > SPARSE_FIEDLER_NODES:
        w = g.weight if weights is None else weights
        bound = fiedler_lower_bound(g.n_nodes, g.edges, w, threshold)
        if bound is not None:
            return bound
    return fiedler(g.laplacian(weights))


def exact_certificates(
    graphs: dict[str, LinearGraph], thr: dict[str, float]
) -> dict[str, Certificate]:
    return {k: Certificate(k, graph_value(k, g, threshold=thr[k]), thr[k]) for k, g in graphs.items()}


def check_gain_rules(team: TeamArrays, params: ControllerParams, n_targets: int,
                     shape_norm: float | None) -> list[Violation]:
    """Rules without which a passing certificate would not mean what it says."""
    out = []
    n = team.n
    if n >= 2:
        f_at_range = float(sigmoid(np.array(-params.network_gain * params.network_offset)))
        bound = n * f_at_range
        if params.network_epsilon <= bound:
            out.append(Violation(
                "gain_rule", "network_epsilon",
                f"network_epsilon={params.network_epsilon:g} <= n*f_N(range) = {n}*"
                f"{f_at_range:.4g} = {bound:.4g}: lambda2(G_N) could pass with the radio "
                f"graph disconnected. Raise network_epsilon above {bound:.4g}, or raise "
                f"network_gain*network_offset (now {params.network_gain * params.network_offset:g})",
            ))
    if n_targets:
        if not team.directional:
            out.append(Violation("coverage", "robots", "targets given but no robot has a fov"))
        off = min(params.coverage_offset_range, params.coverage_offset_angle)
        f_out = float(sigmoid(np.array(-params.coverage_gain * off)))
        N = n + n_targets
        bound = N * n * f_out / (N - 1)
        if params.coverage_epsilon <= bound:
            out.append(Violation(
                "gain_rule", "coverage_epsilon",
                f"coverage_epsilon={params.coverage_epsilon:g} <= N n f_D(out)/(N-1) = "
                f"{bound:.4g}: lambda2(G_D) could pass with a target outside every cone. "
                f"Raise coverage_epsilon above {bound:.4g}, or raise coverage_gain*"
                f"min(coverage_offset_range, coverage_offset_angle) (now {params.coverage_gain * off:g})",
            ))
    if params.objective == "max_scale":
        if params.orientation == "free":
            out.append(Violation("objective", "objective",
                                 "max_scale needs a fixed orientation (toward_goal or an angle)"))
        elif shape_norm is not None and not math.isfinite(params.max_scale) \
                and params.shape_gain * shape_norm <= params.scale_gain:
            out.append(Violation(
                "gain_rule", "scale_gain",
                f"scale_gain={params.scale_gain:g} >= shape_gain*|shape| = "
                f"{params.shape_gain * shape_norm:.4g}: the scale would grow without bound; "
                "lower scale_gain or set max_scale",
            ))
    if params.objective == "max_coverage" and not n_targets:
        out.append(Violation("objective", "objective", "max_coverage needs at least one target"))
    return out


def configuration_violations(
    team: TeamArrays,
    positions: np.ndarray,
    headings: np.ndarray | None,
    obstacle_ids: tuple[str, ...],
    obstacles: np.ndarray,
    obstacle_prox: np.ndarray,
    target_ids: tuple[str, ...],
    targets: np.ndarray,
    graphs: dict[str, LinearGraph],
    certs: dict[str, Certificate],
) -> list[Violation]:
    """Name every pair, robot and target at which a state fails a certificate."""
    out: list[Violation] = []
    ids = team.ids
    n = len(ids)
    # pairwise distances, computed directly (not through the graphs)
    for i in range(n):
        for j in range(i + 1, n):
            d = float(np.linalg.norm(positions[i] - positions[j]))
            p = max(team.proximity[i], team.proximity[j])
            if d < p:
                out.append(Violation("proximity", f"{ids[i]}-{ids[j]}",
                                     f"robots {d:.3f} m apart, below tolerance {p:.3f} m"))
        for k, oid in enumerate(obstacle_ids):
            d = float(np.linalg.norm(positions[i] - obstacles[k]))
            p = max(team.proximity[i], obstacle_prox[k])
            if d < p:
                out.append(Violation("proximity", f"{ids[i]}-{oid}",
                                     f"robot and obstacle {d:.3f} m apart, below tolerance {p:.3f} m"))
    for i in np.flatnonzero(team.floor_margin(positions) < 0):
        out.append(Violation("floor", ids[i], f"robot {positions[i, 2]:.3f} m high, below the floor "
                             f"{team.floor:g} m plus its body {team.floor_tolerance[i]:.3f} m (p/2)"))
    c = certs.get("proximity")
    if c is not None and not c.passed and not any(v.kind == "proximity" for v in out):
        g = graphs["proximity"]
        deficit = g.laplacian()
        vals, vecs = np.linalg.eigh(deficit)
        node = int(np.argmax(np.abs(vecs[:, -1])))
        names = ids + obstacle_ids
        out.append(Violation(
            "proximity", names[node],
            f"crowded: lambda2(G_P)={c.value:.4f} < N-1={c.threshold:g} though every pair is "
            f"apart; the neighbours' deficits around {names[node]} sum to "
            f"{deficit[node, node]:.3f} (lambda_max of the deficit Laplacian {vals[-1]:.3f} > 1). "
            "Spread the team or raise proximity_gain",
        ))
    c = certs.get("network")
    if c is not None:
        pr = pairs_within(positions, float(team.comm_range.max()) + 1e-9)  # pragma: no mutate (candidates: in_range decides)
        b = np.minimum(team.comm_range[pr[:, 0]], team.comm_range[pr[:, 1]])
        in_range = np.linalg.norm(positions[pr[:, 0]] - positions[pr[:, 1]], axis=1) <= b
        comps = node_components(len(ids), pr[in_range])
        if len(comps) > 1:
            groups = "; ".join("{" + ", ".join(ids[v] for v in comp) + "}" for comp in comps)
            out.append(Violation("network", "robots",
                                 f"radio range graph is disconnected into {len(comps)} groups: {groups}"))
        elif not c.passed:
            out.append(Violation("network", "robots",
                                 f"lambda2(G_N)={c.value:.4g} < network_epsilon={c.threshold:g}; "
                                 "bring robots closer or lower network_epsilon (mind the gain rule)"))
    c = certs.get("coverage")
    if c is not None:
        for k, tid in enumerate(target_ids):
            rel = targets[k] - positions
            dist = np.linalg.norm(rel, axis=1)
            bearing = wrap_angle(np.arctan2(rel[:, 1], rel[:, 0]) - headings)
            inside = (dist <= team.fov[:, 0]) & (bearing >= team.fov[:, 1]) & (bearing <= team.fov[:, 2])
            if rel.shape[1] == 3:  # and within the elevation band
                elev = np.arctan2(rel[:, 2], np.hypot(rel[:, 0], rel[:, 1]))
                inside &= (elev >= team.fov[:, 3]) & (elev <= team.fov[:, 4])
            if not inside.any():
                out.append(Violation("coverage", tid, "target lies in no robot's sensing cone"))
        if not c.passed and not any(v.kind == "coverage" for v in out):
            out.append(Violation("coverage", "targets",
                                 f"lambda2(G_D)={c.value:.4g} < coverage_epsilon={c.threshold:g}: "
                                 "targets sit too near the cone edges; aim the sensors"))
    return out


CLEARANCE_HORIZON = 1.0  # m: the swept clearance is exact below this margin (large teams)


def _clearance_pairs(a: np.ndarray, b: np.ndarray | None, reach: float):
    """The pairs the swept clearance evaluates, and the margin all the others keep: every
    pair for up to 4096 pairs (margin +inf), else those starting within reach +
    CLEARANCE_HORIZON (a pair starting further keeps CLEARANCE_HORIZON throughout)."""
    k, kb = a.shape[0], a.shape[0] if b is None else b.shape[0]
    if k * kb <= 4096:  # pragma: no mutate (either side of the switch is exact below the horizon)
        return (pair_index(k) if b is None else cross_index(k, kb)), np.inf
    radius = reach + CLEARANCE_HORIZON
    p = pairs_within(a, radius) if b is None else cross_pairs_within(a, b, radius)  # pragma: no mutate (cross_pairs_within(a, None) is pairs_within(a))
    return (p[:, 0], p[:, 1]), CLEARANCE_HORIZON


def _link_components(team: TeamArrays, start: np.ndarray, end: np.ndarray) -> int:
    """Connected components of the links in range at both ``start`` and ``end``."""
    n = start.shape[0]
    if n <= 64:  # pragma: no mutate (either side of the switch is exact)
        b2 = team.range2
        d0 = start[:, None] - start[None]
        d1 = end[:, None] - end[None]
        return count_components(((d0 * d0).sum(-1) <= b2) & ((d1 * d1).sum(-1) <= b2))
    pairs = pairs_within(start, float(team.comm_range.max()) + 1e-9)
    i, j = pairs[:, 0], pairs[:, 1]
    b = np.minimum(team.comm_range[i], team.comm_range[j])
    ok = (np.linalg.norm(start[i] - start[j], axis=1) <= b) & (np.linalg.norm(end[i] - end[j], axis=1) <= b)
    return len(node_components(n, pairs[ok]))


def _worst(values) -> float:
    """The smallest of several arrays of margins; -inf if any is NaN (a NaN margin is a
    failed check, never one that min() skips)."""
    arrs = [np.atleast_1d(np.asarray(v, float)) for v in values]  # pragma: no mutate (margins are floats)
    allv = np.concatenate(arrs) if arrs else np.zeros(0)  # pragma: no mutate (callers always pass at least one array)
    if np.isnan(allv).any():
        return -np.inf
    return float(allv.min(initial=np.inf))  # pragma: no mutate (never empty: see above)


def _obstacle_margins(team: TeamArrays, start: np.ndarray, move: np.ndarray | None, obstacles,
                      lead: float, dt: float, i: np.ndarray, k: np.ndarray) -> np.ndarray:
    """reach.obstacle_clearance of the pairs (robot i, obstacle k), robots moving by ``move``
    (None: holding) over [lead, lead + dt], exact where it is below CLEARANCE_HORIZON.

    Every pair first gets the speed disc's bound for the robot anywhere within its step of
    its start: |s - o| - |step| - r0 - V (lead + dt) - tolerance (the disc's largest radius
    in the window), a lower bound on the exact one. Only the pairs where that is below
    CLEARANCE_HORIZON are evaluated exactly; the others keep it (at least the horizon).
    Pairs far apart, the usual case, cost a few array operations instead of the full bound."""
    tol = np.maximum(team.proximity[i], obstacles.proximity[k])
    rel = start[i] - obstacles.positions[k]
    out = (np.sqrt((rel * rel).sum(axis=1)) - obstacles.radius[k]
           - obstacles.max_speed[k] * (lead + dt) - tol)
    if move is not None:
        out -= np.sqrt((move * move).sum(axis=1))[i]
    # (NaN compares False: it stays, and counts as contact)
    close = np.flatnonzero(out < CLEARANCE_HORIZON)  # pragma: no mutate (< vs <= at the horizon: both exact below it)
    if len(close):
        ic, kc = i[close], k[close]
        out[close] = obstacle_clearance(
            start[ic], np.zeros((len(ic), start.shape[1])) if move is None else move[ic], lead, dt,
            obstacles.positions[kc], obstacles.velocities[kc], obstacles.max_speed[kc],
            obstacles.max_accel[kc], obstacles.radius[kc], tol[close])
    return out


def swept_certificates(
    team: TeamArrays,
    start: np.ndarray,
    end: np.ndarray,
    obstacles,
    lead: float,
    dt: float,
    hold_robust: bool = True,
) -> dict[str, Certificate]:
    """Checks over the whole window of the step, not only at its end. Robots move in
    straight lines from ``start`` to ``end`` (n, dim) over [lead, lead + dt] after the
    observation; ``obstacles`` (coordinator.model.Obstacles, as observed) may move in any
    way within their declared bounds (coordinator.reach):

    - 'clearance': a lower bound, exact for every such motion, on min over the window and
      over every robot-robot and robot-obstacle pair of distance - max(p_i, p_j), in
      metres, and (with a floor) of each robot's height above its floor tolerance;
      threshold 0. With ``hold_robust`` each robot-robot pair is also checked with
      either robot holding instead of moving (a robot whose command comes late, or whose
      agent dies mid-epoch, holds: the others' step must be safe either way);
    - 'range_links': 0 when the radio links in range at both ends of the step (hence, by
      convexity of distance along straight motion, throughout it) connect the team;
      otherwise minus the number of extra components. Threshold 0.

    Up to 4096 pairs of a kind every pair is evaluated. Beyond, only pairs that start
    closer than max p + both bodies' largest moves + CLEARANCE_HORIZON (KD-tree): every
    other pair keeps at least CLEARANCE_HORIZON of margin throughout, so the clearance is
    exact below CLEARANCE_HORIZON and reported as that lower bound above it. A
    robot-obstacle pair whose cheap bound (_obstacle_margins) already clears the horizon
    is not evaluated further either: above the horizon the value is a lower bound.
    """
    n = start.shape[0]
    out = {}
    margins = [np.inf]
    move = end - start
    p_max = max(team.proximity.max(initial=0.0), obstacles.proximity.max(initial=0.0))
    reach = float(np.sqrt((move * move).sum(axis=1)).max(initial=0.0))
    if n >= 2:
        (i, j), floor = _clearance_pairs(start, None, p_max + 2 * reach)
        r0, dr = start[i] - start[j], move[i] - move[j]
        p_ij = np.maximum(team.proximity[i], team.proximity[j])
        if hold_robust:  # both move, j holds, i holds: one evaluation
            r0, dr, p_ij = (np.concatenate([r0, r0, r0]), np.concatenate([dr, move[i], -move[j]]),
                            np.concatenate([p_ij, p_ij, p_ij]))
        margins += [floor, reach_margin(r0, dr, p_ij)]
    m = len(obstacles)
    if m and n:
        horizon = lead + dt
        obs_reach = float((obstacles.radius + obstacles.max_speed * horizon).max())
        (i, k), floor = _clearance_pairs(start, obstacles.positions, p_max + reach + obs_reach)
        margins += [floor, _obstacle_margins(team, start, move, obstacles, lead, dt, i, k)]
    with_floor = team.floor is not None and n
    if with_floor:  # a straight path is lowest at one of its ends
        margins += [team.floor_margin(start), team.floor_margin(end)]
    if n + m >= 2 or with_floor:
        out["clearance"] = Certificate("clearance", _worst(margins), 0.0)
    if n >= 2:
        count = _link_components(team, start, end)
        out["range_links"] = Certificate("range_links", -(count - 1.0), 0.0)
    return out


def hold_clearance(team: TeamArrays, start: np.ndarray, obstacles, lead: float,
                   dt: float) -> np.ndarray:
    """Each robot's clearance (n,) m from every obstacle, for every motion within the bounds,
    and from the floor (TeamArrays.floor_margin), if it holds at ``start`` over the window
    instead of stepping (+inf where no obstacle can come within CLEARANCE_HORIZON). With the hold-robust robot-robot checks this says whether
    an unplanned hold (a late command, an agent dying mid-epoch) is covered too."""
    n, m = start.shape[0], len(obstacles)
    out = team.floor_margin(start) if n else np.full(n, np.inf)
    if not (n and m):
        return out
    p_max = max(team.proximity.max(initial=0.0), obstacles.proximity.max(initial=0.0))  # pragma: no mutate (both non-empty here; a larger p only adds candidates)
    reach = float((obstacles.radius + obstacles.max_speed * (lead + dt)).max())
    (i, k), _ = _clearance_pairs(start, obstacles.positions, p_max + reach)
    if len(i):
        c = _obstacle_margins(team, start, None, obstacles, lead, dt, i, k)
        # a NaN (no valid bound gives one: Obstacles refuses infinite speeds) counts as contact
        np.minimum.at(out, i, np.where(np.isnan(c), -np.inf, c))  # pragma: no mutate (a guard no valid input reaches)
    return out


def extension_clearance(team: TeamArrays, start: np.ndarray, end: np.ndarray, obstacles,
                        lead: float, dt: float, windows: int = 1) -> np.ndarray:
    """Each robot's clearance (n,) m if its drive continues its step for ``windows`` windows
    more (its next commands late): the straight motion from ``end`` by ``windows`` times
    ``end - start`` over [lead + dt, lead + (1 + windows) dt] after the observation, against
    every obstacle for every motion within the bounds, and against every other robot j
    anywhere within max_speed_j (dt + u) of its window ``start`` (u: time into the windows
    after it): j's next window starts within its reach of this one's start, whatever it does
    (steps, holds or continues), so the bound holds for every other robot's choice; and
    above the floor all along (TeamArrays.floor_margin). +inf where no body can come within
    CLEARANCE_HORIZON."""
    n = start.shape[0]
    out = np.full(n, np.inf)
    if not n:
        return out
    if isinstance(windows, bool) or not isinstance(windows, (int, np.integer)) or windows < 1:
        raise InvalidInput(f"extension_clearance: windows must be a whole number >= 1, got {windows!r}")
    span = windows * dt
    move = end - start
    path = windows * move
    out = np.minimum(team.floor_margin(end), team.floor_margin(end + path))
    p_max = float(np.concatenate([team.proximity, obstacles.proximity]).max())
    reach = float(np.linalg.norm(path, axis=1).max())  # pragma: no mutate (a pre-filter radius: the whole array's norm only widens it)
    if n >= 2:
        v = team.max_speed
        (i, j), _ = _clearance_pairs(end, start, p_max + reach + (dt + span) * float(v.max()))
        keep = i != j
        i, j = i[keep], j[keep]
        if len(i):
            still = np.zeros((len(i), start.shape[1]))  # pragma: no mutate (a velocity read only with a finite max_accel; these are inf)
            c = obstacle_clearance(end[i], path[i], 0.0, span, start[j],
                                   still,  # pragma: no mutate (read only with a finite max_accel)
                                   v[j], np.full(len(i), np.inf), v[j] * dt,
                                   np.maximum(team.proximity[i], team.proximity[j]))
            np.minimum.at(out, i, np.where(np.isnan(c), -np.inf, c))  # pragma: no mutate (a guard no valid input reaches)
    if len(obstacles):
        obs_reach = float((obstacles.radius + obstacles.max_speed * (lead + dt + span)).max())
        (i, k), _ = _clearance_pairs(end, obstacles.positions, p_max + reach + obs_reach)
        if len(i):
            c = obstacle_clearance(end[i], path[i], lead + dt, span, obstacles.positions[k],
                                   obstacles.velocities[k], obstacles.max_speed[k],
                                   obstacles.max_accel[k], obstacles.radius[k],
                                   np.maximum(team.proximity[i], obstacles.proximity[k]))
            np.minimum.at(out, i, np.where(np.isnan(c), -np.inf, c))  # pragma: no mutate (a guard no valid input reaches)
    return out


def start_room(team: TeamArrays, start: np.ndarray, obstacles, lead: float,
               most: np.ndarray) -> np.ndarray:
    """Each obstacle's (m,) smallest margin, over the robots at their window ``start``, to its
    disc at the window start (``lead`` after the observation), clipped to [0, most]: how
    much it can be grown with no robot inside it. Static obstacles (max_speed 0) get 0."""
    m, n = len(obstacles), len(start)
    out = np.zeros(m)
    moving = np.flatnonzero(obstacles.max_speed > 0)
    if not (n and len(moving)):
        return out
    out[moving] = most[moving]
    p_max = max(team.proximity.max(), obstacles.proximity[moving].max())
    reach = float((obstacles.radius[moving] + obstacles.max_speed[moving] * lead + most[moving]).max())
    (i, k), _ = _clearance_pairs(start, obstacles.positions[moving], p_max + reach)
    if len(i):
        o = moving[k]
        margin = start_margin(start[i], obstacles.positions[o], obstacles.velocities[o],
                              obstacles.max_speed[o], obstacles.max_accel[o], obstacles.radius[o],
                              np.maximum(team.proximity[i], obstacles.proximity[o]), lead)
        np.minimum.at(out, o, np.where(np.isnan(margin), 0.0, margin))  # pragma: no mutate (a guard no valid input reaches)
    return np.clip(out, 0.0, None)


def reach_margin(r0: np.ndarray, dr: np.ndarray, tolerance: np.ndarray) -> np.ndarray:
    """min over the straight relative path r0 -> r0 + dr of distance - tolerance."""
    return segment_min_distance(r0, dr) - tolerance
