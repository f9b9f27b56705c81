"""``vfkit demo`` (``make run``): the seed's three tasks on the simulated station, with and
without virtual fixtures, printed as a table of deviations (mm) and drawn in a figure.

Each run starts the simulated PUMA 560 (initialisation, motors, joint-space move to the
task's start, task space), enables the task's fixture (VF on) and lets the scripted operator
work; deviations are measured on the real tool tip, as the seed's optical tracker did.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vfkit.scene import Scene, packaged_scene
from vfkit.station.session import TASKS, run_task


def main(out_dir: str | Path = "out", seconds: float = 5.0, seed: int = 0) -> list[dict]:
    """Run the three tasks with and without fixtures; print a table and save a figure."""
    scene = packaged_scene()
    rows = []
    print(
        f"{'task':8} {'VF':4} {'plane mean':>11} {'plane max':>10} {'curve mean':>11} "
        f"{'weighted':>9}   (mm; within: curve = outside the contour only)"
    )
    for task in TASKS:
        for vf in (False, True):
            r = run_task(task, vf, seconds, seed=seed, scene=scene, keep_track=True)
            rows.append(r)
            print(
                f"{task:8} {'on' if vf else 'off':4} {r['mean_dev_plane_mm']:11.3f} "
                f"{r['max_dev_plane_mm']:10.3f} {r['mean_dev_curve_mm']:11.3f} "
                f"{r['weighted_dev_mm']:9.3f}"
            )
    path = _figure(rows, scene, Path(out_dir))
    print(f"figure: {path}")
    return rows


def _figure(rows: list[dict], scene: Scene, out_dir: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    plane = scene.planes["table"]
    c = scene.curves["circle"].points
    fig, axes = plt.subplots(2, 3, figsize=(13, 7))
    for j, task in enumerate(TASKS):
        top, side = axes[0, j], axes[1, j]
        top.plot(c[:, 0] * 1e3, c[:, 1] * 1e3, "k--", lw=1, label="curve")
        for r in rows:
            if r["task"] != task:
                continue
            tr = r["track"]
            lab = "VF on" if r["vf"] else "VF off"
            top.plot(tr[:, 0] * 1e3, tr[:, 1] * 1e3, lw=1, label=lab)
            t = np.arange(len(tr)) * 1e-3
            side.plot(t, plane.signed_distance(tr) * 1e3, lw=1, label=lab)
        top.set_title(f"task: {task} (top view, mm)")
        top.set_aspect("equal")
        top.legend(fontsize=8)
        side.set_xlabel("time (s)")
        side.set_ylabel("signed distance to plane (mm)")
        side.legend(fontsize=8)
    fig.tight_layout()
    path = out_dir / "demo.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
