"""Independent collision audit of the ground truth with python-fcl.

The world simulator audits every tick without sharing code with the controller (nothing
here imports ``coordinator``). The audited predicate is exactly

    contact(i, j)  <=>  ||q_i - q_j|| < max(p_i, p_j) - margin

for every robot-robot and every robot-obstacle pair (obstacle-obstacle pairs never count),
where p are the proximity tolerances (metres) and ``margin`` (metres, default 1e-6) keeps a
pair that exactly touches its tolerance from counting. The predicate is symmetric and each
pair is reported once. A 3-D team's world may have a floor at height f: a robot whose centre
is below f + p_i / 2 - margin (its body, the sphere of half its tolerance, in the ground)
is in contact with it, reported as the pair (robot, "floor").

How fcl computes it
-------------------
Spheres cannot express max(p_i, p_j) directly (two spheres touch at r_i + r_j), so fcl does
the broad phase and the exact predicate is evaluated on the pairs it returns:

1. Every object is an ``fcl.Sphere`` of one common radius R, centred at (x, y, z) (z = 0 for
   a planar team), with
   2R = P - margin (plus a relative slack of 1e-9 against rounding), P = the largest
   tolerance that enters any pair. A contact pair has d < p_ij - margin <= 2R, so its
   spheres overlap: ``DynamicAABBTreeCollisionManager.collide`` (robots with themselves,
   robots against an obstacle manager) visits it. Our callback never stops the traversal
   (fcl's default callback stops at the first contact) and evaluates the exact predicate on
   the centre distance computed from the positions given to :meth:`CollisionAuditor.audit`.
2. The minimum distances and the minimum margin are exact over *all* pairs, not only near
   ones: ``manager.distance`` is run with a callback that evaluates each visited pair exactly
   and returns, as fcl's pruning threshold, max(best_d - 2R, best_g + P - 2R) where best_d is
   the smallest centre distance and best_g the smallest d - p_ij found so far. A subtree is
   pruned only when its AABB distance reaches that threshold; for separated spheres the AABB
   distance is below the surface distance s = d - 2R, so a pruned pair has d >= best_d and
   d - p_ij >= d - P >= best_g. Pairs whose spheres overlap (s < 0, where the AABB bound
   fails) were all visited in step 1. Both searches are seeded with step 1's values.

fcl hands the callback fresh wrappers of the collision objects; the objects are identified
through the geometry that ``fcl.distance`` reports (each object has its own Sphere).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import fcl
import numpy as np

from sdpteam.errors import InvalidInput

log = logging.getLogger(__name__)

_SLACK = 1e-9  # relative inflation of the broad-phase spheres against rounding in fcl


@dataclass(frozen=True)
class Contact:
    """One audited contact: ids ``a`` and ``b`` (``a`` is always a robot; for two robots the
    one listed first at construction), their centre ``distance`` (m) and the pair's
    ``tolerance`` max(p_a, p_b) (m). A contact means distance < tolerance - margin."""

    a: str
    b: str
    distance: float
    tolerance: float


@dataclass(frozen=True)
class AuditResult:
    """The audit of one configuration.

    contacts: every contact pair, robot-robot first, then robot-obstacle, each in
        construction order, then robot-floor (``b`` "floor", ``distance`` the robot's height
        above it, ``tolerance`` p / 2).
    min_robot_robot / min_robot_obstacle: smallest centre distance (m) over all such pairs,
        ``None`` when there is no such pair.
    min_margin: smallest distance - max(p_i, p_j) (m) over all audited pairs, and height -
        p_i / 2 over the robots with a floor (negative means inside a tolerance), ``None``
        when there is no pair at all.
    """

    contacts: list[Contact]
    min_robot_robot: float | None
    min_robot_obstacle: float | None
    min_margin: float | None

    @property
    def n_contacts(self) -> int:
        """Number of contact pairs."""
        return len(self.contacts)


def _tolerances(ids: Sequence[str], value: float | Sequence[float], what: str) -> np.ndarray:
    """Broadcast a scalar or per-object tolerance to shape (len(ids),) and validate it."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(len(ids), float(arr))
    if arr.shape != (len(ids),):
        raise InvalidInput(f"{what}: expected a scalar or {len(ids)} values, got shape {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr) | (arr < 0.0))
    if bad.size:
        k = int(bad[0])
        raise InvalidInput(f"{what}[{ids[k]!r}]: tolerance must be finite and >= 0, got {arr[k]}")
    return arr


class _Pass:
    """Accumulator of one audit call: exact pair evaluation shared by both fcl phases."""

    def __init__(self, auditor: CollisionAuditor, pos: np.ndarray) -> None:
        self.aud = auditor
        self.pos = pos  # (n + m, dim) robots then obstacles
        self.contacts: dict[tuple[int, int], Contact] = {}
        self.best_rr = math.inf
        self.best_ro = math.inf
        self.best_g = math.inf

    def visit(self, o1: fcl.CollisionObject, o2: fcl.CollisionObject) -> None:
        """Evaluate the pair exactly from the given positions (fcl only names the pair)."""
        res = fcl.DistanceResult()
        fcl.distance(o1, o2, self.aud._dreq, res)  # pragma: no mutate (None: the default request)
        i = self.aud._index[id(res.o1)]
        j = self.aud._index[id(res.o2)]
        if i > j:  # pragma: no mutate (swapping i == j changes nothing)
            i, j = j, i
        n = self.aud.n_robots
        # fcl never hands over a self pair or an obstacle-obstacle pair (the obstacles are
        # only ever queried against the robots): a guard, not observable
        if i >= n or i == j:  # pragma: no mutate (see above)
            return
        d = math.dist(self.pos[i], self.pos[j])
        tol = max(self.aud._tol[i], self.aud._tol[j])
        if j < n:
            self.best_rr = min(self.best_rr, d)
        else:
            self.best_ro = min(self.best_ro, d)
        self.best_g = min(self.best_g, d - tol)
        if d < tol - self.aud.margin and (i, j) not in self.contacts:
            self.contacts[(i, j)] = Contact(self.aud._ids[i], self.aud._ids[j], d, tol)

    def on_collide(self, o1: fcl.CollisionObject, o2: fcl.CollisionObject, _data: object) -> bool:
        self.visit(o1, o2)
        return False  # never stop: collect every candidate

    def _threshold(self, best_d: float, p_max: float) -> float:
        two_r = 2.0 * self.aud._radius
        # a larger threshold only prunes less (slower, the same result)
        return max(best_d - two_r, self.best_g + p_max - two_r)  # pragma: no mutate (see above)

    def on_distance_rr(self, o1: fcl.CollisionObject, o2: fcl.CollisionObject,
                       _data: object) -> tuple[bool, float]:
        self.visit(o1, o2)
        return False, self._threshold(self.best_rr, self.aud._p_rr)

    def on_distance_ro(self, o1: fcl.CollisionObject, o2: fcl.CollisionObject,
                       _data: object) -> tuple[bool, float]:
        self.visit(o1, o2)
        return False, self._threshold(self.best_ro, self.aud._p_ro)


class CollisionAuditor:
    """Audit robot-robot and robot-obstacle contacts of a fixed set of objects with fcl.

    robot_ids, obstacle_ids: object ids (unique over both sets).
    robot_radius, obstacle_radius: the proximity tolerances p (m) -- despite the names these
        are *not* sphere radii: a pair is in contact when its centre distance is below
        max(p_i, p_j) - margin. A scalar applies to every object of the set.
    margin: metres subtracted from each pair's tolerance (default 1e-6), so a pair exactly at
        its tolerance is not a contact. May be negative to audit near misses.

    The sets are fixed at construction; :meth:`audit` moves the objects each call.
    """

    def __init__(self, robot_ids: Sequence[str], robot_radius: float | Sequence[float],
                 obstacle_ids: Sequence[str] = (), obstacle_radius: float | Sequence[float] = (),
                 *, margin: float = 1e-6, floor: float | None = None) -> None:
        robot_ids = [str(r) for r in robot_ids]
        obstacle_ids = [str(o) for o in obstacle_ids]
        ids = robot_ids + obstacle_ids
        if len(set(ids)) != len(ids):
            dup = sorted({x for x in ids if ids.count(x) > 1})
            raise InvalidInput(f"ids must be unique over robots and obstacles; repeated: {dup}")
        if not math.isfinite(margin):
            raise InvalidInput(f"margin must be finite, got {margin}")
        if floor is not None and not math.isfinite(floor):
            raise InvalidInput(f"floor must be finite, got {floor}")
        self.floor = None if floor is None else float(floor)
        p_r = _tolerances(robot_ids, robot_radius, "robot_radius")
        p_o = _tolerances(obstacle_ids, obstacle_radius, "obstacle_radius")
        self.n_robots = len(robot_ids)
        self.n_obstacles = len(obstacle_ids)
        self.margin = float(margin)
        self._ids = ids
        self._tol = np.concatenate([p_r, p_o]).tolist()
        # (a larger broad-phase radius only adds candidates, each evaluated exactly, and with
        # fewer than two robots the robot pass never runs: the fallbacks are not observable)
        self._p_rr = float(p_r.max()) if self.n_robots >= 2 else 0.0  # pragma: no mutate (see above)
        self._p_ro = (float(max(p_r.max(), p_o.max()))
                      if self.n_robots and self.n_obstacles else 0.0)  # pragma: no mutate (see above)
        p_max = max(self._p_rr, self._p_ro)
        reach = max(p_max - self.margin, 0.0)  # the largest contact distance (m)  # pragma: no mutate (see above)
        # any radius at least reach / 2 gives the same audit (candidates are evaluated exactly);
        # the slack only guards pairs within fcl's rounding (1e-9) of their tolerance
        self._radius = reach / 2.0 * (1.0 + _SLACK) + _SLACK * max(p_max, 1.0)  # pragma: no mutate (see above)
        self._dreq = fcl.DistanceRequest()  # pragma: no mutate (fcl's default request)

        self._geoms = [fcl.Sphere(self._radius) for _ in ids]
        self._objs = [fcl.CollisionObject(g, fcl.Transform()) for g in self._geoms]  # pragma: no mutate (the default)
        self._index = {id(g): k for k, g in enumerate(self._geoms)}
        self._robots = self._manager(self._objs[: self.n_robots])
        self._obstacles = self._manager(self._objs[self.n_robots:])

    @staticmethod
    def _manager(objs: list[fcl.CollisionObject]) -> fcl.DynamicAABBTreeCollisionManager | None:
        if not objs:
            return None
        manager = fcl.DynamicAABBTreeCollisionManager()
        manager.registerObjects(objs)
        manager.setup()
        return manager

    @property
    def ids(self) -> tuple[str, ...]:
        """Robot ids then obstacle ids, in construction order."""
        return tuple(self._ids)

    def _positions(self, value: np.ndarray, rows: int, what: str, dim: int | None = None) -> np.ndarray:
        arr = np.asarray(value, dtype=float)
        if rows == 0 and arr.size == 0:
            return np.zeros((0, dim or 2))  # pragma: no mutate (extra rows past n + m are never read)
        cols = arr.shape[1] if arr.ndim == 2 else None
        if arr.ndim != 2 or arr.shape[0] != rows or cols not in ((dim,) if dim else (2, 3)):
            want = f"({rows}, {dim})" if dim else f"({rows}, 2) or ({rows}, 3)"
            raise InvalidInput(f"{what}: expected shape {want}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise InvalidInput(f"{what}: positions must be finite")
        return arr

    def audit(self, robot_positions: np.ndarray,
              obstacle_positions: np.ndarray | None = None) -> AuditResult:
        """Audit one configuration.

        robot_positions: (n, 2) metres (a planar team) or (n, 3) (a 3-D team), in
        construction order; obstacle_positions: (m, 2) or (m, 3), as the robots' (may be
        omitted when m = 0). Headings play no part.
        """
        q = self._positions(robot_positions, self.n_robots, "robot_positions")
        D = q.shape[1] if self.n_robots else None
        o = self._positions(np.zeros((0, D or 2)) if obstacle_positions is None else obstacle_positions,  # pragma: no mutate (any empty array)
                            self.n_obstacles, "obstacle_positions", D)
        pos = np.concatenate([q, o]) if len(o) or not len(q) else q
        centres = np.zeros((len(pos), 3))
        centres[:, : pos.shape[1]] = pos  # a planar team's objects at z = 0
        for obj, c in zip(self._objs, centres):
            obj.setTranslation(c)
        for manager in (self._robots, self._obstacles):
            if manager is not None:
                manager.update()

        acc = _Pass(self, pos)
        # one robot has no robot pair, and with two the distance pass below visits their pair
        if self._robots is not None and self.n_robots >= 2:  # pragma: no mutate (see above)
            self._robots.collide(None, acc.on_collide)
        if self._robots is not None and self._obstacles is not None:
            self._robots.collide(self._obstacles, None, acc.on_collide)
        if self._robots is not None and self.n_robots >= 2:  # pragma: no mutate (see above)
            self._robots.distance(None, acc.on_distance_rr)
        if self._robots is not None and self._obstacles is not None:
            self._robots.distance(self._obstacles, None, acc.on_distance_ro)

        order = sorted(acc.contacts, key=lambda ij: (ij[1] >= self.n_robots, ij))
        contacts = [acc.contacts[k] for k in order]
        if self.floor is not None and self.n_robots:
            if q.shape[1] != 3:
                raise InvalidInput("robot_positions: a floor needs positions (x, y, z)")
            for i in range(self.n_robots):
                height, body = float(q[i, 2]) - self.floor, self._tol[i] / 2.0
                acc.best_g = min(acc.best_g, height - body)
                if height < body - self.margin:
                    contacts.append(Contact(self._ids[i], "floor", height, body))
        if contacts:
            log.debug("audit: %d contacts, min margin %.3g m", len(contacts), acc.best_g)
        return AuditResult(
            contacts=contacts,
            min_robot_robot=acc.best_rr if self.n_robots >= 2 else None,
            min_robot_obstacle=acc.best_ro if self.n_robots and self.n_obstacles else None,
            min_margin=acc.best_g if math.isfinite(acc.best_g) else None,
        )
