"""``vfkit teleop-bench``: telemanipulation across a delayed link in simulated time, with and
without the passivity layer (:mod:`vfkit.experiments.teleop`)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable

from ._common import _bounded_int, _progress_bar, _results_folder, _seconds

AddParser = Callable[[argparse._SubParsersAction], None]


def _delays(text: str) -> tuple[float, ...]:
    """argparse type: round trips in ms, comma separated, each in [0, 2000]."""
    out = []
    for part in text.split(","):
        try:
            v = float(part)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected round trips in ms separated by commas (0,50,100,200), got {text!r}"
            ) from None
        if not (math.isfinite(v) and 0.0 <= v <= 2000.0):
            raise argparse.ArgumentTypeError(f"each round trip must be in [0, 2000] ms, got {part}")
        out.append(v)
    return tuple(dict.fromkeys(out))


def _switches(text: str) -> tuple[bool, ...]:
    """argparse type: passivity settings, "on", "off" or "on,off"."""
    words = [w.strip() for w in text.split(",")]
    if not words or any(w not in ("on", "off") for w in words):
        raise argparse.ArgumentTypeError(f"expected on, off or on,off, got {text!r}")
    return tuple(dict.fromkeys(w == "on" for w in words))


def _cmd_teleop_bench(a: argparse.Namespace) -> int:
    from vfkit.experiments.teleop import teleop_bench, write_bench

    out = _results_folder(a.out)

    def progress(done: int, total: int) -> None:
        if not a.json:
            _progress_bar(done, total, "")

    rows = teleop_bench(a.delays, a.passivity, a.seconds, a.seed, progress)
    write_bench(out, rows)
    if a.json:
        print(
            json.dumps([{k: v for k, v in r.items() if k not in ("series", "runs")} for r in rows])
        )
        return 0
    print(file=sys.stderr)
    print(
        f"{'delay_ms':>8} {'passivity':>9} {'energy_min (mJ)':>15} {'contact_osc_mm':>14}"
        f" {'contact depth':>13} {'plane_dev_mm':>12} {'curve_dev_mm':>12}"
        f" {'task_time_s':>11} {'dissipated (mJ)':>15}"
    )
    for r in rows:
        lap = "-" if r["task_time_s"] is None else f"{r['task_time_s']:.2f}"
        depth = r["runs"]["contact"]["contact_depth_mm"]
        print(
            f"{r['delay_ms']:>8.0f} {r['passivity']:>9} {1e3 * r['energy_min_j']:>15.3f} "
            f"{r['contact_osc_mm']:>14.3f} {depth:>10.2f} mm {r['plane_dev_mm']:>12.3f} "
            f"{r['curve_dev_mm']:>12.3f} {lap:>11} {1e3 * r['dissipated_j']:>15.2f}"
        )
    print(
        "delay_ms: the round trip. energy_min: the lowest energy the hand had put into the "
        "master (negative: the teleoperator gave the hand energy it never put in; passive "
        "is >= 0). contact_osc_mm: the true tool's peak to peak pressing into the plane for "
        "2 s; contact depth its mean depth. plane/curve_dev_mm: the tasks' mean deviations, "
        "fixture on. task_time_s: one lap's time at the pace the tool kept. Lower is better, "
        "but for the energy. docs/teleop.md explains each.",
        file=sys.stderr,
    )
    print(f"table and figure: {out}/teleop_bench.json, .png", file=sys.stderr)
    return 0


def _add_teleop_bench(sub: argparse._SubParsersAction) -> None:
    tb = sub.add_parser(
        "teleop-bench",
        help="telemanipulation across a delayed link in simulation: energy, contact, tasks",
        description="A simulated hand (a mass-spring-damper arm on the master's handle) drives "
        "the simulated station through a link delayed by each round trip, with the passivity "
        "layer on and off: per row the lowest energy the hand put into the master, the true "
        "tool's peak-to-peak while pressing into the plane fixture, the plane and curve tasks' "
        "deviations with their fixtures on and the curve task's lap time (docs/teleop.md).",
    )
    tb.add_argument(
        "--delays",
        type=_delays,
        default=(0.0, 50.0, 100.0, 200.0),
        metavar="MS,MS,...",
        help="round trips in ms (0,50,100,200)",
    )
    tb.add_argument(
        "--passivity",
        type=_switches,
        default=(True, False),
        metavar="on,off",
        help="the passivity layer: on, off or both (on,off)",
    )
    tb.add_argument(
        "--seconds", type=_seconds(600.0), default=10.0, help="each task's length (10 s)"
    )
    tb.add_argument("--seed", type=_bounded_int(0, 2**32 - 1), default=0, help="the seed (0)")
    tb.add_argument(
        "--out",
        default="teleop-bench",
        metavar="DIR",
        help="where the table and figure go (teleop-bench)",
    )
    tb.add_argument("--json", action="store_true", help="print the table as JSON")
    tb.set_defaults(func=_cmd_teleop_bench)


PARSERS: dict[str, AddParser] = {"teleop-bench": _add_teleop_bench}
