"""The vision pipeline in simulation: camera calibration against MuJoCo's own camera,
structured-light registration, the pointer's trace and its contour's end-to-end error, and
breathing tissue re-registered at the camera's rate."""

import json
import subprocess
import sys

import numpy as np
import pytest

from vfkit.experiments.camera import _truth, mm_per_px
from vfkit.vision import (
    CameraModel,
    PointerTracker,
    VisionConfig,
    VisionError,
    VisionScene,
    calibrate,
    contour_error,
    mujoco_camera,
    register,
    segment,
    trace_pointer,
)
from vfkit.vision.pipeline import grid_frame, render_frame
from vfkit.vision.scene import DIM_GREEN, GREEN


@pytest.fixture(scope="module")
def still():
    scene = VisionScene()
    cal = calibrate(scene)
    yield scene, cal
    scene.close()


def test_the_calibrated_camera_is_mujocos_camera(still):
    scene, cal = still
    true = mujoco_camera(scene.model, scene.data, "cam", 640, 480)
    cam = cal.camera
    assert cal.views == 20 and cal.rms_px < 0.3
    assert cam.K[0, 0] == pytest.approx(true.K[0, 0], rel=5e-3)  # focal length
    assert cam.K[1, 1] == pytest.approx(true.K[1, 1], rel=5e-3)
    assert np.linalg.norm(cam.K[:2, 2] - true.K[:2, 2]) < 5.0  # principal point, px
    assert np.linalg.norm(cam.center - true.center) < 3e-3  # extrinsics to the robot, m
    angle = np.degrees(np.arccos(np.clip((np.trace(cam.R @ true.R.T) - 1) / 2, -1, 1)))
    assert angle < 0.5
    assert 0.3 < mm_per_px(scene, cam) < 0.7  # the resolution the error targets are at


def test_a_camera_round_trips_and_its_rays_pass_through_what_it_projects(still):
    _, cal = still
    cam = CameraModel.from_json(json.loads(json.dumps(cal.camera.to_json())))
    P = np.array([[0.52, -0.15, 0.40], [0.55, -0.12, 0.39], [0.49, -0.18, 0.42]])
    o, d = cam.rays(cam.project(P))
    for p, u in zip(P, d, strict=True):
        r = p - o
        assert np.linalg.norm(r - (r @ u) * u) < 1e-6  # p lies on its pixel's ray
    with pytest.raises(ValueError, match="rotation"):
        CameraModel.from_json({**cal.camera.to_json(), "R": np.eye(3) * 2})
    with pytest.raises(ValueError, match="K, dist"):
        CameraModel.from_json({"K": [[1]]})


def test_every_laser_dot_is_segmented_where_it_is(still):
    scene, _ = still
    true = mujoco_camera(scene.model, scene.data, "cam", 640, 480)
    o, D = scene.projector_rays()
    P, _ = scene.cast(o, D)
    hits = P[np.isfinite(P[:, 0])]
    dots = segment(grid_frame(scene), "red")
    assert len(dots) == len(hits) == 81
    px = true.project(hits)
    nearest = np.linalg.norm(px[:, None] - dots[None], axis=2).min(axis=1)
    assert nearest.mean() < 0.25 and nearest.max() < 0.75  # px (measured 0.15 / 0.55)
    assert len(segment(scene.render(), "red")) == 0  # no laser, no dots
    with pytest.raises(VisionError, match="at least 6"):
        register(scene, true, img=scene.render())
    with pytest.raises(ValueError, match="'red' or 'green'"):
        segment(scene.render(), "blue")


def test_structured_light_registers_the_dome(still):
    scene, cal = still
    reg = register(scene, cal.camera)
    o, D = scene.projector_rays()
    P, _ = scene.cast(o, D)
    err = np.linalg.norm(reg.points[:, None] - P[None], axis=2).min(axis=1)
    assert reg.matched >= 78 and err.max() < 1e-3  # each point within 1 mm of its true hit
    th = np.linspace(0, 2 * np.pi, 200)
    inside = np.concatenate(
        [s * np.column_stack([0.03 * np.cos(th), 0.02 * np.sin(th)]) for s in (0, 0.5, 1)]
    )
    h = reg.surface.height_residuals(scene.tissue_point(inside, 0.0))
    assert np.abs(h).max() < 0.5e-3  # the fitted surface, over the drawn region


@pytest.mark.parametrize("hard", [False, True], ids=["clean", "dropout-and-glints"])
def test_the_contour_seen_by_the_camera_is_the_path_drawn(still, hard):
    from vfkit.specify.surface import trace_to_surface_contour

    scene, cal = still
    reg = register(scene, cal.camera)
    kw = {"dropout": 0.15, "glints": 0.15, "seed": 3} if hard else {}
    tr = trace_pointer(scene, cal.camera, reg.surface, seconds=9.0, **kw)
    assert tr.frames == 136 and len(tr.points) >= 130
    contour, _ = trace_to_surface_contour(tr.points, reg.surface, tr.t)
    mean, haus = contour_error(contour.points, _truth(scene))
    # the target: 1 mm at 640 x 480 (about 0.5 mm per pixel); measured 0.32 / 0.58 mm
    assert mean < 0.6 and haus < 1.0
    if hard:
        assert tr.by_flow > 5  # the dim frames were bridged by the optical flow
        per = np.linalg.norm(tr.points - tr.truth, axis=1)
        assert per.max() < 1.5e-3  # no glint was taken for the dot


def test_the_tracker_bridges_a_missing_dot_and_ignores_a_glint(still):
    scene, _ = still
    src = scene.top0 + [-0.05, 0.08, 0.25]
    true = mujoco_camera(scene.model, scene.data, "cam", 640, 480)
    trk = PointerTracker()
    xs = [scene.tissue_point(np.array([0.001 * k, 0.0]), 0.0)[0] for k in range(6)]
    for k, aim in enumerate(xs):
        dim = k == 3
        glint = []
        if k == 4:  # a reflection 15 mm off, and the dot itself dim
            G, N = scene.cast(src, (scene.tissue_point(np.array([0.004, 0.015]))[0] - src)[None])
            glint = [(G[0], N[0], GREEN)]
        rgba = DIM_GREEN if dim or k == 4 else GREEN
        img, hit = render_frame(scene, False, (src, aim), rgba, glint)
        px = trk.update(img)
        assert px is not None
        assert np.linalg.norm(px - true.project(hit[None])[0]) < 1.5  # px
    assert trk.by_flow == 2 and trk.by_colour == 4


@pytest.fixture(scope="module")
def breathing_drawn():
    """The contour drawn on the breathing phantom (draw_contour), shared by the tests."""
    from vfkit.experiments.breathing import breathing_config, draw_contour

    scene = VisionScene(breathing_config())
    yield (scene, *draw_contour(scene))
    scene.close()


def test_on_breathing_tissue_the_fixture_follows_without_jumps(monkeypatch, breathing_drawn):
    from vfkit.experiments import breathing as moving
    from vfkit.experiments.breathing import run_moving

    drawn = breathing_drawn
    mean, haus = drawn[-1]
    assert mean < 0.6 and haus < 1.0  # drawn while the tissue breathed 3 mm
    # one breathing cycle (4 s at 0.25 Hz) each
    res = {u: run_moving(u, 4.0, drawn=drawn) for u in ("none", "step", "smooth")}
    assert all(r["fault"] is None for r in res.values())
    none, smooth, step = res["none"], res["smooth"], res["step"]
    assert none["surface_mm"] > 1.2  # the fixture left behind as the tissue moves
    assert smooth["surface_mm"] < 0.4 and smooth["surface_mm"] < none["surface_mm"] / 4
    assert smooth["contour_mm"] < none["contour_mm"]
    assert smooth["camera_frames"] == 60 and smooth["registrations_failed"] == 0
    # a stepped update changes the fixture's output by mm/s at once; a smooth one by
    # hundredths of that per tick
    assert step["update_jump_median_mm_s"] > 1.0
    assert smooth["update_jump_median_mm_s"] < step["update_jump_median_mm_s"] / 10
    assert smooth["update_jump_p99_mm_s"] < 0.5
    # a registration that fails (every third frame here) holds the surface still: no rate
    # is fed forward past the frame it was measured for
    calls = [0]
    real = moving.register

    def flaky(*a, **k):
        calls[0] += 1
        if calls[0] % 3 == 0:
            raise VisionError("no dots (a test)")
        return real(*a, **k)

    monkeypatch.setattr(moving, "register", flaky)
    r = run_moving("smooth", 4.0, drawn=drawn)
    assert r["fault"] is None and r["registrations_failed"] == 20
    assert r["surface_mm"] < 0.5 and r["update_jump_p99_mm_s"] < 1.0


def test_breathing_tissue_as_a_forbidden_region_follows_the_registrations(
    breathing_drawn, tmp_path
):
    """The registered tissue as the constraint "never closer than 2 mm" on breathing tissue,
    the surface curve fixture pulling the tool onto it: re-registered at the camera's rate,
    the true tip stays above the true tissue over a breath; held on the first registration,
    the rising tissue comes up through the margin into the tool (never pushed away)."""
    from vfkit.experiments.breathing import run_moving
    from vfkit.experiments.camera import _moving_figure

    live = run_moving("smooth", 4.0, drawn=breathing_drawn, tissue_margin=2e-3)
    first = run_moving("none", 4.0, drawn=breathing_drawn, tissue_margin=2e-3)
    for r in (live, first):
        assert r["fault"] is None and r["qp_failed"] == 0 and r["tissue_bound_fraction"] > 0.3
    assert live["clearance_min_mm"] > -0.5 and live["clearance_mean_mm"] > 1.2
    assert first["clearance_min_mm"] < live["clearance_min_mm"] - 0.5
    assert len(live["series_clearance_mm"]) == 200  # 4 s at 50 Hz
    _moving_figure({"smooth": live}, tmp_path / "moving.png", live)
    assert (tmp_path / "moving.png").stat().st_size > 20_000


def test_vfkit_vision_writes_its_numbers_figures_and_a_usable_contour(tmp_path):
    from vfkit.specify import load_contour, scene_with_contour
    from vfkit.specify.surface import SurfaceWithinFixture

    out = tmp_path / "v"
    r = subprocess.run(
        [sys.executable, "-m", "vfkit", "vision", "--still", "--out", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["resolution_px"] == [640, 480]
    assert res["trace"]["clean"]["contour_hausdorff_mm"] < 1.0
    assert json.loads((out / "vision.json").read_text())["trace"] == res["trace"]
    for f in ("camera.png", "contour.png"):
        assert (out / f).stat().st_size > 20_000
    scene = scene_with_contour(load_contour(out / "contour.json"))
    assert isinstance(scene.fixtures["within"], SurfaceWithinFixture)
    r = subprocess.run(
        [sys.executable, "-m", "vfkit", "vision", "--rate", "0", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "rate_hz" in r.stderr


def test_a_bad_vision_config_is_refused_by_name():
    with pytest.raises(ValueError, match="width"):
        VisionConfig(width=10)
    with pytest.raises(ValueError, match="breathing_hz"):
        VisionConfig(breathing_hz=-1)


def test_a_camera_without_an_offscreen_back_end_is_refused_with_the_fix():
    code = (
        "import os; os.environ.pop('MUJOCO_GL', None); os.environ.pop('DISPLAY', None)\n"
        "import mujoco\n"  # before vfkit: MuJoCo picks GLFW, which cannot render here
        "from vfkit.vision import VisionScene\n"
        "try:\n    VisionScene()\nexcept RuntimeError as e:\n    print(e)\n"
    )
    env = {k: v for k, v in __import__("os").environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert "MUJOCO_GL=egl" in r.stdout, r.stdout + r.stderr
