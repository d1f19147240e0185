"""The linear shape operator (Thm 4.1, eq. 3) and its fixed-orientation variant (section VII).

Positions are flattened row-major: q = (x_1, y_1, x_2, y_2, ...), length 2n.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from sdpteam.errors import InvalidInput


def validate_shape(shape: np.ndarray, n: int) -> np.ndarray:
    """Check a desired shape (n, 2): finite, right size, no two points closer than 1e-9 of
    its size. Returns it as float array."""
    s = np.asarray(shape, dtype=float)
    if s.shape != (n, 2):
        raise InvalidInput(f"shape: expected {n} points (one per robot), got array {s.shape}")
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
    """A_S of Thm 4.1 for any shape (n, 2) with distinct points.

    Returns A (2(n-2), 2n) with A q = 0 exactly when q equals the shape up to translation,
    rotation and positive scale (mirror images excluded). Rows for robot i >= 3 encode
    (z_i - z_1) zeta_2 - (z_2 - z_1) zeta_i = 0 in complex notation, with zeta relative to
    the first shape point; they are divided by |zeta_2| so that A does not depend on the
    shape's own scale. For n <= 2 every configuration is similar to the shape and A has no rows.
    """
    return shape_operator_sparse(shape).toarray()


def shape_operator_sparse(shape: np.ndarray) -> sp.csr_matrix:
    """shape_operator as a sparse matrix: six nonzeros per row, memory linear in n (the
    dense operator of 10,000 robots would take 3.2 GB)."""
    s = validate_shape(shape, np.asarray(shape).shape[0])
    n = s.shape[0]
    m = max(2 * (n - 2), 0)
    if n <= 2:
        return sp.csr_matrix((m, 2 * n))
    zeta = (s[:, 0] - s[0, 0]) + 1j * (s[:, 1] - s[0, 1])
    z2 = zeta[1]
    i = np.arange(2, n)
    r = 2 * (i - 2)
    # rows 2r, 2r + 1 for robot i: M2 (q_i - q_1) - Mi (q_2 - q_1), each block the 2 x 2
    # matrix of multiplication by a complex number c: [[Re c, -Im c], [Im c, Re c]]
    m2 = np.full(n - 2, z2 / abs(z2))
    mi = zeta[i] / abs(z2)
    rows, cols, vals = [], [], []
    for c, col in ((m2, 2 * i), (-m2 + mi, np.zeros_like(i)), (-mi, np.full_like(i, 2))):
        for dr, dc, v in ((0, 0, c.real), (0, 1, -c.imag), (1, 0, c.imag), (1, 1, c.real)):
            rows.append(r + dr)
            cols.append(col + dc)
            vals.append(v)
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(m, 2 * n))
    A.eliminate_zeros()  # the pattern of the dense operator's nonzeros
    return A


def rotation(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def fixed_orientation_target(shape: np.ndarray, theta: float) -> np.ndarray:
    """c (2n,): the centred shape rotated by ``theta``, flattened; the fixed-orientation
    disparity is (q - mean(q)) - alpha c (see fixed_orientation_operator)."""
    s = np.asarray(shape, float)
    return ((s - s.mean(axis=0)) @ rotation(theta).T).reshape(-1)


def fixed_orientation_operator(shape: np.ndarray, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """The fixed-orientation disparity of paper section VII, with the scale as a variable.

    Returns (C, c) with C (2n, 2n) and c (2n,) such that the disparity vector is
    ``C q - alpha c``: the centred positions minus alpha times the centred shape rotated by
    ``theta`` (rad). It is zero exactly when q is the shape rotated by theta, scaled by alpha
    and translated. alpha is in units of the given shape (alpha = 1: the shape as written).
    """
    s = validate_shape(shape, np.asarray(shape).shape[0])
    n = s.shape[0]
    centring = np.eye(n) - np.full((n, n), 1.0 / n)
    C = np.kron(centring, np.eye(2))
    c = ((s - s.mean(axis=0)) @ rotation(theta).T).reshape(-1)
    return C, c


def shape_error(positions: np.ndarray, shape: np.ndarray) -> float:
    """Scale-free distance of a configuration from the shape's similarity class.

    The residual of the best similarity fit (Procrustes without reflection) of the shape onto
    the positions, divided by the positions' RMS radius: 0 when similar, at most 1. Used for
    reporting; it shares no code with the operators above.
    """
    p = np.asarray(positions, float)
    s = np.asarray(shape, float)
    zp = (p[:, 0] - p[:, 0].mean()) + 1j * (p[:, 1] - p[:, 1].mean())
    zs = (s[:, 0] - s[:, 0].mean()) + 1j * (s[:, 1] - s[:, 1].mean())
    norm_p = np.linalg.norm(zp)
    if norm_p == 0:
        return 1.0
    c = np.vdot(zs, zp) / np.vdot(zs, zs)  # best complex scale-rotation
    return float(np.linalg.norm(zp - c * zs) / norm_p)
