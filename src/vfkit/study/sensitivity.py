"""Sensitivity of the with-VF prediction to what the seed does not print: one parameter at a
time over its plausible range, the others at the study's values, over a reduced population.

Every value the seed leaves open is a choice (docs/study.md lists them); a prediction at one
choice is a point, the honest prediction is the band the choices span. For each parameter
of :data:`PARAMETERS` and each of its values, every user does ``trials`` trials of each task
it acts on with the fixture on (the same trial seeds for every value: common random numbers,
so a difference between values is the parameter's). Only with-VF trials are run: without the
fixture none of these parameters acts. Reported per task: the mean table metric at each
value, the band over all values, and the seed's with-VF mean beside it. Trial files go to
``DIR/trials`` (resumable, as a study's), the results to ``DIR/sensitivity.json`` and the
figure to ``DIR/sensitivity.png`` (and into ``DIR/report.html`` when a study shares the folder).

The sensing chain (:mod:`vfkit.study.chain`) is swept part by part: the registration's
measurement errors as a multiple of a lab's (:mod:`vfkit.study.registration`), the
controller's kinematic error, the marker's lever arm (a multiple of the study's offset), and
the hand's rotation that the lever turns into tracked motion. A parameter's study value is
the same trial for every parameter (one file, run once).
"""

from __future__ import annotations

import json
import os
import textwrap
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydantic import Field

from vfkit._config import ConfigModel
from vfkit.study.protocol import (
    TASKS,
    StudyConfig,
    run_planned,
    sessions,
    strict,
    trial_seed,
)

#: name → (what it is, the tasks it acts on, the fixture gains it sets, its values, the
#: study's value, why this range).
PARAMETERS: dict[str, dict] = {
    "deadband_mm": {
        "label": "deadband on û and v̂, ε_π = ε_c (mm)",
        "tasks": ("plane", "curve", "within"),
        "gains": {
            "plane": ("eps_plane",),
            "curve": ("eps_plane", "eps_curve"),
            "within": ("eps_plane", "eps_curve"),
        },
        "values": (1.0, 1.5, 2.0, 2.5, 3.0),
        "scale": 1e-3,
        "default": 1.0,
        "why": "unprinted; Appendix B's hard floor is 1 mm, 3 mm a generous upper guess",
    },
    "within_k_tau": {
        "label": "within task's K_τ on the plane normal (-)",
        "tasks": ("within",),
        "gains": {"within": ("plane_k_tau",)},
        "values": (0.0, 0.05, 0.1, 0.2, 0.3),
        "scale": 1.0,
        "default": 0.1,
        "why": "printed as '–' in Table IV.1; 0 (rigid) to three times the other tasks' 0.1",
    },
    "registration": {
        "label": "registration error (× a lab's: the PUMA's and the Vicra's specifications)",
        "tasks": ("plane", "curve", "within"),
        "chain": "scale",
        "values": (0.0, 1.0, 2.0, 4.0, 8.0),
        "scale": 1.0,
        "default": 1.0,
        "why": "never described by the seed; 1: 8 fiducials about the task by the specs, "
        "larger: a poorer registration (fewer or clustered fiducials, a tip calibration error)",
    },
    "kinematic_error_mm": {
        "label": "controller's kinematic error before registration (mm RMS)",
        "tasks": ("plane", "curve", "within"),
        "chain": "kinematic_mm",
        "values": (0.0, 0.5, 1.0, 2.0, 4.0),
        "scale": 1.0,
        "default": 2.0,
        "why": "the seed used the nominal DH table; published PUMA 560 calibrations start from "
        "a few mm and leave a few tenths of a mm",
    },
    "marker_lever": {
        "label": "marker's offset from the tip (× the study's 40 mm off axis, 60 mm up)",
        "tasks": ("plane", "curve", "within"),
        "chain": "marker",
        "values": (0.0, 0.5, 1.0, 1.5, 2.0),
        "scale": 1.0,
        "default": 1.0,
        "why": "the seed says only that a passive marker was mounted on the tool",
    },
    "tracker_systematic": {
        "label": "tracker error fixed over its volume (share of the Vicra's mean square)",
        "tasks": ("plane", "curve", "within"),
        "chain": "systematic",
        "values": (0.0, 0.25, 0.5, 0.75, 1.0),
        "scale": 1.0,
        "default": 0.0,
        "why": "NDI prints only the total 0.25 mm RMS; 0: all frame-to-frame noise, 1: all a "
        "fixed error over the volume",
    },
    "tilt_deg": {
        "label": "hand's rotation passed through to the tool (deg RMS per axis)",
        "tasks": ("plane", "curve", "within"),
        "operator": "tilt_sd",
        "values": (0.0, 0.5, 1.0, 2.0, 4.0),
        "scale": float(np.pi / 180.0),
        "default": 1.0,
        "why": "the seed passes the Omega 7's orientation through and never measured it; "
        "unsourced, 0 (a still wrist) to 4 degrees",
    },
    "within_overshoot": {
        "label": "within task: the reach past the rim (fraction of the radius)",
        "tasks": ("within",),
        "operator": "overshoot",
        "values": (0.0, 0.03, 0.06, 0.1, 0.15),
        "scale": 1.0,
        "default": 0.03,
        "why": "the operator's intent, unsourced: the seed says only to stay inside; with VF "
        "only (the without-VF columns were fitted at 0.03)",
    },
    "k_stiffness": {
        "label": "force feedback stiffness K_stiffness (N/m; 0: off)",
        "tasks": ("plane", "curve", "within"),
        "gains": {t: ("force_stiffness",) for t in ("plane", "curve", "within")},
        "values": (0.0, 250.0, 500.0, 1000.0, 2000.0),
        "scale": 1.0,
        "default": 500.0,
        "why": "unprinted, and whether force feedback was on is not said",
    },
}


class SensitivityConfig(ConfigModel):
    """The reduced population the sensitivity runs over."""

    users: int = Field(6, ge=1, le=1000)
    trials: int = Field(2, ge=1, le=100)
    seconds: float = Field(30.0, gt=0.0, le=600.0)
    seed: int = Field(0, ge=0)


def _chains(cfg: SensitivityConfig, name: str, v: float) -> list:
    """Each user's sensing chain at value ``v`` of parameter ``name`` (the study's chain
    for the other parameters)."""
    study = StudyConfig(users=cfg.users, seed=cfg.seed)
    part = PARAMETERS[name].get("chain")
    if part == "scale":
        got = sessions(study.model_copy(update={"registration": "ideal" if v == 0 else "lab"}), v)
    elif part == "kinematic_mm":
        got = sessions(study, kinematic_mm=v)
    elif part == "marker":
        got = sessions(study, marker_mm=tuple(v * x for x in study.marker_mm))
    elif part == "systematic":
        got = sessions(study, systematic=v)
    else:
        got = sessions(study)
    return [None] * cfg.users if got is None else [c for c, _ in got]


def plan_sensitivity(cfg: SensitivityConfig) -> list:
    """Every with-VF trial of the sensitivity, with its parameter's value set."""
    from vfkit.study.calibrate import population_users
    from vfkit.study.trial import TrialSpec, study_scene

    users = population_users(cfg.users, cfg.seed)
    scene = study_scene()
    specs, chains, names = [], {}, set()

    def add(spec: TrialSpec) -> None:  # the study's values are one trial for every parameter
        if spec.name not in names:
            names.add(spec.name)
            specs.append(spec)

    for name, p in PARAMETERS.items():
        for v in p["values"]:
            default = v == p["default"]  # the study's value: one trial for every parameter
            key = (p.get("chain"), None if default else v)
            if key not in chains:
                chains[key] = _chains(cfg, name, v if p.get("chain") else 0.0)
            for task in p["tasks"]:
                gains = {g: float(v) * p["scale"] for g in p.get("gains", {}).get(task, ())}
                if default and all(
                    np.isclose(scene.fixtures[task].gains()[g], x) for g, x in gains.items()
                ):
                    gains = {}
                op = p.get("operator")
                for user in range(1, cfg.users + 1):
                    params = users[user - 1]
                    if op is not None and not default:
                        params = params.model_copy(update={op: float(v) * p["scale"]})
                    for k in range(1, cfg.trials + 1):
                        add(
                            TrialSpec(
                                task,
                                user,
                                k,
                                "vf",
                                trial_seed(cfg.seed, user, task, "vf", k),
                                cfg.seconds,
                                params,
                                gains=gains or None,
                                kind="sens" if default else f"sens_{name}_{v:g}",
                                chain=chains[key][user - 1],
                            )
                        )
    return specs


def run_sensitivity(
    cfg: SensitivityConfig,
    out: str | Path,
    workers: int | None = None,
    ray_address: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Run (or resume) the sensitivity in ``out``; returns (and writes) its results."""
    from vfkit.study.stats import seed_table_data

    out = Path(out)
    specs = plan_sensitivity(cfg)
    results = run_planned(
        specs, out, "sensitivity_config.json", cfg.model_dump(), workers, ray_address, progress
    )
    seed = seed_table_data()
    seed_with = {
        t: float(np.mean([seed[(t, u)]["with"].mean() for u in range(1, 7)])) for t in TASKS
    }
    params = {}
    for name, p in PARAMETERS.items():
        points = []
        for v in p["values"]:
            row = {"value": float(v)}
            for task in p["tasks"]:
                kind = "sens" if v == p["default"] else f"sens_{name}_{v:g}"
                mine = [
                    results[s.name]["table_mm"] for s in specs if (s.kind, s.task) == (kind, task)
                ]
                row[task] = float(np.mean(mine))
            points.append(row)
        params[name] = {k: p[k] for k in ("label", "tasks", "default", "why")} | {"points": points}
    band = {}
    for task in TASKS:
        vals = [pt[task] for p in params.values() for pt in p["points"] if task in pt]
        band[task] = {"low_mm": min(vals), "high_mm": max(vals), "seed_with_mm": seed_with[task]}
    res = {"config": cfg.model_dump(), "parameters": params, "band": band}
    tmp = out / "sensitivity.json.partial"
    tmp.write_text(json.dumps(strict(res), indent=1, allow_nan=False))
    os.replace(tmp, out / "sensitivity.json")
    _plot(res, out / "sensitivity.png")
    return res


def _plot(res: dict, path: Path) -> None:
    """One panel per parameter and task: the predicted with-VF mean over the parameter's
    values (the study's value marked), the seed's with-VF mean dashed."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = list(res["parameters"])
    fig = Figure(figsize=(10, 2.8 * len(names)), dpi=100)
    FigureCanvasAgg(fig)
    for i, name in enumerate(names):
        p = res["parameters"][name]
        for j, task in enumerate(TASKS):
            ax = fig.add_subplot(len(names), len(TASKS), i * len(TASKS) + j + 1)
            if task not in p["tasks"]:
                ax.set_axis_off()
                continue
            x = [pt["value"] for pt in p["points"]]
            y = [pt[task] for pt in p["points"]]
            ax.plot(x, y, "o-", color="tab:blue", label="predicted with VF")
            d = p["points"][x.index(p["default"])][task] if p["default"] in x else None
            if d is not None:
                ax.plot([p["default"]], [d], "s", color="tab:red", label="the study's value")
            ax.axhline(res["band"][task]["seed_with_mm"], ls="--", color="k", label="seed")
            ax.set_xlabel(textwrap.fill(p["label"], 42), fontsize=7)  # three to a row
            ax.set_ylabel(f"{task} (mm)", fontsize=8)
            ax.set_ylim(bottom=0)
            ax.tick_params(labelsize=7)
            if i == 0 and j == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
