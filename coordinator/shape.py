"""The linear shape operator (Thm 4.1, eq. 3) and its fixed-orientation variant (section VII).

Positions are flattened row-major: q = (x_1, y_1, x_2, y_2, ...), length 2n.
"""

from __future__ import annotations

import numpy as np

from sdpteam.errors import InvalidInput


def _complex_block(c: complex) -> np.ndarray:
    """The 2x2 real matrix of multiplication by the complex number c."""
    return np.array([[c.real, -c.imag], [c.imag, c.real]])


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
        diff = np.linalg.norm(s[:, None, :] - s[None, :, :], axis=-1)
        diff[np.diag_indices(n)] = np.inf
        i, j = np.unravel_index(np.argmin(diff), diff.shape)
        if diff[i, j] <= 1e-9 * max(size, 1.0):
            raise InvalidInput(f"shape: points {i} and {j} coincide")
    return s


def shape_operator(shape: np.ndarray) -> np.ndarray:
    """A_S of Thm 4.1 for any shape (n, 2) with distinct points.

    Returns A (2(n-2), 2n) with A q = 0 exactly when q equals the shape up to translation,
    rotation and positive scale (mirror images excluded). Rows for robot i >= 3 encode
    (z_i - z_1) zeta_2 - (z_2 - z_1) zeta_i = 0 in complex notation, with zeta relative to
    the first shape point; they are divided by |zeta_2| so that A does not depend on the
    shape's own scale. For n <= 2 every configuration is similar to the shape and A has no rows.
    """
    s = validate_shape(shape, np.asarray(shape).shape[0])
    n = s.shape[0]
    A = np.zeros((max(2 * (n - 2), 0), 2 * n))
    if n <= 2:
        return A
    zeta = (s[:, 0] - s[0, 0]) + 1j * (s[:, 1] - s[0, 1])
    z2 = zeta[1]
    M2 = _complex_block(z2) / abs(z2)
    for r, i in enumerate(range(2, n)):
        Mi = _complex_block(zeta[i]) / abs(z2)
        rows = slice(2 * r, 2 * r + 2)
        # M2 (q_i - q_1) - Mi (q_2 - q_1)
        A[rows, 2 * i:2 * i + 2] += M2
        A[rows, 0:2] += -M2 + Mi
        A[rows, 2:4] += -Mi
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
