"""The measuring and packaging commands: ``vfkit demo``, ``bench``, ``safety``, ``soak``
(and its ``--page`` variant) and ``export``, each with its parser and its handler."""

from __future__ import annotations

import argparse
import json
import sys

from ._common import (
    MAX_DEMO_SECONDS,
    _bounded,
    _count,
    _out_file,
    _out_folder,
    _say,
    _seconds,
    _seed,
)

TYPE_CHECKING = False  # typing is not imported at run time: vfkit --help stays fast
if TYPE_CHECKING:
    from ._common import AddParser


def _cmd_demo(a: argparse.Namespace) -> int:
    """vfkit demo: the seed's three tasks, fixtures off and on."""
    from vfkit.demo import main

    main(out_dir=_out_folder(a.out, "--out"), seconds=a.seconds, seed=a.seed)
    return 0


def _cmd_bench(a: argparse.Namespace) -> int:
    """vfkit bench: the speed targets, and exit 1 with --check if one is missed."""
    from vfkit import bench

    progress = None if a.json else (lambda m: print(f"… {m}", file=sys.stderr, flush=True))
    res = bench.run(quick=a.quick, progress=progress, cold=a.cold)
    if a.json:
        print(json.dumps(res))
    else:
        print(bench.report(res))
    if a.check and not res["all_met"]:
        missed = [k for k, t in res["targets"].items() if not t["met"]]
        print(f"vfkit: targets missed: {', '.join(missed)}", file=sys.stderr)
        return 1
    return 0


def _cmd_export(a: argparse.Namespace) -> int:
    """vfkit export: the PUMA 560 as URDF or MJCF, to a file or stdout."""
    from vfkit import cli as _cli
    from vfkit.robot import puma560
    from vfkit.robot.export import to_mjcf, to_urdf

    out = _out_file(a.output, "-o/--output") if a.output else None
    text = to_urdf(puma560()) if a.format == "urdf" else to_mjcf(puma560())
    if out is not None:
        _cli._write_atomic(out, text)  # looked up on the package, so that it can be replaced
        print(f"wrote {out}")
    else:
        sys.stdout.write(text)
    return 0


def _cmd_safety(a: argparse.Namespace) -> int:
    """vfkit safety: the station's safety scenarios, all or --only some."""
    from vfkit.station import safety

    names = a.only or list(safety.SCENARIOS)
    unknown = [n for n in names if n not in safety.SCENARIOS]
    if unknown:
        have = ", ".join(safety.SCENARIOS)
        raise ValueError(f"--only: unknown scenario {unknown[0]!r} (have: {have})")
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


def _print_page_soak(rep: dict) -> None:
    """The page soak's report, a few lines for a person."""
    hb, gaps = rep.get("page_heartbeat", {}), rep["station_page_gaps_s"]
    rate = rep["trips_per_10_min"]
    print(
        f"driven {rep.get('driven_s', 0.0) / 60:.1f} min, {len(rep['trips'])} trips"
        f" ({'-' if rate is None else f'{rate:.2f}'} per 10 min), "
        f"{rep.get('frames_per_s') or 0.0:.1f} frames/s"
    )
    for name, d in (
        ("handle arrivals at the station", gaps),
        ("page heartbeat passes", hb.get("beat_gaps_s", {})),
        ("controlling tab's pong age", hb.get("pong_age_s", {})),
    ):
        if d.get("n"):
            print(
                f"  {name:32} p50 {d['p50'] * 1e3:.0f} ms, p99 {d['p99'] * 1e3:.0f} ms, "
                f"max {d['max'] * 1e3:.0f} ms"
            )
    print(f"  handle withheld (tab not answering): {hb.get('beats_withheld', '?')} passes")
    for t in rep["trips"]:
        why = ", ".join(t["why"]) or "?"
        ok = t.get("recovered")
        print(f"  trip at {t['t_s']:.0f} s ({why}): recovered in one press {ok}")


def _cmd_page_soak(a: argparse.Namespace) -> int:
    """vfkit soak --page: drag the page's handle in headless chromium, count watchdog trips."""
    from vfkit.station.pagesoak import page_soak, write_report

    say = _say(a.json)
    say(f"… page soak: {a.minutes:g} min of dragging in headless chromium, {a.load} extra load")
    rep = page_soak(a.minutes, load=a.load, progress=say, timeout=a.timeout)
    if a.out:
        write_report(rep, a.out)
    if a.json:
        print(json.dumps(rep))
    else:
        _print_page_soak(rep)
    if rep.get("error"):
        print(f"  stopped early: {rep['error']}")
    return 1 if rep["interrupted"] or rep.get("error") else 0


def _cmd_soak(a: argparse.Namespace) -> int:
    """vfkit soak: random requests and adversarial inputs; exit 1 on a violation."""
    if a.page:
        return _cmd_page_soak(a)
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


def _add_demo(sub: argparse._SubParsersAction) -> None:
    """vfkit demo's parser."""
    d = sub.add_parser("demo", help="the seed's three tasks, fixtures off and on: table + figure")
    d.add_argument("--out", default="out", help="folder for the figure demo.png (default: out)")
    d.add_argument(
        "--seconds",
        type=_seconds(MAX_DEMO_SECONDS),
        default=5.0,
        help=f"simulated time of each of the six sessions, s (default 5, at most "
        f"{MAX_DEMO_SECONDS:g})",
    )
    d.add_argument("--seed", type=_seed, default=0, help="noise and tremor seed, >= 0 (default 0)")
    d.set_defaults(func=_cmd_demo)


def _add_bench(sub: argparse._SubParsersAction) -> None:
    """vfkit bench's parser."""
    b = sub.add_parser("bench", help="measure the hot-path speed targets")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--quick", action="store_true", help="fewer repetitions, no cold start")
    b.add_argument("--check", action="store_true", help="exit 1 if any speed target is missed")
    b.add_argument(
        "--cold",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also time a first start with an empty kernel cache (default: unless --quick)",
    )
    b.set_defaults(func=_cmd_bench)


def _add_safety(sub: argparse._SubParsersAction) -> None:
    """vfkit safety's parser."""
    sf = sub.add_parser("safety", help="measure the station's safety scenarios (true state)")
    sf.add_argument("--only", nargs="+", metavar="NAME", help="run only these scenarios")
    sf.add_argument("--json", action="store_true", help="print one JSON object")
    sf.set_defaults(func=_cmd_safety)


def _add_soak(sub: argparse._SubParsersAction) -> None:
    """vfkit soak's parser, --page's options included."""
    so = sub.add_parser("soak", help="random requests and adversarial inputs, worst cases")
    so.add_argument(
        "--ticks", type=_count, default=1_000_000, help="control ticks of 1 ms (default 1e6)"
    )
    so.add_argument("--seed", type=_seed, default=0, help="random seed, >= 0 (default 0)")
    so.add_argument(
        "--page",
        action="store_true",
        help="instead: drag the page's handle in headless chromium, count watchdog trips",
    )
    so.add_argument(
        "--minutes", type=float, default=10.0, help="--page: minutes of driving (default 10)"
    )
    so.add_argument("--load", type=int, default=0, help="--page: extra busy processes (default 0)")
    so.add_argument(
        "--timeout",
        type=_bounded(0.001, 10.0, "s"),
        default=None,
        help="--page: the page master's watchdog, s (default vfkit station's, 1)",
    )
    so.add_argument("--out", metavar="FILE", help="--page: also write the report (JSON) here")
    so.add_argument("--json", action="store_true", help="print one JSON object")
    so.set_defaults(func=_cmd_soak)


def _add_export(sub: argparse._SubParsersAction) -> None:
    """vfkit export's parser."""
    e = sub.add_parser("export", help="write the PUMA 560 model as URDF or MJCF")
    e.add_argument("--format", choices=("urdf", "mjcf"), required=True, help="file format")
    e.add_argument("-o", "--output", metavar="FILE", help="file to write (default: stdout)")
    e.set_defaults(func=_cmd_export)


#: This group's commands: name -> the function that adds its parser to ``sub``.
PARSERS: dict[str, AddParser] = {
    "demo": _add_demo,
    "bench": _add_bench,
    "safety": _add_safety,
    "soak": _add_soak,
    "export": _add_export,
}
