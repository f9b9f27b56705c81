"""``vfkit study --task obstacle``: the study's opt-in fourth task, follow the curve past a
forbidden sphere, with its constraint on and off (:mod:`vfkit.study.obstacle`)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ._common import _progress_bar


def add_task_arg(p: argparse.ArgumentParser) -> None:
    """vfkit study's ``--task``."""
    p.add_argument(
        "--task",
        choices=("obstacle",),
        help="an opt-in task instead of the seed's three: 'obstacle', the curve task past a "
        "1 cm forbidden sphere with its constraint on and off (--users users, --trials "
        "trials each): DIR/obstacle.json and .png",
    )


def obstacle_cmd(a: argparse.Namespace, cfg, out: Path) -> int:
    """Run the obstacle task into ``out``; print each user's clearance and deviation."""
    from vfkit.study.obstacle import run_obstacle

    if cfg.scene is not None or cfg.contour is not None:
        raise ValueError(
            "--task obstacle runs on the seed's tasks: leave out --scene and --contour"
        )

    def progress(done: int, total: int) -> None:
        if not a.json:
            _progress_bar(done, total, "")

    res = run_obstacle(
        out, cfg.users, cfg.trials, cfg.seconds, cfg.seed, workers=a.workers, progress=progress
    )
    if (out / "results.json").exists() and a.report:  # a study in the same folder: its report
        from vfkit.study.report import write_report

        write_report(out, json.loads((out / "results.json").read_text()))
    if a.json:
        print(json.dumps(res))
        return 0
    print(file=sys.stderr)
    print(f"{'user':>4}{'clearance, constraint (mm)':>28}{'free (mm)':>11}"
          f"{'curve dev, constraint (mm)':>28}{'free (mm)':>11}")  # fmt: skip
    for u, row in sorted(res["users"].items(), key=lambda kv: int(kv[0])):
        c, f = row["constraint"], row["free"]
        print(
            f"{u:>4}{c['min_clearance_mm']:>28.2f}{f['min_clearance_mm']:>11.2f}"
            f"{c['mean_dev_curve_mm']:>28.2f}{f['mean_dev_curve_mm']:>11.2f}"
        )
    print(f"figure: {out / 'obstacle.png'}", file=sys.stderr)
    return 0
