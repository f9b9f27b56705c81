"""User-specified fixtures: from a traced stream of 3D points to a smooth, simple, closed
contour on a fitted plane (the seed's Chapter V, Figure V.1: the surgeon draws the allowed
region with a laser on the tissue).

:func:`trace_to_contour` runs, in order:

1. **Plane fit** (SVD of the centred points), robust: points farther from the plane than
   ``max(plane_outlier_mm, 6 × the residuals' MAD)`` are rejected and the plane refitted.
   A trace whose second singular value is tiny against the first is collinear and refused.
2. **Outlier rejection in the plane**: a point far from the running median of its
   neighbours in drawing order (a jump of the laser dot, a reflection) — farther than
   ``max(jump_outlier_mm, 6 σ)``, σ the robust spread of those distances — is dropped.
3. **Ordering**: drawing order (by ``t`` when given, else the rows' order); consecutive
   duplicates (a pause) are merged.
4. **Closure detection**: the first return of the trace to within ``close_mm`` of its start,
   after at least half of its length, closes the contour, and what follows (the overlap
   where the drawing closes) is cut, its length reported (``overlap_mm``). An overlap longer
   than ``max_overlap_fraction`` of the loop before it (a figure-eight, a second loop) is
   refused rather than cut to the first lobe. A trace that never returns is closed across
   its gap if the gap is at most ``gap_fraction`` of its length, and refused otherwise.
5. **Smoothing and arc-length resampling**: a periodic smoothing spline (scipy ``splprep``)
   with smoothing set from the in-plane noise, resampled every ``spacing_mm``.
6. **Checks**: the contour must be simple (shapely), enclose an area, and be long enough.

Every refusal is a :class:`TraceError` (a ValueError) naming the reason. Pure numpy in and
out; :func:`read_trace_csv` and :meth:`Contour.to_json` are the only I/O helpers.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vfkit.geometry import Curve, Plane

#: Largest trace accepted (points).
MAX_TRACE_POINTS = 2_000_000


class TraceError(ValueError):
    """A trace that cannot form a region, with the reason."""


@dataclass
class TraceParams:
    """Thresholds of :func:`trace_to_contour` (mm unless named otherwise)."""

    plane_outlier_mm: float = 2.0
    jump_outlier_mm: float = 3.0
    close_mm: float = 3.0
    gap_fraction: float = 0.1
    spacing_mm: float = 1.0
    min_length_mm: float = 20.0
    min_points: int = 20
    #: The most drawing after the first return to the start, as a fraction of the kept
    #: contour's length: a loop drawn a little past its start is cut there; a figure-eight
    #: (half of it after the return) or a second loop is refused, not cut to its first lobe.
    max_overlap_fraction: float = 0.25


@dataclass
class Contour:
    """A closed contour (robot base frame, m) on its fitted plane, with the fit's report."""

    points: np.ndarray  # (m, 3) m, evenly spaced, closed (the last point is not repeated)
    origin: np.ndarray  # (3,) the plane's point (the inliers' centroid), m
    normal: np.ndarray  # (3,) unit normal
    residual_mm: float  # RMS distance of the inliers from the plane
    outliers: int = 0  # points rejected (off the plane, or jumps)
    gap_mm: float = 0.0  # the gap closed when the trace did not return to its start
    overlap_points: int = 0  # points cut where the drawing overlapped its start
    surface: dict | None = None  # a fitted curved surface, if any (vfkit.specify.surface)
    extra: dict = field(default_factory=dict)
    overlap_mm: float = 0.0  # the length of the drawing cut there (mm)

    @property
    def plane(self) -> Plane:
        return Plane.from_point_normal(self.origin, self.normal)

    @property
    def curve(self) -> Curve:
        return Curve(self.points, closed=True)

    def to_json(self) -> dict:
        """contour.json's content: points, plane (origin, normal), residual_mm, surface."""
        out = {
            "points": self.points.tolist(),
            "plane": {"origin": self.origin.tolist(), "normal": self.normal.tolist()},
            "residual_mm": self.residual_mm,
            "outliers": self.outliers,
            "gap_mm": self.gap_mm,
            "overlap_points": self.overlap_points,
            "overlap_mm": self.overlap_mm,
            "length_mm": 1e3 * self.curve.length,
            "units": "m (robot base frame)",
        }
        if self.surface is not None:
            out["surface"] = json.loads(json.dumps(self.surface))  # a copy, not an alias
        return out


def _check_points(P: object) -> np.ndarray:
    try:
        A = np.asarray(P, dtype=float)
    except (TypeError, ValueError):
        raise TraceError("a trace is an (n, 3) array of numbers (x, y, z in metres)") from None
    if A.ndim != 2 or A.shape[1] != 3:
        raise TraceError(f"a trace is an (n, 3) array (x, y, z in metres), got shape {A.shape}")
    if len(A) > MAX_TRACE_POINTS:
        raise TraceError(f"a trace has at most {MAX_TRACE_POINTS:,} points, got {len(A):,}")
    bad = ~np.isfinite(A).all(axis=1)
    if bad.any():
        raise TraceError(f"the trace has a non-finite value at row {int(np.argmax(bad))}")
    return A


def fit_plane(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares plane of points (n, 3) by SVD: (centroid (3,), unit normal (3,),
    singular values (3,))."""
    c = P.mean(axis=0)
    _, s, Vt = np.linalg.svd(P - c, full_matrices=False)
    n = Vt[2]
    if n[2] < 0 or (n[2] == 0 and n[1] < 0):  # a fixed sign: the normal points up
        n = -n
    return c, n, s


def trace_to_contour(
    points: object, t: object | None = None, params: TraceParams | None = None
) -> Contour:
    """The contour of a traced stream of points (n, 3) m (see the module docstring).
    ``t`` (n,) s orders the points when given."""
    p = params or TraceParams()
    P = _in_drawing_order(_check_points(points), t)
    if len(P) < p.min_points:
        raise TraceError(f"the trace is too short: {len(P)} points (at least {p.min_points})")
    n_in = len(P)
    # 1. the plane, refitted without the points far from it
    P, c, nrm = _robust_plane(P, p.plane_outlier_mm * 1e-3)
    E = _plane_axes(nrm)
    xy = (P - c) @ E
    # 2. jumps: a point far from both its neighbours in drawing order
    kept = _drop_jumps(xy, p.jump_outlier_mm * 1e-3)
    dropped = int((~kept).sum())
    xy, P = xy[kept], P[kept]
    # 3. pauses: merge consecutive duplicates
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    xy = np.vstack([xy[:1], xy[1:][step > 1e-9]])
    if len(xy) < p.min_points:
        raise TraceError(
            f"the trace is too short once outliers are dropped: {len(xy)} points "
            f"(at least {p.min_points})"
        )
    # lengths are measured along a running mean (odd window): a dense noisy trace zigzags,
    # and its raw chords would add up to several times its length
    w = max(5, (len(xy) // 200) | 1)
    # 4. closure: the first return to the start after half the length; else bridge the gap
    xy, gap, overlap, overlap_len = _close(xy, w, p)
    # 5. averaged in arc-length bins, smoothed and resampled evenly
    out_xy = _smooth_loop(xy, w, p.spacing_mm * 1e-3)
    # 6. a simple region
    _check_region(out_xy, p.min_length_mm * 1e-3)
    pts3 = c + out_xy @ E.T
    keep_d = (P - c) @ nrm
    return Contour(
        points=pts3,
        origin=c,
        normal=nrm,
        residual_mm=float(1e3 * np.sqrt(np.mean(keep_d**2))),
        outliers=int(n_in - len(P) + dropped),
        gap_mm=1e3 * gap,
        overlap_points=overlap,
        overlap_mm=1e3 * overlap_len,
    )


def _in_drawing_order(P: np.ndarray, t: object | None) -> np.ndarray:
    """The points (n, 3) sorted by their times ``t`` (n,) s (stable), or as given."""
    if t is None:
        return P
    tt = np.asarray(t, dtype=float).ravel()
    if tt.shape != (len(P),) or not np.isfinite(tt).all():
        raise TraceError(f"t must be {len(P)} finite times, got shape {tt.shape}")
    return P[np.argsort(tt, kind="stable")]


def _robust_plane(P: np.ndarray, floor: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step 1: the points kept, the plane's centroid and unit normal, refitted without the
    points farther from the first fit than max(``floor`` m, 6 × the residuals' MAD);
    a collinear trace is refused."""
    c, nrm, s = fit_plane(P)
    if s[0] <= 0 or s[1] / s[0] < 1e-3:
        raise TraceError("the trace is collinear: it encloses no region")
    d = (P - c) @ nrm
    mad = float(np.median(np.abs(d - np.median(d)))) * 1.4826
    keep = np.abs(d) <= max(floor, 6.0 * mad)
    P = P[keep]
    c, nrm, s = fit_plane(P)
    if s[1] / s[0] < 1e-3:
        raise TraceError("the trace is collinear: it encloses no region")
    return P, c, nrm


def _plane_axes(nrm: np.ndarray) -> np.ndarray:
    """Two orthonormal in-plane axes (3, 2) of the plane with unit normal ``nrm``."""
    e1 = np.cross(nrm, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(nrm, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(nrm, e1)
    return np.column_stack([e1, e2])


def _close(xy: np.ndarray, w: int, p: TraceParams) -> tuple[np.ndarray, float, int, float]:
    """Step 4 on the in-plane trace (n, 2) m, lengths along its running mean of ``w``
    points: the trace cut at its closest approach to its start within its first return
    after half its length (else kept whole and its gap bridged), the gap (m), the points
    and the length (m) cut; refuses a trace too short, a figure-eight or an open one."""
    from scipy.ndimage import uniform_filter1d

    pre = uniform_filter1d(xy, size=w, axis=0, mode="nearest")
    seg = np.linalg.norm(np.diff(pre, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(arc[-1])
    if total < p.min_length_mm * 1e-3:
        raise TraceError(
            f"the trace is too short: {1e3 * total:.1f} mm long (at least {p.min_length_mm:g} mm)"
        )
    r = np.linalg.norm(pre - pre[0], axis=1)
    late = np.nonzero((arc >= 0.5 * total) & (r <= p.close_mm * 1e-3))[0]
    gap = 0.0
    overlap = 0
    overlap_len = 0.0
    if len(late):
        j = int(late[0])
        # the closest approach within this return, not its first point
        run = j
        while run + 1 < len(xy) and r[run + 1] <= p.close_mm * 1e-3:
            run += 1
        j = j + int(np.argmin(r[j : run + 1]))
        overlap = len(xy) - j
        overlap_len = total - float(arc[j])
        if overlap_len > p.max_overlap_fraction * float(arc[j]):
            raise TraceError(
                f"the trace goes on for {1e3 * overlap_len:.0f} mm after it first returns to "
                f"its start, {100 * overlap_len / float(arc[j]):.0f} % of the "
                f"{1e3 * float(arc[j]):.0f} mm loop before it (at most "
                f"{100 * p.max_overlap_fraction:g} %): a figure-eight or a second loop? Draw "
                "one closed loop"
            )
        xy = xy[:j]
    else:
        gap = float(r[-1])
        if gap > p.gap_fraction * total:
            raise TraceError(
                f"the trace is not closed: it ends {1e3 * gap:.1f} mm from its start (at most "
                f"{100 * p.gap_fraction:g} % of its {1e3 * total:.0f} mm length is bridged)"
            )
    if len(xy) < p.min_points:
        raise TraceError("the trace is too short to close")
    return xy, gap, overlap, overlap_len


def _smooth_loop(xy: np.ndarray, w: int, spacing: float) -> np.ndarray | None:
    """Step 5 on the closed in-plane trace (n, 2) m: averaged in arc-length bins (a dense,
    noisy trace zigzags: its chords are shorter than its noise), then a smoothing spline
    scaled to the bins' remaining noise, resampled every ``spacing`` m; bins of half the
    spacing first, wider while the result crosses itself. None if every width crosses."""
    from scipy.ndimage import uniform_filter1d
    from shapely.geometry import LinearRing

    pre = uniform_filter1d(xy, size=w, axis=0, mode="wrap")  # now closed
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pre, axis=0), axis=1))])
    for width in (0.5, 1.0, 2.0, 4.0):
        b = _bin_average(xy, arc, width * spacing)
        if len(b) < 8:
            break
        loop = Curve(np.column_stack([b, np.zeros(len(b))]), closed=True)
        m = max(16, int(round(loop.length / spacing)))
        try:
            smooth = loop.smooth(smoothing=len(b) * _noise(b) ** 2, n=m)
        except (ValueError, TypeError):
            continue
        spaced = smooth.resample(n=max(16, int(round(smooth.length / spacing))))
        if LinearRing(spaced.points[:, :2]).is_simple:
            return spaced.points[:, :2]
    return None


def _check_region(out_xy: np.ndarray | None, min_length: float) -> None:
    """Step 6: the smoothed contour (m, 2) m must be simple and enclose an area of at least
    (``min_length`` m)² / 100."""
    from shapely.geometry import Polygon

    if out_xy is None:
        raise TraceError("the trace crosses itself: a region needs a simple closed contour")
    if Polygon(out_xy).area < min_length**2 / 100.0:
        raise TraceError("the trace encloses no area (it doubles back on itself)")


def _drop_jumps(xy: np.ndarray, floor: float) -> np.ndarray:
    """The mask (n,) of points kept: a point farther than max(floor, 6 σ) from the running
    median of its 11 neighbours in drawing order is dropped (σ: the robust spread of those
    distances); twice, so that a cluster of outliers cannot hide one of its own."""
    from scipy.ndimage import median_filter

    keep = np.ones(len(xy), dtype=bool)
    for _ in range(2):
        idx = np.nonzero(keep)[0]
        if len(idx) < 11:
            break
        q = xy[idx]
        med = median_filter(q, size=(11, 1), mode="nearest")
        r = np.linalg.norm(q - med, axis=1)
        lim = max(floor, 6.0 * 1.4826 * float(np.median(r)))
        bad = r > lim
        if not bad.any():
            break
        keep[idx[bad]] = False
    return keep


def _bin_average(xy: np.ndarray, arc: np.ndarray, width: float) -> np.ndarray:
    """The mean point of each arc-length bin of ``width`` (m), in order (empty bins none)."""
    k = np.floor(arc / width).astype(np.int64)
    n = np.bincount(k)
    ok = n > 0
    sx = np.bincount(k, weights=xy[:, 0])[ok] / n[ok]
    sy = np.bincount(k, weights=xy[:, 1])[ok] / n[ok]
    return np.column_stack([sx, sy])


def _noise(xy: np.ndarray) -> float:
    """In-plane noise (m) of a trace: each point's distance from the chord of its
    neighbours k samples away on either side; for noise σ per point that distance is about
    N(0, 1.5 σ²) on a gently curved trace, so σ = 1.4826 median|d| / √1.5."""
    k = 3
    if len(xy) <= 2 * k:
        return 0.0
    a, b, q = xy[: -2 * k], xy[2 * k :], xy[k:-k]
    ab = b - a
    L = np.linalg.norm(ab, axis=1)
    ok = L > 1e-12
    cross = np.abs(ab[ok, 0] * (q[ok, 1] - a[ok, 1]) - ab[ok, 1] * (q[ok, 0] - a[ok, 0])) / L[ok]
    if not len(cross):
        return 0.0
    return float(1.4826 * np.median(cross) / math.sqrt(1.5))


def read_trace_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """A trace CSV: columns x, y, z in metres (a header row), t optional. Returns (points
    (n, 3), t (n,) or None); TraceError names a bad file, row or column."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise TraceError(f"cannot read trace {p}: {e}") from None
    rows = list(csv.reader(line for line in text.splitlines() if line.strip()))
    if not rows:
        raise TraceError(f"trace {p} is empty")
    head = [h.strip().lower() for h in rows[0]]
    for col in ("x", "y", "z"):
        if col not in head:
            raise TraceError(f"trace {p}: no column {col!r} in the header {rows[0]} (need x,y,z)")
    ix = [head.index(col) for col in ("x", "y", "z")]
    it = head.index("t") if "t" in head else None
    pts, ts = [], []
    for k, row in enumerate(rows[1:], start=2):
        try:
            pts.append([float(row[i]) for i in ix])
            if it is not None:
                ts.append(float(row[it]))
        except (ValueError, IndexError):
            cols = "x, y, z" + (", t" if it is not None else "")
            raise TraceError(f"trace {p}, line {k}: not numbers in {cols}") from None
    return np.array(pts, dtype=float).reshape(-1, 3), (np.array(ts) if it is not None else None)


def load_contour(path: str | Path) -> Contour:
    """A contour.json (:meth:`Contour.to_json`), checked as a closed simple contour."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
        pts = np.asarray(data["points"], dtype=float)
        origin = np.asarray(data["plane"]["origin"], dtype=float)
        normal = np.asarray(data["plane"]["normal"], dtype=float)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise TraceError(
            f"{p} is not a contour.json (points, plane.origin, plane.normal): {e}"
        ) from None
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3 or not np.isfinite(pts).all():
        raise TraceError(f"{p}: points must be at least 3 finite [x, y, z] rows")
    if origin.shape != (3,) or normal.shape != (3,) or not math.isfinite(np.linalg.norm(normal)):
        raise TraceError(f"{p}: plane.origin and plane.normal must be [x, y, z]")
    if np.linalg.norm(normal) < 1e-9:
        raise TraceError(f"{p}: plane.normal is zero")
    c = Contour(
        pts,
        origin,
        normal / np.linalg.norm(normal),
        float(data.get("residual_mm", 0.0)),
        surface=data.get("surface"),
    )
    if c.surface is not None:  # on curved tissue: simple in the surface's (u, v)
        from vfkit.specify.surface import QuadricSurface, SurfaceContour

        try:
            surf = QuadricSurface.from_json(c.surface)
            SurfaceContour.from_points(surf, pts)
        except ValueError as e:
            raise TraceError(f"{p}: its surface contour is refused: {e}") from None
        return c
    c.curve.planar_view(c.plane, tol=max(1e-3, 3e-3 * c.curve.length))  # simple and planar
    return c


def flat_contour(contour: Contour) -> Contour:
    """A contour on curved tissue as its planar view: the points projected into the
    surface's frame plane (the plane ``contour.plane``). A planar contour is returned as is."""
    if contour.surface is None:
        return contour
    plane = contour.plane
    return Contour(
        plane.closest_point(contour.points),
        contour.origin,
        contour.normal,
        contour.residual_mm,
        contour.outliers,
        contour.gap_mm,
        contour.overlap_points,
        None,
        dict(contour.extra),
        contour.overlap_mm,
    )


def scene_data_with_contour(spec: dict, contour: Contour) -> dict:
    """A scene mapping (as parsed from TOML, or ``Scene.spec.model_dump()``) with its plane
    ``table`` and curve ``circle`` replaced by the contour's plane and points: the tasks'
    fixtures (plane, curve, within) keep their gains and use the drawn region. A contour on
    curved tissue enters as its planar view (:func:`flat_contour`)."""
    contour = flat_contour(contour)
    data = json.loads(json.dumps(spec))  # a deep copy of plain data
    data.setdefault("planes", {})["table"] = {
        "origin": contour.origin.tolist(),
        "normal": contour.normal.tolist(),
    }
    data.setdefault("curves", {})["circle"] = {"points": contour.points.tolist(), "closed": True}
    return {k: v for k, v in data.items() if v is not None}


def scene_with_contour(contour: Contour, scene=None):
    """The scene (default: the packaged seed tasks) with the drawn contour as its plane
    ``table`` and curve ``circle`` (:func:`scene_data_with_contour`), built and checked."""
    from vfkit.scene import build_scene, packaged_scene

    scene = scene or packaged_scene()
    spec = scene.spec.model_dump(mode="json", exclude_none=True)
    out = build_scene(scene_data_with_contour(spec, contour), source="scene with contour")
    if contour.surface is not None:  # curved tissue: the tasks' laws on the surface
        from vfkit.specify.surface import surface_scene_fixtures

        out.fixtures.update(surface_scene_fixtures(out.fixtures, contour))
    return out
