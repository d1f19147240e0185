"""Aiming rows: a planning aid that turns each robot's directional sensor toward a target.

The coverage LMI's edge weight f_D is a product of sigmoids (DESIGN.md 1.4). Far outside a
cone its gradient vanishes, so neither the nominal program's coverage objective nor the
re-acquisition program turns a robot toward a target it does not see: a target behind two
robots gave them turn rates of exactly 0, and a target that ran past the robot covering it
was lost for 6 s while the others, 3-5 m away, never turned.

The aiming rows are soft, like the standoff rows (coordinator.separation.standoff). Each
robot with a directional sensor aims at the target it can cover soonest. That target is
the one with the least time to turn into the cone plus the time to come within range (or
to back off, below), from the robot's turn rate and speed. Let e be the target's bearing
from the cone's centre line, w the cone's half-width and r its range, both shrunk as the
coverage certificate shrinks them (by the offsets and the target's reach disc). Then

    dtheta_i + b . dq_i >= e - w,   -dtheta_i - b . dq_i >= -e - w
                                               (turn until |e - b . dq_i - dtheta_i| <= w)
    (p - q_i) / d . dq_i >= d - r              (come within range, linearized at q_i)

where b = t / max(d, BEARING_FLOOR), t the unit normal to the line of sight (counter-clockwise): the bearing of
p from q_i + dq_i is e - b . dq_i to first order. A robot can keep a target that passes it
in its cone by moving with it, not only by turning: a target at 2.5 m moving across the
line of sight at 1.45 m/s sweeps 0.58 rad/s, beyond a 0.5 rad/s turn rate, and a robot
moving alongside at 1 m/s leaves 0.18 rad/s to turn. Without the b term the program could
not see that (measured on classes.track, docs/liveness.md, "Targets").

with p the target's predicted place at the window's end, d its distance and each radian or
metre short costing ``aim_gain``. A robot can also be too close: at distance d the target's
reach disc (radius rho) takes arcsin(rho / d) of the half-width, and near the robot all of
it (a target 1.2 m away at 1.45 m/s takes 14 of a 20 degree half-width). So a third row
keeps the robot at least

    d_near = rho / sin(s w0)                   -(p - q_i) / d . dq_i >= d_near - d

from its target, with w0 the half-width the offsets leave (the disc then takes at most the
share s = NEAR_SHARE of it). It is left out when d_near is not inside the certified range, where there is no
such band. A robot that holds its target inside the shrunk cone, in that band, pays
nothing. The target moves too, so a robot whose target sits at the cone's edge keeps
turning with it. Nothing here enters a certificate: the LMIs and exact checks decide safety
and coverage as before.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .graphs import wrap_angle
from .separation import Separation

# The share of a cone's half-width the target's reach disc may take before its robot is
# too close (module docstring). Measured on 42 runs of classes.track, seeds 0-11 and 20-28
# with other speeds, turn rates and cone widths, in lockstep and with a 0.1 s allowance:
# summed certified fraction 41.09 without the near row, 41.42 at 1/2, 41.56 at 3/4 and
# 41.37 at 1 (docs/liveness.md, "Targets").
NEAR_SHARE = 0.75

# The distance (m) below which the turn rows' bearing term is computed as if the target
# were this far: nearer, a step of half a metre would swing the linearized bearing by more
# than a radian. On classes.track seeds 0-29 in real time, floors of 0.2, 0.5 and 1.0 m
# gave the same certified epochs (the near row keeps robots farther than this).
BEARING_FLOOR = 0.5


def aim(ids: tuple[str, ...], positions: np.ndarray, headings: np.ndarray, fov: np.ndarray,
        max_speed: np.ndarray, max_turn: np.ndarray, targets: np.ndarray,
        target_radius: np.ndarray, target_ids: tuple[str, ...], off_r: float, off_a: float,
        nvar: int) -> Separation | None:
    """The aiming rows G x >= h (module docstring), labelled 'r0>t1 turn', 'r0>t1 range'
    and 'r0>t1 near'.

    positions (n, 2), headings (n,): the window's start; fov (n, 5) as TeamArrays.fov
    (NaN rows: no sensor); targets (u, 2), target_radius (u,): the targets' reach discs
    at the window's end; nvar: the program's decision length (3 n, headings included).
    None when no robot has a sensor or there is no target."""
    n, u = positions.shape[0], targets.shape[0]
    has = ~np.isnan(fov[:, 0])  # NaN: no sensor; an unlimited range (inf) is a cone too
    if not u or not has.any():
        return None
    rel = targets[None, :, :] - positions[:, None, :]  # (n, u, 2)
    d = np.linalg.norm(rel, axis=2)
    rho = np.asarray(target_radius, float)[None, :]
    rng, tmin, tmax = fov[:, 0:1], fov[:, 1:2], fov[:, 2:3]
    centre = 0.5 * (tmin + tmax)
    with np.errstate(divide="ignore", invalid="ignore"):
        shrink = np.arcsin(np.clip(rho / np.where(d > 0, d, 1.0), 0.0, 1.0))
    wide = 0.5 * (tmax - tmin) - off_a  # the half-width the offsets leave
    half = np.maximum(wide - shrink, 0.0)
    reach = rng - off_r - rho  # inf for an unlimited range
    # the nearest distance at which the disc takes at most NEAR_SHARE of that half-width
    with np.errstate(divide="ignore", invalid="ignore"):
        near = np.where(wide > 0, rho / np.sin(np.clip(NEAR_SHARE * wide, 1e-9, None)), np.inf)
    near = np.where(near < reach, near, np.nan)  # NaN: no such band, no row
    e = wrap_angle(np.arctan2(rel[..., 1], rel[..., 0]) - headings[:, None] - centre)
    turn_short = np.maximum(np.abs(e) - half, 0.0)
    range_short = np.where(np.isfinite(reach), np.maximum(d - reach, 0.0), 0.0)
    range_short = range_short + np.where(np.isnan(near), 0.0, np.maximum(near - d, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        soon = (np.where(turn_short > 0, turn_short / max_turn[:, None], 0.0)
                + np.where(range_short > 0, range_short / max_speed[:, None], 0.0))
    pick = np.argmin(soon, axis=1)  # each robot's target (ties: the first)
    sel = np.flatnonzero(has)
    j = pick[sel]
    e_s, w_s, d_s, r_s = e[sel, j], half[sel, j], d[sel, j], reach[sel, j]
    n_s = near[sel, j]
    ranged = np.isfinite(r_s) & (d_s > 0)
    close = ~np.isnan(n_s) & (d_s > 0)
    m, k, c = len(sel), int(ranged.sum()), int(close.sum())
    # rows: per robot its two turn rows (2 i, 2 i + 1), then the range rows of those in range.
    # The bearing moves with the robot's step too, by -b . dq, b = t / max(d, BEARING_FLOOR)
    # with t the unit normal (counter-clockwise) to the line of sight
    rel_s = rel[sel, j]
    with np.errstate(divide="ignore", invalid="ignore"):
        b = (np.column_stack([-rel_s[:, 1], rel_s[:, 0]])
             / (np.where(d_s > 0, d_s, 1.0) * np.maximum(d_s, BEARING_FLOOR))[:, None])
    turn_rows = np.repeat(np.arange(2 * m), 3)
    turn_cols = np.repeat(np.column_stack([2 * n + sel, 2 * sel, 2 * sel + 1]), 2, axis=0).ravel()
    sign = np.tile([1.0, -1.0], m)[:, None]
    turn_vals = (sign * np.repeat(np.column_stack([np.ones(m), b]), 2, axis=0)).ravel()
    turn_h = np.column_stack([e_s - w_s, -e_s - w_s]).ravel()
    rsel = sel[ranged]
    with np.errstate(divide="ignore", invalid="ignore"):
        unit = rel[rsel, j[ranged]] / d_s[ranged][:, None]
    range_rows = np.repeat(2 * m + np.arange(k), 2)
    range_cols = np.column_stack([2 * rsel, 2 * rsel + 1]).ravel()
    csel = sel[close]
    with np.errstate(divide="ignore", invalid="ignore"):
        away = -rel[csel, j[close]] / d_s[close][:, None]
    near_rows = np.repeat(2 * m + k + np.arange(c), 2)
    near_cols = np.column_stack([2 * csel, 2 * csel + 1]).ravel()
    rows = np.concatenate([turn_rows, range_rows, near_rows])
    cols = np.concatenate([turn_cols, range_cols, near_cols])
    vals = np.concatenate([turn_vals, unit.ravel(), away.ravel()])
    h = np.concatenate([turn_h, d_s[ranged] - r_s[ranged], n_s[close] - d_s[close]])
    names = [f"{ids[i]}>{target_ids[t]}" for i, t in zip(sel, j)]
    labels = (tuple(f"{nm} turn" for nm in names for _ in (0, 1))
              + tuple(f"{names[q]} range" for q in np.flatnonzero(ranged))
              + tuple(f"{names[q]} near" for q in np.flatnonzero(close)))
    robots = np.concatenate([np.repeat(sel, 2), rsel, csel]).astype(int)
    G = sp.csr_matrix((vals, (rows, cols)), shape=(len(h), nvar))
    return Separation(G, h, labels, robots=robots)


def aim_3d(ids: tuple[str, ...], positions: np.ndarray, headings: np.ndarray, fov: np.ndarray,
           max_speed: np.ndarray, max_turn: np.ndarray, targets: np.ndarray,
           target_radius: np.ndarray, target_ids: tuple[str, ...], off_r: float, off_a: float) -> Separation | None:
    """The aiming rows of a 3-D team (positions, targets (., 3); the decision vector
    (dq_1x, dq_1y, dq_1z, ..., dq_nz, dtheta_1..n)): :func:`aim`'s rows in the horizontal
    plane, where the azimuth about the yaw and the horizontal distance are what they are in
    the plane, their columns moved to the 3-D layout. The elevation band has no row: it is
    aimed at by the coverage terms alone."""
    n = positions.shape[0]
    flat = aim(ids, positions[:, :2], headings, fov, max_speed, max_turn, targets[:, :2],
               target_radius, target_ids, off_r, off_a, 3 * n)
    if flat is None:
        return None
    G = sp.coo_matrix(flat.G)
    cols = np.where(G.col < 2 * n, 3 * (G.col // 2) + G.col % 2, 3 * n + (G.col - 2 * n))
    lifted = sp.csr_matrix((G.data, (G.row, cols)), shape=(G.shape[0], 4 * n))
    return Separation(lifted, flat.h, flat.labels, robots=flat.robots)
