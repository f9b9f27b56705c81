"""Curved tissue: a smooth surface fitted to registered surface points, the geometry the
laws of Chapter II need on it (closest point, normal, tangent plane).

:class:`QuadricSurface` is a height field over a local frame: the points' SVD plane gives an
origin and axes (e1, e2, n), and h(u, v) = c₀u² + c₁uv + c₂v² + c₃u + c₄v + c₅ is fitted by
least squares to the points' heights. A dome, a bladder wall seen through a port, a curved
phantom: smooth patches whose slope stays well below vertical over the working area.

On a surface the plane law's plane is the **tangent plane at the closest surface point**
(:meth:`QuadricSurface.tangent_plane`); a contour drawn on the surface lies in it near that
point. Pure numpy in and out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vfkit.geometry import Plane


@dataclass(frozen=True)
class QuadricSurface:
    """h(u, v) over the frame (origin (3,), E = [e1 e2 n] (3, 3)), coefficients c (6,)."""

    origin: np.ndarray
    E: np.ndarray
    c: np.ndarray
    residual_mm: float = 0.0

    @classmethod
    def fit(cls, points: object) -> QuadricSurface:
        """Least-squares fit to surface points (n, 3) m, n ≥ 6 and not collinear."""
        P = np.asarray(points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) < 6 or not np.isfinite(P).all():
            raise ValueError("a surface fit needs at least 6 finite [x, y, z] points (m)")
        o = P.mean(axis=0)
        _, s, Vt = np.linalg.svd(P - o, full_matrices=False)
        if s[1] <= 1e-3 * s[0]:
            raise ValueError("the surface points are collinear: they span no surface")
        n = Vt[2] if Vt[2][2] >= 0 else -Vt[2]  # the normal points up, as for planes
        e1 = Vt[0] - (Vt[0] @ n) * n
        e1 /= np.linalg.norm(e1)
        E = np.column_stack([e1, np.cross(n, e1), n])
        L = (P - o) @ E
        u, v, w = L[:, 0], L[:, 1], L[:, 2]
        A = np.column_stack([u * u, u * v, v * v, u, v, np.ones_like(u)])
        c, *_ = np.linalg.lstsq(A, w, rcond=None)
        res = w - A @ c
        return cls(o, E, c, float(1e3 * np.sqrt(np.mean(res**2))))

    # ------------------------------------------------------------------ the field
    def height(self, uv: np.ndarray) -> np.ndarray:
        """h at local coordinates uv (..., 2) m."""
        u, v = uv[..., 0], uv[..., 1]
        c = self.c
        return c[0] * u * u + c[1] * u * v + c[2] * v * v + c[3] * u + c[4] * v + c[5]

    def _grad(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u, v = uv[..., 0], uv[..., 1]
        c = self.c
        return 2 * c[0] * u + c[1] * v + c[3], c[1] * u + 2 * c[2] * v + c[4]

    def point(self, uv: np.ndarray) -> np.ndarray:
        """The surface point (..., 3) m over uv (..., 2)."""
        uv = np.asarray(uv, dtype=float)
        L = np.concatenate([uv, self.height(uv)[..., None]], axis=-1)
        return self.origin + L @ self.E.T

    def normal(self, uv: np.ndarray) -> np.ndarray:
        """The unit surface normal (..., 3) over uv, on the side of the frame's n."""
        uv = np.asarray(uv, dtype=float)
        hu, hv = self._grad(uv)
        m = np.stack([-hu, -hv, np.ones_like(hu)], axis=-1)
        m = m / np.linalg.norm(m, axis=-1, keepdims=True)
        return m @ self.E.T

    def closest_point(
        self, p: object, iterations: int = 12
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """The closest surface point q (3,) to p (3,) m, the unit normal there (3,) and p's
        signed distance along it (m), by Newton steps on the foot point's (u, v) from p's
        own (u, v)."""
        pl = (np.asarray(p, dtype=float) - self.origin) @ self.E
        uv = pl[:2].copy()
        c = self.c
        huu, huv, hvv = 2 * c[0], c[1], 2 * c[2]
        for _ in range(iterations):
            h = float(self.height(uv))
            hu, hv = (float(x) for x in self._grad(uv))
            r = np.array([uv[0] - pl[0], uv[1] - pl[1], h - pl[2]])  # q − p, local
            # gradient and Hessian of ½|q(u, v) − p|²
            g = np.array([r[0] + r[2] * hu, r[1] + r[2] * hv])
            H = np.array(
                [
                    [1 + hu * hu + r[2] * huu, hu * hv + r[2] * huv],
                    [hu * hv + r[2] * huv, 1 + hv * hv + r[2] * hvv],
                ]
            )
            try:
                step = np.linalg.solve(H, g)
            except np.linalg.LinAlgError:
                step = g
            if not np.all(np.isfinite(step)):
                break
            uv -= step
            if float(np.hypot(*step)) < 1e-12:
                break
        q = self.point(uv)
        nrm = self.normal(uv)
        return q, nrm, float((np.asarray(p, dtype=float) - q) @ nrm)

    def tangent_plane(self, p: object) -> Plane:
        """The tangent plane at the surface point closest to p: the plane law's plane on
        curved tissue."""
        q, n, _ = self.closest_point(p)
        return Plane.from_point_normal(q, n)

    def to_json(self) -> dict:
        """contour.json's ``surface``: the fit's parameters."""
        return {
            "type": "quadric",
            "origin": self.origin.tolist(),
            "frame": self.E.tolist(),  # columns e1, e2, n
            "coefficients": self.c.tolist(),  # u², uv, v², u, v, 1
            "residual_mm": self.residual_mm,
        }

    @classmethod
    def from_json(cls, d: dict) -> QuadricSurface:
        try:
            o = np.asarray(d["origin"], dtype=float)
            E = np.asarray(d["frame"], dtype=float)
            c = np.asarray(d["coefficients"], dtype=float)
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"a quadric surface needs origin, frame, coefficients: {e}") from None
        ok = o.shape == (3,) and E.shape == (3, 3) and c.shape == (6,)
        if not ok or not (np.isfinite(o).all() and np.isfinite(E).all() and np.isfinite(c).all()):
            raise ValueError("a quadric surface's origin (3,), frame (3, 3), coefficients (6,)")
        if not np.allclose(E.T @ E, np.eye(3), atol=1e-6):
            raise ValueError("a quadric surface's frame must be orthonormal")
        return cls(o, E, c, float(d.get("residual_mm", 0.0)))


def dome_points(
    center: np.ndarray,
    radius: float,
    half_angle: float,
    n: int = 2000,
    seed: int = 0,
    noise: float = 0.0,
) -> np.ndarray:
    """Points (n, 3) m on a spherical dome (a curved phantom): the cap of half-angle
    ``half_angle`` rad of a sphere of ``radius`` m whose top is ``center``, with Gaussian
    ``noise`` (m, per axis)."""
    rng = np.random.default_rng(seed)
    z_min = math.cos(half_angle)
    z = rng.uniform(z_min, 1.0, n)  # uniform on the cap's area
    phi = rng.uniform(0.0, 2 * math.pi, n)
    s = np.sqrt(1 - z * z)
    unit = np.column_stack([s * np.cos(phi), s * np.sin(phi), z])
    return np.asarray(center) + radius * (unit - [0, 0, 1]) + rng.normal(0, noise, (n, 3))


def surface_fixture(surface: QuadricSurface, k_tau: float = 0.1, kp: float = 0.01, **options):
    """The plane law (eq. II.30) generalised to curved tissue: at each tool position p the
    plane is the tangent plane at the closest surface point q — motion along it passes,
    motion along the normal n is admitted with ``k_tau``, and the drift off the surface is
    pulled back with ``kp`` (m/s) along q − p. A :class:`vfkit.fixtures.ProjectionFixture`
    (the library's generic law); ``options`` as every fixture's (ka, activation_distance,
    force_stiffness, R_master)."""
    from vfkit.fixtures import Param, ProjectionFixture, Terms

    class SurfaceFixture(ProjectionFixture):
        k_tau = Param("soft gain along the surface normal (dimensionless)")
        kp = Param("speed of the pull back onto the surface (m/s)")

        def __init__(self) -> None:
            super().__init__(**options)
            self.surface = surface
            self.k_tau, self.kp = k_tau, kp

        def terms(self, p: np.ndarray, v: np.ndarray) -> Terms:
            q, n, d = self.surface.closest_point(p)
            N = np.outer(n, n)
            return Terms(np.eye(3) - N, N, self.k_tau, [(self.kp, q - p, 1e-4)], d, n)

    return SurfaceFixture()
