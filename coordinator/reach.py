"""Where obstacles and targets can be during an epoch, and clearance bounds that hold for
every motion within their declared bounds (DESIGN.md section 3).

Timing: the observation is at time 0; the epoch's command is executed over the window
[lead, lead + dt] (``lead`` is the latency allowance; 0 in lockstep). A body observed at o
with velocity estimate v, declared speed bound V, acceleration bound A (inf: none) and an
initial uncertainty radius r0 lies at time t in both discs

    S(t): centre o,         radius r0 + V t          (speed bound)
    A(t): centre o + v t,   radius r0 + A t^2 / 2    (acceleration bound, finite A only)

so a robot clear of either disc is clear of the body. A robot moves in a straight line over
the window: r(u) = s + u (step / dt), u = t - lead in [0, dt].

Every function here returns a *lower bound* that is exact for the motions it covers:
the distance from a moving point to the S disc minus its radius is convex in time and is
minimized in closed form; the A disc's quadratic radius is bounded above by its chord on a
few sub-intervals, which again leaves a convex function minimized in closed form.
"""

from __future__ import annotations

import numpy as np

A_PIECES = 4  # sub-intervals of the window for the acceleration disc's chord bound


def discs(positions: np.ndarray, velocities: np.ndarray, max_speed: np.ndarray,
          max_accel: np.ndarray, radius: np.ndarray,
          t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The smaller valid disc (a ball in 3-D) of each body at time ``t`` >= 0: centres
    (m, dim), radii (m,),
    and which disc it is (m,) bool: True for the acceleration disc, whose centre moves with
    the velocity estimate, False for the speed disc, whose centre stays at the position.

    Both discs contain the body; the acceleration disc is taken where its radius is not
    larger (always for a constant-velocity body, A = 0)."""
    r_s = radius + max_speed * t
    if t > 0:  # an infinite bound's radius is +inf, with no warning (inf * t)  # pragma: no mutate (>= at t = 0 gives the same radii, with a warning)
        r_a = radius + 0.5 * max_accel * t * t
    else:
        r_a = np.where(np.isfinite(max_accel), radius, np.inf)
    use_a = r_a <= r_s
    centres = np.where(use_a[:, None], positions + t * velocities, positions)
    return centres, np.where(use_a, r_a, r_s), use_a


def min_norm_minus_linear(a: np.ndarray, b: np.ndarray, c: np.ndarray | float,
                          lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    """min over u in [lo, hi] of |a + b u| - c u, row by row: a, b (k, dim), dim 2 or 3,
    c (k,) >= 0; lo, hi scalars or (k,) (one interval per row).

    The function is convex in u (a norm of an affine map minus a linear term), so the
    minimizer over the interval is the clipped stationary point: where (|b|^2 u + a.b) /
    |a + b u| = c, i.e. |b|^2 u + a.b = c sqrt(D / (|b|^2 - c^2)), D = |a x b|^2 =
    |a|^2 |b|^2 - (a.b)^2 (in any dimension), when c < |b|; for c >= |b| the function does
    not increase and the minimum is at ``hi``."""
    alpha = (b * b).sum(axis=1)
    beta = (a * b).sum(axis=1)
    if a.shape[1] == 2:  # the planar cross product: exact, where the identity cancels
        cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    else:
        cross = np.sqrt((np.cross(a, b) ** 2).sum(axis=1))
    gap = alpha - c * c
    moving = gap > 1e-300  # pragma: no mutate (> vs >= at a 1e-300 guard)
    with np.errstate(divide="ignore", invalid="ignore"):  # pragma: no mutate (warnings only)
        # (the 1.0s are safe denominators where the value is replaced by hi)
        u = np.where(moving, (c * np.abs(cross) / np.sqrt(np.where(moving, gap, 1.0)) - beta)  # pragma: no mutate (a safe denominator)
                     / np.where(moving, alpha, 1.0), hi)  # pragma: no mutate (a safe denominator)
    u = np.clip(u, lo, hi)
    r = a + u[:, None] * b
    return np.sqrt((r * r).sum(axis=1)) - c * u


def segment_min_distance(r0: np.ndarray, dr: np.ndarray) -> np.ndarray:
    """min over s in [0, 1] of |r0 + s dr| for arrays of relative positions (k, dim)."""
    return min_norm_minus_linear(r0, dr, 0.0, 0.0, 1.0)


def obstacle_clearance(start: np.ndarray, step: np.ndarray, lead: float, dt: float,
                       positions: np.ndarray, velocities: np.ndarray, max_speed: np.ndarray,
                       max_accel: np.ndarray, radius: np.ndarray,
                       tolerance: np.ndarray) -> np.ndarray:
    """A lower bound, exact for straight robot motion, on min over the window of
    distance(robot, body) - tolerance, for every body motion within the declared bounds.

    start, step (k, dim): each robot's position at the window start and its step over the
    window; positions, velocities (k, dim), max_speed, max_accel, radius, tolerance (k,): the
    body of each row at the observation. Rows are pairs (robot, body)."""
    k = start.shape[0]
    if k == 0:
        return np.zeros(0)
    b = step / dt
    f = np.flatnonzero(np.isfinite(max_accel))
    if not len(f):
        # speed disc: |s - o + b u| - (r0 + V (lead + u))
        return (min_norm_minus_linear(start - positions, b, max_speed, 0.0, dt)
                - radius - max_speed * lead - tolerance)
    # the speed disc's rows, then the acceleration disc's (finite rows only), one piece of
    # the window at a time: A (lead + u)^2 / 2 <= its chord on [u0, u1],
    # A (lead + u0)^2 / 2 + c (u - u0), so each piece is a norm minus a linear term again
    A = max_accel[f]
    edges = np.linspace(0.0, dt, A_PIECES + 1) if (A > 0).any() else np.array([0.0, dt])  # pragma: no mutate (more pieces only tighten a sound bound)
    u0, u1 = np.repeat(edges[:-1], len(f)), np.repeat(edges[1:], len(f))
    pieces = len(edges) - 1
    A_rep = np.tile(A, pieces)
    c = 0.5 * A_rep * (2 * lead + u0 + u1)
    rel0 = np.tile(start[f] - positions[f] - lead * velocities[f], (pieces, 1))  # the A disc's centre at u = 0
    rel_v = np.tile(b[f] - velocities[f], (pieces, 1))
    values = min_norm_minus_linear(
        np.concatenate([start - positions, rel0]), np.concatenate([b, rel_v]),
        np.concatenate([max_speed, c]), np.concatenate([np.zeros(k), u0]),
        np.concatenate([np.full(k, dt), u1]))
    best = values[:k] - radius - max_speed * lead - tolerance
    acc = (values[k:] - (0.5 * A_rep * (lead + u0) ** 2 - c * u0)).reshape(pieces, len(f)).min(axis=0)
    best[f] = np.maximum(best[f], acc - radius[f] - tolerance[f])
    return best


def start_margin(points: np.ndarray, positions: np.ndarray, velocities: np.ndarray,
                 max_speed: np.ndarray, max_accel: np.ndarray, radius: np.ndarray,
                 tolerance: np.ndarray, t: float) -> np.ndarray:
    """distance(point, body) - tolerance at time ``t``, a lower bound over every body
    position within the bounds (rows are pairs): a point clear of either disc is clear."""
    d_s = np.sqrt(((points - positions) ** 2).sum(axis=1)) - radius - max_speed * t
    rel = points - positions - t * velocities
    with np.errstate(invalid="ignore"):  # pragma: no mutate (warnings only)
        d_a = np.where(np.isfinite(max_accel),
                       np.sqrt((rel * rel).sum(axis=1)) - radius - 0.5 * max_accel * t * t, -np.inf)
    return np.maximum(d_s, d_a) - tolerance
