"""Curved tissue: a smooth surface fitted to registered surface points, the geometry the
laws of Chapter II need on it (closest point, normal, tangent plane), and a contour drawn on
it.

:class:`QuadricSurface` is a height field over a local frame: the points' SVD plane gives an
origin and axes (e1, e2, n), and h(u, v) = c₀u² + c₁uv + c₂v² + c₃u + c₄v + c₅ is fitted by
least squares to the points' heights. A dome, a bladder wall seen through a port, a curved
phantom: smooth patches whose slope stays well below vertical over the working area.

On a surface the plane law's plane is the **tangent plane at the closest surface point**
(:meth:`QuadricSurface.tangent_plane`); a contour drawn on the surface
(:class:`SurfaceContour`) lies in it near that point. The laws on a surface are in
:mod:`vfkit.fixtures.surface`, a trace made a surface contour in :mod:`vfkit.specify.surface`.
Pure numpy in and out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vfkit._jit import jit
from vfkit.geometry.curve import Curve, _signed
from vfkit.geometry.plane import Plane


@dataclass(frozen=True)
class QuadricSurface:
    """h(u, v) over the frame (origin (3,), E = [e1 e2 n] (3, 3)), coefficients c (6,)."""

    origin: np.ndarray
    E: np.ndarray
    c: np.ndarray
    residual_mm: float = 0.0

    @classmethod
    def fit(
        cls, points: object, frame: tuple[np.ndarray, np.ndarray] | None = None
    ) -> QuadricSurface:
        """Least-squares fit to surface points (n, 3) m, n ≥ 6 and not collinear.

        ``frame`` = (origin (3,), E (3, 3)) keeps a given frame and refits only the
        heights: a re-registration of moving tissue in the frame its contour was drawn in,
        so the contour's (u, v) stay where they were drawn."""
        P = np.asarray(points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) < 6 or not np.isfinite(P).all():
            raise ValueError("a surface fit needs at least 6 finite [x, y, z] points (m)")
        if frame is None:
            o = P.mean(axis=0)
            _, s, Vt = np.linalg.svd(P - o, full_matrices=False)
            if s[1] <= 1e-3 * s[0]:
                raise ValueError("the surface points are collinear: they span no surface")
            n = Vt[2] if Vt[2][2] >= 0 else -Vt[2]  # the normal points up, as for planes
            e1 = Vt[0] - (Vt[0] @ n) * n
            e1 /= np.linalg.norm(e1)
            E = np.column_stack([e1, np.cross(n, e1), n])
        else:
            o, E = np.asarray(frame[0], dtype=float), np.asarray(frame[1], dtype=float)
            if o.shape != (3,) or E.shape != (3, 3) or not np.allclose(E.T @ E, np.eye(3)):
                raise ValueError("frame must be (origin (3,), orthonormal E (3, 3))")
            uv = (P - o) @ E[:, :2]
            if np.linalg.matrix_rank(uv - uv.mean(axis=0), tol=1e-6) < 2:
                raise ValueError("the surface points are collinear: they span no surface")
        L = (P - o) @ E
        u, v, w = L[:, 0], L[:, 1], L[:, 2]
        A = np.column_stack([u * u, u * v, v * v, u, v, np.ones_like(u)])
        c, *_ = np.linalg.lstsq(A, w, rcond=None)
        res = w - A @ c
        return cls(o, E, c, float(1e3 * np.sqrt(np.mean(res**2))))

    @classmethod
    def fit_robust(
        cls,
        points: object,
        frame: tuple[np.ndarray, np.ndarray] | None = None,
        floor: float = 5e-4,
        rounds: int = 3,
    ) -> tuple[QuadricSurface, np.ndarray]:
        """:meth:`fit`, then refitted without the points whose height residual exceeds
        max(``floor`` m, 4 robust σ) (dots on the table beside the tissue, mismatches):
        the surface and the inlier mask (n,)."""
        P = np.asarray(points, dtype=float)
        keep = np.ones(len(P), dtype=bool) if P.ndim == 2 else np.zeros(0, dtype=bool)
        surf = cls.fit(P, frame)
        for _ in range(rounds):
            r = surf.height_residuals(P)
            sigma = 1.4826 * float(np.median(np.abs(r[keep] - np.median(r[keep]))))
            new = np.abs(r) <= max(floor, 4.0 * sigma)
            if new.sum() < 6 or np.array_equal(new, keep):
                break
            keep = new
            surf = cls.fit(P[keep], frame if frame is not None else (surf.origin, surf.E))
        return surf, keep

    def height_residuals(self, P: object) -> np.ndarray:
        """Heights (n,) m of points P (n, 3) above the surface, along the frame's n."""
        L = (np.asarray(P, dtype=float) - self.origin) @ self.E
        return L[:, 2] - self.height(L[:, :2])

    def with_coefficients(self, c: np.ndarray) -> QuadricSurface:
        """The same frame with heights c (6,): a moving surface's state at one instant."""
        return QuadricSurface(self.origin, self.E, np.asarray(c, dtype=float), self.residual_mm)

    @property
    def frame_plane(self) -> Plane:
        """The frame's (u, v) plane (through origin, normal n): where contours are drawn."""
        return Plane(self.origin, self.E[:, :2])

    # ------------------------------------------------------------------ the field
    def uv(self, p: object) -> np.ndarray:
        """Local coordinates (..., 2) m of points p (..., 3): the surface point over them is
        :meth:`point` (a height field: every (u, v) has one surface point)."""
        return (np.asarray(p, dtype=float) - self.origin) @ self.E[:, :2]

    def height_rate(self, uv: np.ndarray, c_dot: np.ndarray) -> np.ndarray:
        """dh/dt (...,) m/s at fixed uv (..., 2) for coefficient rates c_dot (6,)."""
        return self.with_coefficients(c_dot).height(np.asarray(uv, dtype=float))

    def intersect_ray(self, origin: object, direction: object) -> np.ndarray | None:
        """The first point (3,) m where the ray origin + s·direction (s > 0) meets the
        surface, or None: h is quadratic in (u, v) and (u, v, w) linear in s, so this is a
        quadratic in s, solved exactly."""
        o = (np.asarray(origin, dtype=float) - self.origin) @ self.E
        d = np.asarray(direction, dtype=float) @ self.E
        c = self.c
        # w(s) − h(u(s), v(s)) = a s² + b s + k
        a = -(c[0] * d[0] ** 2 + c[1] * d[0] * d[1] + c[2] * d[1] ** 2)
        b = d[2] - (
            2 * c[0] * o[0] * d[0]
            + c[1] * (o[0] * d[1] + o[1] * d[0])
            + 2 * c[2] * o[1] * d[1]
            + c[3] * d[0]
            + c[4] * d[1]
        )
        k = o[2] - float(self.height(o[:2]))
        if abs(a) < 1e-12 * max(abs(b), 1e-300):
            roots = [-k / b] if b != 0 else []
        else:
            disc = b * b - 4 * a * k
            if disc < 0:
                return None
            r = math.sqrt(disc)
            q = -0.5 * (b + math.copysign(r, b))  # the stable quadratic formula
            roots = [q / a, k / q] if q != 0 else [0.0]
        pos = [x for x in roots if x > 0 and math.isfinite(x)]
        if not pos:
            return None
        return np.asarray(origin, dtype=float) + min(pos) * np.asarray(direction, dtype=float)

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

    def closest_point(self, p: object) -> tuple[np.ndarray, np.ndarray, float]:
        """The closest surface point q (3,) to p (3,) m, the unit normal there (3,) and p's
        signed distance along it (m): Newton steps on the foot point's (u, v) from p's own
        (u, v) (a compiled kernel, a few µs)."""
        p = np.asarray(p, dtype=float)
        pl = (p - self.origin) @ self.E
        uv = np.empty(2)
        _foot(pl, self.c, uv)
        q = self.point(uv)
        nrm = self.normal(uv)
        return q, nrm, float((p - q) @ nrm)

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
        if np.linalg.det(E) < 0 or E[2, 2] <= 0:
            raise ValueError(
                "a quadric surface's frame must be right-handed with its normal (third column) "
                "pointing up, to the side the tool works from (as fit gives it)"
            )
        if np.abs(o).max() > 10.0 or np.abs(c).max() > 1e3:
            raise ValueError("a quadric surface's origin must be within 10 m and |c| < 1000")
        try:
            res = float(d.get("residual_mm", 0.0))
        except (TypeError, ValueError):
            res = float("nan")
        if not (math.isfinite(res) and res >= 0):
            raise ValueError(f"a quadric surface's residual_mm must be finite and >= 0, got {res}")
        return cls(o, E, c, res)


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


@jit
def _foot(pl, c, uv):  # pragma: no cover
    """Newton on ½|q(u, v) − p|² for the foot point's uv (2,) of local p (3,)."""
    u, v = pl[0], pl[1]
    huu, huv, hvv = 2 * c[0], c[1], 2 * c[2]
    for _ in range(20):
        h = c[0] * u * u + c[1] * u * v + c[2] * v * v + c[3] * u + c[4] * v + c[5]
        hu = 2 * c[0] * u + c[1] * v + c[3]
        hv = c[1] * u + 2 * c[2] * v + c[4]
        r0, r1, r2 = u - pl[0], v - pl[1], h - pl[2]
        g0 = r0 + r2 * hu
        g1 = r1 + r2 * hv
        a = 1 + hu * hu + r2 * huu
        b = hu * hv + r2 * huv
        d = 1 + hv * hv + r2 * hvv
        det = a * d - b * b
        if abs(det) < 1e-18:
            s0, s1 = g0, g1  # a gradient step where the Hessian is singular
        else:
            s0 = (d * g0 - b * g1) / det
            s1 = (a * g1 - b * g0) / det
        if not (math.isfinite(s0) and math.isfinite(s1)):
            break
        u -= s0
        v -= s1
        if s0 * s0 + s1 * s1 < 1e-24:
            break
    uv[0] = u
    uv[1] = v


class SurfaceContour:
    """A closed contour drawn on a surface, held in the surface's (u, v) coordinates.

    ``uv`` (m, 2) m are the contour's points in ``surface``'s frame; its points in space are
    ``surface.point(uv)``. Holding the contour where it was drawn on the tissue (not where it
    was in space) lets it follow the tissue when the surface is re-registered in the same
    frame (:meth:`QuadricSurface.fit` with ``frame``). The contour must be simple and enclose
    an area (checked in the (u, v) plane, where inside tests are exact for a height field).
    """

    def __init__(self, surface: QuadricSurface, uv: object) -> None:
        UV = np.asarray(uv, dtype=float)
        if UV.ndim != 2 or UV.shape[1] != 2 or len(UV) < 3 or not np.isfinite(UV).all():
            raise ValueError("a surface contour's uv is an (m, 2) array of finite numbers, m ≥ 3")
        self.surface = surface
        self.uv = UV
        plane = surface.frame_plane
        self.flat = Curve(surface.origin + UV @ surface.E[:, :2].T, closed=True)
        self.view = self.flat.planar_view(plane, 1e-9)  # simple and closed, or ValueError

    @classmethod
    def from_points(cls, surface: QuadricSurface, points: object) -> SurfaceContour:
        """The contour through points (m, 3) m on (or near) the surface."""
        return cls(surface, surface.uv(np.asarray(points, dtype=float)))

    def points(self, surface: QuadricSurface | None = None) -> np.ndarray:
        """The contour in space (m, 3) m on ``surface`` (default: its own)."""
        return (surface or self.surface).point(self.uv)

    def geometry(
        self, q: np.ndarray, n: np.ndarray, surface: QuadricSurface | None = None
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """At the foot point q (3,) with normal n (3,): the contour's closest point c (3,)
        on the surface, its unit tangent t (3,) in q's tangent plane, and q's signed
        distance from the contour along the surface (m, positive inside).

        The closest point is found in (u, v) (a compiled query on the flat contour) and
        lifted onto the surface; the distance is |c − q| signed by the exact inside test."""
        S = surface or self.surface
        qf = self.view.plane.closest_point(q)
        k, t, d2 = self.flat.query(qf)
        ix = self.flat.index
        cf = ix.A[k] + t * ix.D[k]
        c_uv = (cf - S.origin) @ S.E[:, :2]
        c = S.point(c_uv)
        tf = self.flat.tangent_at(k, t) @ S.E[:, :2]  # the tangent in (u, v)
        hu, hv = (float(x) for x in S._grad(c_uv))
        t3 = S.E[:, :2] @ tf + (hu * tf[0] + hv * tf[1]) * S.E[:, 2]
        t3 = t3 - (t3 @ n) * n
        t3 /= max(float(np.linalg.norm(t3)), 1e-12)
        inside = _signed(qf, ix, self.view.out_seg, self.view.out_vert, k, t, d2) >= 0.0
        dist = float(np.linalg.norm(c - q))
        return c, t3, dist if inside else -dist
