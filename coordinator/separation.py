"""Linear sufficient conditions for pairwise clearance over a step: half-planes.

For a pair whose relative position moves on a straight line during the window and a fixed
unit vector n (the direction between the pair at the window start), distance >= n . rel.
n . rel(t) is linear in time; the required distance (the tolerance plus the radius of the
other body's reachable disc, constant, linear or quadratic and convex in time, see
coordinator.reach) is convex, so n . rel(t) - required(t) is concave and its minimum over the
window is at one of its ends. The start is fixed, so one linear constraint on the step,

    n . rel(end) >= required(end),

certifies the pair's clearance for the whole window, for every motion of the other body
within its bounds. Robot-robot pairs get the condition three times when hold-robust: both
robots move, or one of them holds (its command came late, or its agent died).

These rows are exact implications, not approximations: a step that satisfies them passes the
swept clearance check (up to the solver's tolerance, ``TIGHTEN``). They are conservative
(one direction per pair); the controller's exact checks remain the certificate.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.sparse as sp

from .graphs import near_pairs
from .reach import discs, start_margin

TIGHTEN = 1e-6  # m added to every row's requirement, against the solver's tolerance


def _directions(rel: np.ndarray, d: np.ndarray, salt: np.ndarray) -> np.ndarray:
    """Unit vectors along ``rel`` (k, dim); a coincident pair gets a fixed horizontal
    direction of its own (any unit vector gives a valid row; the golden angle spreads them
    apart)."""
    angle = 2.399963229728653 * salt  # pragma: no mutate (any angle gives a valid row)
    fixed = np.zeros(rel.shape)
    fixed[:, 0], fixed[:, 1] = np.cos(angle), np.sin(angle)
    safe = np.where(d > 1e-12, d, 1.0)[:, None]  # pragma: no mutate (the value is replaced where d <= 1e-12)
    return np.where((d > 1e-12)[:, None], rel / safe, fixed)  # pragma: no mutate (> vs >= at a 1e-12 guard)


def floor_normals(nv: np.ndarray, height: np.ndarray, d: np.ndarray, salt: np.ndarray) -> np.ndarray:
    """Robot-obstacle row normals (k, 3) with their downward part removed for the rows whose
    robot is nearer its floor tolerance (``height``, m) than the obstacle (``d``, m): a row
    along the line of centres from a mover above would push the robot straight down, where
    the floor stops it, trapped under the mover. Any unit normal gives a valid row; a
    vertical one becomes a fixed horizontal direction of its own (the golden angle)."""
    bend = (nv[:, 2] < 0) & (height < d)
    if not bend.any():
        return nv
    out = nv.copy()
    out[bend, 2] = 0.0
    flat = np.sqrt((out[bend, :2] ** 2).sum(axis=1))
    angle = 2.399963229728653 * salt[bend]  # pragma: no mutate (any angle gives a valid row)
    horizontal = np.column_stack([np.cos(angle), np.sin(angle), np.zeros(int(bend.sum()))])
    safe = np.where(flat > 1e-9, flat, 1.0)[:, None]  # pragma: no mutate (replaced where flat <= 1e-9)
    out[bend] = np.where((flat > 1e-9)[:, None], out[bend] / safe, horizontal)
    return out


class _Rows:
    """Accumulates half-plane rows n . (sum of sign * dq_robot) >= need, in CSR form (each
    row's robots are distinct, so no entry repeats)."""

    def __init__(self, nvar: int, dim: int = 2) -> None:
        self.nvar = nvar
        self.dim = dim
        self.cols: list[np.ndarray] = []  # (k, dim * terms) per block
        self.vals: list[np.ndarray] = []
        self.need: list[np.ndarray] = []
        self.labels: list[str] = []
        self.robots: list[np.ndarray] = []
        self.count = 0

    def add(self, nv: np.ndarray, need: np.ndarray, labels: list[str], *terms) -> None:
        """One row per entry of ``need``; terms: (robot indices, sign) whose steps enter."""
        cols, vals, D = [], [], self.dim
        for robot, sign in terms:
            cols += [D * robot + a for a in range(D)]
            vals += [sign * nv[:, a] for a in range(D)]
        self.cols.append(np.column_stack(cols))
        self.vals.append(np.column_stack(vals))
        self.need.append(need)
        self.labels += labels
        self.robots.append(np.asarray(terms[0][0], int))  # pragma: no mutate (indices are ints already)
        self.count += len(need)

    def matrix(self) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
        """(G, h, the robot of each row), of at least one row (no rows: see empty)."""
        per_row = np.concatenate([np.full(c.shape[0], c.shape[1]) for c in self.cols])
        indptr = np.zeros(self.count + 1, np.int32)  # pragma: no mutate (dtype: scipy casts index arrays)
        np.cumsum(per_row, out=indptr[1:])
        G = sp.csr_matrix((np.concatenate([v.ravel() for v in self.vals]),
                           np.concatenate([c.ravel() for c in self.cols]).astype(np.int32), indptr),  # pragma: no mutate (dtype: scipy casts index arrays)
                          shape=(self.count, self.nvar))
        return G, np.concatenate(self.need), np.concatenate(self.robots)


@lru_cache(maxsize=64)
def _empty_matrix(nvar: int) -> sp.csr_matrix:
    G = sp.csr_matrix((0, nvar))
    for a in (G.data, G.indices, G.indptr):
        a.setflags(write=False)  # shared by every empty set of rows of this width
    return G


@lru_cache(maxsize=64)
def empty(nvar: int) -> "Separation":
    """No rows (shared: its arrays are read-only)."""
    h, kinds, robots = np.zeros(0), np.zeros(0, bool), np.zeros(0, int)
    for a in (h, kinds, robots):
        a.setflags(write=False)
    return Separation(_empty_matrix(nvar), h, (), obstacle=kinds, robots=robots)


def triplets(G: sp.csr_matrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, values) of a sparse matrix's entries (without scipy's COO conversion for
    a CSR one)."""
    if G.format != "csr":  # pragma: no mutate (converting a CSR matrix again changes nothing)
        G = sp.csr_matrix(G)
    return np.repeat(np.arange(G.shape[0]), np.diff(G.indptr)), G.indices, G.data


@dataclass(frozen=True)
class Separation:
    """G x >= h, one row per pair condition; labels name the pair of each row
    ('r0-r1', 'r0-r1|r1 holds', 'r0-o2'), robots (k,) the robot index of each row's pair
    (its first robot). inside: the pairs already within their tolerance at the window
    start, (label, margin m) with margin < 0; robots_inside: whether any of them is a
    robot-robot pair."""

    G: sp.csr_matrix
    h: np.ndarray
    labels: tuple[str, ...]
    inside: tuple[tuple[str, float], ...] = ()
    obstacle: np.ndarray | None = None  # (k,) bool: the row is a robot-obstacle pair's
    robots: np.ndarray | None = None
    robots_inside: bool = False
    floor: np.ndarray | None = None  # (k,) bool: the row is a robot's floor row

    def __len__(self) -> int:
        return len(self.h)

    @property
    def obstacle_rows(self) -> np.ndarray:
        return np.zeros(len(self.h), bool) if self.obstacle is None else self.obstacle

    def margin_rows(self, obstacles_only: bool) -> np.ndarray:
        """The rows (indices) whose margin the safety program maximizes: every row, or the
        robot-obstacle rows only, but never a floor row. The floor is a hard limit: traded
        against a mover's reach ball in one margin, a robot pressed by a mover from above
        was driven into the ground."""
        rows = self.obstacle_rows if obstacles_only else np.ones(len(self.h), bool)
        if self.floor is not None:
            rows = rows & ~self.floor
        return np.flatnonzero(rows)


def separation(ids: tuple[str, ...], proximity: np.ndarray, start: np.ndarray,
               step_radius: np.ndarray, obstacles, lead: float, dt: float, nvar: int,
               hold_robust: bool = True, horizon: float = 0.0,
               floor: float | None = None) -> Separation:
    """The half-plane rows of every pair that could come within its tolerance during the
    step (robots within ``step_radius`` of ``start``), plus those within ``horizon`` metres
    more. obstacles: coordinator.model.Obstacles as observed. floor (3-D teams): the ground's
    height; each robot within reach of it gets the row z_i + dz_i >= floor + p_i / 2 (label
    'r0-floor'; a straight step above it at both ends is above it throughout). A robot
    already below that rises as far as it must, at most nine tenths of its step. And a
    robot nearer the floor than an obstacle gets that obstacle's row with its normal's
    downward part removed (floor_normals): escaping down would end at the floor."""
    n = start.shape[0]  # pragma: no mutate (shape[1] is 2: only n < 2 differs, and has no robot pair)
    out = _Rows(nvar, start.shape[1])
    inside: list[tuple[str, float]] = []
    r_max = float(step_radius.max(initial=0.0))  # pragma: no mutate (never empty here; a larger r only adds candidates)
    if n >= 2:
        p_max = float(proximity.max())
        i, j, rel = near_pairs(start, None, p_max + 2 * r_max + horizon + 1e-9)
        if len(i):
            d = np.sqrt((rel * rel).sum(axis=1))
            p = np.maximum(proximity[i], proximity[j])
            keep = d < p + step_radius[i] + step_radius[j] + horizon
            i, j, rel, d, p = i[keep], j[keep], rel[keep], d[keep], p[keep]
        if len(i):
            for a, b, dist, pp in zip(i[d < p], j[d < p], d[d < p], p[d < p]):
                inside.append((f"{ids[a]}-{ids[b]}", float(dist - pp)))
            nv = _directions(rel, d, i + j)
            need = p + TIGHTEN - d
            names = [f"{ids[a]}-{ids[b]}" for a, b in zip(i, j)]
            out.add(nv, need, names, (i, 1.0), (j, -1.0))
            if hold_robust:  # either robot holds instead of stepping
                out.add(nv, need, [f"{x}|{ids[b]} holds" for x, b in zip(names, j)], (i, 1.0))
                out.add(nv, need, [f"{x}|{ids[a]} holds" for x, a in zip(names, i)], (j, -1.0))
    robots_inside = bool(inside)
    robot_rows = out.count
    m = len(obstacles)
    if n and m:
        te = lead + dt
        centre_end, rad_end, use_a = discs(obstacles.positions, obstacles.velocities,
                                           obstacles.max_speed, obstacles.max_accel,
                                           obstacles.radius, te)
        # the chosen disc's centre at the window start (the acceleration disc moves)
        centre_start = np.where(use_a[:, None], obstacles.positions + lead * obstacles.velocities,
                                obstacles.positions)
        shift = np.sqrt(((centre_end - centre_start) ** 2).sum(axis=1))
        p_max = max(float(proximity.max()), float(obstacles.proximity.max()))
        radius = p_max + r_max + float((rad_end + shift).max()) + horizon + 1e-9
        i, k, rel = near_pairs(start, centre_start, radius)
        if len(i):
            p = np.maximum(proximity[i], obstacles.proximity[k])
            d = np.sqrt((rel * rel).sum(axis=1))
            keep = d < p + rad_end[k] + step_radius[i] + shift[k] + horizon
            i, k, p, rel, d = i[keep], k[keep], p[keep], rel[keep], d[keep]
        if len(i):
            m0 = start_margin(start[i], obstacles.positions[k], obstacles.velocities[k],
                              obstacles.max_speed[k], obstacles.max_accel[k], obstacles.radius[k], p, lead)
            for a, b, mm in zip(i[m0 < 0], k[m0 < 0], m0[m0 < 0]):
                inside.append((f"{ids[a]}-{obstacles.ids[b]}", float(mm)))
            nv = _directions(rel, d, i + k)
            if floor is not None:
                nv = floor_normals(nv, start[i, 2] - floor - 0.5 * proximity[i], d, i + k)
            # n . (start + dq - centre_end) >= p + radius_end
            need = p + rad_end[k] + TIGHTEN - (nv * (start[i] - centre_end[k])).sum(axis=1)
            out.add(nv, need, [f"{ids[a]}-{obstacles.ids[b]}" for a, b in zip(i, k)], (i, 1.0))
    floor_from = out.count  # the floor rows come last
    if floor is not None and n:
        height = start[:, 2] - floor - 0.5 * proximity
        i = np.flatnonzero(height < step_radius + horizon + 1e-9)
        for a in i[height[i] < 0]:
            inside.append((f"{ids[a]}-floor", float(height[a])))
        if len(i):
            up = np.zeros((len(i), start.shape[1]))
            up[:, 2] = 1.0
            need = np.minimum(TIGHTEN - height[i], 0.9 * step_radius[i])
            out.add(up, need, [f"{ids[a]}-floor" for a in i], (i, 1.0))
    if not out.count:  # (no row, so no pair inside either)
        return empty(nvar)
    G, hh, robots = out.matrix()
    is_obstacle = np.zeros(out.count, bool)
    is_obstacle[robot_rows:] = True
    is_floor = None
    if floor is not None:
        is_floor = np.zeros(out.count, bool)
        is_floor[floor_from:] = True
    return Separation(G, hh, tuple(out.labels), tuple(sorted(set(inside), key=lambda x: x[1])),
                      is_obstacle, robots, robots_inside, is_floor)


def standoff(ids: tuple[str, ...], proximity: np.ndarray, start: np.ndarray,
             step_radius: np.ndarray, obstacles, lead: float, dt: float, nvar: int,
             time: float, floor: float | None = None) -> Separation:
    """Soft rows that keep robots off where moving obstacles can be over the next ``time``
    seconds after the window (a horizon T = lead + dt + time). For each moving obstacle the
    smaller of its two reachable discs at T is used (coordinator.reach): the speed disc
    (centre fixed, radius growing with max_speed: a mover that may turn at once, such as a
    chaser, keeps robots max_speed * T away), or the acceleration disc, whose centre moves
    along the velocity estimate (a predictable mover keeps robots off its path, not out of
    a circle around it). The robot's end position must be clear of the disc's path over
    [end of the window, T]: with one direction n (from the path's nearest point to the
    robot), n . (x - c(t)) - radius(t) is concave in t, so the rows at both ends suffice.

    The program pays ControllerParams.standoff_gain for every metre a row is violated, so
    the team gives way to a mover while it still can, instead of letting it come to the edge
    of its tolerance, where a mover that follows a robot, or movers on two sides, could
    corner it. A planning aid only: the hard rows of :func:`separation` and the exact checks
    are the certificate. floor (3-D teams): near it the normals do not point down
    (floor_normals), so a mover from above pushes robots aside, not into the ground."""
    n = start.shape[0]  # pragma: no mutate (shape[1] is 2: only n = 0 differs, and finds no pair)
    if not len(obstacles):
        return empty(nvar)
    moving = np.flatnonzero((obstacles.max_speed > 0) | (obstacles.radius > 0))
    if not (n and len(moving) and time > 0):
        return empty(nvar)
    te, T = lead + dt, lead + dt + time
    # the disc chosen at the horizon, and its centre and radius at both ends of the horizon
    _, _, use_a = discs(obstacles.positions, obstacles.velocities, obstacles.max_speed,
                        obstacles.max_accel, obstacles.radius, T)
    ends = []
    accel = np.where(use_a, obstacles.max_accel, 0.0)  # pragma: no mutate (read only where use_a)
    for t in (te, T):
        c = np.where(use_a[:, None], obstacles.positions + t * obstacles.velocities, obstacles.positions)
        r = np.where(use_a, obstacles.radius + 0.5 * accel * t * t,
                     obstacles.radius + obstacles.max_speed * t)
        ends.append((c, r))
    (c0, r0), (c1, r1) = ends
    p_max = max(float(proximity.max()), float(obstacles.proximity.max()))
    reach = float(step_radius.max())
    # candidate pairs: robots near either end of the path (the path is a segment)
    length = np.sqrt(((c1 - c0) ** 2).sum(axis=1))
    mid = 0.5 * (c0 + c1)
    radius = p_max + float((0.5 * length + np.maximum(r0, r1))[moving].max()) + reach + 1e-9
    i, k, _ = near_pairs(start, mid[moving], radius)
    if not len(i):
        return empty(nvar)
    k = moving[k]
    p = np.maximum(proximity[i], obstacles.proximity[k])
    seg = c1[k] - c0[k]
    ll = (seg * seg).sum(axis=1)
    s_par = np.clip(((start[i] - c0[k]) * seg).sum(axis=1) / np.where(ll > 0, ll, 1.0), 0.0, 1.0)  # pragma: no mutate (a safe denominator: 0 / anything where ll = 0)
    near = c0[k] + s_par[:, None] * seg
    rel = start[i] - near
    d = np.sqrt((rel * rel).sum(axis=1))
    keep = d < p + np.maximum(r0[k], r1[k]) + step_radius[i]
    i, k, p, rel, d = i[keep], k[keep], p[keep], rel[keep], d[keep]
    if not len(i):
        return empty(nvar)
    nv = _directions(rel, d, i + k)
    if floor is not None:
        nv = floor_normals(nv, start[i, 2] - floor - 0.5 * proximity[i], d, i + k)
    out = _Rows(nvar, start.shape[1])
    names = [f"{ids[a]}-{obstacles.ids[b]}" for a, b in zip(i, k)]
    for c, r in ends:
        # n . (start + dq - c(t)) >= p + r(t)
        out.add(nv, p + r[k] - (nv * (start[i] - c[k])).sum(axis=1), names, (i, 1.0))
    G, need, robots = out.matrix()
    return Separation(G, need, tuple(out.labels), obstacle=np.ones(out.count, bool), robots=robots)
