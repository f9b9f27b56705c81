"""User-specified fixtures on curved tissue: a traced stream of points made a contour on a
fitted surface (:func:`trace_to_surface_contour`), and the scene's task fixtures rebuilt on
it with the surface laws (:func:`surface_scene_fixtures`).

The surface (:class:`~vfkit.geometry.surface.QuadricSurface`,
:class:`~vfkit.geometry.surface.SurfaceContour`, :func:`~vfkit.geometry.surface.dome_points`)
lives in :mod:`vfkit.geometry.surface` and the laws (:class:`SurfaceFixture`,
:class:`SurfaceCurveFixture`, :class:`SurfaceWithinFixture`) in
:mod:`vfkit.fixtures.surface`; both are importable from here as before.
"""

from __future__ import annotations

import numpy as np

from vfkit.fixtures.surface import SurfaceCurveFixture, SurfaceFixture, SurfaceWithinFixture
from vfkit.geometry.surface import QuadricSurface, SurfaceContour, dome_points

__all__ = [
    "QuadricSurface",
    "SurfaceContour",
    "SurfaceCurveFixture",
    "SurfaceFixture",
    "SurfaceWithinFixture",
    "dome_points",
    "surface_scene_fixtures",
    "trace_to_surface_contour",
]


def trace_to_surface_contour(
    points: object, surface: QuadricSurface, t: object | None = None, params=None
):
    """A traced stream of points (n, 3) m on curved tissue → (Contour, SurfaceContour).

    The trace is flattened into the surface's (u, v) plane, made a contour there by
    :func:`vfkit.specify.trace_to_contour` (outliers, ordering, closure, smoothing, checks)
    and lifted back onto the surface: the Contour's points lie on the surface, its plane is
    the frame's and its ``surface`` the fit's parameters."""
    from vfkit.specify import TraceError, _check_points, trace_to_contour

    P = _check_points(points)
    uv = surface.uv(P)
    flat = surface.origin + uv @ surface.E[:, :2].T
    c = trace_to_contour(flat, t, params)
    sc = SurfaceContour(surface, surface.uv(c.points))
    lifted = sc.points()
    off = (P - surface.point(uv)) @ surface.E[:, 2]
    mad = float(np.median(np.abs(off - np.median(off))))
    keep = np.abs(off - np.median(off)) <= max(2e-3, 6 * 1.4826 * mad)  # as the plane fit's
    c.points = lifted
    c.origin, c.normal = surface.origin.copy(), surface.E[:, 2].copy()
    c.residual_mm = float(1e3 * np.sqrt(np.mean(off[keep] ** 2)))  # inliers' RMS off it
    c.surface = surface.to_json()
    if not np.isfinite(lifted).all():
        raise TraceError("the contour leaves the fitted surface")
    return c, sc


def surface_scene_fixtures(fixtures: dict, contour) -> dict:
    """The scene tasks' fixtures ``plane``, ``curve``, ``within`` (those present) rebuilt on
    a curved contour (a :class:`vfkit.specify.Contour` with ``surface``): the surface laws
    with the planar fixtures' gains (K_a, K_τ, the corrections' speeds and deadbands, the
    normal's soft gain, eq. II.34's p and a, the within law's curve correction) and options
    (activation distance, force stiffness). Appendix B's k_tau schedule and pull-away ratio
    have no surface counterpart and are not carried over; other fixtures stay planar."""
    surf = QuadricSurface.from_json(contour.surface)
    sc = SurfaceContour.from_points(surf, contour.points)
    out = {}
    for name in ("plane", "curve", "within"):
        fx = fixtures.get(name)
        if fx is None:
            continue
        g = fx.gains()
        opts = {
            "ka": g.get("ka", 1.0),
            "force_stiffness": fx.force_stiffness,
            "activation_distance": g.get("activation_distance", np.inf),
        }
        kp_plane, eps_plane = g.get("kp_plane", 0.01), g.get("eps_plane", 1e-3)
        if name == "plane":
            out[name] = SurfaceFixture(surf, g.get("k_tau", 0.1), kp_plane, eps_plane, **opts)
            continue
        curve_opts = {
            "plane_k_tau": g.get("plane_k_tau", 0.0),
            "eps_plane": eps_plane,
            "eps_curve": g.get("eps_curve", 1e-3),
            **opts,
        }
        kp_curve = g.get("kp_curve", 0.01)
        if name == "curve":
            out[name] = SurfaceCurveFixture(
                sc, g.get("k_tau", 0.1), kp_plane, kp_curve, **curve_opts
            )
        else:
            out[name] = SurfaceWithinFixture(
                sc,
                kp_plane,
                kp_curve,
                g.get("tanh_p", 100.0),
                g.get("tanh_a"),
                curve_correction=getattr(fx, "curve_correction", "always"),
                **curve_opts,
            )
    return out
