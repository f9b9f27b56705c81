"""The curve and within-curve laws on curved tissue, contours drawn on a dome, and the
dome experiment in the closed loop."""

import json
import subprocess
import sys

import numpy as np
import pytest

from vfkit.experiments.dome import Dome, dome_setup, plan, run_dome_trial
from vfkit.specify.surface import (
    QuadricSurface,
    SurfaceContour,
    SurfaceCurveFixture,
    SurfaceFixture,
    SurfaceWithinFixture,
    dome_points,
    surface_scene_fixtures,
    trace_to_surface_contour,
)

TOP = np.array([0.52, -0.15, 0.40])
R = 0.10


@pytest.fixture(scope="module")
def surf():
    return QuadricSurface.fit(dome_points(TOP, R, 0.45, noise=0.05e-3))


@pytest.fixture(scope="module")
def contour(surf):
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    uv = surf.uv(TOP) + np.column_stack([0.03 * np.cos(th), 0.02 * np.sin(th)])
    return SurfaceContour(surf, uv)


def test_a_surface_file_with_its_normal_down_or_a_bad_residual_is_refused(surf):
    d = surf.to_json()
    flipped = np.array(d["frame"]) * [1, -1, -1]  # right-handed, normal down
    with pytest.raises(ValueError, match="pointing up"):
        QuadricSurface.from_json({**d, "frame": flipped.tolist()})
    mirrored = np.array(d["frame"]) * [1, 1, -1]
    with pytest.raises(ValueError, match="right-handed"):
        QuadricSurface.from_json({**d, "frame": mirrored.tolist()})
    with pytest.raises(ValueError, match="residual_mm"):
        QuadricSurface.from_json({**d, "residual_mm": float("nan")})
    with pytest.raises(ValueError, match="within 10 m"):
        QuadricSurface.from_json({**d, "coefficients": [1e9, 0, 0, 0, 0, 0]})
    assert np.allclose(QuadricSurface.from_json(d).c, surf.c)


def test_a_ray_meets_the_quadric_where_it_meets_the_dome(surf):
    c = TOP - [0, 0, R]
    rng = np.random.default_rng(1)
    for _ in range(20):
        o = TOP + [rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.3]
        target = TOP + [rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), 0.0]
        d = target - o
        hit = surf.intersect_ray(o, d)
        # the sphere's own first hit
        oc = o - c
        b = oc @ d / (d @ d)
        s = -b - np.sqrt(b * b - (oc @ oc - R * R) / (d @ d))
        assert np.linalg.norm(hit - (o + s * d)) < 2e-4
        assert abs(surf.closest_point(hit)[2]) < 1e-9  # on the fitted surface
    assert surf.intersect_ray(TOP + [0, 0, 0.3], [0, 0, 1.0]) is None  # pointing away


def test_a_refit_in_the_same_frame_keeps_the_contour_on_the_tissue(surf, contour):
    moved = dome_points(TOP + [0, 0, 0.003], R, 0.45, seed=3)
    s2 = QuadricSurface.fit(moved, frame=(surf.origin, surf.E))
    assert np.allclose(s2.E, surf.E) and np.allclose(s2.origin, surf.origin)
    lift = contour.points(s2) - contour.points()
    assert np.allclose(lift[:, 2], 0.003, atol=2e-4)  # the contour rose with the tissue
    with pytest.raises(ValueError, match="orthonormal"):
        QuadricSurface.fit(moved, frame=(surf.origin, 2 * surf.E))


def test_the_curve_law_on_the_dome_follows_the_drawn_contour(surf, contour):
    fx = SurfaceCurveFixture(contour, k_tau=0.1)
    pts = contour.points()
    i = 37
    q, n, _ = surf.closest_point(pts[i])
    t = pts[i + 1] - pts[i - 1]
    t -= (t @ n) * n
    t /= np.linalg.norm(t)
    across = np.cross(n, t)
    out = fx.filter(q, np.concatenate([0.02 * t, np.zeros(3)])).twist[:3]
    assert np.linalg.norm(out - 0.02 * t) < 2e-4  # along the contour: passes
    out = fx.filter(q, np.concatenate([0.02 * across, np.zeros(3)])).twist[:3]
    assert out @ across == pytest.approx(0.1 * 0.02, rel=0.05)  # across: K_τ of it
    out = fx.filter(q, np.concatenate([-0.02 * n, np.zeros(3)])).twist[:3]
    assert abs(out @ n) < 2e-4  # into the tissue: nothing (eq. II.32's P_π)
    # 4 mm off the contour on the tissue: pulled back towards it, along the tissue
    off = surf.closest_point(q + 0.004 * across)[0]
    o = fx.filter(off, np.zeros(6))
    assert o.twist[:3] @ -across > 0.009 and abs(o.twist[:3] @ n) < 1e-3
    assert o.curve_distance == pytest.approx(0.004, abs=3e-4)


def test_the_within_law_on_the_dome_frees_the_inside_and_holds_the_rim(surf, contour):
    fx = SurfaceWithinFixture(contour, curve_correction="outside")
    e2 = surf.E[:, 1]  # the contour's minor axis (its v) in the base frame
    push = np.concatenate([0.02 * e2, np.zeros(3)])
    q_in = surf.closest_point(TOP)[0]  # the contour's middle: 20 mm from the rim
    o = fx.filter(q_in, push)
    assert o.curve_distance == pytest.approx(0.020, abs=5e-4)
    k = 0.5 * (1 + np.tanh(100.0 * (o.curve_distance - fx.tanh_a)))  # eq. II.34, x > 0
    assert o.k_soft == pytest.approx(k, abs=1e-6) and k > 0.95
    assert o.twist[:3] @ e2 == pytest.approx(0.02 * k, rel=0.02)
    # at the rim, pushing out: K_τ,computed = ½[1 + tanh(p (0 − a))], a small gain
    pts = contour.points()
    rim = surf.closest_point(pts[100])[0]  # the +v end of the ellipse (u = 0)
    o = fx.filter(rim, push)
    k = 0.5 * (1 + np.tanh(100.0 * (0.0 - fx.tanh_a)))
    assert o.k_soft == pytest.approx(k, abs=0.02) and k < 0.5
    outside = surf.closest_point(pts[100] + 0.004 * e2)[0]
    o = fx.filter(outside, np.zeros(6))
    k = 0.5 * (1 + np.tanh(100.0 * (-o.curve_distance - fx.tanh_a)))  # x < 0 outside
    assert o.k_soft == pytest.approx(k, abs=1e-6) and k < 0.25
    assert o.twist[:3] @ e2 < -0.009  # pulled back in
    # the seed's "always" correction pulls towards the rim even inside
    always = SurfaceWithinFixture(contour)
    assert np.linalg.norm(always.filter(q_in, np.zeros(6)).twist[:3]) > 0.009
    assert np.linalg.norm(fx.filter(q_in, np.zeros(6)).twist[:3]) < 2e-3


def test_a_new_surface_moves_the_fixture_and_its_rate_is_fed_forward(surf, contour):
    fx = SurfaceFixture(surf)
    q = surf.closest_point(TOP)[0]
    assert np.linalg.norm(fx.filter(q, np.zeros(6)).twist[:3]) < 1e-6
    up = surf.with_coefficients(surf.c + [0, 0, 0, 0, 0, 0.002])
    fx.set_surface(up, c_dot=[0, 0, 0, 0, 0, 0.004])  # rising at 4 mm/s
    out = fx.filter(q, np.zeros(6)).twist[:3]
    assert out[2] == pytest.approx(0.004 + 0.01, rel=0.02)  # the tissue's rate + the pull
    with pytest.raises(ValueError, match="frame"):
        other = QuadricSurface.fit(dome_points(TOP + [0.05, 0, 0], R, 0.3))
        fx.set_surface(other)
    with pytest.raises(ValueError, match="finite"):
        fx.set_surface(surf, c_dot=[np.nan] * 6)
    with pytest.raises(ValueError, match="SurfaceContour"):
        SurfaceCurveFixture(np.zeros((5, 3)))


def test_a_self_crossing_contour_on_the_surface_is_refused(surf):
    th = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    eight = np.column_stack([0.02 * np.sin(th), 0.02 * np.sin(th) * np.cos(th)])
    with pytest.raises(ValueError, match="self-intersects"):
        SurfaceContour(surf, eight)


def test_a_trace_on_the_dome_becomes_its_drawn_contour():
    dome = Dome()
    surf = QuadricSurface.fit(dome_points(dome.top, dome.radius, 0.45, 400, 0, 2e-4))
    c, sc = trace_to_surface_contour(dome.trace(seed=2), surf)
    d = dome._curve.closest_points(c.points)[1]  # contour → drawn path
    back = c.curve.closest_points(dome.path)[1]  # drawn path → contour
    mean = 1e3 * np.concatenate([d, back]).mean()
    haus = 1e3 * max(d.max(), back.max())
    assert mean < 0.15 and haus < 0.6  # measured 0.06 / 0.23 mm
    assert c.residual_mm < 0.6  # the inliers' 0.3 mm noise, per axis: 0.3 mm normal RMS
    assert c.surface["type"] == "quadric" and c.outliers > 0
    z = c.points[:, 2]
    assert z.max() - z.min() > 2e-3  # a curved contour (2.6 mm of rise): not in one plane


def test_a_curved_contour_file_becomes_surface_fixtures(tmp_path):
    from vfkit.specify import load_contour, scene_with_contour

    dome, surf, c, _ = dome_setup()
    f = tmp_path / "dome.json"
    f.write_text(json.dumps(c.to_json()))
    loaded = load_contour(f)
    assert loaded.surface is not None
    from vfkit.scene import packaged_scene

    base = packaged_scene()
    base.fixtures["curve"].set_gain("k_tau", 0.25)
    base.fixtures["curve"].set_gain("eps_curve", 2e-3)
    base.fixtures["plane"].set_gain("kp_plane", 0.02)
    base.fixtures["within"].curve_correction = "outside"
    scene = scene_with_contour(loaded, base)
    assert isinstance(scene.fixtures["plane"], SurfaceFixture)
    assert isinstance(scene.fixtures["within"], SurfaceWithinFixture)
    # the scene's gains carried over: spec values the scene file set
    spec = base.spec.fixtures
    assert scene.fixtures["within"].tanh_p == spec["within"].tanh_p
    assert scene.fixtures["plane"].eps == pytest.approx(1e-3)  # the planar eps_plane
    # ... and live edits of the fixtures the contour replaces
    live = surface_scene_fixtures(base.fixtures, loaded)
    assert live["curve"].k_tau == 0.25 and live["curve"].eps_curve == 2e-3
    assert live["plane"].kp == 0.02 and live["within"].curve_correction == "outside"
    assert isinstance(live["curve"], SurfaceCurveFixture)
    bad = c.to_json()
    bad["surface"]["frame"] = [[2, 0, 0], [0, 1, 0], [0, 0, 1]]
    f.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="orthonormal"):
        load_contour(f)
    # the study's metrics are planar: a curved contour is refused by name
    from vfkit.study.protocol import StudyConfig, _scene_source

    f.write_text(json.dumps(c.to_json()))
    with pytest.raises(ValueError, match="vfkit dome"):
        _scene_source(StudyConfig(contour=str(f)))


def test_specify_fits_the_surface_from_registered_points(tmp_path):
    dome = Dome()
    trace = tmp_path / "trace.csv"
    trace.write_text("x,y,z\n" + "\n".join(",".join(map(str, p)) for p in dome.trace(seed=4)))
    reg = tmp_path / "surface.csv"
    pts = dome_points(dome.top, dome.radius, 0.45, 300, 1, 1e-4)
    reg.write_text("x,y,z\n" + "\n".join(",".join(map(str, p)) for p in pts))
    out = tmp_path / "c.json"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "vfkit",
            "specify",
            "--trace",
            str(trace),
            "--out",
            str(out),
            "--surface-points",
            str(reg),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "surface residual" in r.stdout
    data = json.loads(out.read_text())
    assert data["surface"]["type"] == "quadric"
    d = dome._curve.closest_points(np.array(data["points"]))[1]
    assert 1e3 * d.max() < 0.6


@pytest.mark.parametrize("task", ["surface", "curve", "within"])
def test_on_the_dome_each_fixture_cuts_the_true_deviation(task):
    jobs = [j for j in plan(1, 6.0) if j["task"] == task]
    res = {j["condition"]: run_dome_trial(j) for j in jobs}
    assert res["none"]["fault"] is None and res["vf"]["fault"] is None
    none, vf = res["none"]["metric_mm"], res["vf"]["metric_mm"]
    assert vf < 0.35 * none, (none, vf)
    assert vf < 1.0
    assert res["vf"]["surface_mm"] < 0.5  # with any of them the tool stays on the tissue


def test_the_dome_command_writes_its_table_figure_and_resumes(tmp_path):
    out = tmp_path / "dome"
    cmd = [
        sys.executable,
        "-m",
        "vfkit",
        "dome",
        "--out",
        str(out),
        "--users",
        "1",
        "--seconds",
        "2",
        "--workers",
        "1",
        "--json",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert [t["task"] for t in res["tasks"]] == ["surface", "curve", "within"]
    assert all(t["none_trials"] == 1 and t["vf_trials"] == 1 for t in res["tasks"])
    assert (out / "dome.png").stat().st_size > 10_000
    files = sorted((out / "trials").glob("*.json"))
    assert len(files) == 6
    stamp = {f: f.stat().st_mtime_ns for f in files}
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and json.loads(r.stdout)["tasks"] == res["tasks"]
    assert all(f.stat().st_mtime_ns == stamp[f] for f in files)  # resumed: nothing rerun
