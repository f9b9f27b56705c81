"""The study's opt-in fourth task: follow the curve past an obstacle (docs/constraints.md).

The curve task of Chapter IV with a forbidden sphere of 1 cm radius on the circle, a quarter
of the way round from the start, in the operator's direction. Each simulated user (the
calibrated population of the study) does ``trials`` trials with the curve fixture on, once
with the sphere declared as a constraint and once without it (the same trial seeds: the
same operator draws), and the trials' true tip gives per user the mean curve deviation and
the smallest clearance to the sphere (negative: the tool went into it). Not part of the
default study: ``vfkit study --task obstacle``.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from vfkit.study.protocol import run_planned, trial_seed
from vfkit.study.trial import TrialSpec

#: The obstacle: a forbidden sphere of this radius (m) on the circle.
RADIUS = 0.01
#: How far round the circle from the start it sits (a fraction of its length).
AHEAD = 0.25
#: The two conditions: the sphere declared as a constraint, and not.
CONDITIONS = ("constraint", "free")


def obstacle_scene() -> tuple[str, np.ndarray]:
    """The seed's tasks' scene with the obstacle declared (TOML), and its centre (3,) m."""
    from vfkit.scene import packaged_scene, scene_file
    from vfkit.study.operator import OperatorModel, OperatorParams

    text = scene_file("seed_tasks").read_text()
    sc = packaged_scene()
    circle = sc.curves["circle"]
    op = OperatorModel("curve", sc.planes["table"], circle, OperatorParams(), 1.0, 0, 1e-3)
    s0 = circle.closest_point(op.start).s
    c = circle.point_at((s0 + AHEAD * circle.length) % circle.length)
    centre = ", ".join(repr(float(x)) for x in c)
    text += (
        "\n# the obstacle task's forbidden sphere (vfkit.study.obstacle)\n"
        f'[constraints.obstacle]\ntype = "forbidden_sphere"\ncenter = [{centre}]\n'
        f"radius = {RADIUS!r}\n"
    )
    return text, np.asarray(c, dtype=float)


def run_obstacle(
    out: str | Path,
    users: int = 6,
    trials: int = 2,
    seconds: float = 30.0,
    seed: int = 0,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Run (or resume) the obstacle task in ``out``: per user and condition the mean true
    curve deviation (mm) and the smallest true clearance to the obstacle (mm); written to
    ``out/obstacle.json`` with its figure ``out/obstacle.png``; returns the results."""
    from vfkit.study.calibrate import population_users

    out = Path(out)
    params = population_users(users, seed)
    text, centre = obstacle_scene()
    free = text.replace('type = "forbidden_sphere"', 'type = "forbidden_sphere"\non = false')
    specs = []
    for user in range(1, users + 1):
        for k in range(1, trials + 1):
            for cond in CONDITIONS:
                specs.append(
                    TrialSpec(
                        "curve",
                        user,
                        k,
                        "vf",
                        trial_seed(seed, user, "curve", "vf", k),
                        seconds,
                        params[user - 1],
                        0,
                        text if cond == "constraint" else free,
                        None,
                        kind=f"obstacle-{cond}",
                    )
                )
    settings = {"users": users, "trials": trials, "seconds": seconds, "seed": seed}
    got = run_planned(specs, out, "obstacle_manifest.json", settings, workers, None, progress)
    res = {"settings": settings, "obstacle": {"center": centre.tolist(), "radius": RADIUS}}
    res["users"] = {}
    for user in range(1, users + 1):
        row = {}
        for cond in CONDITIONS:
            ms = [got[s.name] for s in specs if s.user == user and s.kind == f"obstacle-{cond}"]
            row[cond] = {
                "mean_dev_curve_mm": float(np.mean([m["true_mean_dev_curve_mm"] for m in ms])),
                "min_clearance_mm": float(min(m["true_min_clearance_mm"] for m in ms)),
            }
        res["users"][str(user)] = row
    (out / "obstacle.json").write_text(json.dumps(res, indent=1))
    _figure(res, out / "obstacle.png")
    return res


def _figure(res: dict, path: Path) -> None:
    """Per user, the smallest clearance and the mean curve deviation in both conditions."""
    from matplotlib.figure import Figure

    users = sorted(res["users"], key=int)
    x = np.arange(len(users))
    fig = Figure(figsize=(9, 3.6), layout="constrained")
    for j, (key, label) in enumerate(
        (("min_clearance_mm", "smallest clearance to the obstacle (mm)"),
         ("mean_dev_curve_mm", "mean curve deviation (mm)"))
    ):  # fmt: skip
        ax = fig.add_subplot(1, 2, j + 1)
        for i, (cond, colour) in enumerate((("free", "tab:red"), ("constraint", "tab:blue"))):
            v = [res["users"][u][cond][key] for u in users]
            ax.bar(x + (i - 0.5) * 0.38, v, 0.38, color=colour, label=f"{cond}")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xticks(x, [f"user {u}" for u in users])
        ax.set_ylabel(label)
        ax.legend(frameon=False, loc="center right" if j == 0 else "upper right")
    fig.suptitle("Follow the curve past a 1 cm forbidden sphere: with the constraint and without")
    fig.savefig(path, dpi=110)
