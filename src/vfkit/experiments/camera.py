"""``vfkit vision``: the whole pipeline, measured, with its figures.

:func:`run_vision` calibrates the camera, registers the dome by structured light, draws the
ellipse with the pointer on still tissue (cleanly, then with dim frames and glints), and
on breathing tissue runs the curve task with the fixture's surface never updated, updated by
steps and updated smoothly. It writes ``vision.json`` (every number), ``contour.json`` (the
contour seen on still tissue, usable as ``--contour``), and the figures ``camera.png``,
``contour.png`` and ``moving.png``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from vfkit.experiments._plots import figure, finish_series, write_atomic
from vfkit.vision.camera import mujoco_camera
from vfkit.vision.pipeline import (
    calibrate,
    contour_error,
    pointer_path,
    register,
    render_frame,
    segment,
    trace_pointer,
)
from vfkit.vision.scene import VisionConfig, VisionScene

SEMI_AXES = (0.030, 0.020)


def _truth(scene: VisionScene) -> np.ndarray:
    th = np.linspace(0.0, 2 * math.pi, 2000, endpoint=False)
    xy = np.column_stack([SEMI_AXES[0] * np.cos(th), SEMI_AXES[1] * np.sin(th)])
    return scene.tissue_point(xy, 0.0)


def mm_per_px(scene: VisionScene, camera) -> float:
    """The size of one pixel on the tissue's top (mm), from the calibrated camera."""
    depth = float(camera.depth(scene.top0[None])[0])
    return 1e3 * depth / float(camera.K[0, 0])


def run_vision(
    out: str | Path,
    config: VisionConfig | None = None,
    moving: bool = True,
    seconds: float = 20.0,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Run the pipeline (see the module docstring); returns what ``vision.json`` holds."""
    say = progress or (lambda s: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = config or VisionConfig()
    static_cfg = cfg.model_copy(update={"breathing_mm": 0.0})
    scene = VisionScene(static_cfg)
    try:
        return _run(out, cfg, scene, moving, seconds, seed, say)
    finally:
        scene.close()


def _run(out: Path, cfg: VisionConfig, scene: VisionScene, moving, seconds, seed, say) -> dict:
    from vfkit.specify.surface import trace_to_surface_contour

    res: dict = {"config": cfg.model_dump(), "resolution_px": [cfg.width, cfg.height]}
    say("calibrating the camera")
    cal = calibrate(scene, seed=seed)
    truth_cam = mujoco_camera(scene.model, scene.data, "cam", cfg.width, cfg.height)
    cam = cal.camera
    res["calibration"] = {
        "views": cal.views,
        "rms_px": cal.rms_px,
        "extrinsic_rms_px": cal.extrinsic_rms_px,
        "focal_error_percent": float(100 * (cam.K[0, 0] / truth_cam.K[0, 0] - 1)),
        "principal_point_error_px": float(np.linalg.norm(cam.K[:2, 2] - truth_cam.K[:2, 2])),
        "centre_error_mm": float(1e3 * np.linalg.norm(cam.center - truth_cam.center)),
        "rotation_error_deg": float(
            math.degrees(math.acos(np.clip((np.trace(cam.R @ truth_cam.R.T) - 1) / 2, -1, 1)))
        ),
        "mm_per_px": mm_per_px(scene, cam),
        "seconds": cal.seconds,
        "camera": cam.to_json(),
    }
    say("registering the tissue")
    reg = register(scene, cam)
    center, r = scene.tissue_state(0.0)
    off = np.linalg.norm(reg.points - center, axis=1) - r
    inside = _truth(scene)[:, :2] - scene.top0[:2]  # the contour, relative to the top
    res["registration"] = {
        "dots": reg.dots,
        "matched": reg.matched,
        "points": len(reg.points),
        "ray_gap_mm": reg.gap_mm,
        "fit_residual_mm": reg.surface.residual_mm,
        "points_off_tissue_mean_mm": float(1e3 * np.mean(np.abs(off))),
        "surface_error_in_contour_max_mm": float(
            1e3 * np.abs(reg.surface.height_residuals(_disc(scene, inside))).max()
        ),
        "seconds": reg.seconds,
    }
    img, _ = render_frame(scene, True, (scene.top0 + [-0.05, 0.08, 0.25], scene.top0))
    _camera_figure(img, out / "camera.png")
    traces = {}
    for name, kw in (("clean", {}), ("dropout_and_glints", {"dropout": 0.15, "glints": 0.15})):
        say(f"tracing the pointer ({name.replace('_', ' ')})")
        tr = trace_pointer(scene, cam, reg.surface, seconds=9.0, seed=seed, **kw)
        contour, _ = trace_to_surface_contour(tr.points, reg.surface, tr.t)
        mean, haus = contour_error(contour.points, _truth(scene))
        per = 1e3 * np.linalg.norm(tr.points - tr.truth, axis=1)
        traces[name] = {
            "frames": tr.frames,
            "points": len(tr.points),
            "by_colour": tr.by_colour,
            "by_flow": tr.by_flow,
            "lost": tr.lost,
            "point_error_mean_mm": float(per.mean()),
            "point_error_max_mm": float(per.max()),
            "contour_mean_mm": mean,
            "contour_hausdorff_mm": haus,
            "outliers_dropped": contour.outliers,
            "achieved_hz_wall": tr.achieved_hz,
            "rate_hz_sim": cfg.rate_hz,
        }
        if name == "clean":
            write_atomic(out / "contour.json", json.dumps(contour.to_json()))
            _contour_figure(scene, contour.points, tr.points, out / "contour.png", mean, haus)
    res["trace"] = traces
    if moving:
        from vfkit.experiments.breathing import UPDATES, breathing_config, draw_contour, run_moving
        from vfkit.station.tissue import StationTissue

        say("drawing on breathing tissue")
        mscene = VisionScene(breathing_config(**_sizes(cfg)))
        try:
            drawn = (mscene, *draw_contour(mscene, seed=seed))
            runs = {}
            for u in UPDATES:
                say(f"the curve task on breathing tissue, update {u}")
                runs[u] = run_moving(u, seconds, seed, drawn=drawn)
            margin = StationTissue.TISSUE_MARGIN  # the station's
            say(f"the same, the tissue a forbidden region ({1e3 * margin:g} mm)")
            tissue = run_moving("smooth", seconds, seed, drawn=drawn, tissue_margin=margin)
        finally:
            mscene.close()

        def numbers(r: dict) -> dict:
            return {k: v for k, v in r.items() if not k.startswith("series")}

        res["moving"] = {
            "drawing_error_mm": list(drawn[-1]),
            "runs": {u: numbers(r) for u, r in runs.items()},
            "tissue_constraint": numbers(tissue),
        }
        _moving_figure(runs, out / "moving.png", tissue)
    write_atomic(out / "vision.json", json.dumps(res, indent=1))
    return res


def _sizes(cfg: VisionConfig) -> dict:
    return {k: getattr(cfg, k) for k in ("width", "height", "fovy", "rate_hz")}


def _disc(scene: VisionScene, xy: np.ndarray) -> np.ndarray:
    """Points of the tissue inside and on the contour (for the surface's error there)."""
    pts = [xy * s for s in (0.0, 0.25, 0.5, 0.75, 1.0)]
    return scene.tissue_point(np.concatenate(pts), 0.0)


def _camera_figure(img: np.ndarray, path: Path) -> None:
    fig = figure(6.4, 5.0)
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(img)
    red = segment(img, "red")
    green = segment(img, "green")
    ax.plot(red[:, 0], red[:, 1], "+", color="cyan", ms=6, label=f"grid dots ({len(red)})")
    ax.plot(green[:, 0], green[:, 1], "x", color="yellow", ms=9, mew=2, label="pointer")
    ax.set_title("the simulated camera: structured light and the pointer, as segmented")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_axis_off()
    fig.tight_layout()
    fig.savefig(path)


def _contour_figure(scene, contour, trace, path: Path, mean: float, haus: float) -> None:
    fig = figure(6.0, 4.6)
    ax = fig.add_subplot(1, 1, 1)
    top = scene.top0

    def mm(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x and y (mm) of points (n, 3) m from the tissue's top."""
        return 1e3 * (X[:, 0] - top[0]), 1e3 * (X[:, 1] - top[1])

    ax.plot(*mm(_truth(scene)), "k-", lw=2, label="drawn path")
    ax.plot(*mm(trace), ".", color="tab:green", ms=3, label="trace seen by the camera")
    c = np.vstack([contour, contour[:1]])
    ax.plot(*mm(c), "-", color="tab:orange", lw=1, label="contour")
    ax.set_aspect("equal")
    ax.set_xlabel("x from the top (mm)")
    ax.set_ylabel("y from the top (mm)")
    ax.set_title(f"contour from vision: mean {mean:.2f} mm, Hausdorff {haus:.2f} mm", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)


def _moving_figure(runs: dict, path: Path, tissue: dict | None = None) -> None:
    """The breathing runs' distances from the tissue and the contour, and with ``tissue``
    (the run with the tissue as a forbidden region) the true tip's signed clearance."""
    panels = 2 if tissue is None else 3
    fig = figure(5.5 * panels, 3.8)
    colours = {"none": "tab:red", "step": "tab:gray", "smooth": "tab:blue"}
    for i, (key, title) in enumerate(
        (
            ("series_surface_mm", "distance from the breathing tissue"),
            ("series_contour_mm", "distance from the moving contour, along the tissue"),
        )
    ):
        ax = fig.add_subplot(1, panels, i + 1)
        for u, r in runs.items():
            y = np.abs(np.asarray(r[key]))
            ax.plot(
                np.arange(len(y)) / 50.0,
                y,
                color=colours[u],
                lw=0.9,
                label=f"update {u}: mean {np.mean(y):.2f} mm",
            )
        finish_series(ax, title, "mm")
    if tissue is not None:
        ax = fig.add_subplot(1, panels, 3)
        y = np.asarray(tissue["series_clearance_mm"])
        ax.plot(np.arange(len(y)) / 50.0, y, color="tab:purple", lw=0.9, label="true tip")
        m = tissue["tissue_margin_mm"]
        ax.axhline(m, color="k", ls="--", lw=0.8, label=f"margin {m:g} mm")
        ax.axhline(0.0, color="tab:red", lw=0.8, label="the tissue")
        finish_series(ax, "the tissue forbidden (update smooth): clearance", "mm")
    fig.tight_layout()
    fig.savefig(path)


def bench_frame(frames: int = 30) -> dict:
    """Seconds per camera frame (render the grid and the pointer, segment both, register)
    and the rate it allows, on still tissue with the packaged camera."""
    scene = VisionScene()
    try:
        cal = calibrate(scene, views=8)
        o = scene.top0 + [-0.05, 0.08, 0.25]
        path = pointer_path(scene)
        t0 = time.perf_counter()
        for k in range(frames):
            img, _ = render_frame(scene, True, (o, scene.tissue_point(path(k / 15.0))[0]))
            segment(img, "green")
            register(scene, cal.camera, img=img)
        dt = (time.perf_counter() - t0) / frames
    finally:
        scene.close()
    return {"vision_frame_s": dt, "vision_rate_hz": 1.0 / dt}
