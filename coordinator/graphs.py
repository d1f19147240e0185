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
[dtheta_1, ..., dtheta_n]). Obstacles and targets enter at their *predicted* positions
(current + velocity * dt), so their known motion is exact and only the robots' own step is
linearized. Gradients are the true derivatives (eq. 8 as printed divides by d^2; it should
divide by d once).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.sparse as sp


def sigmoid(x: np.ndarray) -> np.ndarray:
    """Numerically stable logistic function."""
    x = np.asarray(x, dtype=float)
    out = np.empty_like(x)
    pos = x >= 0
    out[pos] = 1.0 / (1.0 + np.exp(-x[pos]))
    ex = np.exp(x[~pos])
    out[~pos] = ex / (1.0 + ex)
    return out


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class LinearGraph:
    """A weighted graph on ``n_nodes`` nodes with a first-order model of its weights.

    edges (E, 2) int node pairs; weight (E,) at the linearization point. The gradient of
    each weight involves at most two robots: ``ri``/``rj`` (E,) are the robots at the two
    ends (-1 where the end is an obstacle or target, or the weight is constant), and
    ``gi``/``gj`` (E, 3) the derivatives with respect to that robot's (x, y, theta).
    ``n`` is the number of robots and ``nvar`` the length of the decision vector
    x = (dq_1, ..., dq_n, [dtheta_1..n]). Node order: robots first, then obstacles/targets.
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

    def _cols(self):
        """(edge index, column, value) triplets of d weight / d x."""
        rows, cols, vals = [], [], []
        e = np.arange(len(self.weight))
        for r, g in ((self.ri, self.gi), (self.rj, self.gj)):
            ok = r >= 0
            for k in range(2 if self.nvar == 2 * self.n else 3):
                col = 2 * r[ok] + k if k < 2 else 2 * self.n + r[ok]
                val = g[ok, k]
                nz = val != 0
                rows.append(e[ok][nz])
                cols.append(col[nz])
                vals.append(val[nz])
        return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)

    @property
    def grad(self) -> sp.csr_matrix:
        """d weight / d x as a sparse (E, nvar) matrix."""
        r, c, v = self._cols()
        return sp.csr_matrix((v, (r, c)), shape=(len(self.weight), self.nvar))

    def _x_parts(self, x: np.ndarray):
        dq = x[: 2 * self.n].reshape(self.n, 2)
        dth = x[2 * self.n:] if self.nvar > 2 * self.n else np.zeros(self.n)
        return np.column_stack([dq, dth])

    def weights_at(self, x: np.ndarray) -> np.ndarray:
        """The linearized weights after step x."""
        X = self._x_parts(np.asarray(x, float))
        w = self.weight.copy()
        for r, g in ((self.ri, self.gi), (self.rj, self.gj)):
            ok = r >= 0
            w[ok] += (g[ok] * X[r[ok]]).sum(1)
        return w

    def grad_dot(self, v: np.ndarray) -> np.ndarray:
        """grad^T v: the (nvar,) coefficients of x in sum_e v_e w_e(x); for v (E, k), the
        (k, nvar) coefficients of k such sums."""
        V = v[:, None] if v.ndim == 1 else v
        k = V.shape[1]
        out = np.zeros((self.n, 3, k))
        for r, g in ((self.ri, self.gi), (self.rj, self.gj)):
            ok = r >= 0
            np.add.at(out, r[ok], g[ok][:, :, None] * V[ok][:, None, :])
        flat = out[:, :2, :].reshape(2 * self.n, k)
        res = flat if self.nvar == 2 * self.n else np.vstack([flat, out[:, 2, :]])
        return res[:, 0] if v.ndim == 1 else res.T

    def worst_change(self, step_radius: np.ndarray, turn_radius: np.ndarray | None) -> np.ndarray:
        """max |w_e(x) - w_e(0)| over steps with |dq_i| <= step_radius_i, |dtheta_i| <=
        turn_radius_i (E,)."""
        out = np.zeros(len(self.weight))
        for r, g in ((self.ri, self.gi), (self.rj, self.gj)):
            ok = r >= 0
            out[ok] += np.hypot(g[ok, 0], g[ok, 1]) * step_radius[r[ok]]
            if turn_radius is not None:
                out[ok] += np.abs(g[ok, 2]) * turn_radius[r[ok]]
        return out

    def subgraph(self, sel: np.ndarray) -> "LinearGraph":
        """The graph of the edges ``sel`` on the nodes they touch, renumbered locally."""
        nodes = np.unique(self.edges[sel].ravel())
        local = np.searchsorted(nodes, self.edges[sel])
        return LinearGraph(len(nodes), local, self.weight[sel], self.ri[sel], self.gi[sel],
                           self.rj[sel], self.gj[sel], self.n, self.nvar)

    def laplacian(self, weights: np.ndarray | None = None) -> np.ndarray:
        """Dense Laplacian (N, N) for the given (default: current) edge weights."""
        w = self.weight if weights is None else weights
        return laplacian(self.n_nodes, self.edges, w)


def _graph(n_nodes, edges, weight, ri, gi, rj, gj, n, nvar) -> LinearGraph:
    E = len(weight)
    return LinearGraph(n_nodes, np.asarray(edges, int).reshape(E, 2), np.asarray(weight, float),
                       np.asarray(ri, int), np.asarray(gi, float).reshape(E, 3),
                       np.asarray(rj, int), np.asarray(gj, float).reshape(E, 3), n, nvar)


def _xy(g2: np.ndarray) -> np.ndarray:
    """(E, 2) position gradient -> (E, 3) with a zero heading column."""
    return np.column_stack([g2, np.zeros(len(g2))])


def laplacian(n_nodes: int, edges: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """L = diag(W 1) - W for an undirected weighted edge list."""
    L = np.zeros((n_nodes, n_nodes))
    if len(edges):
        i, j = edges[:, 0], edges[:, 1]
        np.add.at(L, (i, j), -weights)
        np.add.at(L, (j, i), -weights)
        np.add.at(L, (i, i), weights)
        np.add.at(L, (j, j), weights)
    return L


def gershgorin(n_nodes: int, edges: np.ndarray, w: np.ndarray) -> float:
    """2 x the largest weighted degree: an upper bound on lambda_max of the Laplacian."""
    if len(w) == 0:
        return 0.0
    rows = np.zeros(n_nodes)
    np.add.at(rows, edges[:, 0], w)
    np.add.at(rows, edges[:, 1], w)
    return 2.0 * float(rows.max())


def _labels(n_nodes: int, edges: np.ndarray) -> np.ndarray:
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    adj = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n_nodes, n_nodes))
    return connected_components(adj, directed=False)[1]


def node_components(n_nodes: int, edges: np.ndarray) -> list[np.ndarray]:
    """The connected components (sorted node indices) of the graph with these edges."""
    label = _labels(n_nodes, np.asarray(edges, int).reshape(-1, 2))
    order = np.argsort(label, kind="stable")
    return np.split(order, np.flatnonzero(np.diff(label[order])) + 1)


def edge_components(n_nodes: int, edges: np.ndarray) -> list[np.ndarray]:
    """Indices of ``edges`` grouped by the connected component they belong to."""
    if len(edges) == 0:
        return []
    comp = _labels(n_nodes, edges)[edges[:, 0]]
    order = np.argsort(comp, kind="stable")
    return np.split(order, np.flatnonzero(np.diff(comp[order])) + 1)


def fiedler(L: np.ndarray) -> float:
    """lambda_2 of a Laplacian; +inf for graphs of fewer than two nodes (nothing to connect)."""
    if L.shape[0] < 2:
        return float("inf")
    return float(np.linalg.eigvalsh(L)[1])


@lru_cache(maxsize=32)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.triu_indices(n, k=1)
    i.setflags(write=False)
    j.setflags(write=False)
    return i, j


def pairs_within(points: np.ndarray, radius: float) -> np.ndarray:
    """All pairs (i, j), i < j, of rows of ``points`` (k, 2) closer than ``radius`` (m)."""
    k = points.shape[0]
    if k < 2:
        return np.zeros((0, 2), int)
    if not np.isfinite(radius) or k <= 64:
        i, j = _pairs(k)
        if np.isfinite(radius):
            near = ((points[i] - points[j]) ** 2).sum(1) < radius * radius
            i, j = i[near], j[near]
        return np.column_stack([i, j]).astype(int)
    from scipy.spatial import cKDTree
    p = cKDTree(points).query_pairs(radius, output_type="ndarray")
    return np.sort(p, axis=1).astype(int) if len(p) else np.zeros((0, 2), int)


def cross_pairs_within(a: np.ndarray, b: np.ndarray, radius: float) -> np.ndarray:
    """All (i, j) with |a_i - b_j| < radius for a (n, 2), b (m, 2)."""
    if a.shape[0] == 0 or b.shape[0] == 0:
        return np.zeros((0, 2), int)
    if not np.isfinite(radius) or a.shape[0] * b.shape[0] <= 4096:
        i, j = np.meshgrid(np.arange(a.shape[0]), np.arange(b.shape[0]), indexing="ij")
        i, j = i.ravel(), j.ravel()
        if np.isfinite(radius):
            near = ((a[i] - b[j]) ** 2).sum(1) < radius * radius
            i, j = i[near], j[near]
        return np.column_stack([i, j])
    from scipy.spatial import cKDTree
    m = cKDTree(a).sparse_distance_matrix(cKDTree(b), radius, output_type="ndarray")
    return np.column_stack([m["i"], m["j"]]).astype(int) if len(m) else np.zeros((0, 2), int)


def proximity_deficits(
    robots: np.ndarray,
    robot_prox: np.ndarray,
    obstacles: np.ndarray,
    obstacle_prox: np.ndarray,
    gamma: float,
    nvar: int,
    cutoff: float = np.inf,
    sweep: np.ndarray | None = None,
) -> LinearGraph:
    """The deficit graph of G_P: edge weights 1 - f_P for robot-robot and robot-obstacle
    pairs closer than ``cutoff`` (m); obstacle-obstacle pairs have deficit 0.

    With D its Laplacian over the N = n + m nodes, L_P = N I - 1 1^T - D, so
    lambda_2(L_P) = N - lambda_max(D) (DESIGN.md section 1.3). ``grad`` is d deficit / d x.

    sweep (n + m,): how far each body may move during the step (m). When given, each pair's
    tolerance p is raised to sqrt(p^2 + L^2 / 4), L the sum of the pair's sweeps: a straight
    relative path of length L whose ends are that far apart keeps at least p everywhere, so
    the step's end-state constraint also keeps the pair apart in between.
    """
    n, m = robots.shape[0], obstacles.shape[0]
    rr = pairs_within(robots, cutoff)
    ro = cross_pairs_within(robots, obstacles, cutoff)
    ia = np.concatenate([rr[:, 0], ro[:, 0]])
    ja = np.concatenate([rr[:, 1], n + ro[:, 1]])
    pts = np.vstack([robots, obstacles]) if m else robots
    prox = np.concatenate([robot_prox, obstacle_prox]) if m else np.asarray(robot_prox)
    diff = pts[ia] - pts[ja]
    d = np.linalg.norm(diff, axis=1)
    p = np.maximum(prox[ia], prox[ja])
    if sweep is not None:
        L = sweep[ia] + sweep[ja]
        p = np.sqrt(p * p + 0.25 * L * L)
    deficit = sigmoid(gamma * (p - d))
    dd_dd = -gamma * deficit * (1 - deficit)
    with np.errstate(divide="ignore", invalid="ignore"):
        unit = np.where(d[:, None] > 0, diff / d[:, None], 0.0)
    g = dd_dd[:, None] * unit
    rj = np.where(ja < n, ja, -1)
    return _graph(n + m, np.column_stack([ia, ja]), deficit, ia, _xy(g), rj, _xy(-g), n, nvar)


def proximity_graph(
    robots: np.ndarray,
    robot_prox: np.ndarray,
    obstacles: np.ndarray,
    obstacle_prox: np.ndarray,
    gamma: float,
    nvar: int,
) -> LinearGraph:
    """G_P itself over robots (n, 2) and obstacles (m, 2), every pair: weights f_P = 1 -
    deficit for robot-robot and robot-obstacle pairs, 1 for obstacle-obstacle pairs (14).
    The controller works with :func:`proximity_deficits`; this full graph is for checks."""
    d = proximity_deficits(robots, robot_prox, obstacles, obstacle_prox, gamma, nvar)
    n, m = robots.shape[0], obstacles.shape[0]
    oi, oj = _pairs(m) if m >= 2 else (np.zeros(0, int), np.zeros(0, int))
    k = len(oi)
    edges = np.vstack([d.edges, np.column_stack([n + oi, n + oj])])
    none = np.full(k, -1)
    return _graph(n + m, edges, np.concatenate([1.0 - d.weight, np.ones(k)]),
                  np.concatenate([d.ri, none]), np.vstack([-d.gi, np.zeros((k, 3))]),
                  np.concatenate([d.rj, none]), np.vstack([-d.gj, np.zeros((k, 3))]), n, nvar)


def network_graph(
    robots: np.ndarray, comm_range: np.ndarray, gamma: float, offset: float, nvar: int,
    cutoff: float = np.inf,
) -> LinearGraph:
    """G_N over robots (n, 2); weight sigma(gamma (min(b_i, b_j) - offset - d)), for pairs
    closer than ``cutoff`` (m; dropping the others only lowers lambda_2: conservative)."""
    n = robots.shape[0]
    pr = pairs_within(robots, cutoff)
    i, j = pr[:, 0], pr[:, 1]
    diff = robots[i] - robots[j]
    d = np.linalg.norm(diff, axis=1)
    c = np.minimum(comm_range[i], comm_range[j]) - offset
    w = sigmoid(gamma * (c - d))
    dw_dd = -gamma * w * (1 - w)
    with np.errstate(divide="ignore", invalid="ignore"):
        unit = np.where(d[:, None] > 0, diff / d[:, None], 0.0)
    g = dw_dd[:, None] * unit
    return _graph(n, np.column_stack([i, j]), w, i, _xy(g), j, _xy(-g), n, nvar)


def directional_weights(
    robots: np.ndarray,
    headings: np.ndarray,
    fov: np.ndarray,
    targets: np.ndarray,
    gamma: float,
    off_r: float,
    off_a: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """f_D for every robot-target pair and its gradient.

    fov (n, 3): (range, theta_min, theta_max) per robot, NaN rows for robots without a
    directional sensor (their weight is 0). Returns (w, dw/dx_i, dw/dy_i, dw/dtheta_i), each
    (n, u).
    """
    rel = targets[None, :, :] - robots[:, None, :]  # (n, u, 2)
    d = np.linalg.norm(rel, axis=2)
    bearing = wrap_angle(np.arctan2(rel[..., 1], rel[..., 0]) - headings[:, None])
    rng, tmin, tmax = fov[:, 0:1], fov[:, 1:2], fov[:, 2:3]
    has = np.isfinite(rng)
    rng = np.where(has, rng, 0.0)
    tmin = np.where(has, tmin, 0.0)
    tmax = np.where(has, tmax, 0.0)
    D1 = d - (rng - off_r)
    D2 = bearing - (tmax - off_a)
    D3 = (tmin + off_a) - bearing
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
    # D2 = bearing - c, D3 = c - bearing
    a_b = a2 - a3
    gx = w * (a1 * dd_dq[..., 0] + a_b * db_dx)
    gy = w * (a1 * dd_dq[..., 1] + a_b * db_dy)
    gth = w * (a_b * -1.0)
    zero = ~has
    zero = np.broadcast_to(zero, w.shape)
    w, gx, gy, gth = (np.where(zero, 0.0, a) for a in (w, gx, gy, gth))
    return w, gx, gy, gth


def directional_graph(
    robots: np.ndarray,
    headings: np.ndarray,
    fov: np.ndarray,
    targets: np.ndarray,
    gamma: float,
    off_r: float,
    off_a: float,
    nvar: int,
) -> LinearGraph:
    """G_D over robots then targets (at predicted positions). x must include headings."""
    n, u = robots.shape[0], targets.shape[0]
    w, gx, gy, gth = directional_weights(robots, headings, fov, targets, gamma, off_r, off_a)
    ri, rj = _pairs(n)
    ti, tj = np.meshgrid(np.arange(n), np.arange(u), indexing="ij")
    ti, tj = ti.ravel(), tj.ravel()
    n_rr = len(ri)
    edges = np.column_stack([np.concatenate([ri, ti]), np.concatenate([rj, n + tj])])
    weight = np.concatenate([np.ones(n_rr), w.ravel()])
    gi = np.vstack([np.zeros((n_rr, 3)), np.column_stack([gx.ravel(), gy.ravel(), gth.ravel()])])
    r_i = np.concatenate([np.full(n_rr, -1), ti])
    none = np.full(len(weight), -1)
    return _graph(n + u, edges, weight, r_i, gi, none, np.zeros((len(weight), 3)), n, nvar)
