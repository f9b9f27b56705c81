"""Polyline curves c of Chapter II: exact closest point, tangent, arc length, inside tests."""

from __future__ import annotations

import bisect
import functools
import math
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from vfkit._checks import as_matrix, as_vector, positive
from vfkit.geometry import _kernels as K
from vfkit.geometry.plane import Plane

_DUP_TOL = 1e-12
#: Most points :meth:`Curve.resample` makes (a guard against a tiny spacing exhausting memory).
MAX_RESAMPLE_POINTS = 10_000_000


class ClosestPoint(NamedTuple):
    """Closest point on a curve to a query point (all in metres, base frame)."""

    point: np.ndarray  # (3,) closest point on the polyline
    distance: float  # |point − p|
    tangent: np.ndarray  # (3,) unit tangent at the closest point (curve direction)
    s: float  # arc-length parameter of the closest point from the first vertex (m)
    segment: int  # index of the segment holding the closest point
    t: float  # position on that segment, 0 at its start, 1 at its end


class CurveIndex(NamedTuple):
    """Arrays the compiled kernels need (segments and the flattened cKDTree)."""

    A: np.ndarray  # (M, 3) segment starts
    D: np.ndarray  # (M, 3) segment vectors
    L2: np.ndarray  # (M,) squared segment lengths
    sample_seg: np.ndarray  # (S,) segment of each tree-ordered sample
    lo: np.ndarray
    hi: np.ndarray
    start: np.ndarray
    end: np.ndarray
    left: np.ndarray
    right: np.ndarray
    half_h: float


class Curve:
    """Polyline through ``points`` (N, 3) in metres; ``closed`` joins the last point to the first.

    Consecutive duplicate points are dropped. An open curve needs at least 2 distinct points,
    a closed one at least 3 (a repeated first point at the end of a closed curve is dropped).
    """

    def __init__(self, points: object, closed: bool = False) -> None:
        pts = as_matrix(points, (None, 3), "points")
        if pts.shape[0] > 1:
            keep = np.ones(pts.shape[0], dtype=bool)
            keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > _DUP_TOL
            pts = pts[keep]
        if closed and pts.shape[0] > 1 and np.linalg.norm(pts[-1] - pts[0]) <= _DUP_TOL:
            pts = pts[:-1]
        need = 3 if closed else 2
        if pts.shape[0] < need:
            kind = "a closed" if closed else "an open"
            raise ValueError(
                f"{kind} curve needs at least {need} distinct points, got {pts.shape[0]}"
            )
        self.closed = bool(closed)
        self.points = pts
        B = np.roll(pts, -1, axis=0) if closed else pts[1:]
        A = pts if closed else pts[:-1]
        D = B - A
        L = np.linalg.norm(D, axis=1)
        self.segment_lengths = L
        self.length = float(L.sum())
        self.vertex_s = np.concatenate([[0.0], np.cumsum(L)])[: pts.shape[0]]
        U = D / L[:, None]
        self._U = U
        # tangent at each vertex: bisector of the adjacent segment directions
        VT = np.empty_like(pts)
        if closed:
            VT[:] = U + np.roll(U, 1, axis=0)
        else:
            VT[0] = U[0]
            VT[-1] = U[-1]
            VT[1:-1] = U[1:] + U[:-1]
        nv = np.linalg.norm(VT, axis=1)
        cusp = nv < 1e-12
        VT[cusp] = U[np.minimum(np.arange(len(pts)), len(U) - 1)][cusp]
        VT /= np.linalg.norm(VT, axis=1)[:, None]
        self._VT = VT
        self.index = self._build_index(A, D, L)
        ix = self.index
        self._F, self._I = K.pack_index(
            ix.A,
            ix.D,
            ix.L2,
            U,
            VT,
            ix.lo,
            ix.hi,
            ix.half_h,
            ix.sample_seg,
            ix.start,
            ix.end,
            ix.left,
            ix.right,
        )
        self._planar_views: dict[int, _PlanarView] = {}
        self._stack = K.new_stack()
        for a in (self.points, self.segment_lengths, self.vertex_s):
            a.setflags(write=False)

    @staticmethod
    def _build_index(A: np.ndarray, D: np.ndarray, L: np.ndarray) -> CurveIndex:
        M = A.shape[0]
        h = max(float(np.median(L)), float(L.sum()) / (4.0 * M))
        pieces = np.maximum(1, np.ceil(L / h).astype(np.int64))
        seg = np.repeat(np.arange(M), pieces + 1)
        frac = _fractions(pieces)
        samples = A[seg] + frac[:, None] * D[seg]
        h_eff = float(np.max(L / pieces))
        tree = cKDTree(samples, leafsize=16)
        lo, hi, start, end, left, right = K.flatten_kdtree(tree)
        return CurveIndex(
            np.ascontiguousarray(A),
            np.ascontiguousarray(D),
            np.ascontiguousarray(L * L),
            np.ascontiguousarray(seg[tree.indices]),
            lo,
            hi,
            start,
            end,
            left,
            right,
            0.5 * h_eff,
        )

    # ------------------------------------------------------------------ queries
    def query(self, p: np.ndarray, hint: int = 0) -> tuple[int, float, float]:
        """Compiled closest-segment query: (segment k, t, squared distance). No validation."""
        return K.closest_segment(p[0], p[1], p[2], self._F, self._I, hint, *self._stack)

    def tangent_at(self, k: int, t: float) -> np.ndarray:
        """Unit tangent (3,) at parameter t of segment k (vertex bisector at t = 0 or 1)."""
        if t <= 0.0:
            return self._VT[k].copy()
        if t >= 1.0:
            return self._VT[(k + 1) % len(self.points)].copy()
        return self._U[k].copy()

    def closest_point(self, p: object) -> ClosestPoint:
        """Exact closest point on the polyline (projection onto segments) to p (3,)."""
        q = _point(p)
        k, t, d2 = self.query(q)
        ix = self.index
        c = ix.A[k] + t * ix.D[k]
        return ClosestPoint(
            c,
            float(np.sqrt(d2)),
            self.tangent_at(k, t),
            float(self.vertex_s[k] + t * self.segment_lengths[k]),
            int(k),
            float(t),
        )

    def closest_points(self, P: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised closest points of P (N, 3): (points (N, 3), distances (N,), s (N,))."""
        Q = np.ascontiguousarray(as_matrix(P, (None, 3), "P"))
        n = Q.shape[0]
        k = np.empty(n, dtype=np.int64)
        t = np.empty(n)
        d2 = np.empty(n)
        ix = self.index
        K.closest_many(Q, self._F, self._I, k, t, d2)
        pts = ix.A[k] + t[:, None] * ix.D[k]
        s = self.vertex_s[k] + t * self.segment_lengths[k]
        return pts, np.sqrt(d2), s

    @functools.cached_property
    def _table(self) -> tuple[np.ndarray, np.ndarray, list, list]:
        """:meth:`point_at`'s table: arc length at each knot (k,) and the knots' points
        (k, 3), as arrays and as lists; a closed curve ends with its first point again at
        ``length``. Built on first use."""
        knots = np.concatenate([self.vertex_s, [self.length]])
        pts = np.vstack([self.points, self.points[:1]]) if self.closed else self.points
        if not self.closed:
            knots = knots[:-1]
        return knots, pts, knots.tolist(), pts.tolist()

    def _knots(self) -> tuple[np.ndarray, np.ndarray]:
        """(arc length at each knot (k,), the knots' points (k, 3)) of :meth:`point_at`."""
        return self._table[0], self._table[1]

    def point_at(self, s: float | np.ndarray) -> np.ndarray:
        """Point(s) at arc length s (m) from the first vertex; wraps around closed curves.
        A scalar ``s`` gives (3,) (a per-tick call: no array is built but the result),
        an array (..., 3)."""
        if isinstance(s, float | int) or (isinstance(s, np.ndarray) and s.ndim == 0):
            return np.array(self._point_at_scalar(float(s)))
        knots, pts = self._knots()
        s = np.asarray(s, dtype=np.float64)
        if self.closed:
            s = np.mod(s, self.length)
        return np.stack([np.interp(s, knots, pts[:, j]) for j in range(3)], axis=-1)

    def _point_at_scalar(self, s: float) -> list[float]:
        """np.interp's arithmetic for one s, on Python floats (the same numbers)."""
        _, _, xs, ps = self._table
        if self.closed:
            s = s % self.length  # np.mod's result for a float and a positive length
        if not s < xs[-1]:
            return list(ps[-1]) if s == s else [math.nan] * 3  # right of the last knot
        if s <= xs[0]:
            return list(ps[0]) if s == s else [math.nan] * 3
        j = bisect.bisect_right(xs, s) - 1
        if xs[j] == s:
            return list(ps[j])
        x0, x1, a, b = xs[j], xs[j + 1], ps[j], ps[j + 1]
        out = []
        for i in range(3):
            slope = (b[i] - a[i]) / (x1 - x0)
            v = slope * (s - x0) + a[i]
            if v != v:  # as np.interp: from the right knot, else the equal value
                v = slope * (s - x1) + b[i]
                if v != v and a[i] == b[i]:
                    v = a[i]
            out.append(v)
        return out

    # ------------------------------------------------------------ resampling
    def resample(self, spacing: float | None = None, n: int | None = None) -> Curve:
        """Curve with points evenly spaced in arc length: ``spacing`` (m) or ``n`` points."""
        if (spacing is None) == (n is None):
            raise ValueError("give exactly one of spacing (m) or n (number of points)")
        if spacing is not None:
            positive(spacing, "spacing")
            count = self.length / spacing
            if not count <= MAX_RESAMPLE_POINTS:
                raise ValueError(
                    f"spacing {spacing:g} m on a {self.length:.4g} m curve would make "
                    f"{count:.3g} points (at most {MAX_RESAMPLE_POINTS:,}); use a larger spacing"
                )
            n = max(3 if self.closed else 2, int(round(count)) + (0 if self.closed else 1))
        assert n is not None
        if n < (3 if self.closed else 2):
            raise ValueError(f"n must be at least {3 if self.closed else 2}, got {n}")
        if n > MAX_RESAMPLE_POINTS:
            raise ValueError(
                f"resampling would make {n:,} points (at most {MAX_RESAMPLE_POINTS:,}); "
                "use a larger spacing or a smaller n"
            )
        s = np.linspace(0.0, self.length, n, endpoint=not self.closed)
        return Curve(self.point_at(s), closed=self.closed)

    def smooth(self, smoothing: float = 0.0, n: int | None = None) -> Curve:
        """Smoothing-spline fit (scipy.interpolate.splprep), resampled evenly in arc length.

        ``smoothing`` is splprep's ``s`` in m² (0 interpolates); ``n`` output points
        (default: as many as the input).
        """
        positive(smoothing, "smoothing", allow_zero=True)
        pts = self.points
        if self.closed:
            pts = np.vstack([pts, pts[:1]])
        u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        u /= u[-1]
        k = min(3, pts.shape[0] - 1)
        from scipy.interpolate import splev, splprep  # here: its import costs 0.6 s

        tck, _ = splprep(pts.T, u=u, s=smoothing, per=int(self.closed), k=k)
        m = n or len(self.points)
        dense = np.column_stack(splev(np.linspace(0, 1, 8 * m + 1), tck))
        if self.closed:
            dense = dense[:-1]  # u = 1 is u = 0 again: no zero-length closing segment
        return Curve(dense, closed=self.closed).resample(n=m)

    # ---------------------------------------------------------- inside tests
    def planar_view(self, plane: Plane, tol: float = 1e-3) -> _PlanarView:
        """Validated in-plane view of this closed curve (cached per plane)."""
        key = id(plane)
        view = self._planar_views.get(key)
        if view is None or view.plane is not plane or view.tol != tol:
            view = _PlanarView(self, plane, tol)
            self._planar_views[key] = view
        return view

    def signed_distance_in_plane(self, p: object, plane: Plane, tol: float = 1e-3) -> float:
        """Distance (m) in the plane from p's projection to the contour; positive inside."""
        return self.planar_view(plane, tol).signed_distance(_point(p))

    def contains(self, p: object, plane: Plane, tol: float = 1e-3) -> bool:
        """True if p's projection on ``plane`` lies inside this closed contour (winding number)."""
        return self.planar_view(plane, tol).winding(_point(p)) != 0

    def __len__(self) -> int:
        return len(self.points)

    def __repr__(self) -> str:
        return f"Curve({len(self.points)} points, closed={self.closed}, length={self.length:.4g} m)"


class _PlanarView:
    """A closed contour projected onto a plane, checked planar (within ``tol``) and simple."""

    def __init__(self, curve: Curve, plane: Plane, tol: float) -> None:
        if not curve.closed:
            raise ValueError("inside tests need a closed curve (Curve(points, closed=True))")
        positive(tol, "tol")
        off = np.abs(plane.signed_distance(curve.points))
        worst = int(np.argmax(off))
        if off[worst] > tol:
            raise ValueError(
                f"contour is not planar within {tol:g} m of the plane: point {worst} is "
                f"{off[worst]:.4g} m away"
            )
        from shapely.geometry import LinearRing, Polygon

        # orthonormal in-plane frame for a metric 2-D polygon
        e1 = plane.basis[:, 0] / np.linalg.norm(plane.basis[:, 0])
        e2 = np.cross(plane.normal, e1)
        rel = curve.points - plane.origin
        xy = np.column_stack([rel @ e1, rel @ e2])
        ring = LinearRing(xy)
        if not ring.is_simple:
            raise ValueError(
                "contour self-intersects in the plane: an inside test needs a simple closed curve"
            )
        self.plane = plane
        self.tol = tol
        self._e = np.column_stack([e1, e2])
        self.xy = np.ascontiguousarray(xy)
        self.flat = Curve(plane.closest_point(curve.points), closed=True)
        area2 = float(np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1]))
        sigma = 1.0 if area2 > 0 else -1.0  # +1 if counter-clockwise about the normal
        U = self.flat._U
        on = sigma * np.cross(U, plane.normal)  # outward in-plane normal of each segment
        ov = on + np.roll(on, 1, axis=0)  # vertex pseudo-normal
        ov /= np.linalg.norm(ov, axis=1)[:, None]
        self.out_seg = np.ascontiguousarray(on)
        self.out_vert = np.ascontiguousarray(ov)
        c2 = np.asarray(Polygon(xy).centroid.coords[0])  # area centroid in the plane
        self.centroid = plane.origin + self._e @ c2
        mid = 0.5 * (self.flat.points + np.roll(self.flat.points, -1, axis=0))
        w = self.flat.segment_lengths
        # mean distance of the contour from its centroid, weighted by arc length
        self.mean_radius = float(np.sum(w * np.linalg.norm(mid - self.centroid, axis=1)) / w.sum())

    def winding(self, p: np.ndarray) -> int:
        q = (p - self.plane.origin) @ self._e
        return int(K.winding_number(q, self.xy))

    def signed_distance(self, p: np.ndarray) -> float:
        q = self.plane.closest_point(p)
        k, t, d2 = self.flat.query(q)
        return float(_signed(q, self.flat.index, self.out_seg, self.out_vert, k, t, d2))

    def signed_distances(self, P: np.ndarray) -> np.ndarray:
        """:meth:`signed_distance` of many points P (N, 3) m: (N,) m, positive inside."""
        Q = np.ascontiguousarray(self.plane.closest_point(np.asarray(P, dtype=np.float64)))
        n = Q.shape[0]
        k, t, d2 = np.empty(n, dtype=np.int64), np.empty(n), np.empty(n)
        K.closest_many(Q, self.flat._F, self.flat._I, k, t, d2)
        ix, nv = self.flat.index, len(self.out_vert)
        N = np.where(
            (t <= 0.0)[:, None],
            self.out_vert[k],
            np.where((t >= 1.0)[:, None], self.out_vert[(k + 1) % nv], self.out_seg[k]),
        )
        side = np.einsum("ij,ij->i", Q - (ix.A[k] + t[:, None] * ix.D[k]), N)
        d = np.sqrt(d2)
        return np.where(side > 0.0, -d, d)


def _signed(q, ix, out_seg, out_vert, k, t, d2):
    n = out_vert[k] if t <= 0.0 else out_vert[(k + 1) % len(out_vert)] if t >= 1.0 else out_seg[k]
    c = ix.A[k] + t * ix.D[k]
    side = float(np.dot(q - c, n))
    d = np.sqrt(d2)
    return -d if side > 0.0 else d


def _fractions(pieces: np.ndarray) -> np.ndarray:
    """Concatenated np.linspace(0, 1, n + 1) for every n in ``pieces``, without a Python loop."""
    total = int(np.sum(pieces + 1))
    starts = np.repeat(np.cumsum(np.concatenate([[0], pieces[:-1] + 1])), pieces + 1)
    local = np.arange(total) - starts
    return local / np.repeat(pieces, pieces + 1)


def _point(p: object) -> np.ndarray:
    return as_vector(p, 3, "p")
