"""The seed's three tasks on curved tissue: a dome phantom, its registered surface, a contour
traced on it, and the surface laws (:mod:`vfkit.specify.surface`) in the closed loop.

The phantom is a sphere cap (10 cm radius, its top at the station's start point), scored
against as geometry, as in the planar study: the tip does not touch it
(:class:`vfkit.sim.DomePhantom` puts it in the plant when contact is wanted). The
registration is a quadric fitted to points measured on it (by default 400 points with
0.2 mm noise; :mod:`vfkit.vision` measures them with the simulated camera instead). The
contour is drawn on the tissue: an ellipse of 30 × 20 mm semi-axes about the top, traced
with 0.3 mm noise and 2 % jumps and made a contour by
:func:`vfkit.specify.surface.trace_to_surface_contour`.

The tasks are the planar study's on the surface: ``surface`` (the plane task: move over the
tissue, in and out), ``curve`` (follow the contour), ``within`` (stay inside it), each done by
the study's simulated operators (:class:`vfkit.study.operator.OperatorModel` with its path
lifted onto the surface) without and with the fixture (:class:`SurfaceFixture`,
:class:`SurfaceCurveFixture`, :class:`SurfaceWithinFixture`, Table IV.1's gains, the
station's force feedback). Deviations are measured on the true tip against the true
geometry: the distance from the sphere, and the distance along the tissue from the drawn
ellipse (outside it only, for within). :func:`run_dome` writes one JSON file per trial, so a
stopped run resumes; :func:`dome_figure` draws the deviations over time.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import math
import multiprocessing as mp
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from vfkit.experiments._plots import figure, finish_series
from vfkit.geometry import Curve
from vfkit.specify.surface import (
    QuadricSurface,
    SurfaceContour,
    SurfaceCurveFixture,
    SurfaceFixture,
    SurfaceWithinFixture,
    dome_points,
    trace_to_surface_contour,
)

TASKS = ("surface", "curve", "within")
#: The operator model's task for each dome task.
OPERATOR_TASK = {"surface": "plane", "curve": "curve", "within": "within"}
TOP = (0.52008, -0.1501, 0.40436)  # the station's start point (m)
RADIUS = 0.10  # m
SEMI_AXES = (0.030, 0.020)  # m, the drawn ellipse
RATE_HZ = 50.0  # rows of the deviation series


class Dome:
    """The true phantom and its drawn path: a sphere (center, radius) and the ellipse lifted
    onto it (dense (n, 3) m)."""

    def __init__(self, top=TOP, radius: float = RADIUS, semi_axes=SEMI_AXES, n: int = 2000):
        self.top = np.asarray(top, dtype=float)
        self.radius = float(radius)
        self.center = self.top - [0.0, 0.0, self.radius]
        th = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
        xy = np.column_stack([semi_axes[0] * np.cos(th), semi_axes[1] * np.sin(th)])
        self.path_xy = xy  # about the top, in the base frame's x, y
        self.path = self.lift(xy)
        self._curve = Curve(self.path, closed=True)
        from matplotlib.path import Path as MplPath

        self._inside = MplPath(xy)

    def lift(self, xy: np.ndarray) -> np.ndarray:
        """Points on the sphere over xy (n, 2) m (relative to the top)."""
        r2 = np.sum(xy**2, axis=1)
        z = self.center[2] + np.sqrt(self.radius**2 - r2)
        return np.column_stack([self.top[0] + xy[:, 0], self.top[1] + xy[:, 1], z])

    def foot(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Foot points on the sphere (n, 3) and signed distances (n,) m (+ outside it)."""
        r = P - self.center
        n = np.linalg.norm(r, axis=1)
        return self.center + r * (self.radius / n)[:, None], n - self.radius

    def path_distance(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (n,) m of the foot points of P from the drawn path, and inside (n,)."""
        F, _ = self.foot(P)
        _, d, _ = self._curve.closest_points(F)
        inside = self._inside.contains_points(F[:, :2] - self.top[:2])
        return d, inside

    def trace(self, seed: int = 0, noise: float = 3e-4, jumps: float = 0.02) -> np.ndarray:
        """A laser trace of the path (n, 3) m: uneven speed, 10 % overlap, noise, jumps."""
        rng = np.random.default_rng(seed)
        n = 1500
        u = np.linspace(0.0, 1.1, n)
        th = 2 * math.pi * (u + 0.05 * np.sin(2 * math.pi * u))
        xy = np.column_stack([SEMI_AXES[0] * np.cos(th), SEMI_AXES[1] * np.sin(th)])
        P = self.lift(xy) + rng.normal(0.0, noise, (n, 3))
        k = rng.random(n) < jumps
        P[k] += rng.normal(0.0, 0.01, (int(k.sum()), 3))
        return P


def registration(
    dome: Dome, seed: int = 0, points: int = 400, noise: float = 2e-4
) -> QuadricSurface:
    """The registered surface: a quadric fitted to ``points`` measured on the dome within a
    45 mm radius of its top, with ``noise`` (m) per axis."""
    half = math.asin(0.045 / dome.radius)
    return QuadricSurface.fit(dome_points(dome.top, dome.radius, half, points, seed, noise))


def dome_setup(seed: int = 0, surface: QuadricSurface | None = None):
    """(dome, registered surface, the traced contour (Contour, SurfaceContour))."""
    dome = Dome()
    surf = surface or registration(dome, seed)
    contour, sc = trace_to_surface_contour(dome.trace(seed), surf)
    return dome, surf, contour, sc


def dome_fixtures(sc: SurfaceContour, force_stiffness: float | None = None) -> dict:
    """The three tasks' fixtures (Table IV.1's gains, the station's force feedback)."""
    from vfkit.study.trial import STATION_FORCE_STIFFNESS

    k = STATION_FORCE_STIFFNESS if force_stiffness is None else force_stiffness
    return {
        "surface": SurfaceFixture(sc.surface, k_tau=0.1, kp=0.01, force_stiffness=k),
        "curve": SurfaceCurveFixture(sc, k_tau=0.1, force_stiffness=k),
        "within": SurfaceWithinFixture(sc, tanh_p=100.0, force_stiffness=k),
    }


def run_dome_trial(job: dict) -> dict:
    """One trial: job = {task, condition ("none" | "vf"), user, params (OperatorParams
    fields), seconds, seed}. Returns deviations (mm) and their series at 50 Hz."""
    from vfkit.control import Controller, ControllerConfig
    from vfkit.sim import PlantConfig, PumaPlant
    from vfkit.station.config import Q_START, station_arm
    from vfkit.station.session import start_task_space
    from vfkit.study.operator import OperatorModel, OperatorParams
    from vfkit.study.trial import run_operator

    task, cond = job["task"], job["condition"]
    if task not in TASKS or cond not in ("none", "vf"):
        raise ValueError(f"task must be one of {TASKS} and condition none|vf, got {task}/{cond}")
    seeds = np.random.SeedSequence(job["seed"]).generate_state(3)
    dome, surf, _, sc = dome_setup(int(job.get("scene_seed", 0)))
    fixtures = dome_fixtures(sc)
    pc = PlantConfig(seed=int(seeds[0]))
    cc = ControllerConfig().model_copy(update={"tool_mass": pc.tool_mass})
    dt = pc.timestep
    params = OperatorParams(**job["params"])
    op = OperatorModel(
        OPERATOR_TASK[task],
        surf.frame_plane,
        sc.flat,
        params,
        job["seconds"],
        int(seeds[1]),
        dt,
        surface=surf,
    )
    plant = PumaPlant(pc, q0=Q_START)
    ctrl = Controller(station_arm(plant=pc), cc, fixtures=fixtures)
    start_task_space(plant, ctrl, op.start)
    if cond == "vf":
        d = ctrl.fixture_on(task)
        if not d.ok:
            raise RuntimeError(f"fixture {task!r} refused: {d.reason}")
    n = int(round(job["seconds"] / dt))
    tips = np.empty((n, 3))
    k_box = [0]

    def on_tick(t, pl, c):
        tips[k_box[0]] = pl.tip()
        k_box[0] += 1

    run_operator(plant, ctrl, op, job["seconds"], on_tick)
    fault = ctrl.fault_log[0][1] if ctrl.fault_log else None
    tips = tips[: k_box[0]]
    _, off = dome.foot(tips)
    dc, inside = dome.path_distance(tips)
    outside = np.where(inside, 0.0, dc)
    every = max(1, int(round(1.0 / (RATE_HZ * dt))))
    metric = {"surface": np.abs(off), "curve": dc, "within": outside}[task]
    return {
        **{k: job[k] for k in ("task", "condition", "user", "seconds", "seed")},
        "fault": fault,
        "surface_mm": float(1e3 * np.mean(np.abs(off))),
        "surface_max_mm": float(1e3 * np.max(np.abs(off))),
        "curve_mm": float(1e3 * np.mean(dc)),
        "outside_mm": float(1e3 * np.mean(outside)),
        "metric_mm": float(1e3 * np.mean(metric)),
        "series_mm": (1e3 * metric[::every]).round(4).tolist(),
        "depth_mm": (1e3 * off[::every]).round(4).tolist(),
    }


def plan(users: int, seconds: float, seed: int = 0) -> list[dict]:
    """The trials: every task, without and with its fixture, for users 1..``users`` (the
    study's calibrated operators, then the population fitted to them)."""
    from vfkit.study.calibrate import population_users

    jobs = []
    for u, params in enumerate(population_users(users, seed), start=1):
        for ti, task in enumerate(TASKS):
            s = int(np.random.SeedSequence([seed, u, ti]).generate_state(1)[0])
            for cond in ("none", "vf"):  # common random numbers across the conditions
                jobs.append(
                    {
                        "task": task,
                        "condition": cond,
                        "user": u,
                        "params": params.model_dump(),
                        "seconds": float(seconds),
                        "seed": s,
                    }
                )
    return jobs


def _name(job: dict) -> str:
    return f"u{job['user']:02d}_{job['task']}_{job['condition']}"


def run_dome(
    out: str | Path,
    users: int = 3,
    seconds: float = 20.0,
    seed: int = 0,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Run (or resume) the dome experiment in ``out``: one JSON per trial in out/trials,
    the summary in out/dome.json (means over users, mm) and the figure out/dome.png."""
    out = Path(out)
    (out / "trials").mkdir(parents=True, exist_ok=True)
    jobs = plan(users, seconds, seed)
    results: dict[str, dict] = {}
    todo = []
    for j in jobs:
        f = out / "trials" / f"{_name(j)}.json"
        try:
            r = json.loads(f.read_text())
            if all(r.get(k) == j[k] for k in ("task", "condition", "user", "seconds", "seed")):
                results[_name(j)] = r
                continue
        except (OSError, ValueError):
            pass
        todo.append(j)
    if progress:
        progress(len(results), len(jobs))
    n = min(workers or os.cpu_count() or 1, max(len(todo), 1))
    if n <= 1:
        it = map(run_dome_trial, todo)
        pool = None
    else:
        from vfkit.study.workers import die_with_parent

        pool = cf.ProcessPoolExecutor(
            n, mp_context=mp.get_context("spawn"), initializer=die_with_parent
        )
        it = pool.map(run_dome_trial, todo)
    try:
        for r in it:
            if r["fault"] is None:
                f = out / "trials" / f"{_name(r)}.json"
                tmp = f.with_suffix(".tmp")
                tmp.write_text(json.dumps(r))
                tmp.replace(f)  # atomic: a stopped run never leaves half a trial
                results[_name(r)] = r
            if progress:
                progress(len(results), len(jobs))
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    summary = summarise(list(results.values()))
    summary["config"] = {"users": users, "seconds": seconds, "seed": seed}
    tmp = out / "dome.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1))
    tmp.replace(out / "dome.json")
    dome_figure(list(results.values()), out / "dome.png")
    return summary


def summarise(results: list[dict]) -> dict:
    """Means over users (mm) of each task's metric, without and with its fixture."""
    rows = []
    for task in TASKS:
        row = {"task": task}
        for cond in ("none", "vf"):
            v = [r["metric_mm"] for r in results if r["task"] == task and r["condition"] == cond]
            m = [r["surface_mm"] for r in results if r["task"] == task and r["condition"] == cond]
            row[f"{cond}_mm"] = float(np.mean(v)) if v else float("nan")
            row[f"{cond}_surface_mm"] = float(np.mean(m)) if m else float("nan")
            row[f"{cond}_trials"] = len(v)
        rows.append(row)
    return {"tasks": rows, "faulted": [r for r in results if r.get("fault")]}


def dome_figure(results: list[dict], path: str | Path) -> Path:
    """Deviation over time per task (user 1; every user's faint), without and with."""
    fig = figure(12, 3.6)
    titles = {
        "surface": "surface task: distance from the dome",
        "curve": "curve task: distance from the drawn contour",
        "within": "within task: distance outside the contour",
    }
    for i, task in enumerate(TASKS):
        ax = fig.add_subplot(1, 3, i + 1)
        for cond, colour in (("none", "tab:red"), ("vf", "tab:blue")):
            rs = sorted(
                (r for r in results if r["task"] == task and r["condition"] == cond),
                key=lambda r: r["user"],
            )
            for j, r in enumerate(rs):
                y = np.asarray(r["series_mm"])
                t = np.arange(len(y)) / RATE_HZ
                label = None
                if j == 0:
                    label = ("without" if cond == "none" else "with") + " fixture"
                ax.plot(
                    t,
                    y,
                    color=colour,
                    lw=1.2 if j == 0 else 0.6,
                    alpha=1 if j == 0 else 0.35,
                    label=label,
                )
        finish_series(ax, titles[task], "deviation (mm)")
    fig.tight_layout()
    fig.savefig(path)
    return Path(path)
