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

import numpy as np
import scipy.sparse as sp

from .graphs import cross_pairs_within, pairs_within
from .reach import discs, start_margin

TIGHTEN = 1e-6  # m added to every row's requirement, against the solver's tolerance


def _directions(rel: np.ndarray, d: np.ndarray, salt: np.ndarray) -> np.ndarray:
    """Unit vectors along ``rel`` (k, 2); a coincident pair gets a fixed direction of its
    own (any unit vector gives a valid row; the golden angle spreads them apart)."""
    angle = 2.399963229728653 * salt
    fixed = np.column_stack([np.cos(angle), np.sin(angle)])
    safe = np.where(d > 1e-12, d, 1.0)[:, None]
    return np.where((d > 1e-12)[:, None], rel / safe, fixed)


@dataclass(frozen=True)
class Separation:
    """G x >= h, one row per pair condition; labels name the pair of each row
    ('r0-r1', 'r0-r1|r1 holds', 'r0-o2'). inside: the pairs already within their
    tolerance at the window start, (label, margin m) with margin < 0."""

    G: sp.csr_matrix
    h: np.ndarray
    labels: tuple[str, ...]
    inside: tuple[tuple[str, float], ...] = ()

    def __len__(self) -> int:
        return len(self.h)


def separation(ids: tuple[str, ...], proximity: np.ndarray, start: np.ndarray,
               step_radius: np.ndarray, obstacles, lead: float, dt: float, nvar: int,
               hold_robust: bool = True, horizon: float = 0.0) -> Separation:
    """The half-plane rows of every pair that could come within its tolerance during the
    step (robots within ``step_radius`` of ``start``), plus those within ``horizon`` metres
    more. obstacles: coordinator.model.Obstacles as observed."""
    n = start.shape[0]
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    vals: list[np.ndarray] = []
    h: list[np.ndarray] = []
    labels: list[str] = []
    inside: list[tuple[str, float]] = []
    count = 0
    r_max = float(step_radius.max(initial=0.0))
    if n >= 2:
        p_max = float(proximity.max())
        pr = pairs_within(start, p_max + 2 * r_max + horizon + 1e-9)
        i, j = pr[:, 0], pr[:, 1]
        rel = start[i] - start[j]
        d = np.sqrt((rel * rel).sum(axis=1))
        p = np.maximum(proximity[i], proximity[j])
        keep = d < p + step_radius[i] + step_radius[j] + horizon
        i, j, rel, d, p = i[keep], j[keep], rel[keep], d[keep], p[keep]
        for a, b, dist, pp in zip(i[d < p], j[d < p], d[d < p], p[d < p]):
            inside.append((f"{ids[a]}-{ids[b]}", float(dist - pp)))
        nv = _directions(rel, d, i + j)
        need = p + TIGHTEN - d
        cases = [(True, True, "")] + ([(True, False, "|{b} holds"), (False, True, "|{a} holds")]
                                      if hold_robust else [])
        for mi, mj, tag in cases:
            k = len(i)
            r = count + np.arange(k)
            for moves, robot, sign in ((mi, i, 1.0), (mj, j, -1.0)):
                if moves:
                    rows += [r, r]
                    cols += [2 * robot, 2 * robot + 1]
                    vals += [sign * nv[:, 0], sign * nv[:, 1]]
            h.append(need)
            labels += [f"{ids[a]}-{ids[b]}" + tag.format(a=ids[a], b=ids[b]) for a, b in zip(i, j)]
            count += k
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
        pr = cross_pairs_within(start, centre_start, radius)
        i, k = pr[:, 0], pr[:, 1]
        p = np.maximum(proximity[i], obstacles.proximity[k])
        rel = start[i] - centre_start[k]
        d = np.sqrt((rel * rel).sum(axis=1))
        keep = d < p + rad_end[k] + step_radius[i] + shift[k] + horizon
        i, k, p, rel, d = i[keep], k[keep], p[keep], rel[keep], d[keep]
        m0 = start_margin(start[i], obstacles.positions[k], obstacles.velocities[k],
                          obstacles.max_speed[k], obstacles.max_accel[k], obstacles.radius[k], p, lead)
        for a, b, mm in zip(i[m0 < 0], k[m0 < 0], m0[m0 < 0]):
            inside.append((f"{ids[a]}-{obstacles.ids[b]}", float(mm)))
        nv = _directions(rel, d, i + k)
        # n . (start + dq - centre_end) >= p + radius_end
        need = p + rad_end[k] + TIGHTEN - (nv * (start[i] - centre_end[k])).sum(axis=1)
        r = count + np.arange(len(i))
        rows += [r, r]
        cols += [2 * i, 2 * i + 1]
        vals += [nv[:, 0], nv[:, 1]]
        h.append(need)
        labels += [f"{ids[a]}-{obstacles.ids[b]}" for a, b in zip(i, k)]
        count += len(i)
    if count:
        G = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(count, nvar))
        hh = np.concatenate(h)
    else:
        G, hh = sp.csr_matrix((0, nvar)), np.zeros(0)
    return Separation(G, hh, tuple(labels), tuple(sorted(set(inside), key=lambda x: x[1])))
