"""State-dependent graphs: sigmoid edge weights, their true gradients, and Laplacians.

Edge weights (DESIGN.md section 1.2), sigma(x) = 1 / (1 + exp(-x)):
- proximity (6), (15): f_P = sigma(gamma_P (d_ij - p_ij)), p_ij = max(p_i, p_j);
  obstacle-obstacle weight 1 (14);
- network (11): f_N = sigma(gamma_N (c_ij - d_ij)), c_ij = min(b_i, b_j) - offset (the
  sigmoid centred inside the range, section 1.4);
- directional (25): f_D = sigma(-gamma_D D1) sigma(-gamma_D D2) sigma(-gamma_D D3) with
  D1 = d - (range - off_r), D2 = theta_ij - (theta_max - off_a),
  D3 = (theta_min + off_a) - theta_ij; robot-robot weight 1, target-target 0 (23).

Each builder returns a :class:`LinearGraph`: the weights at the linearization point and
their gradient with respect to the decision vector x = (dq_1x, dq_1y, ..., dq_nx, dq_ny,
[dtheta_1, ..., dtheta_n]); for a 3-D team x = (dq_1x, dq_1y, dq_1z, ..., dq_nz), without
headings. The proximity and network graphs take positions of either dimension (their
weights depend on distances only); directional sensing is planar. Obstacles and targets enter at their *predicted* positions
(current + velocity * dt), so their known motion is exact and only the robots' own step is
linearized. Gradients are the true derivatives (eq. 8 as printed divides by d^2; it should
divide by d once).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
import scipy.sparse as sp
from scipy.special import expit

# a graph's Jacobian is kept dense up to this many entries (E x nvar), sparse beyond
DENSE_JACOBIAN_LIMIT = 200_000


def sigmoid(x: np.ndarray) -> np.ndarray:
    """Numerically stable logistic function."""
    return expit(np.asarray(x, dtype=float))


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class LinearGraph:
    """A weighted graph on ``n_nodes`` nodes with a first-order model of its weights.

    edges (E, 2) int node pairs; weight (E,) at the linearization point. The gradient of
    each weight involves at most two robots: ``ri``/``rj`` (E,) are the robots at the two
    ends (-1 where the end is an obstacle or target, or the weight is constant), and
    ``gi``/``gj`` (E, dim + 1) the derivatives with respect to that robot's position
    (x, y[, z]) and heading theta (a yaw in 3-D). ``n`` is the number of
    robots, ``dim`` the team's dimension (2 or 3) and ``nvar`` the length of the decision
    vector x = (dq_1, ..., dq_n, [dtheta_1..n]), dq_i of length dim. Node order: robots
    first, then obstacles/targets.
    """

    n_nodes: int
    edges: np.ndarray
    weight: np.ndarray
    ri: np.ndarray
    gi: np.ndarray
    rj: np.ndarray
    gj: np.ndarray
    n: int
    nvar: int
    model: bool = True  # False: weights only (no first-order model; see _constant)
    dim: int = 2

    @property
    def headings(self) -> bool:
        """Whether the decision vector carries headings after the positions."""
        return self.nvar > self.dim * self.n

    def _cols(self):
        """(edge index, column, value) triplets of d weight / d x (nonzeros only)."""
        E, D = len(self.weight), self.dim
        k = D + 1 if self.headings else D
        r = np.concatenate([self.ri, self.rj])
        g = np.concatenate([self.gi[:, :k], self.gj[:, :k]])
        col = np.empty((2 * E, k), int)
        for a in range(D):
            col[:, a] = D * r + a
        if k > D:
            col[:, D] = D * self.n + r
        at, j = np.nonzero((r >= 0)[:, None] & (g != 0))  # (row-major: the order of a mask)
        return at % E if E else at, col[at, j], g[at, j]

    @cached_property
    def jacobian(self):
        """d weight / d x, (E, nvar): a dense array for small graphs, CSR beyond
        DENSE_JACOBIAN_LIMIT entries (built once per graph)."""
        self._need_model()
        E = len(self.weight)
        r, c, v = self._cols()
        if E * self.nvar > DENSE_JACOBIAN_LIMIT:
            J = sp.csr_matrix((v, (r, c)), shape=(E, self.nvar))
            for a in (J.data, J.indices, J.indptr):
                a.setflags(write=False)
            return J
        J = np.bincount(r * self.nvar + c, v, minlength=E * self.nvar).reshape(E, self.nvar)
        J.setflags(write=False)
        return J

    def _need_model(self) -> None:
        if not self.model:
            raise ValueError("this graph holds weights only (built with gradients=False): "
                             "it has no first-order model to linearize with")

    @property
    def grad(self) -> sp.csr_matrix:
        """d weight / d x as a sparse (E, nvar) matrix (a copy)."""
        return sp.csr_matrix(self.jacobian, copy=True)

    def weights_at(self, x: np.ndarray) -> np.ndarray:
        """The linearized weights after step x."""
        return self.weight + self.jacobian @ np.asarray(x, float)

    def grad_dot(self, v: np.ndarray) -> np.ndarray:
        """grad^T v: the (nvar,) coefficients of x in sum_e v_e w_e(x); for v (E, k), the
        (k, nvar) coefficients of k such sums."""
        out = self.jacobian.T @ v
        return out if v.ndim == 1 else out.T

    def worst_change(self, step_radius: np.ndarray, turn_radius: np.ndarray | None) -> np.ndarray:
        """max |w_e(x) - w_e(0)| over steps with |dq_i| <= step_radius_i, |dtheta_i| <=
        turn_radius_i (E,)."""
        self._need_model()
        out = np.zeros(len(self.weight))
        for r, g in ((self.ri, self.gi), (self.rj, self.gj)):
            ok = r >= 0
            out[ok] += np.sqrt((g[ok, : self.dim] ** 2).sum(axis=1)) * step_radius[r[ok]]
            if turn_radius is not None:
                out[ok] += np.abs(g[ok, self.dim]) * turn_radius[r[ok]]
        return out

    def subgraph(self, sel: np.ndarray) -> "LinearGraph":
        """The graph of the edges ``sel`` on the nodes they touch, renumbered locally."""
        nodes = np.unique(self.edges[sel].ravel())
        local = np.searchsorted(nodes, self.edges[sel])
        return LinearGraph(len(nodes), local, self.weight[sel], self.ri[sel], self.gi[sel],
                           self.rj[sel], self.gj[sel], self.n, self.nvar, self.model, self.dim)

    def laplacian(self, weights: np.ndarray | None = None) -> np.ndarray:
        """Dense Laplacian (N, N) for the given (default: current) edge weights."""
        w = self.weight if weights is None else weights
        return laplacian(self.n_nodes, self.edges, w)


def _graph(n_nodes, edges, weight, ri, gi, rj, gj, n, nvar, dim=2) -> LinearGraph:
    E = len(weight)
    return LinearGraph(n_nodes, np.asarray(edges, int).reshape(E, 2), np.asarray(weight, float),
                       np.asarray(ri, int), np.asarray(gi, float).reshape(E, dim + 1),
                       np.asarray(rj, int), np.asarray(gj, float).reshape(E, dim + 1), n, nvar,
                       dim=dim)


def _constant(n_nodes: int, edges: np.ndarray, weight: np.ndarray, n: int, nvar: int,
              dim: int = 2) -> LinearGraph:
    """A graph whose weights do not depend on x."""
    none, zero = np.full(len(weight), -1), np.zeros((len(weight), dim + 1))
    return LinearGraph(n_nodes, edges, weight, none, zero, none, zero, n, nvar, model=False, dim=dim)


def _pair_gradient(w: np.ndarray, gamma: float, diff: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(E, dim + 1) gradient of sigma(gamma (c - d_ij)) with respect to robot i's position
    and heading, for weights w of pairs at offsets diff = q_i - q_j (E, dim), distances d
    (0 for coincident)."""
    D = diff.shape[1]
    g = np.zeros((len(w), D + 1))
    dw_dd = -gamma * w * (1.0 - w)
    safe = np.where(d > 0, d, 1.0)  # d/dq_i of d_ij = diff / d (0 where the pair coincides)
    g[:, :D] = (dw_dd / safe)[:, None] * diff
    return g


def laplacian(n_nodes: int, edges: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """L = diag(W 1) - W for an undirected weighted edge list (repeated edges add up)."""
    N = n_nodes
    if not len(edges):
        return np.zeros((N, N))
    i, j = edges[:, 0], edges[:, 1]
    w = np.asarray(weights, float)
    flat = np.concatenate([i * N + j, j * N + i, i * (N + 1), j * (N + 1)])
    return np.bincount(flat, np.concatenate([-w, -w, w, w]), minlength=N * N).reshape(N, N)


def gershgorin(n_nodes: int, edges: np.ndarray, w: np.ndarray) -> float:
    """2 x the largest weighted degree: an upper bound on lambda_max of the Laplacian."""
    if len(w) == 0:
        return 0.0
    rows = np.bincount(edges.ravel(), np.repeat(w, 2), minlength=n_nodes)
    return 2.0 * float(rows.max())


def component_labels(n_nodes: int, edges: np.ndarray) -> np.ndarray:
    """The connected component of each node (labels 0, 1, ...) of the graph ``edges``."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    adj = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n_nodes, n_nodes))
    return connected_components(adj, directed=False)[1]


def node_components(n_nodes: int, edges: np.ndarray) -> list[np.ndarray]:
    """The connected components (sorted node indices) of the graph with these edges."""
    label = component_labels(n_nodes, np.asarray(edges, int).reshape(-1, 2))
    order = np.argsort(label, kind="stable")
    return np.split(order, np.flatnonzero(np.diff(label[order])) + 1)


def count_components(adjacency: np.ndarray) -> int:
    """Number of connected components of the graph with this symmetric boolean adjacency
    matrix (k, k), k <= 64: a flood fill over bitmasks, far cheaper than scipy's csgraph
    at this size."""
    k = adjacency.shape[0]
    if k > 64:
        raise ValueError("count_components takes at most 64 nodes; use node_components")
    rows = (adjacency.astype(np.uint64) << np.arange(k, dtype=np.uint64)).sum(axis=1).tolist()
    rows = [int(r) for r in rows]
    left, count = (1 << k) - 1, 0
    while left:
        comp = frontier = left & -left  # lowest node not yet reached
        while frontier:
            low = frontier & -frontier
            frontier ^= low
            new = rows[low.bit_length() - 1] & ~comp
            comp |= new
            frontier |= new
        left &= ~comp
        count += 1
    return count


def edge_components(n_nodes: int, edges: np.ndarray) -> list[np.ndarray]:
    """Indices of ``edges`` grouped by the connected component they belong to."""
    if len(edges) == 0:
        return []
    comp = component_labels(n_nodes, edges)[edges[:, 0]]
    order = np.argsort(comp, kind="stable")
    return np.split(order, np.flatnonzero(np.diff(comp[order])) + 1)


def fiedler(L: np.ndarray) -> float:
    """lambda_2 of a Laplacian: the smallest eigenvalue on the complement of the ones vector
    (the lambda_min(J^T L J) of the LMIs); +inf for fewer than two nodes (nothing to
    connect). With nonnegative weights that is the second smallest eigenvalue. A linearized
    Laplacian can have negative weights and a negative eigenvalue: the ones vector's is 0 up
    to rounding, so an eigenvalue below -1e-9 ||L|| is the complement's and is returned."""
    if L.shape[0] < 2:
        return float("inf")
    vals = np.linalg.eigvalsh(L)
    if vals[0] < -1e-9 * max(1.0, abs(vals[-1])):
        return float(vals[0])
    return float(vals[1])


def sparse_laplacian(n_nodes: int, edges: np.ndarray, weights: np.ndarray) -> sp.csc_matrix:
    """L = diag(W 1) - W as a sparse (CSC) matrix (repeated edges add up)."""
    i, j = (edges[:, 0], edges[:, 1]) if len(edges) else (np.zeros(0, int), np.zeros(0, int))
    w = np.asarray(weights, float)
    W = sp.coo_matrix((np.concatenate([w, w]), (np.concatenate([i, j]), np.concatenate([j, i]))),
                      shape=(n_nodes, n_nodes)).tocsc()
    return (sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W).tocsc()


_U = float(np.finfo(float).eps)


def fiedler_at_least(L: sp.spmatrix, level: float) -> bool:
    """Whether lambda_2(L) >= ``level`` is *proven* for the Laplacian L (sparse, n >= 2),
    without a dense eigensolve. False: not proven (it may hold all the same).

    Factor A = L - (level + delta) I as P V D V^T P^T by a sparse LDL^T (qdldl: no
    pivoting, a fill-reducing order; V unit lower triangular). The product M = P V D V^T P^T
    of the computed factors has exactly the inertia of D (Sylvester). So if D has one
    negative entry and none zero, lambda_2(M) > 0. With E = A - M, Weyl's inequality gives

        lambda_2(L - level I) = lambda_2(M + E + delta I) >= delta - ||E||_2,

    and the claim is proven when a bound on ||E||_2 is at most delta. Elimination without
    pivoting, in any order of its inner products, has |E| <= gamma_k |V| |D| |V|^T
    componentwise (Higham, Accuracy and Stability of Numerical Algorithms, Thm 9.3), k the
    longest inner product. Its 2-norm is at most ||V |D|^1/2||_F^2 = sum V_ij^2 |d_j|, which
    costs one pass over the factor. gamma_2k is used for k (a margin for the variants),
    plus (gamma_n + u)(||L||_1 + level + delta) for forming L - (level + delta) I.

    The ones vector's eigenvalue of A is -(level + delta) < 0: that is the one negative
    entry. A second one means an eigenvalue of L below level + delta (or a breakdown of the
    elimination without pivoting), and then nothing is proven."""
    import qdldl

    n = L.shape[0]
    scale = float(abs(L).sum(axis=1).max())  # ||L||_1 = ||L||_inf >= ||L||_2
    delta = 1e-6 * max(scale, level)
    A = (L - (level + delta) * sp.identity(n, format="csc")).tocsc()
    try:
        F, d, _ = qdldl.Solver(sp.triu(A, format="csc"), upper=True).factors()
    except Exception:  # a zero pivot: no LDL^T without pivoting in this order
        return False
    d = np.asarray(d, float)
    if not np.isfinite(d).all() or (d == 0).any() or int((d < 0).sum()) != 1:
        return False
    F = sp.csr_matrix(F)
    k = 2 * (1 + int(np.diff(F.indptr).max(initial=0)))  # 2 x the longest row of V = I + F
    gamma = lambda m: m * _U / (1.0 - m * _U)  # noqa: E731
    size = float(np.abs(d).sum() + (F.multiply(F) @ np.abs(d)).sum())  # sum V_ij^2 |d_j|
    bound = gamma(k) * size + (gamma(n) + _U) * (scale + level + delta)
    return bool(bound * (1 + 1e-6) <= delta)


def light_edges(n_nodes: int, edges: np.ndarray, weights: np.ndarray, level: float) -> np.ndarray:
    """The edges of nonnegative weight at most level / (4 x the largest degree) (E,) bool:
    together they move lambda_2 by at most half of ``level`` (their Gershgorin mass)."""
    degree = int(np.bincount(np.asarray(edges, int).ravel(), minlength=n_nodes).max()) if len(weights) else 0
    return (weights >= 0.0) & (weights <= level / (4.0 * max(degree, 1)))


def droppable_edges(n_nodes: int, edges: np.ndarray, weights: np.ndarray, budget: float) -> np.ndarray:
    """Edges (E,) bool that may be left out of a Laplacian of nonnegative weights with the
    Laplacian of those left out below ``budget`` I: lightest first at each node, an edge
    goes when it fits in the budget / 2 of both of its ends. The weight left out at each
    node is then at most budget / 2, and a Laplacian is at most twice its degree matrix
    (their difference is the signless Laplacian, PSD)."""
    w = np.asarray(weights, float)
    E = len(w)
    if E == 0:
        return np.zeros(0, bool)
    node = np.asarray(edges, int).reshape(E, 2).ravel()  # incidence k: edge k // 2
    wk = np.repeat(np.maximum(w, 0.0), 2)  # an edge of negative weight is never left out
    order = np.lexsort((wk, node))
    sn, sw = node[order], wk[order]
    total = np.cumsum(sw)
    start = np.r_[0, np.flatnonzero(sn[1:] != sn[:-1]) + 1]
    before = np.repeat(total[start] - sw[start], np.diff(np.r_[start, 2 * E]))
    fits = np.zeros(2 * E, bool)
    fits[order] = total - before <= budget / 2.0
    return fits.reshape(E, 2).all(axis=1) & (w >= 0.0)


def fiedler_lower_bound(n_nodes: int, edges: np.ndarray, weights: np.ndarray,
                        level: float) -> float | None:
    """``level`` if lambda_2 >= level is proven for the Laplacian (fiedler_at_least: one
    sparse factorization, two at most), else None (the caller then computes lambda_2
    densely).

    Removing an edge of nonnegative weight lowers every eigenvalue or leaves it (L minus a
    PSD term), so a proof for the graph without some of them is a proof for the graph. It
    is tried first without the light edges, those of weight at most level / (4 x the
    largest degree), whose Gershgorin mass is at most half the level: within radio range,
    most of a large team's pairs weigh next to nothing, and the factor of the rest is
    several times sparser (10,000 robots: 74,000 of 361,000 edges, 0.14 s against 1.3 s).
    Only if that fails is the whole graph factored."""
    edges = np.asarray(edges, int).reshape(-1, 2)
    w = np.asarray(weights, float)
    if len(w):
        light = light_edges(n_nodes, edges, w, level)
        if light.any() and fiedler_at_least(
                sparse_laplacian(n_nodes, edges[~light], w[~light]), level):
            return float(level)
    if fiedler_at_least(sparse_laplacian(n_nodes, edges, w), level):
        return float(level)
    return None


@lru_cache(maxsize=32)
def pair_index(n: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.triu_indices(n, k=1)
    i.setflags(write=False)
    j.setflags(write=False)
    return i, j


@lru_cache(maxsize=32)
def cross_index(n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.repeat(np.arange(n), m), np.tile(np.arange(m), n)
    i.setflags(write=False)
    j.setflags(write=False)
    return i, j


def near_pairs(a: np.ndarray, b: np.ndarray | None, radius: float):
    """The pairs closer than ``radius`` as (i, j, diff): i < j within ``a`` when b is None,
    else a_i against b_j; diff (E, dim) = a_i - (a or b)_j (points of 2 or 3 coordinates). Every pair is tested for small
    sets, a KD-tree is used for large ones."""
    k = a.shape[0]
    other = a if b is None else b
    kb = other.shape[0]
    if k == 0 or kb == 0 or (b is None and k < 2):
        return np.zeros(0, int), np.zeros(0, int), np.zeros((0, a.shape[1]))
    if not np.isfinite(radius) or k * kb <= 4096:
        i, j = pair_index(k) if b is None else cross_index(k, kb)
        diff = a[i] - other[j]
        if np.isfinite(radius):
            near = (diff * diff).sum(axis=1) < radius * radius
            i, j, diff = i[near], j[near], diff[near]
        return i, j, diff
    from scipy.spatial import cKDTree
    if b is None:
        p = cKDTree(a).query_pairs(radius, output_type="ndarray")
        if not len(p):
            return np.zeros(0, int), np.zeros(0, int), np.zeros((0, a.shape[1]))
        p = np.sort(p, axis=1).astype(int)
        i, j = p[:, 0], p[:, 1]
    else:
        m = cKDTree(a).sparse_distance_matrix(cKDTree(b), radius, output_type="ndarray")
        i, j = m["i"].astype(int), m["j"].astype(int)
    return i, j, a[i] - other[j]


def pairs_within(points: np.ndarray, radius: float) -> np.ndarray:
    """All pairs (i, j), i < j, of rows of ``points`` (k, dim) closer than ``radius`` (m)."""
    i, j, _ = near_pairs(points, None, radius)
    return np.column_stack([i, j]).astype(int)


def cross_pairs_within(a: np.ndarray, b: np.ndarray, radius: float) -> np.ndarray:
    """All (i, j) with |a_i - b_j| < radius for a (n, dim), b (m, dim)."""
    i, j, _ = near_pairs(a, b, radius)
    return np.column_stack([i, j]).astype(int)


def proximity_deficits(
    robots: np.ndarray,
    robot_prox: np.ndarray,
    obstacles: np.ndarray,
    obstacle_prox: np.ndarray,
    gamma: float,
    nvar: int,
    cutoff: float = np.inf,
    inflation: np.ndarray | None = None,
    sweep: np.ndarray | None = None,
    gradients: bool = True,
) -> LinearGraph:
    """The deficit graph of G_P: edge weights 1 - f_P for robot-robot and robot-obstacle
    pairs closer than ``cutoff`` (m); obstacle-obstacle pairs have deficit 0.

    With D its Laplacian over the N = n + m nodes, L_P = N I - 1 1^T - D, so
    lambda_2(L_P) = N - lambda_max(D) (DESIGN.md section 1.3). ``grad`` is d deficit / d x.

    inflation (m,): metres added to each obstacle's pairs' tolerance, max(p_i, p_j) +
    inflation_j: the radius of the disc the obstacle may occupy (coordinator.reach), so that
    a pair that passes is apart from every point of the disc.

    sweep (n + m,): how far each body may move during the step (m), for a linearization
    only. Each pair's tolerance P is then raised to sqrt(P^2 + L^2 / 4), L the sum of the
    pair's sweeps: a straight relative path of length L whose ends are that far apart keeps
    at least P everywhere. The end-state constraint then looks ahead along the step, which
    keeps robots from being cornered at their tolerance by a body that follows them (the
    exact checks use the true tolerances; the separation rows certify the path itself).

    gradients=False leaves out the first-order model (an exact evaluation only needs the
    weights): the graph then has constant weights.
    """
    n, m = robots.shape[0], obstacles.shape[0]
    ri, rj, drr = near_pairs(robots, None, cutoff)
    oi, oj, dro = near_pairs(robots, obstacles, cutoff)
    ia = np.concatenate([ri, oi])
    ja = np.concatenate([rj, n + oj])
    prox = np.concatenate([robot_prox, obstacle_prox]) if m else np.asarray(robot_prox)
    diff = np.concatenate([drr, dro])
    d = np.sqrt((diff * diff).sum(axis=1))
    p = np.maximum(prox[ia], prox[ja])
    if inflation is not None and m:
        p[len(ri):] += inflation[oj]
    if sweep is not None:
        L = sweep[ia] + sweep[ja]
        p = np.sqrt(p * p + 0.25 * L * L)
    deficit = expit(gamma * (p - d))
    edges = np.column_stack([ia, ja])
    dim = robots.shape[1]
    if not gradients:
        return _constant(n + m, edges, deficit, n, nvar, dim)
    # deficit = 1 - f_P = sigma(gamma (p - d)): the same derivative form as f_N
    g = _pair_gradient(deficit, gamma, diff, d)
    return LinearGraph(n + m, edges, deficit, ia, g, np.where(ja < n, ja, -1), -g, n, nvar, dim=dim)


def proximity_graph(
    robots: np.ndarray,
    robot_prox: np.ndarray,
    obstacles: np.ndarray,
    obstacle_prox: np.ndarray,
    gamma: float,
    nvar: int,
) -> LinearGraph:
    """G_P itself over robots (n, dim) and obstacles (m, dim), every pair: weights f_P = 1 -
    deficit for robot-robot and robot-obstacle pairs, 1 for obstacle-obstacle pairs (14).
    The controller works with :func:`proximity_deficits`; this full graph is for checks."""
    d = proximity_deficits(robots, robot_prox, obstacles, obstacle_prox, gamma, nvar)
    n, m = robots.shape[0], obstacles.shape[0]
    oi, oj = pair_index(m) if m >= 2 else (np.zeros(0, int), np.zeros(0, int))
    k, D = len(oi), d.dim
    edges = np.vstack([d.edges, np.column_stack([n + oi, n + oj])])
    none = np.full(k, -1)
    return _graph(n + m, edges, np.concatenate([1.0 - d.weight, np.ones(k)]),
                  np.concatenate([d.ri, none]), np.vstack([-d.gi, np.zeros((k, D + 1))]),
                  np.concatenate([d.rj, none]), np.vstack([-d.gj, np.zeros((k, D + 1))]), n, nvar, D)


def network_graph(
    robots: np.ndarray, comm_range: np.ndarray, gamma: float, offset: float, nvar: int,
    cutoff: float = np.inf, gradients: bool = True,
) -> LinearGraph:
    """G_N over robots (n, dim); weight sigma(gamma (min(b_i, b_j) - offset - d)), for pairs
    closer than ``cutoff`` (m; dropping the others only lowers lambda_2: conservative).
    gradients=False: weights only (constant weights), as for proximity_deficits."""
    n = robots.shape[0]
    i, j, diff = near_pairs(robots, None, cutoff)
    d = np.sqrt((diff * diff).sum(axis=1))
    c = np.minimum(comm_range[i], comm_range[j]) - offset
    w = expit(gamma * (c - d))
    dim = robots.shape[1]
    if not gradients:
        return _constant(n, np.column_stack([i, j]), w, n, nvar, dim)
    g = _pair_gradient(w, gamma, diff, d)
    return LinearGraph(n, np.column_stack([i, j]), w, i, g, j, -g, n, nvar, dim=dim)


def directional_weights(
    robots: np.ndarray,
    headings: np.ndarray,
    fov: np.ndarray,
    targets: np.ndarray,
    gamma: float,
    off_r: float,
    off_a: float,
    target_radius: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """f_D for every robot-target pair and its gradient.

    fov (n, 3 or 5): (range, theta_min, theta_max[, phi_min, phi_max]) per robot, NaN rows
    for robots without a directional sensor (their weight is 0; the elevation band is for
    3-D teams, directional_weights_3d). target_radius (u,) m: each target may be
    anywhere in a disc of this radius around its position (coordinator.reach); the cone is
    then shrunk by the radius in range and by asin(radius / d) in bearing on both sides, so
    that a target counted inside is inside with its whole disc. Returns (w, dw/dx_i,
    dw/dy_i, dw/dtheta_i), each (n, u).
    """
    rel = targets[None, :, :] - robots[:, None, :]  # (n, u, 2)
    d = np.linalg.norm(rel, axis=2)
    bearing = wrap_angle(np.arctan2(rel[..., 1], rel[..., 0]) - headings[:, None])
    rng, tmin, tmax = fov[:, 0:1], fov[:, 1:2], fov[:, 2:3]
    has = ~np.isnan(rng)  # NaN: no sensor; an unlimited range (inf) is a cone too
    rng = np.where(has, rng, 0.0)
    tmin = np.where(has, tmin, 0.0)
    tmax = np.where(has, tmax, 0.0)
    rho = np.zeros(targets.shape[0]) if target_radius is None else np.asarray(target_radius, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        inside = d > rho[None, :]
        # inside the disc the target may be at any bearing: shrunk by pi, no cone of at most
        # 2 pi keeps it (D2 + D3 >= 2 off_a)
        delta = np.where(inside, np.arcsin(np.clip(rho[None, :] / np.where(d > 0, d, 1.0), 0, 1)),
                         np.pi)
        # d delta / d d = -rho / (d sqrt(d^2 - rho^2)) outside the disc, 0 inside (delta = pi)
        ddelta = np.where(inside & (rho[None, :] > 0),
                          -rho[None, :] / (d * np.sqrt(np.maximum(d * d - rho[None, :] ** 2, 1e-300))), 0.0)
    D1 = d - (rng - off_r - rho[None, :])
    D2 = bearing - (tmax - off_a - delta)
    D3 = (tmin + off_a + delta) - bearing
    s1, s2, s3 = sigmoid(-gamma * D1), sigmoid(-gamma * D2), sigmoid(-gamma * D3)
    w = s1 * s2 * s3
    # d log s_k / d D_k = -gamma (1 - s_k)
    a1, a2, a3 = -gamma * (1 - s1), -gamma * (1 - s2), -gamma * (1 - s3)
    with np.errstate(divide="ignore", invalid="ignore"):
        dd_dq = np.where(d[..., None] > 0, -rel / d[..., None], 0.0)  # d d / d q_i
        d2 = np.where(d > 0, d * d, np.inf)
    # bearing = atan2(ty - y, tx - x) - theta: d/dx = rel_y / d^2, d/dy = -rel_x / d^2
    db_dx = rel[..., 1] / d2
    db_dy = -rel[..., 0] / d2
    # D2 = bearing + delta(d) - c, D3 = c + delta(d) - bearing
    a_b = a2 - a3
    a_d = (a2 + a3) * ddelta
    gx = w * ((a1 + a_d) * dd_dq[..., 0] + a_b * db_dx)
    gy = w * ((a1 + a_d) * dd_dq[..., 1] + a_b * db_dy)
    gth = w * (a_b * -1.0)
    zero = ~has
    zero = np.broadcast_to(zero, w.shape)
    w, gx, gy, gth = (np.where(zero, 0.0, a) for a in (w, gx, gy, gth))
    return w, gx, gy, gth


def _shrink(dist: np.ndarray, rho: np.ndarray, inside: float) -> tuple[np.ndarray, np.ndarray]:
    """asin(rho / dist), the half-angle a ball (disc) of radius rho at distance dist subtends,
    ``inside`` from inside it, and its derivative in dist (0 inside)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        out = dist > rho
        delta = np.where(out, np.arcsin(np.clip(rho / np.where(dist > 0, dist, 1.0), 0, 1)), inside)
        ddelta = np.where(out & (rho > 0),
                          -rho / (dist * np.sqrt(np.maximum(dist * dist - rho * rho, 1e-300))), 0.0)
    return delta, ddelta


def directional_weights_3d(
    robots: np.ndarray,
    headings: np.ndarray,
    fov: np.ndarray,
    targets: np.ndarray,
    gamma: float,
    off_r: float,
    off_a: float,
    target_radius: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """f_D in space for every robot-target pair and its gradient: robots (n, 3), targets
    (u, 3), headings the robots' yaws (n,), fov (n, 5) as TeamArrays.fov.

    The sensor sees a target within ``range`` (the distance in space), at an azimuth
    (bearing from the heading, in the horizontal plane) in [theta_min, theta_max] and an
    elevation (above the horizontal) in [phi_min, phi_max]: f_D is the product of the
    planar factors and, where the elevation is limited, two more,
    sigma(-gamma D4) sigma(-gamma D5), D4 = elev - (phi_max - off_a - delta_e),
    D5 = (phi_min + off_a + delta_e) - elev. A target anywhere in a ball of radius rho:
    the range shrinks by rho, the azimuth bounds by asin(rho / h) (h the horizontal
    distance: the ball's shadow on the plane is a disc of radius rho) and the elevation
    bounds by asin(rho / d) (the ball's angular radius bounds any angle's change). Returns
    (w (n, u), dw/dq_i (n, u, 3), dw/dtheta_i (n, u))."""
    rel = targets[None, :, :] - robots[:, None, :]  # (n, u, 3)
    d = np.linalg.norm(rel, axis=2)
    h = np.hypot(rel[..., 0], rel[..., 1])
    bearing = wrap_angle(np.arctan2(rel[..., 1], rel[..., 0]) - headings[:, None])
    elev = np.arctan2(rel[..., 2], h)
    has = ~np.isnan(fov[:, 0:1])
    rng, tmin, tmax, pmin, pmax = (np.where(has, fov[:, k:k + 1], 0.0) for k in range(5))
    # each elevation bound counts only where it limits (a bound at +-pi/2 sees up or down)
    below, above = has & (pmin > -0.5 * np.pi), has & (pmax < 0.5 * np.pi)  # (n, 1)
    rho = (np.zeros(targets.shape[0]) if target_radius is None
           else np.asarray(target_radius, float))[None, :]
    # a ball over the robot's vertical axis may be at any azimuth: shrunk by pi, no sector of
    # at most 2 pi keeps it (D2 + D3 >= 2 off); any elevation: pi / 2, a band is at most pi
    db, ddb = _shrink(h, rho, np.pi)  # azimuth shrink, in h
    de, dde = _shrink(d, rho, 0.5 * np.pi)  # elevation shrink, in d
    D1 = d - (rng - off_r - rho)
    D2 = bearing - (tmax - off_a - db)
    D3 = (tmin + off_a + db) - bearing
    D4 = elev - (pmax - off_a - de)
    D5 = (pmin + off_a + de) - elev
    s = [sigmoid(-gamma * Dk) for Dk in (D1, D2, D3, D4, D5)]
    s[3] = np.where(above, s[3], 1.0)
    s[4] = np.where(below, s[4], 1.0)
    w = s[0] * s[1] * s[2] * s[3] * s[4]
    a = [-gamma * (1 - sk) for sk in s]  # d log s_k / d D_k (0 for an unlimited elevation)
    with np.errstate(divide="ignore", invalid="ignore"):
        dd = np.where(d[..., None] > 0, -rel / d[..., None], 0.0)  # d d / d q_i
        flat = np.concatenate([rel[..., :2], np.zeros_like(rel[..., :1])], axis=2)
        dh = np.where(h[..., None] > 0, -flat / h[..., None], 0.0)  # d h / d q_i
        h2 = np.where(h > 0, h * h, np.inf)
        d2 = np.where(d > 0, d * d, np.inf)
        hh = np.where(h > 0, h, np.inf)
    # bearing = atan2(ry, rx) - theta: d/dq = (ry, -rx, 0) / h^2
    dbear = np.stack([rel[..., 1] / h2, -rel[..., 0] / h2, np.zeros_like(h)], axis=2)
    # elev = atan2(rz, h): d/dq = (h d rz - rz d h) / d^2, d rz / d q = (0, 0, -1)
    delev = np.stack([rel[..., 2] * rel[..., 0] / (hh * d2), rel[..., 2] * rel[..., 1] / (hh * d2),
                      -h / d2], axis=2)
    # D2 = bearing + db(h) - c, D3 = c + db(h) - bearing; D4 = elev + de(d) - c', D5 = c' + de(d) - elev
    coef_d = a[0] + (a[3] + a[4]) * dde
    coef_h = (a[1] + a[2]) * ddb
    grad = w[..., None] * (coef_d[..., None] * dd + coef_h[..., None] * dh
                           + (a[1] - a[2])[..., None] * dbear + (a[3] - a[4])[..., None] * delev)
    gth = w * -(a[1] - a[2])
    zero = np.broadcast_to(~has, w.shape)
    w, gth = np.where(zero, 0.0, w), np.where(zero, 0.0, gth)
    grad = np.where(zero[..., None], 0.0, np.nan_to_num(grad))
    return w, grad, gth


def directional_graph(
    robots: np.ndarray,
    headings: np.ndarray,
    fov: np.ndarray,
    targets: np.ndarray,
    gamma: float,
    off_r: float,
    off_a: float,
    nvar: int,
    target_radius: np.ndarray | None = None,
) -> LinearGraph:
    """G_D over robots then targets (at predicted positions; target_radius as in
    directional_weights; 3-D positions: directional_weights_3d). x must include headings."""
    n, u = robots.shape[0], targets.shape[0]
    D = robots.shape[1]
    if D == 3:
        w, grad, gth = directional_weights_3d(robots, headings, fov, targets, gamma, off_r, off_a,
                                              target_radius)
        cols = [grad[..., 0].ravel(), grad[..., 1].ravel(), grad[..., 2].ravel(), gth.ravel()]
    else:
        w, gx, gy, gth = directional_weights(robots, headings, fov, targets, gamma, off_r, off_a,
                                             target_radius)
        cols = [gx.ravel(), gy.ravel(), gth.ravel()]
    ri, rj = pair_index(n)
    ti, tj = np.meshgrid(np.arange(n), np.arange(u), indexing="ij")
    ti, tj = ti.ravel(), tj.ravel()
    n_rr = len(ri)
    edges = np.column_stack([np.concatenate([ri, ti]), np.concatenate([rj, n + tj])])
    weight = np.concatenate([np.ones(n_rr), w.ravel()])
    gi = np.vstack([np.zeros((n_rr, D + 1)), np.column_stack(cols)])
    r_i = np.concatenate([np.full(n_rr, -1), ti])
    none = np.full(len(weight), -1)
    return _graph(n + u, edges, weight, r_i, gi, none, np.zeros((len(weight), D + 1)), n, nvar, D)
