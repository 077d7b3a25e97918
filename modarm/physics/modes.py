"""Eigenvalues of a stiffness against a metric: H z = λ M z, M symmetric positive definite.

The stability of a state (M: the vertex metric, λ in N/mm per mm of vertex motion) and
the natural frequencies of small motions (M: the mass matrix, λ = ω²) are both this.
"""
from __future__ import annotations

import numpy as np


def generalized_eigh(H: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(λ ascending, Z) with H Z = M Z diag(λ) and Zᵀ M Z = I; stacks (k, n, n) too.

    Raises
    ------
    numpy.linalg.LinAlgError
        When M is not positive definite.
    """
    def t(X):
        return np.swapaxes(X, -1, -2)
    C = np.linalg.cholesky(0.5 * (M + t(M)))
    Ci = np.linalg.inv(C)
    A = Ci @ H @ t(Ci)
    w, Y = np.linalg.eigh(0.5 * (A + t(A)))
    return w, t(Ci) @ Y


__all__ = ["generalized_eigh"]
