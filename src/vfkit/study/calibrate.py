"""Calibration of the operator population on the seed's **without-VF** columns only.

Each of the seed's six users has skill parameters drawn once from the population and frozen
(speed, visual delay, correction gain, tremor, depth bias: :func:`skill_of`), and three
perception parameters fitted so that the simulated
without-VF table metric of each task matches that user's mean in Tables IV.2–IV.4:

- ``depth_sd`` (the depth error's drift) to the plane task's mean plane deviation;
- ``lateral_sd`` (the in-plane error across the path) to the curve task's weighted deviation,
  less its plane part;
- ``within_lateral_sd`` (the in-plane error in the within task, where the operator keeps
  inside a boundary rather than on a line) to the within task's weighted deviation, less its
  plane part.

The fit is a fixed-point iteration on simulated trials with common random numbers (the same
trial seeds every round, so a round's change is the parameters' alone): the two spreads are
scaled by target / simulated; the other tasks' plane part is taken from the same round.
Everything that acts only with a fixture on — the hand's yield to force feedback
(``arm_stiffness``), the fixture gains — is never touched: the with-VF columns are a
prediction.

Users beyond six are drawn from the population: a log-normal fitted to the six users' depth
and both lateral parameters (:func:`population_users`).

``vfkit calibrate`` runs the fit and writes ``calibration.json``; the shipped one
(``vfkit/study/data/calibration.json``) is what ``vfkit study`` uses.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from importlib import resources
from pathlib import Path

import numpy as np

from vfkit.study.operator import OperatorParams
from vfkit.study.stats import seed_table_data
from vfkit.study.trial import TrialSpec, run_trial

FITTED = ("depth_sd", "lateral_sd", "within_lateral_sd")


def seed_targets(trials: tuple[int, ...] | None = None) -> dict[int, dict[str, float]]:
    """Per user, each task's mean table metric without VF (mm) in the seed's tables, over
    its ``trials`` (1-based trial numbers; None: all five)."""
    if trials is not None and (not trials or any(k not in range(1, 6) for k in trials)):
        raise ValueError(f"the seed's trials are numbered 1-5, got {tuple(trials)}")
    data = seed_table_data()
    out: dict[int, dict[str, float]] = {}
    for (task, user), d in data.items():
        x = np.asarray(d["without"], dtype=float)
        if trials is not None:
            x = x[[k - 1 for k in trials]]
        out.setdefault(user, {})[task] = float(np.mean(x))
    return out


def seed_chains(ideal: bool = False) -> list:
    """The seed users' sensing chains (users 1–6 of a default study, seed 0:
    :func:`vfkit.study.protocol.sessions`), as the calibration simulates them; Nones for
    the ideal chain."""
    from vfkit.study.protocol import StudyConfig, sessions

    got = None if ideal else sessions(StudyConfig(users=6, seed=0))
    return [None] * 6 if got is None else [c for c, _ in got]


def _simulate(params: OperatorParams, trials: int, seconds: float, seed: int, chain=None) -> dict:
    """Mean metrics per task of ``trials`` simulated without-VF trials through the sensing
    chain ``chain`` (:class:`vfkit.study.chain.Session`; None: ideal), and the table metric's
    SD over them (``table_sd_mm``; NaN for one trial)."""
    out = {}
    for task in ("plane", "curve", "within"):
        ms = [
            run_trial(TrialSpec(task, 0, k, "no_vf", seed + 97 * k, seconds, params, chain=chain))
            for k in range(1, trials + 1)
        ]
        out[task] = {
            key: float(np.mean([m[key] for m in ms]))
            for key in ms[0]
            if isinstance(ms[0][key], float)
        }
        tm = [m["table_mm"] for m in ms]
        out[task]["table_sd_mm"] = float(np.std(tm, ddof=1)) if len(tm) > 1 else float("nan")
    return out


def calibrate_user(
    target: dict[str, float],
    rounds: int = 5,
    trials: int = 3,
    seconds: float = 30.0,
    seed: int = 0,
    start: OperatorParams | None = None,
    progress: Callable[[str], None] | None = None,
    chain=None,
) -> tuple[OperatorParams, dict]:
    """Fit one user's perception parameters to ``target`` (task → without-VF mean, mm),
    simulated through ``chain`` (None: the ideal chain); returns the parameters and the last
    round's simulated means."""
    p = start or OperatorParams()
    sim: dict = {}
    for r in range(rounds + 1):
        sim = _simulate(p, trials, seconds, seed, chain)  # common random numbers across rounds
        if r == rounds:  # the fit's own result, after the last update
            break
        plane_sim = sim["plane"]["mean_dev_plane_mm"]
        depth = p.depth_sd * _ratio(target["plane"], plane_sim)
        # the curve and within tasks: what the plane part leaves to the curve part
        curve_part = sim["curve"]["mean_dev_curve_mm"]
        curve_goal = target["curve"] - 0.75 * sim["curve"]["mean_dev_plane_mm"]
        lateral = p.lateral_sd * _ratio(max(curve_goal, 0.05), curve_part)
        out_part = sim["within"]["mean_dev_curve_mm"]
        out_goal = target["within"] - 0.75 * sim["within"]["mean_dev_plane_mm"]
        w = p.within_lateral_sd if p.within_lateral_sd is not None else p.lateral_sd
        within = w * _ratio(max(out_goal, 0.02), max(out_part, 0.02))
        p = p.model_copy(
            update={
                "depth_sd": float(np.clip(depth, 1e-4, 0.05)),
                "lateral_sd": float(np.clip(lateral, 1e-4, 0.05)),
                "within_lateral_sd": float(np.clip(within, 1e-4, 0.05)),
            }
        )
        if progress is not None:
            progress(
                f"round {r + 1}/{rounds}: plane {plane_sim:.2f}/{target['plane']:.2f} mm, "
                f"curve {sim['curve']['table_mm']:.2f}/{target['curve']:.2f} mm, "
                f"within {sim['within']['table_mm']:.2f}/{target['within']:.2f} mm"
            )
    return p, sim


def _ratio(goal: float, now: float) -> float:
    """The multiplicative step towards ``goal`` (the metric grows about linearly with the
    spread of the error that drives it), limited to a factor of 4 per round."""
    return float(np.clip(max(goal, 1e-6) / max(now, 1e-6), 0.25, 4.0))


def skill_of(user: int) -> OperatorParams:
    """Seed user ``user``'s skill parameters: a frozen draw from the population
    (:func:`~vfkit.study.operator.draw_skill`), before the perception parameters are fitted."""
    from vfkit.study.operator import draw_skill

    return OperatorParams(**draw_skill(np.random.default_rng([user, 13])))


def _fit(job: tuple) -> tuple[OperatorParams, dict]:
    target, rounds, trials, seconds, seed, user, chain = job
    return calibrate_user(target, rounds, trials, seconds, seed, start=skill_of(user), chain=chain)


def calibrate(
    rounds: int = 5,
    trials: int = 3,
    seconds: float = 30.0,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
    workers: int | None = None,
    on_trials: tuple[int, ...] | None = None,
    ideal_chain: bool = False,
) -> dict:
    """Fit every seed user (see the module docstring) through the study's sensing chain
    (:func:`seed_chains`; ``ideal_chain``: none); returns the calibration record.
    ``on_trials``: fit on the means of these seed trials only (1-based; None: all five)."""
    targets = seed_targets(on_trials)
    users = {}
    chains = seed_chains(ideal_chain)
    jobs = [
        (targets[u], rounds, trials, seconds, seed + u, u, chains[u - 1]) for u in sorted(targets)
    ]
    fitted = _pool_map(_fit, jobs, workers)
    for user, (p, sim) in zip(sorted(targets), fitted, strict=True):
        if progress is not None:
            progress(
                f"user {user}: "
                + ", ".join(f"{t} {sim[t]['table_mm']:.2f}/{targets[user][t]:.2f} mm" for t in sim)
            )
        users[str(user)] = {
            "params": p.model_dump(),
            "target_mm": targets[user],
            "simulated_mm": {t: sim[t]["table_mm"] for t in sim},
        }
    on = "the seed's without-VF columns (Tables IV.2-IV.4)"
    if on_trials is not None:
        on += f", trials {', '.join(map(str, on_trials))}"
    return {
        "fitted": list(FITTED),
        "on": on,
        "rounds": rounds,
        "trials_per_round": trials,
        "seconds": seconds,
        "seed": seed,
        "chain": "ideal" if ideal_chain else "the study's default (vfkit.study.chain)",
        "users": users,
    }


def load_calibration(path: str | Path | None = None) -> dict:
    """A calibration record (default: the one shipped with vfkit)."""
    if path is None:
        text = resources.files("vfkit").joinpath("study/data/calibration.json").read_text()
    else:
        text = Path(path).read_text()
    return json.loads(text)


def population_users(n: int, seed: int = 0, calibration: dict | None = None) -> list:
    """Operators for users 1..n: the calibrated seed users first (1–6), then users drawn
    from the population fitted to them (seeded by ``seed``)."""
    cal = calibration or load_calibration()
    base = [
        OperatorParams(**cal["users"][str(u)]["params"]) for u in sorted(map(int, cal["users"]))
    ]
    out = base[:n]
    if n > len(base):
        rng = np.random.default_rng([seed, 11])
        logs = np.log([[getattr(b, k) for k in FITTED] for b in base])  # (6, 3)
        mu, cov = logs.mean(axis=0), np.cov(logs, rowvar=False)
        from vfkit.study.operator import draw_skill

        for _ in range(n - len(base)):
            draw = np.exp(rng.multivariate_normal(mu, cov))
            upd = {k: float(v) for k, v in zip(FITTED, draw, strict=True)}
            out.append(OperatorParams(**draw_skill(rng), **upd))
    return out


def _pool_map(fn: Callable, jobs: list, workers: int | None) -> list:
    """``fn`` over ``jobs`` in spawned processes (one per core, at most one per job)."""
    import concurrent.futures as cf
    import multiprocessing as mp
    import os

    n = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    from vfkit.study.workers import die_with_parent

    ctx = mp.get_context("spawn")
    with cf.ProcessPoolExecutor(n, mp_context=ctx, initializer=die_with_parent) as pool:
        return list(pool.map(fn, jobs))


def _predict(job: tuple) -> dict:
    params, trials, seconds, seed, chain = job
    return _simulate(OperatorParams(**params), trials, seconds, seed, chain)


def holdout(
    fit: tuple[int, ...] = (1, 2, 3),
    test: tuple[int, ...] = (4, 5),
    rounds: int = 5,
    trials: int = 3,
    predict_trials: int = 10,
    seconds: float = 30.0,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
    workers: int | None = None,
) -> dict:
    """Identifiability, out of sample: the population calibrated on the seed's trials ``fit``
    only, then ``predict_trials`` fresh simulated trials per user and task (other seeds than
    the fit's) against the seed's held-out trials ``test``. Per user and task: the predicted
    and the held-out mean (mm), the error, the held-out mean's standard error from the seed's
    own trial-to-trial spread over all five trials (what two trials can pin down), and the
    simulated against the seed's per-trial SD."""
    if set(fit) & set(test) or not fit or not test:
        raise ValueError(f"fit {fit} and test {test} trials must be disjoint and not empty")
    cal = calibrate(rounds, trials, seconds, seed, progress, workers, on_trials=fit)
    data = seed_table_data()
    users = sorted(map(int, cal["users"]))
    chains = seed_chains()
    jobs = [
        (cal["users"][str(u)]["params"], predict_trials, seconds, seed + 1000 + u, chains[u - 1])
        for u in users
    ]
    sims = _pool_map(_predict, jobs, workers)
    rows = []
    for u, sim in zip(users, sims, strict=True):
        for task in ("plane", "curve", "within"):
            x = np.asarray(data[(task, u)]["without"], dtype=float)
            held = float(np.mean(x[[k - 1 for k in test]]))
            sd = float(np.std(x, ddof=1))
            se = sd / np.sqrt(len(test))
            pred = float(sim[task]["table_mm"])
            rows.append(
                {
                    "user": u,
                    "task": task,
                    "fit_mm": cal["users"][str(u)]["target_mm"][task],
                    "predicted_mm": pred,
                    "held_out_mm": held,
                    "error_mm": pred - held,
                    "held_out_se_mm": se,
                    "within_2se": bool(abs(pred - held) <= 2 * se),
                    "seed_sd_mm": sd,
                    "simulated_sd_mm": float(sim[task]["table_sd_mm"]),
                }
            )
    return {"fit_trials": list(fit), "test_trials": list(test), "calibration": cal, "rows": rows}
