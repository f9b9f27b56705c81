"""The seed's protocol (Chapter IV) in silico: per user and task, K trials without and K with
the task's fixture, in a randomised order that is recorded; one Parquet file per trial;
resumable; in parallel on the local cores or on a Ray cluster; the same numbers for the same
seed however many workers run it.

Layout of a study folder::

    DIR/study.json            the manifest: settings, every trial (name, seed, order), version
    DIR/trials/NAME.parquet   one per finished trial (docs/recording.md + tracker columns)
    DIR/results.json          per-trial metrics and the per-task, per-user tests

A trial file appears only when its trial has finished (written whole, then renamed), so a
study killed half-way and run again on the same folder skips the trials already written and
reruns the others; its results equal an uninterrupted run's.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from vfkit._config import ConfigModel
from vfkit.study.chain import KINEMATIC_RMS, MARKER_OFFSET
from vfkit.study.operator import OperatorParams
from vfkit.study.trial import CONDITIONS, TrialSpec, run_trial

TASKS = ("plane", "curve", "within")
MANIFEST_VERSION = 1


class StudyConfig(ConfigModel):
    """The study's settings (the seed's: 6 users × 3 tasks × (5 + 5) trials of 30 s)."""

    users: int = Field(6, ge=1, le=1000)
    trials: int = Field(5, ge=2, le=100)  # per condition, per task, per user
    seconds: float = Field(30.0, gt=0.0, le=600.0)  # simulated seconds per trial
    seed: int = Field(0, ge=0)
    record_rate: float = Field(20.0, gt=0.0, le=1000.0)  # Hz, rows of each trial file
    scene: str | None = None  # a scene .toml (None: the packaged seed tasks)
    contour: str | None = None  # a contour.json: the drawn region as plane and curve
    # "seed": per user, the tasks in the seed's order, five trials without then five with
    # (Chapter IV); "random": the tasks in a random order, the conditions shuffled together;
    # "counterbalanced" (for real participants): the tasks' order from a balanced Latin
    # square over the participants, and which condition comes first alternating
    order: Literal["seed", "random", "counterbalanced"] = "seed"
    # the participants' IDs, user 1 first (None: the users' numbers); recorded with each
    # trial and test
    participants: list[Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,40}$")]] | None = None
    # the sensing chain (vfkit.study.chain): the tracker-to-robot registration, "lab"
    # (fiducials touched and fitted with the PUMA's and the Vicra's errors, one draw per
    # participant's session; vfkit.study.registration) or "ideal" (the same fit without
    # measurement errors); the controller's kinematic error (mm RMS before registration;
    # 0: the model is the robot); the tracked marker's offset from the tip (mm, tool frame)
    registration: Literal["ideal", "lab"] = "lab"
    kinematic_error_mm: float = Field(KINEMATIC_RMS * 1e3, ge=0.0, le=20.0)
    marker_mm: tuple[float, float, float] = tuple(1e3 * x for x in MARKER_OFFSET)
    # the share of the Vicra's mean-square error that is a fixed field over its volume (one
    # Vicra per study seed); the rest is frame-to-frame noise (0: all noise)
    tracker_systematic: float = Field(0.0, ge=0.0, le=1.0)
    # the master across a link of this round trip (ms): the simulated hand on a simulated
    # master, the passivity layer on (vfkit.teleop.bilateral); None: the seed's rig, the
    # operator model's hand on the station's master directly
    delay_ms: float | None = Field(None, ge=0.0, le=2000.0)

    @field_validator("marker_mm")
    @classmethod
    def _marker_on_the_tool(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(math.isfinite(x) and abs(x) <= 300.0 for x in v):
            raise ValueError(f"marker_mm must be 3 finite offsets within 300 mm, got {v}")
        return v

    @property
    def ideal_chain(self) -> bool:
        """Whether the tracker sees the tip itself through the identity (no sensing chain)."""
        return (
            self.registration == "ideal"
            and self.kinematic_error_mm == 0.0
            and not any(self.marker_mm)
            and self.tracker_systematic == 0.0
        )

    @model_validator(mode="after")
    def _participants_match(self) -> StudyConfig:
        p = self.participants
        if p is not None and (len(p) != self.users or len(set(p)) != len(p)):
            raise ValueError(
                f"participants needs {self.users} different IDs (one per user), got {len(p)}"
                + (" with a repeat" if len(set(p)) != len(p) else "")
            )
        return self


#: The settings of no sensing chain (:attr:`StudyConfig.ideal_chain`): a live study's, where
#: the rig itself is the chain, and ``vfkit study --ideal-chain``.
IDEAL_CHAIN = {
    "registration": "ideal",
    "kinematic_error_mm": 0.0,
    "marker_mm": (0.0, 0.0, 0.0),
    "tracker_systematic": 0.0,
}


def trial_seed(seed: int, user: int, task: str, condition: str, trial: int) -> int:
    """The trial's own seed: a function of the study seed and the trial's identity only, so
    the numbers do not depend on which worker runs it, or when. Trial k without and trial k
    with the fixture share it (the same operator draws: common random numbers), which is
    what makes the paired test's pairing meaningful; ``condition`` is taken for the record."""
    if condition not in CONDITIONS:
        raise ValueError(f"condition must be one of {CONDITIONS}, got {condition!r}")
    key = [seed, user, TASKS.index(task), trial]
    return int(np.random.SeedSequence(key).generate_state(1)[0])


def _scene_source(config: StudyConfig) -> tuple[str | None, str | None]:
    """The scene's source for the trials: (TOML or JSON text, its folder), (None, None) for
    the packaged seed tasks; checked for what the tasks need."""
    if config.scene is None and config.contour is None:
        return None, None
    from vfkit.study.trial import study_scene

    text, base = None, None
    if config.scene is not None:
        from vfkit.scene import scene_file

        p = scene_file(config.scene)
        try:
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise ValueError(f"cannot read scene file {p}: {e}") from None
        base = str(p.parent.resolve())
    if config.contour is not None:  # the drawn region replaces the plane and the curve
        from vfkit.specify import load_contour, scene_data_with_contour

        spec = study_scene(text, base).spec.model_dump(mode="json", exclude_none=True)
        contour = load_contour(config.contour)
        if contour.surface is not None:
            raise ValueError(
                f"{config.contour} lies on a curved surface; the study's tasks and metrics "
                "are planar. Run the tasks on curved tissue with `vfkit dome`"
            )
        text = json.dumps(scene_data_with_contour(spec, contour))
    study_scene(text, base)  # refuses what the tasks cannot use, by name
    return text, base


def plan(config: StudyConfig, params: list[OperatorParams] | None = None) -> list[TrialSpec]:
    """Every trial of the study, in each user's order (``config.order``): the seed's (the
    tasks as Chapter IV lists them, K trials without the fixture, then K with), or random
    (the tasks in a random order, the K + K trials of both conditions shuffled together).
    In silico the order is cosmetic: a trial's seed depends on its identity only and the
    operator model neither learns nor tires, so only the recorded ``order`` differs.
    ``params[u - 1]``: user u's operator (default: the population's calibrated users)."""
    if params is None:
        from vfkit.study.calibrate import population_users

        params = population_users(config.users, config.seed)
    if len(params) < config.users:
        raise ValueError(f"{config.users} users need as many operators, got {len(params)}")
    text, base = _scene_source(config)
    specs: list[TrialSpec] = []
    chains = sessions(config)
    for user in range(1, config.users + 1):
        rng = np.random.default_rng([config.seed, user, 7])
        order = 0
        for task, block in _user_order(config, user, rng):
            for cond, k in block:
                order += 1
                specs.append(
                    TrialSpec(
                        str(task),
                        user,
                        k,
                        cond,
                        trial_seed(config.seed, user, str(task), cond, k),
                        config.seconds,
                        params[user - 1],
                        order,
                        text,
                        base,
                        chain=None if chains is None else chains[user - 1][0],
                        delay_ms=config.delay_ms,
                    )
                )
    return specs


def sessions(
    config: StudyConfig,
    scale: float = 1.0,
    kinematic_mm: float | None = None,
    marker_mm: tuple[float, float, float] | None = None,
    systematic: float | None = None,
) -> list | None:
    """Each participant's sensing chain (:class:`vfkit.study.chain.Session`) with its
    registration's report (:class:`vfkit.study.registration.Registration`), as pairs; None
    for the ideal chain (:attr:`StudyConfig.ideal_chain`). The robot's kinematic error is
    one draw per study seed (one PUMA), the registration one per participant's session,
    about the task's centre, its measurement errors × ``scale`` (0 for "ideal").
    ``kinematic_mm``, ``marker_mm`` and ``systematic`` replace the config's (a sensitivity
    sweep). The tracker's fixed error field is one draw per study seed (one Vicra)."""
    kin = config.kinematic_error_mm if kinematic_mm is None else kinematic_mm
    marker = config.marker_mm if marker_mm is None else marker_mm
    f = config.tracker_systematic if systematic is None else systematic
    if config.registration == "ideal" and kin == 0.0 and not any(marker) and f == 0.0:
        return None
    from vfkit.study.chain import Session, kinematic_deltas, tracker_field
    from vfkit.study.registration import TRACKER_RMS, register
    from vfkit.study.trial import study_scene

    if config.registration == "ideal":
        scale = 0.0
    scene = study_scene(*_scene_source(config))
    centre, pc = np.asarray(scene.planes["table"].origin, dtype=float), scene.plant
    deltas = kinematic_deltas(np.random.default_rng([config.seed, 37]), kin * 1e-3, pc, centre)
    deltas = None if kin == 0.0 else deltas
    m = None if not any(marker) else tuple(float(x) * 1e-3 for x in marker)
    field = tracker_field(np.random.default_rng([config.seed, 41]), TRACKER_RMS * f**0.5)
    noise = None if f == 0.0 else TRACKER_RMS * (1.0 - f) ** 0.5
    out = []
    for user in range(1, config.users + 1):
        rng = np.random.default_rng([config.seed, user, 31])
        rms = TRACKER_RMS if noise is None else noise
        reg = register(
            rng, centre, scale, tracker_rms=rms, deltas=deltas, marker=m, field=field, plant=pc
        )
        kin_t = None if deltas is None else tuple(float(x) for x in deltas.ravel())
        out.append((Session(tuple(reg.as_list()), kin_t, m, field, noise), reg))
    return out


#: A balanced Latin square (Williams) for the three tasks: its three rows and their
#: mirror images, so that over every six participants each task comes first, second and
#: third twice, and each task follows each other task equally often.
TASK_SQUARE = ((0, 1, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0), (0, 2, 1), (1, 0, 2))


def _user_order(config: StudyConfig, user: int, rng: np.random.Generator) -> list:
    """User ``user``'s tasks in order, each with its (condition, trial) block in order."""
    k_all = range(1, config.trials + 1)
    if config.order == "random":
        out = []
        for task in rng.permutation(TASKS):
            block = [(c, k) for c in CONDITIONS for k in k_all]
            out.append((str(task), [block[i] for i in rng.permutation(len(block))]))
        return out
    if config.order == "seed":
        return [(task, [(c, k) for c in CONDITIONS for k in k_all]) for task in TASKS]
    # counterbalanced: the square's row; the first condition without the fixture for its three
    # rows and with it for their mirrors (so each task, in each place, meets each condition
    # first once in every six participants), swapped in the next six
    i = user - 1
    without_first = (i % len(TASK_SQUARE) < 3) != ((i // len(TASK_SQUARE)) % 2 == 1)
    conds = CONDITIONS if without_first else CONDITIONS[::-1]
    row = TASK_SQUARE[i % len(TASK_SQUARE)]
    return [(TASKS[j], [(c, k) for c in conds for k in k_all]) for j in row]


def _manifest(config: StudyConfig, specs: list[TrialSpec]) -> dict:
    import hashlib

    from vfkit import __version__

    text = specs[0].scene_text if specs else None
    return {
        "manifest_version": MANIFEST_VERSION,
        "vfkit_version": __version__,
        "config": config.model_dump(mode="json"),
        "scene_sha256": None if text is None else hashlib.sha256(text.encode()).hexdigest(),
        "trials": [{**s.identity(), "operator": s.params.model_dump()} for s in specs],
    }


def strict(x: object) -> object:
    """``x`` with every non-finite float as None: strict JSON (a test that cannot be done,
    such as the across-user test of a one-user study, is null, not NaN)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: strict(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [strict(v) for v in x]
    return x


def _write_json(path: Path, data: object) -> None:
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(json.dumps(strict(data), indent=1, allow_nan=False))
    os.replace(tmp, path)


def _done(path: Path, spec: TrialSpec | None = None) -> dict | None:
    """The metrics of a finished trial file, or None if it is missing, unreadable, faulted,
    or not the trial ``spec`` describes (another seed, length, gains or operator): such a
    file is rerun, never trusted."""
    if not path.is_file():
        return None
    try:
        from vfkit.station.recording import read_recording

        _, meta = read_recording(path)
    except Exception:  # noqa: BLE001 - a damaged file is rerun, never trusted
        return None
    m = meta.get("metrics")
    if not isinstance(m, dict) or m.get("fault") is not None:
        return None
    if spec is not None:
        want = {
            "task": spec.task,
            "user": spec.user,
            "trial": spec.trial,
            "condition": spec.condition,
            "seed": spec.seed,
            "seconds": spec.seconds,
        }
        if any(meta.get(k) != v for k, v in want.items()):
            return None
        if (meta.get("operator") or None) != (spec.params.model_dump() if spec.params else None):
            return None
        if spec.gains and any(meta.get("gains", {}).get(g) != v for g, v in spec.gains.items()):
            return None
        if meta.get("chain") != (None if spec.chain is None else spec.chain.as_dict()):
            return None
    return m


def pending(specs: list[TrialSpec], out: Path, record_rate: float) -> tuple[dict, list]:
    """The metrics of the trials already written in ``out/trials`` (and trusted, see
    :func:`_done`), and the jobs ``(spec, path, record_rate)`` of the others."""
    results: dict[str, dict] = {}
    todo = []
    for s in specs:
        path = out / "trials" / f"{s.name}.parquet"
        m = _done(path, s)
        if m is not None:
            results[s.name] = m
        else:
            todo.append((s, str(path), record_rate))
    return results, todo


def run_planned(
    specs: list[TrialSpec],
    out: Path,
    manifest: str,
    settings: dict,
    workers: int | None = None,
    ray_address: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, dict]:
    """Run (or resume) planned trials in ``out/trials`` for a sweep-like run whose
    ``settings`` are kept in ``out/manifest`` (another run's folder is refused); returns the
    metrics by trial name. A faulted trial stops the run (it would not be counted)."""
    (out / "trials").mkdir(parents=True, exist_ok=True)
    mpath = out / manifest
    if mpath.exists() and json.loads(mpath.read_text()) != settings:
        raise ValueError(f"{out} holds a run with other settings ({manifest}); use another folder")
    mpath.write_text(json.dumps(settings))
    results, todo = pending(specs, out, 20.0)
    for name, m in execute(todo, workers, ray_address):
        if m.get("fault") is not None:
            raise RuntimeError(f"trial {name} faulted ({m['fault']}); it is not counted")
        results[name] = m
        if progress is not None:
            progress(len(results), len(specs))
    return results


def _work(args: tuple) -> tuple[str, dict]:
    spec, path, rate = args
    return spec.name, run_trial(spec, path=path, record_rate=rate)


def _warm() -> None:
    """A worker's first job: end with the study's process
    (:func:`~vfkit.study.workers.die_with_parent`), and load the compiled kernels before the
    first trial."""
    from vfkit.study.trial import study_scene
    from vfkit.study.workers import die_with_parent

    die_with_parent()
    study_scene()


def execute(todo: list, workers: int | None = None, ray_address: str | None = None):
    """Run trial jobs ``(spec, path, record_rate)``; yields ``(name, metrics)`` as they
    finish: on Ray (``ray_address``), in this process (one worker or one job), or in a pool
    of spawned local processes."""
    if not todo:
        return
    if ray_address is not None:
        yield from _run_ray(todo, ray_address)
    elif (workers or os.cpu_count() or 1) <= 1 or len(todo) <= 1:
        for job in todo:
            yield _work(job)
    else:
        import concurrent.futures as cf
        import multiprocessing as mp

        n = min(workers or os.cpu_count() or 1, len(todo))
        ctx = mp.get_context("spawn")  # no fork of a process holding threads and MuJoCo
        with cf.ProcessPoolExecutor(n, mp_context=ctx, initializer=_warm) as pool:
            yield from pool.map(_work, todo, chunksize=1)


def run_study(
    config: StudyConfig,
    out: str | Path,
    workers: int | None = None,
    ray_address: str | None = None,
    progress: Callable[[int, int, float], None] | None = None,
    params: list[OperatorParams] | None = None,
) -> dict:
    """Run (or resume) the study in folder ``out``; returns the results (also written to
    ``out/results.json``). ``workers``: local processes (default: the CPU count; 1 runs in
    this process). ``ray_address``: run the trials as Ray tasks on that cluster ("auto", or
    "local" for a Ray instance of this machine) instead. ``progress(done, total, eta_s)``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "trials").mkdir(exist_ok=True)
    specs = plan(config, params)
    manifest = _manifest(config, specs)
    mpath = out / "study.json"
    if mpath.exists():
        old = json.loads(mpath.read_text())
        if old.get("vfkit_version") != manifest["vfkit_version"]:
            raise ValueError(
                f"{out} was started with vfkit {old.get('vfkit_version')}; this is vfkit "
                f"{manifest['vfkit_version']}: its trials would mix two versions of the models. "
                "Use another folder (or that version to resume it)"
            )
        same = all(old.get(k) == manifest[k] for k in ("config", "trials", "scene_sha256"))
        if not same:
            raise ValueError(
                f"{out} holds a study with other settings ({old.get('config')}); use another "
                "folder, or the same settings to resume it"
            )
    else:
        _write_json(mpath, manifest)
    results, todo = pending(specs, out, config.record_rate)
    total, t0 = len(specs), time.monotonic()
    done0 = len(results)

    def tick() -> None:
        if progress is not None:
            n = len(results) - done0
            rate = n / max(time.monotonic() - t0, 1e-9)
            left = (total - len(results)) / rate if n else float("nan")
            progress(len(results), total, left)

    tick()
    faulted = []
    for name, m in execute(todo, workers, ray_address):
        if m.get("fault") is not None:  # not counted, no file kept
            faulted.append(f"{name}: {m['fault']}")
            continue
        results[name] = m
        tick()
    if faulted:
        raise RuntimeError(
            f"{len(faulted)} trial(s) faulted and were not counted (the study is resumable "
            "once the cause is fixed): " + "; ".join(faulted[:5])
        )
    res = summarise(specs, results, config.participants)
    chains = sessions(config)
    if chains is not None:  # each session's registration, as a lab would report it
        res["registration"] = [
            {"user": u, "fre_mm": r.fre_mm, "tre_mm": r.tre_mm}
            for u, (_, r) in enumerate(chains, 1)
        ]
    _write_json(out / "results.json", res)
    return res


def _run_ray(todo: list, address: str):
    try:
        import ray
    except ImportError:
        raise RuntimeError("--ray needs Ray: pip install 'ray[default]'") from None
    started = not ray.is_initialized()
    if started:
        if address == "local":  # a Ray instance of this machine, for a test or a laptop
            ray.init(include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        remote = ray.remote(_work)
        pending = [remote.remote(job) for job in todo]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                yield ray.get(ref)
    finally:
        if started:
            ray.shutdown()


def summarise(
    specs: list[TrialSpec], results: dict[str, dict], participants: list[str] | None = None
) -> dict:
    """Per-trial metrics and, per task and user, the table metric's means and tests;
    ``participants[u - 1]``: user u's ID, recorded with its trials and tests."""
    from vfkit.study.stats import group_tests, holm, paired_test, power_analysis, seed_test

    def who(user: int) -> dict:
        return {} if participants is None else {"participant": participants[user - 1]}

    trials = []
    for s in specs:
        m = results[s.name]
        trials.append({**s.identity(), **who(s.user), **m})
    tests = []
    users = sorted({s.user for s in specs})
    for task in TASKS:
        for user in users:
            rows = [t for t in trials if t["task"] == task and t["user"] == user]
            x = [
                t["table_mm"]
                for t in sorted(rows, key=lambda t: t["trial"])
                if t["condition"] == "no_vf"
            ]
            y = [
                t["table_mm"]
                for t in sorted(rows, key=lambda t: t["trial"])
                if t["condition"] == "vf"
            ]
            st, pr = seed_test(x, y), paired_test(x, y)
            tests.append(
                {
                    "task": task,
                    "user": user,
                    **who(user),
                    "mean_without_mm": float(np.mean(x)),
                    "mean_with_mm": float(np.mean(y)),
                    "p_seed_test": st.p,
                    "p_paired": pr.p,
                    "seed_test": st.as_dict(),
                    "paired": pr.as_dict(),
                }
            )
    for entry, p_holm in zip(tests, holm([e["p_seed_test"] for e in tests]), strict=True):
        entry["p_holm"] = float(p_holm)  # the seed's test, corrected across all of them
    return {
        "trials": trials,
        "tests": tests,
        "group": group_tests(trials),
        "power": power_analysis(trials),
    }
