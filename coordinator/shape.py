"""The linear shape operator (Thm 4.1, eq. 3) and its fixed-orientation variant (section VII).

Positions are flattened row-major: q = (x_1, y_1, x_2, y_2, ...), length 2n, for a planar team
(shape (n, 2)); q = (x_1, y_1, z_1, x_2, ...), length 3n, for a 3-D team (shape (n, 3)), whose
z axis is the vertical. Rotations of 3-D teams are about the vertical axis (yaw).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from sdpteam.errors import InvalidInput


def validate_shape(shape: np.ndarray, n: int, *, dim: int | None = None) -> np.ndarray:
    """Check a desired shape (n, 2) or (n, 3): finite, right size, no two points closer than
    1e-9 of its size. ``dim`` (2 or 3), when given, is the team's dimension and the number of
    coordinates the points must have. Returns it as float array."""
    s = np.asarray(shape, dtype=float)
    coords = "2 or 3" if dim is None else str(dim)
    if s.ndim != 2 or s.shape[0] != n:
        raise InvalidInput(f"shape: expected {n} points of {coords} coordinates (one per robot), "
                           f"got array {s.shape}")
    if dim is not None and s.shape[1] != dim:
        raise InvalidInput(f"shape: the team is {dim}-D, its shape points need {dim} coordinates, "
                           f"got {s.shape[1]}")
    if s.shape[1] not in (2, 3):
        raise InvalidInput(f"shape: expected {n} points of {coords} coordinates (one per robot), "
                           f"got array {s.shape}")
    if not np.isfinite(s).all():
        raise InvalidInput("shape: points must be finite")
    if n >= 2:
        size = np.ptp(s, axis=0).max()
        # each point's nearest other point (a KD-tree: memory linear in n)
        from scipy.spatial import cKDTree
        dist, idx = cKDTree(s).query(s, k=2)
        i = int(np.argmin(dist[:, 1]))
        if dist[i, 1] <= 1e-9 * max(size, 1.0):
            other = int(idx[i, 1]) if idx[i, 1] != i else int(idx[i, 0])  # ties come in any order
            a, b = sorted((i, other))
            raise InvalidInput(f"shape: points {a} and {b} coincide")
    return s


def shape_operator(shape: np.ndarray) -> np.ndarray:
    """A_S of Thm 4.1 for any shape (n, 2) or (n, 3) with distinct points.

    Planar shape (n, 2): returns A (2(n-2), 2n) with A q = 0 exactly when q equals the shape up
    to translation, rotation and positive scale (mirror images excluded). Rows for robot
    i >= 3 encode (z_i - z_1) zeta_2 - (z_2 - z_1) zeta_i = 0 in complex notation, with zeta
    relative to the first shape point; they are divided by |zeta_2| so that A does not depend
    on the shape's own scale. For n <= 2 every configuration is similar to the shape and A has
    no rows.

    3-D shape (n, 3): see shape_operator_sparse; A is (3n - 6, 3n) for a generic shape and its
    kernel is wider than the similarity class: it admits vertical stretches and flips.
    """
    return shape_operator_sparse(shape).toarray()


def shape_operator_sparse(shape: np.ndarray) -> sp.csr_matrix:
    """shape_operator as a sparse matrix: at most six nonzeros per row, memory linear in n (the
    dense operator of 10,000 planar robots would take 3.2 GB).

    For a 3-D shape (n, 3), A (rows, 3n) has as kernel exactly the configurations whose xy part
    is the shape's xy part up to a similarity of the plane (translation, rotation about the
    vertical axis, scale c complex of any modulus, mirror images excluded) and whose z part is
    beta * shape_z + t_z, for any real beta and t_z. That is the widest class a *linear*
    operator can have that contains translation, uniform scale and yaw (a uniform scale needs
    beta = |c|, which is not linear in q): **the kernel also holds vertical stretches
    (beta != |c|) and vertical flips (beta < 0)**, which are not similar to the shape. Use
    shape_error, or fixed_orientation_operator, where they matter.

    Rows (xy rows first, two per robot, then z rows, one per robot):

    - xy: reference points 0 and k2, the point whose xy is farthest from point 0's (two points
      of a 3-D shape may share xy); for every other i, (z_i - z_0) zeta_k2 - (z_k2 - z_0) zeta_i
      = 0 in complex notation (z the robots' complex xy, zeta the shape's relative to point 0),
      divided by |zeta_k2|: 2(n - 2) rows, kernel of dimension 4. If all shape points share
      their xy (a vertical column, |zeta_k2| <= 1e-9 of the shape's size): q_i,xy - q_0,xy = 0,
      2(n - 1) rows, kernel the 2 translations.
    - z: reference point kz, the point whose shape z differs most from point 0's; if
      |sz_kz - sz_0| > 1e-9 of the shape's size, for every other i, (Z_i - Z_0) -
      (sz_i - sz_0) / (sz_kz - sz_0) (Z_kz - Z_0) = 0: n - 2 rows, kernel 2 (beta and t_z). If
      the shape is flat (all sz equal): Z_i - Z_0 = 0, n - 1 rows, kernel 1 (t_z; beta is then
      undefined).

    The kernel's dimension is 6 for a generic shape, 5 for a flat one, 4 for a vertical column.
    n = 1: no rows, every configuration is in the class. n = 2: the xy part has no rows (two
    points with distinct xy are always similar in the plane) unless the two are stacked (2 rows:
    same xy); the z part has no rows unless the two share their height (1 row: same height).
    """
    s = validate_shape(shape, np.asarray(shape).shape[0])
    if s.shape[1] == 3:
        return _spatial_operator(s)
    n = s.shape[0]
    m = max(2 * (n - 2), 0)
    if n <= 2:
        return sp.csr_matrix((m, 2 * n))
    zeta = (s[:, 0] - s[0, 0]) + 1j * (s[:, 1] - s[0, 1])
    triplets = _similarity_triplets(zeta, 1, np.arange(2, n), first_row=0, stride=2)
    return _assemble(triplets, (m, 2 * n))


def _similarity_triplets(zeta: np.ndarray, ref: int, others: np.ndarray, first_row: int,
                         stride: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(rows, cols, values) of the rows M_ref (q_i - q_0) - M_i (q_ref - q_0), two per robot i
    of ``others`` from ``first_row`` on, M_j the 2 x 2 matrix of multiplication by
    zeta_j / |zeta_ref|; robot j's x and y are columns stride * j and stride * j + 1."""
    r = first_row + 2 * np.arange(len(others))
    m_ref = np.full(len(others), zeta[ref] / abs(zeta[ref]))
    m_i = zeta[others] / abs(zeta[ref])
    triplets = []
    # each block the 2 x 2 matrix of multiplication by a complex number c: [[Re c, -Im c], [Im c, Re c]]
    for c, col in ((m_ref, stride * others), (-m_ref + m_i, np.zeros_like(others)),
                   (-m_i, np.full_like(others, stride * ref))):
        for dr, dc, v in ((0, 0, c.real), (0, 1, -c.imag), (1, 0, c.imag), (1, 1, c.real)):
            triplets.append((r + dr, col + dc, v))
    return triplets


def _spatial_operator(s: np.ndarray) -> sp.csr_matrix:
    """shape_operator_sparse for a 3-D shape s (n, 3), already validated."""
    n = s.shape[0]
    tol = 1e-9 * np.ptp(s, axis=0).max()
    zeta = (s[:, 0] - s[0, 0]) + 1j * (s[:, 1] - s[0, 1])
    dz = s[:, 2] - s[0, 2]
    k2 = int(np.argmax(np.abs(zeta)))
    kz = int(np.argmax(np.abs(dz)))
    if abs(zeta[k2]) > tol:
        triplets = _similarity_triplets(zeta, k2, np.setdiff1d(np.arange(1, n), [k2]), first_row=0, stride=3)
        first_z = 2 * (n - 2)
    else:  # a vertical column: q_i,xy - q_0,xy = 0
        others = np.arange(1, n)
        r, one = 2 * np.arange(n - 1), np.ones(n - 1)
        triplets = [t for d in (0, 1)
                    for t in ((r + d, 3 * others + d, one), (r + d, np.full_like(others, d), -one))]
        first_z = 2 * (n - 1)
    flat = abs(dz[kz]) <= tol
    # (Z_i - Z_0) - ratio_i (Z_kz - Z_0) = 0, or Z_i - Z_0 = 0 for a flat shape
    others = np.arange(1, n) if flat else np.setdiff1d(np.arange(1, n), [kz])
    ratio = np.zeros(len(others)) if flat else dz[others] / dz[kz]
    r = first_z + np.arange(len(others))
    triplets += [(r, 3 * others + 2, np.ones(len(others))), (r, np.full_like(others, 2), ratio - 1.0)]
    if not flat:
        triplets.append((r, np.full_like(others, 3 * kz + 2), -ratio))
    return _assemble(triplets, (first_z + len(others), 3 * n))


def _assemble(triplets: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
              shape: tuple[int, int]) -> sp.csr_matrix:
    """The csr matrix of (rows, cols, values) triplets, no two at the same place; zeros dropped."""
    rows, cols, vals = (np.concatenate(part) for part in zip(*triplets))
    A = sp.csr_matrix((vals, (rows, cols)), shape=shape)
    A.eliminate_zeros()  # the pattern of the dense operator's nonzeros
    return A


def rotation(theta: float) -> np.ndarray:
    """The 2 x 2 rotation by ``theta`` (rad), counter-clockwise."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def rotation3(theta: float) -> np.ndarray:
    """The 3 x 3 rotation by ``theta`` (rad) about the vertical z axis (a yaw)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _yaw(theta: float, dim: int) -> np.ndarray:
    """rotation(theta) for a planar shape, rotation3(theta) for a 3-D one."""
    if dim == 2:
        return rotation(theta)
    if dim == 3:
        return rotation3(theta)
    raise InvalidInput(f"shape: points need 2 or 3 coordinates, got {dim}")


def fixed_orientation_target(shape: np.ndarray, theta: float) -> np.ndarray:
    """c (dn,): the centred shape (n, d), d = 2 or 3, rotated by ``theta`` (about the vertical
    axis in 3-D), flattened; the fixed-orientation disparity is (q - mean(q)) - alpha c (see
    fixed_orientation_operator)."""
    s = np.asarray(shape, float)
    return ((s - s.mean(axis=0)) @ _yaw(theta, s.shape[1]).T).reshape(-1)


def fixed_orientation_operator(shape: np.ndarray, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """The fixed-orientation disparity of paper section VII, with the scale as a variable.

    Returns (C, c) with C (dn, dn) and c (dn,), d = 2 for a planar shape (n, 2) and 3 for a
    3-D one (n, 3), such that the disparity vector is ``C q - alpha c``: the centred positions
    minus alpha times the centred shape rotated by ``theta`` (rad; about the vertical axis in
    3-D). It is zero exactly when q is the shape rotated by theta, scaled by alpha and
    translated: in 3-D the exact similarity class with fixed yaw (no vertical stretch or flip,
    unlike shape_operator). alpha is in units of the given shape (alpha = 1: the shape as
    written).
    """
    s = validate_shape(shape, np.asarray(shape).shape[0])
    n, d = s.shape
    centring = np.eye(n) - np.full((n, n), 1.0 / n)
    C = np.kron(centring, np.eye(d))
    c = ((s - s.mean(axis=0)) @ _yaw(theta, d).T).reshape(-1)
    return C, c


def shape_error(positions: np.ndarray, shape: np.ndarray) -> float:
    """Scale-free distance of a configuration from the shape's similarity class.

    The residual of the best similarity fit (Procrustes without reflection) of the shape onto
    the positions, divided by the positions' RMS radius: 0 when similar, at most 1. Used for
    reporting; it shares no code with the operators above.

    Positions and shape (n, 2), or both (n, 3): in 3-D the class is the true similarity class
    of a 3-D team, translation, uniform scale >= 0 and rotation about the vertical axis (no
    vertical stretch or flip, which shape_operator admits).
    """
    p = np.asarray(positions, float)
    s = np.asarray(shape, float)
    if p.shape[-1:] == (3,) or s.shape[-1:] == (3,):
        return _spatial_shape_error(p, s)
    zp = (p[:, 0] - p[:, 0].mean()) + 1j * (p[:, 1] - p[:, 1].mean())
    zs = (s[:, 0] - s[:, 0].mean()) + 1j * (s[:, 1] - s[:, 1].mean())
    norm_p = np.linalg.norm(zp)
    if norm_p == 0:
        return 1.0
    c = np.vdot(zs, zp) / np.vdot(zs, zs)  # best complex scale-rotation
    return float(np.linalg.norm(zp - c * zs) / norm_p)


def _spatial_shape_error(p: np.ndarray, s: np.ndarray) -> float:
    """shape_error of positions p (n, 3) against a shape s (n, 3).

    With P, S the centred positions and shape, zp, zs their complex xy and pz, sz their z, the
    squared residual of the fit P ~ scale * R(phi) S is
    |P|^2 - 2 scale (Re(e^{-i phi} a) + b) + scale^2 |S|^2, a = sum(conj(zs) zp), b = pz . sz.
    The best yaw turns the shape by arg(a), making the xy term |a|; the best scale is then
    max(0, (|a| + b) / |S|^2).
    """
    if p.shape != s.shape or p.ndim != 2:
        raise InvalidInput(f"shape_error: positions {p.shape} and shape {s.shape} must both be (n, 3)")
    P = p - p.mean(axis=0)
    S = s - s.mean(axis=0)
    norm_p = np.linalg.norm(P)
    if norm_p == 0:
        return 1.0
    zp = P[:, 0] + 1j * P[:, 1]
    zs = S[:, 0] + 1j * S[:, 1]
    a = np.vdot(zs, zp)
    b = float(P[:, 2] @ S[:, 2])
    norm_s2 = float(np.sum(S * S))
    turn = a / abs(a) if abs(a) > 0 else 1.0
    scale = max(0.0, (abs(a) + b) / norm_s2) if norm_s2 > 0 else 0.0
    xy = np.linalg.norm(zp - scale * turn * zs)
    z = np.linalg.norm(P[:, 2] - scale * S[:, 2])
    return float(np.hypot(xy, z) / norm_p)
