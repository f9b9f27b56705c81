"""The ``vfkit`` command: thin wrappers over the library."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _cmd_demo(a: argparse.Namespace) -> int:
    from vfkit.demo import main

    main(out_dir=a.out, seconds=a.seconds)
    return 0


def _cmd_bench(a: argparse.Namespace) -> int:
    from vfkit import bench

    progress = None if a.json else (lambda m: print(f"… {m}", file=sys.stderr, flush=True))
    res = bench.run(quick=a.quick, progress=progress)
    if a.json:
        print(json.dumps(res))
    else:
        print(bench.report(res))
    return 0


def _cmd_export(a: argparse.Namespace) -> int:
    from vfkit.robot import puma560
    from vfkit.robot.export import to_mjcf, to_urdf

    text = to_urdf(puma560()) if a.format == "urdf" else to_mjcf(puma560())
    if a.output:
        Path(a.output).write_text(text)
        print(f"wrote {a.output}")
    else:
        sys.stdout.write(text)
    return 0


def _cmd_scene(a: argparse.Namespace) -> int:
    from vfkit.scene import load_scene

    scene = load_scene(a.file)
    for name, fx in scene.fixtures.items():
        print(f"{name}: {type(fx).__name__}")
    print(f"ok: {scene}")
    return 0


def _cmd_run(a: argparse.Namespace) -> int:
    from vfkit.scene import load_scene
    from vfkit.station import run_task

    scene = load_scene(a.scene) if a.scene else None
    if not a.json:
        print(f"… {a.task} task, fixtures {a.vf}, {a.seconds:g} s simulated", file=sys.stderr)
    res = run_task(
        a.task,
        a.vf == "on",
        a.seconds,
        seed=a.seed,
        scene=scene,
        paced=a.paced,
        deadline=a.deadline,
        deadline_misses=a.deadline_misses,
    )
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:22} {v:.4f}" if isinstance(v, float) else f"{k:22} {v}")
    if res["fault"] is not None:
        print(f"vfkit: fault: {res['fault']}", file=sys.stderr)
        return 3
    if res["mujoco_warnings"]:
        print(f"vfkit: simulator warnings: {res['mujoco_warnings']}", file=sys.stderr)
        return 3
    return 0


def _cmd_safety(a: argparse.Namespace) -> int:
    from vfkit.station import safety

    names = a.only or list(safety.SCENARIOS)
    unknown = [n for n in names if n not in safety.SCENARIOS]
    if unknown:
        have = ", ".join(safety.SCENARIOS)
        raise ValueError(f"unknown scenario {unknown[0]!r} (have: {have})")
    res = {}
    for n in names:
        if not a.json:
            print(f"… {n}", file=sys.stderr, flush=True)
        res[n] = safety.SCENARIOS[n]()
    if a.json:
        print(json.dumps(res))
        return 0
    for n, figs in res.items():
        print(n)
        for k, v in figs.items():
            print(f"  {k:28} {v:.4g}")
    return 0


def _cmd_soak(a: argparse.Namespace) -> int:
    from vfkit.station.soak import FIGURES, soak

    def progress(done: int, worst: dict) -> None:
        figs = ", ".join(f"{k} {worst[k]:.3g}" for k in FIGURES)
        print(f"… {done:,}/{a.ticks:,} ticks: {figs}", file=sys.stderr, flush=True)

    rep = soak(a.ticks, seed=a.seed, progress=None if a.json else progress)
    if a.json:
        print(json.dumps(rep))
    else:
        print(f"ticks {rep['ticks']:,} (seed {rep['seed']}) in {rep['wall_s']:.1f} s")
        for k, v in rep["worst"].items():
            print(f"  worst {k:26} {v:.4g}")
        for k in ("non_finite_ticks", "faults", "rejected", "exceptions", "mujoco_warnings"):
            print(f"  {k:32} {rep[k]}")
        print("violations: " + ("; ".join(rep["violations"]) or "none"))
    bad = rep["violations"] or rep["exceptions"] or rep["mujoco_warnings"]
    return 1 if bad else 0


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def _int_at_least(lo: int):
    """argparse type: an integer >= lo, with a message naming what was wrong."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {v}")
        return v

    return parse


_count = _int_at_least(1)
_seed = _int_at_least(0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vfkit", description="virtual fixtures for the PUMA 560")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="each fixture filtering a scripted operator's twists")
    d.add_argument("--out", default="out", help="folder for the figure (default: out)")
    d.add_argument("--seconds", type=float, default=5.0, help="length of each run (s)")
    d.set_defaults(func=_cmd_demo)
    b = sub.add_parser("bench", help="measure the hot-path speed targets")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--quick", action="store_true", help="fewer repetitions")
    b.set_defaults(func=_cmd_bench)
    r = sub.add_parser("run", help="headless task-space session on the simulated PUMA 560")
    r.add_argument("--task", choices=("plane", "curve", "within"), required=True)
    r.add_argument("--vf", choices=("on", "off"), default="on")
    r.add_argument("--seconds", type=_positive, default=10.0, help="simulated time (s)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--scene", help="scene TOML (planes.table, curves.circle, fixtures.TASK)")
    r.add_argument("--paced", action="store_true", help="pace the loop to the wall clock")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.add_argument(
        "--deadline",
        choices=("count", "hold"),
        default="count",
        help="on missed deadlines: count them (default) or hold the slave and fault",
    )
    r.add_argument(
        "--deadline-misses",
        type=_count,
        default=10,
        metavar="K",
        help="consecutive missed periods that trip the hold policy (default 10)",
    )
    r.set_defaults(func=_cmd_run)
    sf = sub.add_parser("safety", help="measure the station's safety scenarios (true state)")
    sf.add_argument("--only", nargs="+", metavar="NAME", help="run only these scenarios")
    sf.add_argument("--json", action="store_true", help="print one JSON object")
    sf.set_defaults(func=_cmd_safety)
    so = sub.add_parser("soak", help="random requests and adversarial inputs, worst cases")
    so.add_argument("--ticks", type=_count, default=1_000_000, help="control ticks (1 ms)")
    so.add_argument("--seed", type=_seed, default=0)
    so.add_argument("--json", action="store_true", help="print one JSON object")
    so.set_defaults(func=_cmd_soak)
    e = sub.add_parser("export", help="write the PUMA 560 model as URDF or MJCF")
    e.add_argument("--format", choices=("urdf", "mjcf"), required=True)
    e.add_argument("-o", "--output", help="file to write (default: stdout)")
    e.set_defaults(func=_cmd_export)
    s = sub.add_parser("scene", help="validate a scene TOML file")
    s.add_argument("file")
    s.set_defaults(func=_cmd_scene)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ValueError as e:
        print(f"vfkit: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
