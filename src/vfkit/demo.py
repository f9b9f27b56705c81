"""A short demonstration: each fixture filtering a scripted operator's twists on the PUMA 560.

The scripted operator steers towards a reference moving along the task's path, with hand
tremor (an Ornstein-Uhlenbeck velocity disturbance) and a slow drift across the plane. The
filtered twist drives the arm kinematically through resolved rates (eqs. II.7-II.8); the
tool's deviations are measured from forward kinematics. The station with dynamics and a
real operator come later; this shows what each law does to the same input.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from vfkit.fixtures import Fixture
from vfkit.robot import puma560, twist_step
from vfkit.scene import Scene, loads_scene

TASKS = ("plane", "curve", "within")


def seed_scene() -> Scene:
    """The packaged scene of the seed's three tasks."""
    text = resources.files("vfkit").joinpath("scenes/seed_tasks.toml").read_text()
    return loads_scene(text, source="seed_tasks.toml")


@dataclass
class Operator:
    """Scripted master: P-tracking of a moving reference, tremor and cross-plane drift."""

    gain: float = 4.0  # 1/s, tracking gain towards the reference
    tremor: float = 0.01  # m/s, OU tremor standard deviation
    tremor_tau: float = 0.1  # s, tremor correlation time
    drift: float = 0.004  # m/s, amplitude of the slow drift along the plane normal
    speed: float = 0.02  # m/s, reference speed along the path

    def reference(self, task: str, t: float, center: np.ndarray, radius: float) -> np.ndarray:
        w = self.speed / radius
        r = radius if task != "within" else radius * (0.8 + 0.3 * np.sin(0.7 * t))
        return center + r * np.array([np.cos(w * t), np.sin(w * t), 0.0])


def run_task(
    fixture: Fixture | None,
    task: str,
    scene: Scene,
    seconds: float = 5.0,
    dt: float = 1e-3,
    seed: int = 0,
    operator: Operator | None = None,
) -> dict:
    """Run one scripted session; returns deviation statistics (mm) and the tool trace."""
    op = operator or Operator()
    rng = np.random.default_rng(seed)
    robot = puma560()
    plane = scene.planes["table"]
    curve = scene.curves["circle"]
    center = curve.points.mean(axis=0)
    radius = float(np.mean(np.linalg.norm(curve.points - center, axis=1)))
    T0 = robot.fk(np.zeros(6))
    res = robot.ik(
        np.vstack(
            [np.column_stack([T0[:3, :3], op.reference(task, 0.0, center, radius)]), [0, 0, 0, 1]]
        ),
        np.zeros(6),
    )
    q = res.q
    n = int(round(seconds / dt))
    trace = np.empty((n, 3))
    noise = np.zeros(3)
    a = np.exp(-dt / op.tremor_tau)
    for i in range(n):
        t = i * dt
        p = robot.fk(q)[:3, 3]
        trace[i] = p
        noise = a * noise + np.sqrt(1 - a * a) * op.tremor * rng.standard_normal(3)
        v = op.gain * (op.reference(task, t, center, radius) - p) + noise
        v += op.drift * np.sin(0.5 * t) * plane.normal
        twist = np.concatenate([v, np.zeros(3)])
        if fixture is not None:
            twist = fixture.filter(p, twist).twist
        q, _, _ = twist_step(robot, q, twist, dt)
    dev_plane = np.abs(plane.signed_distance(trace)) * 1e3
    _, dev_curve, _ = curve.closest_points(trace)
    dev_curve = dev_curve * 1e3
    outside = np.array([-min(0.0, curve.signed_distance_in_plane(x, plane)) for x in trace]) * 1e3
    return dict(
        task=task,
        vf=fixture is not None,
        trace=trace,
        mean_dev_plane_mm=float(dev_plane.mean()),
        max_dev_plane_mm=float(dev_plane.max()),
        rms_dev_plane_mm=float(np.sqrt(np.mean(dev_plane**2))),
        mean_dev_curve_mm=float(dev_curve.mean()),
        mean_outside_mm=float(outside.mean()),
    )


def main(out_dir: str | Path = "out", seconds: float = 5.0) -> list[dict]:
    """Run the three tasks with and without fixtures; print a table and save a figure."""
    scene = seed_scene()
    rows = []
    print(
        f"{'task':8} {'VF':4} {'plane mean':>11} {'plane max':>10} {'curve mean':>11} "
        f"{'outside':>8}   (mm)"
    )
    for task in TASKS:
        for vf in (False, True):
            r = run_task(scene.fixtures[task] if vf else None, task, scene, seconds=seconds)
            rows.append(r)
            print(
                f"{task:8} {'on' if vf else 'off':4} {r['mean_dev_plane_mm']:11.3f} "
                f"{r['max_dev_plane_mm']:10.3f} {r['mean_dev_curve_mm']:11.3f} "
                f"{r['mean_outside_mm']:8.3f}"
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
    fig, axes = plt.subplots(2, 3, figsize=(13, 7))
    c = scene.curves["circle"].points
    for j, task in enumerate(TASKS):
        top, side = axes[0, j], axes[1, j]
        top.plot(c[:, 0] * 1e3, c[:, 1] * 1e3, "k--", lw=1, label="curve")
        for r in rows:
            if r["task"] != task:
                continue
            tr = r["trace"]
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
