"""Projection matrices, seed Section II.3 (eqs. II.16, II.21, Theorems 1-4).

Pure numpy: ``X`` is an (n, r) matrix whose columns span the subspace (n = 3 for linear
velocities, 6 for twists), ``r < n`` not required (r = n gives the identity).
"""

from __future__ import annotations

import numpy as np

from vfkit._checks import as_matrix

_RANK_RTOL = 1e-9


def _basis(X: object, name: str = "X") -> np.ndarray:
    arr = np.asarray(X, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    arr = as_matrix(arr, (None, None), name)
    n, r = arr.shape
    if r > n:
        raise ValueError(f"{name} must have at most as many columns as rows, got shape {arr.shape}")
    s = np.linalg.svd(arr, compute_uv=False)
    if s.size == 0 or s[-1] <= _RANK_RTOL * max(s[0], 1e-300):
        rank = int(np.sum(s > _RANK_RTOL * max(s[0] if s.size else 0.0, 1e-300)))
        raise ValueError(
            f"{name} is rank-deficient (rank {rank} < {r} columns): its columns must be "
            "linearly independent to define a projector"
        )
    return arr


def orthogonal_projector(X: object) -> np.ndarray:
    """Orthogonal projector onto span(X): P = X (XᵀX)⁻¹ Xᵀ, shape (n, n).  # eq. II.16

    Raises ValueError if X is rank-deficient.
    """
    A = _basis(X)
    return A @ np.linalg.solve(A.T @ A, A.T)  # eq. II.16


def complement_projector(X: object) -> np.ndarray:
    """Projector onto the orthogonal complement of span(X): P̃ = I − P.  # Theorem 4, eq. II.23"""
    P = orthogonal_projector(X)
    return np.eye(P.shape[0]) - P  # Theorem 4


def oblique_projector(X: object, Phi: object) -> np.ndarray:
    """Oblique projector onto span(X) weighted by Φ: X (XᵀΦ⁻¹X)⁻¹ XᵀΦ⁻¹, shape (n, n).  # eq. II.21

    ``Phi`` must be symmetric positive definite (n, n); otherwise ValueError.
    """
    A = _basis(X)
    n = A.shape[0]
    F = as_matrix(Phi, (n, n), "Phi")
    if not np.allclose(F, F.T, rtol=1e-10, atol=1e-12 * max(1.0, float(np.abs(F).max()))):
        raise ValueError("Phi must be symmetric positive definite; it is not symmetric")
    try:
        L = np.linalg.cholesky(F)
    except np.linalg.LinAlgError:
        raise ValueError(
            "Phi must be symmetric positive definite; it is not positive definite"
        ) from None
    Fi = np.linalg.inv(L).T @ np.linalg.inv(L)  # Φ⁻¹ = L⁻ᵀ L⁻¹
    return A @ np.linalg.solve(A.T @ Fi @ A, A.T @ Fi)  # eq. II.21
