"""Gain sweeps: one fixture gain varied over the simulated population, deviation against
task time (the seed notes that its results depend on the tuning of the gains).

For each value of the gain, every user does ``trials`` trials of the task with its fixture
on (the same trial seeds for every value: common random numbers, so a difference between
values is the gain's), plus the same trials without the fixture as the reference. Reported
per value: the mean table metric (mm) and the mean task time (s: how long the tool needs for
the operator's intended path at the pace it actually kept, :func:`vfkit.study.trial.run_trial`'s
``task_time_s``). Trial files go to ``DIR/trials`` (resumable, as a study's), the results to
``DIR/sweep.json`` and the figure to ``DIR/sweep.png``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydantic import Field

from vfkit._config import ConfigModel
from vfkit.study.protocol import TASKS, run_planned, strict, trial_seed
from vfkit.study.trial import TrialSpec, study_scene


class SweepConfig(ConfigModel):
    """What to sweep: ``gain`` of the ``task``'s fixture over ``values``."""

    task: str
    gain: str
    values: list[float] = Field(min_length=1, max_length=50)
    users: int = Field(6, ge=1, le=1000)
    trials: int = Field(2, ge=1, le=100)
    seconds: float = Field(30.0, gt=0.0, le=600.0)
    seed: int = Field(0, ge=0)


def _check(cfg: SweepConfig) -> None:
    if cfg.task not in TASKS:
        raise ValueError(f"task must be one of {', '.join(TASKS)}, got {cfg.task!r}")
    if len(set(map(float, cfg.values))) != len(cfg.values):
        raise ValueError(f"--values has a value twice: {cfg.values}")
    fx = study_scene().fixtures[cfg.task]
    have = fx.gains()
    if cfg.gain not in have:
        raise ValueError(
            f"the {cfg.task} fixture has no gain {cfg.gain!r} (it has: {', '.join(have)})"
        )
    for v in cfg.values:
        try:
            fx.set_gain(cfg.gain, float(v))  # refused values are named before any trial
        except ValueError as e:
            raise ValueError(f"{cfg.gain} = {v!r}: {e}") from None


def plan_sweep(cfg: SweepConfig) -> list[TrialSpec]:
    """The reference trials (no fixture) and, per value, the same trials with it."""
    from vfkit.study.calibrate import population_users

    _check(cfg)
    params = population_users(cfg.users, cfg.seed)
    specs = []
    for user in range(1, cfg.users + 1):
        for k in range(1, cfg.trials + 1):
            seed = trial_seed(cfg.seed, user, cfg.task, "vf", k)
            specs.append(
                TrialSpec(
                    cfg.task, user, k, "no_vf", seed, cfg.seconds, params[user - 1], kind="sweep"
                )
            )
            for v in cfg.values:
                specs.append(
                    TrialSpec(
                        cfg.task,
                        user,
                        k,
                        "vf",
                        seed,
                        cfg.seconds,
                        params[user - 1],
                        gains={cfg.gain: float(v)},
                        kind="sweep",
                    )
                )
    return specs


def run_sweep(
    cfg: SweepConfig,
    out: str | Path,
    workers: int | None = None,
    ray_address: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Run (or resume) the sweep in ``out``; returns (and writes) its results."""
    out = Path(out)
    specs = plan_sweep(cfg)
    results = run_planned(
        specs, out, "sweep_config.json", cfg.model_dump(), workers, ray_address, progress
    )

    def summary(rows: list[dict]) -> dict:
        dev = np.array([r["table_mm"] for r in rows])
        tt = np.array([np.nan if r["task_time_s"] is None else r["task_time_s"] for r in rows])
        return {
            "table_mm": float(dev.mean()),
            "table_mm_sd": float(dev.std(ddof=1)) if len(dev) > 1 else 0.0,
            "task_time_s": float(tt.mean()),
            "task_time_s_sd": float(tt.std(ddof=1)) if len(tt) > 1 else 0.0,
            "trials": len(rows),
        }

    ref = [results[s.name] for s in specs if s.condition == "no_vf"]
    points = []
    for v in cfg.values:
        rows = [results[s.name] for s in specs if s.gains and s.gains[cfg.gain] == float(v)]
        points.append({"value": float(v), **summary(rows)})
    res = {"config": cfg.model_dump(), "without_vf": summary(ref), "points": points}
    tmp = out / "sweep.json.partial"
    tmp.write_text(json.dumps(strict(res), indent=1, allow_nan=False))
    os.replace(tmp, out / "sweep.json")
    _plot(res, out / "sweep.png")
    return res


def _plot(res: dict, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cfg = res["config"]
    fig = Figure(figsize=(10, 4))
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    pts = res["points"]
    x = [p["task_time_s"] for p in pts]
    y = [p["table_mm"] for p in pts]
    ax1.errorbar(
        x,
        y,
        xerr=[p["task_time_s_sd"] for p in pts],
        yerr=[p["table_mm_sd"] for p in pts],
        fmt="o-",
        color="tab:blue",
        label="with VF",
    )
    for p in pts:
        ax1.annotate(
            f"{p['value']:g}",
            (p["task_time_s"], p["table_mm"]),
            fontsize=7,
            xytext=(4, 4),
            textcoords="offset points",
        )
    w = res["without_vf"]
    ax1.errorbar(
        [w["task_time_s"]],
        [w["table_mm"]],
        xerr=[w["task_time_s_sd"]],
        yerr=[w["table_mm_sd"]],
        fmt="s",
        color="tab:red",
        label="without VF",
    )
    ax1.set_xlabel("task time (s)")
    ax1.set_ylabel("table metric (mm)")
    ax1.set_title(
        f"{cfg['task']}: deviation against task time ({cfg['gain']} labelled)", fontsize=9
    )
    ax1.legend(fontsize=8)
    vals = [p["value"] for p in pts]
    ax2.errorbar(vals, y, yerr=[p["table_mm_sd"] for p in pts], fmt="o-", color="tab:blue")
    ax2.axhline(w["table_mm"], color="tab:red", ls="--", lw=1, label="without VF")
    positive = all(v > 0 for v in vals)
    if positive and max(vals) / min(vals) > 20:
        ax2.set_xscale("log")
    ax2.set_xlabel(cfg["gain"])
    ax2.set_ylabel("table metric (mm)")
    ax2.legend(fontsize=8)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
