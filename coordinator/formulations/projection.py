"""The paper's J-projected form of a Laplacian LMI, shared by the dense formulations.

J is an orthonormal basis of the complement of the ones vector, and the LMI
lambda_2(L(x)) >= threshold reads J^T L(x) J - threshold I PSD. Pure numpy/scipy, so the
direct Clarabel formulations do not import cvxpy.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import scipy.linalg

from ..program import LMI


@lru_cache(maxsize=64)
def projection_basis(n_nodes: int) -> np.ndarray:
    """J (N, N-1) with orthonormal columns spanning the complement of the ones vector."""
    J = scipy.linalg.null_space(np.ones((1, n_nodes)))
    J.setflags(write=False)
    return J


def projected_affine(lmi: LMI, nvar: int) -> tuple[np.ndarray, np.ndarray, int]:
    """(c0, A, K): vec(J^T L(k+1) J) = c0 + A x, column-major, K = N - 1.

    For proximity the graph holds deficits: J^T L_P J = N I - J^T D J."""
    g = lmi.graph
    J = projection_basis(g.n_nodes)
    K = g.n_nodes - 1
    L0 = g.laplacian()
    U = J[g.edges[:, 0]] - J[g.edges[:, 1]]  # (E, K)
    # vec(u u^T) for every edge, (E, K*K)
    UU = (U[:, :, None] * U[:, None, :]).reshape(len(U), K * K)
    c0 = (J.T @ L0 @ J).reshape(-1, order="F")
    A = np.asarray((g.grad.T @ UU).T)  # (K*K, nvar)
    if lmi.name == "proximity":
        c0 = g.n_nodes * np.eye(K).reshape(-1) - c0
        A = -A
    return c0, A, K
