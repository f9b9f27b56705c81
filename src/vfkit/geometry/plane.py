"""The constraint plane π of Chapter II, given by an origin and two spanning vectors X_π."""

from __future__ import annotations

import numpy as np

from vfkit._checks import as_matrix, as_vector
from vfkit.geometry.projections import orthogonal_projector


class Plane:
    """Plane through ``origin`` (3,) spanned by the columns of ``basis`` (3, 2), in metres.

    The columns are the seed's X_π = [x1, x2]; they need not be orthonormal. The unit
    normal is n = (x1 × x2)/|x1 × x2|, which fixes the sign of :meth:`signed_distance`.
    """

    __slots__ = ("origin", "basis", "normal", "projector", "complement", "_coord_map")

    def __init__(self, origin: object, basis: object) -> None:
        self.origin = as_vector(origin, 3, "origin")
        X = as_matrix(basis, (3, 2), "basis")
        c = np.cross(X[:, 0], X[:, 1])
        nc = float(np.linalg.norm(c))
        scale = float(np.linalg.norm(X[:, 0]) * np.linalg.norm(X[:, 1]))
        if scale == 0.0 or nc <= 1e-9 * scale:
            raise ValueError(
                "basis is degenerate: its two columns must be non-zero and not parallel "
                f"(got columns {X[:, 0].tolist()} and {X[:, 1].tolist()})"
            )
        self.basis = X
        self.normal = c / nc
        self.projector = orthogonal_projector(X)  # eq. II.24
        self.complement = np.eye(3) - self.projector  # eq. II.23, P̃_π
        self._coord_map = np.linalg.solve(X.T @ X, X.T)  # (XᵀX)⁻¹Xᵀ, section II.3
        for a in (self.origin, self.basis, self.normal, self.projector, self.complement):
            a.setflags(write=False)

    @classmethod
    def from_point_normal(cls, origin: object, normal: object) -> Plane:
        """Plane through ``origin`` with unit normal along ``normal`` (3,); basis orthonormal."""
        n = as_vector(normal, 3, "normal")
        norm = float(np.linalg.norm(n))
        if norm == 0.0:
            raise ValueError("normal must be a non-zero vector")
        n = n / norm
        helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x1 = np.cross(helper, n)
        x1 /= np.linalg.norm(x1)
        x2 = np.cross(n, x1)
        return cls(origin, np.column_stack([x1, x2]))

    def signed_distance(self, p: np.ndarray) -> np.ndarray | float:
        """Signed distance (m) of p (3,) or (N, 3) along the unit normal."""
        d = (np.asarray(p, dtype=np.float64) - self.origin) @ self.normal
        return float(d) if np.ndim(d) == 0 else d

    def closest_point(self, p: np.ndarray) -> np.ndarray:
        """Orthogonal projection of p (3,) or (N, 3) onto the plane (m)."""
        p = np.asarray(p, dtype=np.float64)
        d = (p - self.origin) @ self.normal
        return p - np.multiply.outer(d, self.normal)

    def coordinates(self, p: np.ndarray) -> np.ndarray:
        """In-plane coordinates (2,) or (N, 2) of p in the basis X_π: (XᵀX)⁻¹Xᵀ(p − origin)."""
        return (np.asarray(p, dtype=np.float64) - self.origin) @ self._coord_map.T

    def point_at(self, uv: np.ndarray) -> np.ndarray:
        """3-D point(s) origin + X_π uv for coordinates uv (2,) or (N, 2)."""
        return self.origin + np.asarray(uv, dtype=np.float64) @ self.basis.T

    def __repr__(self) -> str:
        return f"Plane(origin={self.origin.tolist()}, normal={np.round(self.normal, 6).tolist()})"
