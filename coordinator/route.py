"""A route for the virtual leader around the known static obstacles (a layer above the
paper's program, which is unchanged).

The paper's waypoint term pulls the virtual leader straight at the goal, and a per-epoch
convex program stops where the straight line meets a wall or the bottom of a cup. The
route turns the goal into an intermediate waypoint each epoch: the cost-to-go to the goal
over a grid around the static obstacles (Dijkstra on the 8-connected free cells), and the
farthest point of the leader's path that it sees in a straight line, within a lookahead.

Geometry, in metres:
- a cell is *free* when a robot centred in it is clear of every static obstacle:
  ``clearance = min_j |c - o_j| - tol_j > margin``, tol_j = max(the obstacle's tolerance,
  the largest robot tolerance) and margin half a cell's diagonal (the grid never routes
  between two blocked spots closer than its resolution);
- a free cell within ``footprint`` of a blocked one costs up to ``1 + penalty`` per metre,
  so the route keeps the formation's width from obstacles where there is room, and takes
  a narrow passage only where going round costs more;
- :meth:`Route.width_ahead` is the smallest clearance along the path ahead: the half-width
  of the narrowest passage the team has to go through.

Moving obstacles are not in the route: they stay the SDP's job.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

MAX_CELLS = 250_000  # the resolution is coarsened to stay below this
PENALTY = 1.0  # extra cost per metre at zero clearance inside the footprint band
#: m beyond the formation's radius a route point beside a wall is moved off it (Route.relieved)
RELIEF_MARGIN = 0.5
_NEIGHBOURS = ((1, 0), (0, 1), (1, 1), (1, -1))  # half of the 8-neighbourhood (edges are symmetric)


class Route:
    """The cost-to-go to ``goal`` around static obstacles.

    centres (m, 2) and tolerances (m,): the static obstacles (tolerances already the pair
    tolerance with a robot). extent (k, 2): points the grid must cover (the team, the goal);
    it reaches ``pad`` metres beyond them and the obstacles. footprint (m): the formation's
    half-width, kept from obstacles where there is room.
    """

    def __init__(self, centres, tolerances, goal, extent, *, resolution: float = 0.1,
                 footprint: float = 1.0, pad: float = 5.0) -> None:
        self.centres = np.asarray(centres, float).reshape(-1, 2)
        self.tolerances = np.asarray(tolerances, float).reshape(-1)
        self.goal = np.asarray(goal, float).reshape(2)
        self._tree = None
        pts = np.vstack([np.asarray(extent, float).reshape(-1, 2), self.goal[None], self.centres])
        lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
        h = float(resolution)
        while math.ceil((hi[0] - lo[0]) / h) * math.ceil((hi[1] - lo[1]) / h) > MAX_CELLS:
            h *= 1.25
        self.h = h
        self.origin = lo
        self.shape = (int(math.ceil((hi[0] - lo[0]) / h)) + 1, int(math.ceil((hi[1] - lo[1]) / h)) + 1)
        nx, ny = self.shape
        ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        cells = np.column_stack([ix.ravel(), iy.ravel()]) * h + lo
        self.clearance = self._clearance(cells).reshape(nx, ny)
        self.margin = 0.5 * h * math.sqrt(2.0)
        self.free = self.clearance > self.margin
        band = np.clip((footprint - self.clearance) / max(footprint, 1e-9), 0.0, 1.0)
        cost = np.where(self.free, 1.0 + PENALTY * band, np.inf)
        self.cost_to_go, self._next = self._solve(cost)
        self.group_size = self._group_sizes()

    # ------------------------------------------------------------------ building
    def _group_sizes(self) -> np.ndarray:
        """Each obstacle's group size (m): the group of obstacles no robot passes between
        (tolerance discs closer than two grid cells, chained), measured as the diagonal of
        its centres' bounding box plus its largest tolerance twice; a lone disc's diameter."""
        m = len(self.centres)
        if m == 0:
            return np.zeros(0)
        reach = 2.0 * float(self.tolerances.max()) + 2.0 * self.h
        pairs = cKDTree(self.centres).query_pairs(reach, output_type="ndarray")
        if len(pairs):
            i, j = pairs[:, 0], pairs[:, 1]
            near = (np.linalg.norm(self.centres[i] - self.centres[j], axis=1)
                    <= self.tolerances[i] + self.tolerances[j] + 2.0 * self.h)
            i, j = i[near], j[near]
        else:
            i = j = np.zeros(0, int)
        _, label = connected_components(sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(m, m)),
                                        directed=False)
        groups = int(label.max()) + 1
        lo, hi = np.full((groups, 2), np.inf), np.full((groups, 2), -np.inf)
        widest = np.zeros(groups)
        np.minimum.at(lo, label, self.centres)
        np.maximum.at(hi, label, self.centres)
        np.maximum.at(widest, label, self.tolerances)
        return (np.linalg.norm(hi - lo, axis=1) + 2.0 * widest)[label]

    def clearance_at(self, points, exact: bool = True) -> np.ndarray:
        """Clearance (m) of a robot centred at each of ``points`` (k, 2) from the static
        obstacles: min_j |p - o_j| - tol_j (+inf with none). exact=False reads the grid's
        nearest cell inside it (within half a cell's diagonal of the exact value), for the
        per-epoch queries."""
        pts = np.asarray(points, float).reshape(-1, 2)
        if exact or not len(self.centres):
            return self._clearance(pts)
        idx = np.rint((pts - self.origin) / self.h).astype(int)
        inside = ((idx >= 0) & (idx < np.array(self.shape))).all(axis=1)
        out = np.empty(len(pts))
        out[inside] = self.clearance[idx[inside, 0], idx[inside, 1]]
        if not inside.all():
            out[~inside] = self._clearance(pts[~inside])
        return out

    def _clearance(self, cells: np.ndarray) -> np.ndarray:
        m = len(self.centres)
        if m == 0:
            return np.full(len(cells), np.inf)
        k = min(m, 16)
        if self._tree is None:
            self._tree = cKDTree(self.centres)
        dist, idx = self._tree.query(cells, k=k)
        dist, idx = dist.reshape(len(cells), k), idx.reshape(len(cells), k)
        out = (dist - self.tolerances[idx]).min(axis=1)
        if k < m:
            # the k nearest centres decide unless a farther one has a larger tolerance: check
            # the cells where that could be, against every obstacle
            worry = dist[:, -1] - self.tolerances.max() < out
            if worry.any():
                d = np.linalg.norm(cells[worry, None, :] - self.centres[None], axis=2) - self.tolerances
                out[worry] = d.min(axis=1)
        return out

    def _solve(self, cost: np.ndarray):
        nx, ny = self.shape
        index = np.arange(nx * ny).reshape(nx, ny)
        rows, cols, w = [], [], []
        for dx, dy in _NEIGHBOURS:
            a = index[max(0, -dx): nx - max(0, dx), max(0, -dy): ny - max(0, dy)]
            b = index[max(0, dx): nx - max(0, -dx) or None, max(0, dy): ny - max(0, -dy) or None]
            ca, cb = cost.ravel()[a.ravel()], cost.ravel()[b.ravel()]
            ok = np.isfinite(ca) & np.isfinite(cb)
            if dx and dy:  # no corner cutting between two blocked cells
                side1 = self.free[a.ravel() // ny + dx, a.ravel() % ny]
                side2 = self.free[a.ravel() // ny, a.ravel() % ny + dy]
                ok &= side1 & side2
            length = self.h * math.hypot(dx, dy)
            rows.append(a.ravel()[ok])
            cols.append(b.ravel()[ok])
            w.append(0.5 * (ca[ok] + cb[ok]) * length)
        r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        graph = sp.csr_matrix((np.concatenate([ww, ww]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                              shape=(nx * ny, nx * ny))
        source = self._nearest_free(self.goal)
        if source is None:
            return np.full(nx * ny, np.inf), np.full(nx * ny, -9999)
        dist, pred = dijkstra(graph, directed=False, indices=source, return_predecessors=True)
        self._source = source
        return dist, pred

    # ------------------------------------------------------------------ queries
    def _cell(self, p) -> tuple[int, int]:
        i = np.clip(np.rint((np.asarray(p, float) - self.origin) / self.h).astype(int), 0,
                    np.array(self.shape) - 1)
        return int(i[0]), int(i[1])

    def _nearest_free(self, p) -> int | None:
        """The free cell nearest to ``p`` (flat index), None if no cell is free."""
        i, j = self._cell(p)
        if self.free[i, j]:
            return i * self.shape[1] + j
        fi, fj = np.nonzero(self.free)
        if not len(fi):
            return None
        k = int(np.argmin((fi - i) ** 2 + (fj - j) ** 2))
        return int(fi[k] * self.shape[1] + fj[k])

    def _point(self, flat: int) -> np.ndarray:
        return self.origin + self.h * np.array(divmod(int(flat), self.shape[1]), float)

    def reachable(self, p) -> bool:
        """Whether the goal can be reached from ``p`` by a robot in single file."""
        return math.isfinite(self.cost(p))

    def cost(self, p) -> float:
        """The route length (m, weighted by the footprint penalty) from ``p`` to the goal;
        inf when the goal cannot be reached from there."""
        c = self._nearest_free(p)
        if c is None:
            return math.inf
        return float(self.cost_to_go[c] + np.linalg.norm(np.asarray(p, float) - self._point(c)))

    def costs(self, points) -> np.ndarray:
        """:meth:`cost` of each of ``points`` (k, 2), from their grid cells (free cells only;
        a point on a blocked cell counts as unreachable here, inf)."""
        pts = np.asarray(points, float).reshape(-1, 2)
        idx = np.clip(np.rint((pts - self.origin) / self.h).astype(int), 0, np.array(self.shape) - 1)
        flat = idx[:, 0] * self.shape[1] + idx[:, 1]
        cell = self.origin + self.h * idx
        out = self.cost_to_go[flat] + np.linalg.norm(pts - cell, axis=1)
        return np.where(self.free[idx[:, 0], idx[:, 1]], out, np.inf)

    def visible_each(self, a, b, margin: float = 0.0) -> np.ndarray:
        """:meth:`visible` for each pair of rows of ``a`` and ``b`` (k, 2), as a (k,) bool."""
        a, b = np.asarray(a, float).reshape(-1, 2), np.asarray(b, float).reshape(-1, 2)
        if not len(self.centres) or not len(a):
            return np.ones(len(a), bool)
        k = max(2, int(math.ceil(float(np.linalg.norm(b - a, axis=1).max()) / (0.5 * self.h))) + 1)
        f = np.linspace(0.0, 1.0, k)
        pts = a[:, None, :] + f[None, :, None] * (b - a)[:, None, :]
        return (self.clearance_at(pts.reshape(-1, 2), exact=False).reshape(len(a), k) > margin).all(axis=1)

    def path(self, p, length: float = math.inf) -> np.ndarray:
        """The route's points (k, 2) from ``p`` toward the goal, at most ``length`` metres of
        it (the first point is ``p``'s nearest free cell); just ``p`` when the goal is not
        reachable."""
        c = self._nearest_free(p)
        if c is None or not math.isfinite(self.cost_to_go[c]):
            return np.asarray(p, float).reshape(1, 2)
        out = [self._point(c)]
        walked = 0.0
        while c != self._source and walked < length:
            c = int(self._next[c])
            if c < 0:
                break
            q = self._point(c)
            walked += float(np.linalg.norm(q - out[-1]))
            out.append(q)
        return np.array(out)

    def visible(self, a, b, margin: float = 0.0) -> bool:
        """Whether the straight segment a-b keeps more than ``margin`` metres of clearance
        from every static obstacle (read from the grid: within half a cell's diagonal)."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        if not len(self.centres):
            return True
        k = max(2, int(math.ceil(np.linalg.norm(b - a) / (0.5 * self.h))) + 1)
        pts = a + np.linspace(0.0, 1.0, k)[:, None] * (b - a)
        return bool((self.clearance_at(pts, exact=False) > margin).all())

    def waypoint(self, p, lookahead: float, margin: float = 0.0, keep: float = 0.0) -> np.ndarray:
        """The leader's waypoint from ``p``: the goal when the straight line to it keeps
        ``margin`` metres clear (the team's smallest half-width: a line through a gap only
        one robot fits is no way for a formation), else the farthest point of the route
        within ``lookahead`` metres that ``p`` sees in a straight line that cuts no corner:
        keeping ``keep`` metres clear (the formation's radius: a chord cutting a corner
        would sweep the formation's side into it), or as much as its two ends have where
        that is less (a way into a gap ends in the gap); failing that the farthest it sees
        at all (at least the route's next cell)."""
        p = np.asarray(p, float)
        if self.visible(p, self.goal, margin):
            return self.goal.copy()
        path = self.path(p, lookahead)
        if keep > 0.0:
            ends = self.clearance_at(np.vstack([p, path]), exact=False)
            for k in range(len(path) - 1, -1, -1):
                need = min(keep, float(ends[0]), float(ends[k + 1])) - self.h
                if need > 0.0 and self.visible(p, path[k], need):
                    return self.relieved(p, path[k], keep + RELIEF_MARGIN, need)
        for q in path[::-1]:
            if self.visible(p, q):
                return self.relieved(p, q, keep + RELIEF_MARGIN) if keep > 0.0 else q
        return path[min(1, len(path) - 1)]

    def relieved(self, p, w, keep: float, margin: float = 0.0) -> np.ndarray:
        """The route point ``w`` moved straight away from its nearest obstacle toward
        ``keep`` metres of clearance, as far as the clearance keeps growing, ``p`` sees the
        point keeping ``margin`` metres clear (the chord's own), and the point stays ahead
        of ``p`` on the route (a route turning round a wall's end would otherwise send the
        leader back). A shortest route hugs every corner it turns round: a formation centred
        on such a point straddles the obstacle, its robots on both sides of a wall's end. In
        a gap the clearance grows in neither direction across it, and the point stays. So
        does a point beside an obstacle group smaller than twice ``keep`` (``group_size``):
        the formation flows round it, as the paper's does, shrinking."""
        w = np.asarray(w, float)
        c = float(self._clearance(w[None])[0])
        if not len(self.centres) or c >= keep:
            return w
        d = w - self.centres
        j = int(np.argmin(np.linalg.norm(d, axis=1) - self.tolerances))
        if self.group_size[j] < 2.0 * keep:
            return w
        norm = float(np.linalg.norm(d[j]))
        if norm < 1e-9:
            return w
        steps = np.linspace(0.0, keep - c, 9)[1:]
        pts = w + steps[:, None] * (d[j] / norm)
        best, best_c = w, c
        ahead = self.cost(p)
        for q, cq in zip(pts, self._clearance(pts)):
            if cq <= best_c + 1e-6 or not self.visible(p, q, margin) or not self.cost(q) < ahead:
                break
            best, best_c = q, cq
        return best

    def width_ahead(self, p, length: float, cap: float = 5.0) -> float:
        """The half-width (m) of the narrowest passage along the route from ``p`` over
        ``length`` metres: at each route point, half the length of the free stretch across
        the route through it (where a robot centre is clear of every static obstacle), at
        most ``cap``. A formation whose robot centres lie within w of its centre line passes
        where this is at least w."""
        path = self.path(p, length)
        if not len(self.centres) or len(path) < 2:
            return float(cap)
        step = max(1, int(round(0.25 / self.h)))  # a point every ~0.25 m
        idx = np.arange(0, len(path), step)
        d = np.gradient(path, axis=0)[idx]
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        normal = np.column_stack([-d[:, 1], d[:, 0]])
        m = int(math.ceil(cap / self.h))
        offs = np.linspace(-cap, cap, 2 * m + 1)
        pts = path[idx][:, None, :] + offs[None, :, None] * normal[:, None, :]
        free = (self.clearance_at(pts.reshape(-1, 2), exact=False) > 0).reshape(len(idx), len(offs))
        widths = []
        for row in free:
            if not row[m]:
                widths.append(0.0)
                continue
            left = m - np.flatnonzero(~row[: m + 1])[-1] if (~row[: m + 1]).any() else None
            right = np.flatnonzero(~row[m:])[0] if (~row[m:]).any() else None
            if left is None or right is None:
                widths.append(cap)  # open on a side
                continue
            widths.append(0.5 * (left + right) * (offs[1] - offs[0]))
        return float(min(widths))

    def direction_at(self, p, length: float = 1.0) -> np.ndarray:
        """The unit direction of the route at ``p`` (toward the point ``length`` metres on)."""
        path = self.path(p, length)
        d = path[-1] - np.asarray(p, float)
        if len(path) < 2 or np.linalg.norm(d) < 1e-9:
            d = self.goal - np.asarray(p, float)
        norm = float(np.linalg.norm(d))
        return d / norm if norm > 1e-12 else np.array([1.0, 0.0])
