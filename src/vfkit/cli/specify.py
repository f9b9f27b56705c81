"""The commands about the tissue and its scene: ``vfkit specify`` (a trace to a contour),
``vision`` (the camera pipeline), ``dome`` (the tasks on a curved phantom), ``scene`` (a
scene file's validation) and ``check-fixture`` (one of its fixtures sampled), each with its
parser and its handler."""

from __future__ import annotations

import argparse
import json
import sys
import time

from ._common import (
    _bounded_int,
    _count,
    _file_in_folder,
    _plugin_arg,
    _progress_bar,
    _results_folder,
    _seconds,
    _seed,
    _write_atomic,
)

TYPE_CHECKING = False  # typing is not imported at run time: vfkit --help stays fast
if TYPE_CHECKING:
    from ._common import AddParser


def _cmd_scene(a: argparse.Namespace) -> int:
    """vfkit scene: load a scene file and name its fixtures."""
    from vfkit.scene import load_scene

    scene = load_scene(a.file)
    for name, fx in scene.fixtures.items():
        print(f"{name}: {type(fx).__name__}")
    print(f"ok: {scene}")
    return 0


def _cmd_check_fixture(a: argparse.Namespace) -> int:
    """vfkit check-fixture: sample one fixture of a scene and print what its law does."""
    import json

    from vfkit.fixtures import check_fixture
    from vfkit.scene import load_scene

    scene = load_scene(a.scene)
    if a.name not in scene.fixtures:
        have = ", ".join(scene.fixtures) or "none"
        raise ValueError(f"the scene has no fixture {a.name!r} (it has: {have})")
    report = check_fixture(scene.fixtures[a.name], n=a.n, seed=a.seed)
    print(json.dumps(report.to_dict(), indent=1) if a.json else report)
    return 0 if report.ok else 1


def _print_vision(res: dict, a: argparse.Namespace) -> None:
    """vfkit vision's numbers, a few lines for a person."""
    c, g = res["calibration"], res["registration"]
    print(
        f"camera {a.width} x {a.height} px, {c['mm_per_px']:.2f} mm/px at the tissue; "
        f"calibration RMS {c['rms_px']:.3f} px over {c['views']} views, focal error "
        f"{c['focal_error_percent']:+.2f} %, centre {c['centre_error_mm']:.2f} mm off"
    )
    print(
        f"registration: {g['points']} of {g['dots']} dots triangulated, surface error in "
        f"the contour <= {g['surface_error_in_contour_max_mm']:.2f} mm"
    )
    for name, t in res["trace"].items():
        print(
            f"contour from vision ({name.replace('_', ' ')}): mean {t['contour_mean_mm']:.2f} "
            f"mm, Hausdorff {t['contour_hausdorff_mm']:.2f} mm; {t['by_colour']} frames by "
            f"colour, {t['by_flow']} by optical flow; {t['achieved_hz_wall']:.0f} frames/s"
        )
    if "moving" in res:
        print("breathing tissue (curve task)    surface mm   contour mm   update jump mm/s")
        for u, r in res["moving"]["runs"].items():
            print(
                f"  update {u:<8} {'':15} {r['surface_mm']:8.2f} {r['contour_mm']:12.2f} "
                f"{r['update_jump_median_mm_s']:10.3f} (max {r['update_jump_mm_s']:.2f})"
            )
        t = res["moving"].get("tissue_constraint")
        if t:
            print(
                f"  the tissue forbidden ({t['tissue_margin_mm']:g} mm, update smooth): the true "
                f"tip's clearance mean {t['clearance_mean_mm']:.2f} mm, least "
                f"{t['clearance_min_mm']:+.2f} mm; inside the margin "
                f"{100 * t['inside_margin_fraction']:.0f} % of the time (rising tissue is not "
                "pushed away)"
            )


def _cmd_vision(a: argparse.Namespace) -> int:
    """vfkit vision: calibrate, register, trace and follow moving tissue in simulation."""
    from vfkit.experiments.camera import run_vision
    from vfkit.vision.scene import VisionConfig

    out = _results_folder(a.out)
    cfg = VisionConfig(width=a.width, height=a.height, rate_hz=a.rate)  # ValueError: says why
    t0 = time.monotonic()

    def say(step: str) -> None:
        if not a.json:
            print(f"[{time.monotonic() - t0:6.1f} s] {step}", file=sys.stderr, flush=True)

    res = run_vision(out, cfg, moving=not a.still, seconds=a.seconds, seed=a.seed, progress=say)
    if a.json:
        print(json.dumps(res))
        return 0
    _print_vision(res, a)
    print(f"figures and numbers: {out}")
    return 0


def _cmd_dome(a: argparse.Namespace) -> int:
    """vfkit dome: the three tasks on a curved phantom, fixtures off and on."""
    from vfkit.experiments.dome import run_dome

    out = _results_folder(a.out)

    def progress(done: int, total: int) -> None:
        if not a.json:
            _progress_bar(done, total)

    res = run_dome(out, a.users, a.seconds, a.seed, a.workers, progress)
    if a.json:
        print(json.dumps(res))
        return 0
    print(file=sys.stderr)
    print("task      deviation (mm, mean over users)   without    with")
    for r in res["tasks"]:
        print(f"{r['task']:<9} {'':<33} {r['none_mm']:7.2f} {r['vf_mm']:7.2f}")
    print(f"figure: {out / 'dome.png'}   results: {out / 'dome.json'}")
    return 0


def _cmd_specify(a: argparse.Namespace) -> int:
    """vfkit specify: a traced stream of points to a closed contour file."""
    from vfkit.specify import TraceParams, read_trace_csv, trace_to_contour

    out = _file_in_folder(a.out)
    pts, t = read_trace_csv(a.trace)
    params = TraceParams(spacing_mm=a.spacing)
    if a.surface_points is not None:  # curved tissue: the contour on the fitted surface
        from vfkit.specify.surface import QuadricSurface, trace_to_surface_contour

        sp, _ = read_trace_csv(a.surface_points)
        c, _ = trace_to_surface_contour(pts, QuadricSurface.fit(sp), t, params)
    else:
        c = trace_to_contour(pts, t, params)
    data = c.to_json()
    _write_atomic(out, json.dumps(data))
    summary = {
        "points": len(c.points),
        "length_mm": data["length_mm"],
        "residual_mm": c.residual_mm,
        "outliers": c.outliers,
        "gap_mm": c.gap_mm,
        "overlap_points": c.overlap_points,
        "overlap_mm": c.overlap_mm,
        "out": str(out),
    }
    if a.json:
        print(json.dumps(summary))
    else:
        what = "surface" if c.surface is not None else "plane"
        print(
            f"contour: {len(c.points)} points, {data['length_mm']:.1f} mm long, {what} residual "
            f"{c.residual_mm:.3f} mm, {c.outliers} outliers dropped"
            + (f", a {c.gap_mm:.1f} mm gap closed" if c.gap_mm else "")
            + f", {c.overlap_mm:.1f} mm drawn past the start discarded ({c.overlap_points} points)"
            + f" -> {out}"
        )
    return 0


def _add_specify(sub: argparse._SubParsersAction) -> None:
    """vfkit specify's parser."""
    sp = sub.add_parser("specify", help="a traced stream of points -> a closed contour")
    sp.add_argument(
        "--trace",
        required=True,
        metavar="FILE.csv",
        help="columns x,y,z in metres (robot base frame), t optional",
    )
    sp.add_argument("--out", required=True, metavar="contour.json", help="the contour file")
    sp.add_argument(
        "--spacing", type=float, default=1.0, help="the contour's point spacing, mm (1)"
    )
    sp.add_argument(
        "--surface-points",
        metavar="FILE.csv",
        help="registered points on curved tissue (x,y,z in m): the contour lies on the "
        "quadric fitted to them and contour.json gets its 'surface'",
    )
    sp.add_argument("--json", action="store_true", help="print a JSON summary")
    sp.set_defaults(func=_cmd_specify)


def _add_dome(sub: argparse._SubParsersAction) -> None:
    """vfkit dome's parser."""
    dm = sub.add_parser(
        "dome", help="the three tasks on a curved phantom, fixtures off and on: table + figure"
    )
    dm.add_argument("--out", default="out/dome", metavar="DIR", help="results folder (out/dome)")
    dm.add_argument("--users", type=_count, default=3, help="simulated operators (3)")
    dm.add_argument(
        "--seconds", type=_seconds(600.0), default=20.0, help="simulated seconds per trial (20)"
    )
    dm.add_argument("--seed", type=_seed, default=0, help="the operators' seed (0)")
    dm.add_argument("--workers", type=_count, default=None, help="local processes (CPUs)")
    dm.add_argument("--json", action="store_true", help="print the summary as JSON")
    dm.set_defaults(func=_cmd_dome)


def _add_vision(sub: argparse._SubParsersAction) -> None:
    """vfkit vision's parser."""
    vi = sub.add_parser(
        "vision",
        help="the camera pipeline in simulation: calibrate, register, trace, moving tissue",
    )
    vi.add_argument("--out", default="out/vision", metavar="DIR", help="results (out/vision)")
    vi.add_argument("--rate", type=float, default=15.0, help="camera frames per simulated s (15)")
    vi.add_argument("--width", type=int, default=640, help="image width, px (640)")
    vi.add_argument("--height", type=int, default=480, help="image height, px (480)")
    vi.add_argument(
        "--seconds", type=_seconds(600.0), default=20.0, help="moving-tissue task length, s (20)"
    )
    vi.add_argument("--still", action="store_true", help="skip the moving-tissue runs")
    vi.add_argument("--seed", type=_seed, default=0, help="seed (0)")
    vi.add_argument("--json", action="store_true", help="print vision.json's numbers as JSON")
    vi.set_defaults(func=_cmd_vision)


def _add_scene(sub: argparse._SubParsersAction) -> None:
    """vfkit scene's parser."""
    s = sub.add_parser("scene", help="validate a scene TOML file")
    s.add_argument("file", help="the scene TOML file")
    _plugin_arg(s)
    s.set_defaults(func=_cmd_scene)


def _add_check_fixture(sub: argparse._SubParsersAction) -> None:
    """vfkit check-fixture's parser."""
    c = sub.add_parser(
        "check-fixture",
        help="sample a scene's fixture: invalid terms, terms_many vs terms, timing",
    )
    c.add_argument("name", help="the fixture's name in the scene")
    c.add_argument("--scene", required=True, metavar="FILE", help="the scene TOML file")
    c.add_argument("--n", type=_bounded_int(1, 1_000_000), default=1000, help="samples (1000)")
    c.add_argument("--seed", type=_seed, default=0, help="sampling seed (0)")
    c.add_argument("--json", action="store_true", help="print the report as JSON")
    _plugin_arg(c)
    c.set_defaults(func=_cmd_check_fixture)


#: This group's commands: name -> the function that adds its parser to ``sub``.
PARSERS: dict[str, AddParser] = {
    "specify": _add_specify,
    "dome": _add_dome,
    "vision": _add_vision,
    "scene": _add_scene,
    "check-fixture": _add_check_fixture,
}
