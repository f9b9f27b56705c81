"""One trial of the seed's protocol: a simulated operator does one task with or without its
fixture for ``seconds`` of simulated time, the simulated Vicra measures the tool, and the
trial's metrics come from the tracker's frames (as the seed's did).

The trial file is a recording of docs/recording.md at ``record_rate`` (default 20 Hz, the
tracker's rate: every 50th control tick) with three columns more, ``trk_x``, ``trk_y``,
``trk_z`` (m, robot frame): the tracker's measurement on the rows where a tracker frame
fell, NaN elsewhere. It is
written whole and atomically (``.partial``, then renamed), its metadata carrying the trial
(task, user, trial, condition, order, gains, seed, operator parameters) and its metrics.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vfkit.control import Controller, ControllerConfig
from vfkit.scene import Scene, packaged_scene
from vfkit.sim import PlantConfig, PumaPlant
from vfkit.station.config import Q_START
from vfkit.station.live import STATION_FORCE_STIFFNESS
from vfkit.station.loop import LoopRunner
from vfkit.station.recording import COLUMNS, fill_row
from vfkit.station.session import deviations, start_task_space
from vfkit.study.chain import Session, field_error, marker_position, model_arm
from vfkit.study.operator import OperatorModel, OperatorParams
from vfkit.study.tracker import VICRA_RATE_HZ, VICRA_RMS_M, SimulatedVicra, tool_position

CONDITIONS = ("no_vf", "vf")
#: The tracker a trial file names when the simulated Vicra measured it.
SIMULATED_TRACKER = "simulated NDI Polaris Vicra"
#: The seed's table metric per task (Chapter IV): the plane task's mean deviation from the
#: plane; the others' weighted deviation, mean curve deviation + 0.75 × mean plane deviation
#: (within: curve deviation outside the contour only).
TABLE_METRIC = {
    "plane": "mean_dev_plane_mm",
    "curve": "weighted_dev_mm",
    "within": "weighted_dev_mm",
}


@dataclass
class TrialSpec:
    """One trial: task, 1-based user and trial numbers, condition, its seed, its length."""

    task: str
    user: int
    trial: int
    condition: str
    seed: int
    seconds: float = 30.0
    params: OperatorParams = field(default_factory=OperatorParams)
    order: int = 0  # its place in the user's randomised order
    scene_text: str | None = None  # a scene's TOML or JSON (None: the packaged seed tasks)
    scene_base: str | None = None  # the folder its relative paths (csv curves) start from
    gains: dict[str, float] | None = None  # the task fixture's gains to set (a sweep)
    kind: str = "study"  # "study" or "sweep": part of the file name
    # the sensing chain (vfkit.study.chain.Session: the registration the tracked positions
    # go through, the controller's kinematic error, the marker; None: the tracker sees the
    # tip through the identity and the controller's model is the robot)
    chain: Session | None = None
    # the master across a link of this round trip (ms), the simulated hand on it and the
    # passivity layer on (vfkit.teleop.bilateral); None: the operator model's hand on the
    # station's master directly, as the seed's rig had it
    delay_ms: float | None = None

    @property
    def registration(self) -> tuple[float, ...] | None:
        """The registration's 16 numbers (tracker ← robot, row by row), None if ideal."""
        return None if self.chain is None else self.chain.registration

    def identity(self) -> dict:
        """The trial's name and identity (task, user, trial, condition, order, seed), as
        the manifest and the results list it."""
        return {
            "name": self.name,
            "task": self.task,
            "user": self.user,
            "trial": self.trial,
            "condition": self.condition,
            "order": self.order,
            "seed": self.seed,
        }

    @property
    def name(self) -> str:
        base = f"u{self.user:02d}-{self.task}-{self.condition}-t{self.trial:02d}"
        if self.kind != "study":
            base = f"{self.kind}-{base}"
        if self.gains:
            base += "".join(f"-{k}={v!r}" for k, v in sorted(self.gains.items()))
        if self.chain is not None:  # a sensing chain of its own: a file of its own
            base += f"-ch{self.chain.key()}"
        if self.delay_ms is not None:  # across a delayed link: a file of its own
            base += f"-d{self.delay_ms:g}ms"
        return base


def study_scene(text: str | None = None, base: str | None = None) -> Scene:
    """A study's scene: the seed's tasks (``seed_tasks``), or a scene file's TOML ``text``,
    checked for what the tasks need (a plane ``table``, a closed curve ``circle``, fixtures
    ``plane``, ``curve`` and ``within``), with the station's force feedback on fixtures that
    set none (``STATION_FORCE_STIFFNESS``, N/m), which the operator model's hand reacts to."""
    from vfkit.scene import SceneError, loads_scene

    if text is None:
        scene = packaged_scene()
    elif text.lstrip().startswith("{"):  # a scene mapping as JSON (a drawn contour's)
        from vfkit.scene import build_scene

        folder = None if base is None else Path(base)
        scene = build_scene(json.loads(text), base=folder, source="scene")
    else:
        scene = loads_scene(text, base=None if base is None else Path(base), source="scene")
        missing = ["plane 'table'"] if "table" not in scene.planes else []
        if "circle" not in scene.curves:
            missing.append("curve 'circle'")
        elif not scene.curves["circle"].closed:
            missing.append("a closed curve 'circle' (the within task's contour)")
        missing += [f"fixture {t!r}" for t in TABLE_METRIC if t not in scene.fixtures]
        if missing:
            raise SceneError(f"a study scene needs {', '.join(missing)}")
    for fx in scene.fixtures.values():
        if fx.force_stiffness == 0.0:
            fx.force_stiffness = STATION_FORCE_STIFFNESS
    return scene


def _scene_of(spec: TrialSpec) -> Scene:
    """The trial's scene, built fresh (a few ms): fixtures keep search hints between calls,
    and a trial must not depend on which trials its worker ran before."""
    return study_scene(spec.scene_text, spec.scene_base)


def metrics(task: str, pts: np.ndarray, scene: Scene, prefix: str = "") -> dict[str, float]:
    """Mean and RMS deviations (mm) from the plane and the curve, the weighted deviation and
    the task's table metric (``table_mm``) of tool positions (n, 3) m (NaN rows skipped)."""
    pts = np.asarray(pts, dtype=float)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        raise ValueError("no tool positions to score (the tracker saw nothing)")
    dp, dc = deviations(task, pts, scene)
    out = {
        "mean_dev_plane_mm": float(dp.mean()),
        "rms_dev_plane_mm": float(np.sqrt((dp * dp).mean())),
        "mean_dev_curve_mm": float(dc.mean()),
        "rms_dev_curve_mm": float(np.sqrt((dc * dc).mean())),
        "weighted_dev_mm": float(dc.mean() + 0.75 * dp.mean()),
    }
    out["table_mm"] = out[TABLE_METRIC[task]]
    return {prefix + k: v for k, v in out.items()}


def lap_time(pts: np.ndarray, scene: Scene, seconds: float) -> float | None:
    """The task's completion time as the live and the simulated trials both measure it: the
    time (s) one lap round the task's curve takes at the trial's pace, ``seconds`` × 2π over
    the angle the tool positions (n, 3) m (NaN rows skipped) turned about the curve's centre
    in the plane; None when they turned less than an eighth of a lap."""
    pts = np.asarray(pts, dtype=float)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < 2:
        return None
    plane, curve = scene.planes["table"], scene.curves["circle"]
    centre = curve.point_at(np.linspace(0.0, curve.length, 64, endpoint=False)).mean(axis=0)
    n = np.asarray(plane.normal, dtype=float)
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    r = pts - centre
    turned = float(np.abs(np.sum(np.diff(np.unwrap(np.arctan2(r @ b, r @ a))))))
    return None if turned < np.pi / 4 else float(seconds * 2.0 * np.pi / turned)


def run_trial(
    spec: TrialSpec,
    scene: Scene | None = None,
    path: str | Path | None = None,
    record_rate: float = 20.0,
    metadata: dict | None = None,
) -> dict:
    """Run one trial; returns its metrics (tracker-measured, and ``true_*`` from the true tip
    at 1 kHz). With ``path`` the trial file is written there (see the module docstring)."""
    if spec.task not in TABLE_METRIC:
        raise ValueError(f"task must be one of {', '.join(TABLE_METRIC)}, got {spec.task!r}")
    if spec.condition not in CONDITIONS:
        raise ValueError(f"condition must be one of {CONDITIONS}, got {spec.condition!r}")
    scene = scene or _scene_of(spec)
    seeds = np.random.SeedSequence(spec.seed).generate_state(3)
    pc = (scene.plant or PlantConfig()).model_copy(update={"seed": int(seeds[0])})
    cc = scene.controller or ControllerConfig()
    if "tool_mass" not in cc.model_fields_set:
        cc = cc.model_copy(update={"tool_mass": pc.tool_mass})
    dt = pc.timestep
    plane, curve = scene.planes["table"], scene.curves["circle"]
    op = OperatorModel(spec.task, plane, curve, spec.params, spec.seconds, int(seeds[1]), dt)
    plant = PumaPlant(pc, q0=Q_START)
    chain = spec.chain or Session()
    arm = model_arm(None if chain.kinematics is None else np.array(chain.kinematics), pc)
    ctrl = Controller(arm, cc, fixtures=scene.fixtures, constraints=scene.constraints)
    start_task_space(plant, ctrl, op.start)
    for name in [n for n, c in scene.constraints.items() if c.start_on]:  # on from the start
        d = ctrl.constraint_on(name)
        if not d.ok:
            raise RuntimeError(f"constraint {name!r} refused: {d.reason}")
    if spec.condition == "vf":
        d = ctrl.fixture_on(spec.task)
        if not d.ok:
            raise RuntimeError(f"fixture {spec.task!r} refused: {d.reason}")
    for g, v in (spec.gains or {}).items():
        scene.fixtures[spec.task].set_gain(g, float(v))  # ValueError names a refused value
    n = int(round(spec.seconds / dt))
    every = max(1, int(round(1.0 / (record_rate * dt))))
    trk_every = max(1, int(round(1.0 / (VICRA_RATE_HZ * dt))))
    if trk_every % every:
        raise ValueError(
            f"record rate {record_rate:g} Hz: the tracker's {VICRA_RATE_HZ:g} Hz frames must "
            "fall on rows (use a multiple of 20 Hz that divides 1000 Hz: 20, 40, 100, ...)"
        )
    rows = (n + every - 1) // every
    tips = np.empty((n, 3))
    num = np.full((rows, len(COLUMNS)), np.nan)
    status = np.full(rows, -1, dtype=np.int8)
    trk = np.full((rows, 3), np.nan)
    trk_pts: list[np.ndarray] = []
    t0 = plant.t
    k_box = [0]
    tracker = SimulatedVicra(
        lambda: _marker_pose(plant, chain.marker),
        lambda: plant.t - t0,
        rms=VICRA_RMS_M if chain.tracker_noise is None else chain.tracker_noise,
        seed=int(seeds[2]),
        systematic=None
        if chain.tracker_field is None
        else (lambda p, f=chain.tracker_field: field_error(f, p)),
    )

    tip_now = plant.tip_view  # the true tip after each step
    T_reg = None if chain.registration is None else np.reshape(chain.registration, (4, 4))

    def on_tick(t, pl, c):
        k = k_box[0]
        tips[k] = tip_now
        if k % every == 0:
            i = k // every
            status[i] = fill_row(num[i], t - t0, pl, c)
        if k % trk_every == 0:  # a tracker frame (on a row: trk_every is a multiple)
            _, _, _, tracking, _ = tracker.get_frame()
            p = tool_position(tracking[0], T_reg)
            trk[k // every] = p
            trk_pts.append(p)
        k_box[0] = k + 1

    extra = _drive(spec, plant, ctrl, op, on_tick, int(seeds[2]))
    fault = ctrl.fault_log[0][1] if ctrl.fault_log else None
    k = k_box[0]
    out = {
        **metrics(spec.task, np.array(trk_pts), scene),
        **metrics(spec.task, tips[:k], scene, prefix="true_"),
        **_task_time(tips[:k], op.ref[:k], plane, spec.seconds),
        "lap_time_s": lap_time(np.array(trk_pts), scene, k * dt),
        "ticks": k,
        "fault": fault,
        "tracker_frames": len(trk_pts),
    }
    out.update(extra)
    if scene.constraints:  # the true tip's smallest clearance to a forbidden region (mm)
        out["true_min_clearance_mm"] = _min_clearance(scene.constraints, tips[:k])
    if path is not None and fault is None:  # a faulted trial is never kept
        from vfkit.station.recording import write_recording

        used = (k + every - 1) // every
        fx = scene.fixtures.get(spec.task)
        meta = trial_metadata(
            spec,
            1.0 / (every * dt),
            SIMULATED_TRACKER,
            fx.gains() if fx is not None else {},
            spec.params.model_dump(),
            out,
        )
        mode = "task" if fault is None else "fault"
        write_recording(
            path,
            num[:used],
            status[:used],
            [mode] * used,
            [spec.task if spec.condition == "vf" else ""] * used,
            np.ones(used, dtype=bool),
            {**meta, **(metadata or {})},
            tracker_columns(trk[:used]),
        )
    return out


def _min_clearance(constraints: dict, tips: np.ndarray) -> float | None:
    """The smallest signed distance (mm) of the tips (N, 3) to the forbidden regions among
    ``constraints`` (None without one)."""
    from vfkit.fixtures.constraints import least_clearance

    least = least_clearance(constraints.values(), tips)
    return 1e3 * least if np.isfinite(least) else None


def run_operator(
    plant: PumaPlant,
    ctrl: Controller,
    op: OperatorModel,
    seconds: float,
    on_tick: Callable[[float, PumaPlant, Controller], None],
) -> None:
    """Run the loop for ``seconds`` with the operator model's hand on the master (its twist
    at the true tool tip, reacting to the force feedback), ``on_tick(t, plant, ctrl)`` after
    every tick; stops at a latched fault."""
    tip = plant.tip_view  # the operator's kernel copies what it sees
    LoopRunner(
        plant,
        ctrl,
        source=lambda t, c: op.twist(tip, c.force_feedback),
        on_tick=on_tick,
        stop_on_fault=True,
    ).run(seconds)


def _drive(spec: TrialSpec, plant, ctrl, op, on_tick, seed: int) -> dict:
    """The trial's loop: the operator model's hand on the master, or across the link of
    ``spec.delay_ms``; returns the link's metrics (the hand's energy, the passivity layer's
    dissipation) or nothing."""
    if spec.delay_ms is None:
        run_operator(plant, ctrl, op, spec.seconds, on_tick)
        return {}
    link = run_linked(plant, ctrl, op, spec.seconds, on_tick, spec.delay_ms, seed)
    return {
        "hand_energy_min_j": link.hand.energy_min,
        "passivity_dissipated_j": link.layer.status()["dissipated_j"],
    }


def run_linked(
    plant: PumaPlant,
    ctrl: Controller,
    op: OperatorModel,
    seconds: float,
    on_tick: Callable[[float, PumaPlant, Controller], None],
    delay_ms: float,
    seed: int,
    passivity: bool = True,
):
    """:func:`run_operator` across a link of ``delay_ms`` round trip: the operator model's
    intent moves a simulated hand on a simulated master (:mod:`vfkit.teleop.bilateral`),
    which feels the fixture's force; returns the link (its hand's energy, its passivity
    layer's counts)."""
    from vfkit.teleop.bilateral import BilateralLink

    link = BilateralLink(
        delay_ms, passivity, plant.tip(), operator_intent(op), plant.config.timestep, seed
    )
    tip = plant.tip_view

    def tick(t: float, pl: PumaPlant, c: Controller) -> None:
        link.after_tick(c, tip)
        on_tick(t, pl, c)

    LoopRunner(plant, ctrl, source=link.source, on_tick=tick, stop_on_fault=True).run(seconds)
    return link


def operator_intent(op: OperatorModel) -> Callable[[int, np.ndarray], tuple]:
    """The operator model as a hand's intent on a master: the velocity (3,) and turn (3,)
    it commands from the tip it sees (the link's delay already on it), with no force (the
    hand model feels the force instead of the model's own yield)."""
    zero = np.zeros(3)
    seen = np.zeros(3)

    def intent(k: int, tip_seen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        seen[:] = tip_seen
        tw = op.twist(seen, zero)
        return tw[:3].copy(), tw[3:].copy()

    return intent


def trial_metadata(
    spec: TrialSpec,
    record_rate_hz: float,
    tracker_model: str,
    gains: dict[str, float],
    operator: dict | None,
    metrics: dict,
    live: bool = False,
) -> dict:
    """A trial file's metadata (the module docstring): the trial's identity and length, the
    row rate, the tracker, the fixture's gains, the operator model's parameters (None at the
    station), the vfkit version and the metrics; ``live`` marks a trial at the station."""
    from vfkit import __version__

    return {
        "task": spec.task,
        "user": spec.user,
        "trial": spec.trial,
        "condition": spec.condition,
        "order": spec.order,
        "seed": spec.seed,
        "seconds": spec.seconds,
        "record_rate_hz": record_rate_hz,
        **({"live": True} if live else {}),
        "tracker": {"model": tracker_model, "rate_hz": VICRA_RATE_HZ},
        "gains": gains,
        "operator": operator,
        **({} if spec.chain is None else {"chain": spec.chain.as_dict()}),
        "vfkit_version": __version__,
        "metrics": metrics,
    }


def tracker_columns(trk: np.ndarray) -> dict[str, tuple[np.ndarray, str]]:
    """The trial file's tracker columns ``trk_x``, ``trk_y``, ``trk_z`` (m) of the tracker's
    positions (rows, 3), as :func:`~vfkit.station.recording.write_recording`'s ``extra``."""
    return {f"trk_{a}": (trk[:, i], "m") for i, a in enumerate("xyz")}


def _task_time(tips: np.ndarray, ref: np.ndarray, plane, seconds: float) -> dict:
    """How far the tool got along the operator's intended path: ``progress`` = the tool's
    travelled length in the plane / the intended path's, both through a 0.5 s running mean
    (tremor and the drift's small corrections not counted), and ``task_time_s`` = the time the
    tool would need for the intended path at that pace (seconds / progress)."""
    if len(tips) < 1000:  # under a second: no pace to speak of
        return {"progress": None, "task_time_s": None}
    from scipy.ndimage import uniform_filter1d

    def length(p):
        q = uniform_filter1d(plane.closest_point(p), size=500, axis=0, mode="nearest")[::50]
        return float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum())

    intended = length(ref)
    prog = length(tips) / intended if intended > 0 else 0.0
    return {"progress": prog, "task_time_s": seconds / prog if prog > 0 else None}


def _marker_pose(plant: PumaPlant, marker) -> np.ndarray:
    """The marker's true pose (4×4, robot frame): the tool's orientation, at ``marker``
    (3, tool frame, m) from the true tip (None: at the tip)."""
    truth = plant.truth()
    T = np.eye(4)
    T[:3, :3] = truth["R_tip"]
    T[:3, 3] = marker_position(truth["tip"], truth["R_tip"], marker)
    return T
