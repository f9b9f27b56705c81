"""A headless task-space session: the seed's tasks on the simulated station.

Sequence: initialise from the potentiometers, enable the motors, move in joint space to the
task's start point, switch to task space, enable the task's fixture (``vf=True``), and let
the scripted operator work for ``seconds``. Deviations are scored on the real tool tip.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from vfkit._checks import as_matrix
from vfkit.control import Controller, ControllerConfig, Mode
from vfkit.fixtures.constraints import ForbiddenRegion, least_clearance
from vfkit.scene import Scene, packaged_scene, with_task_geometry
from vfkit.sim import PlantConfig, PumaPlant
from vfkit.station.config import Q_START, station_arm
from vfkit.station.loop import LoopRunner
from vfkit.station.operator import ScriptedOperator

TASKS = ("plane", "curve", "within")
#: Longest session (s of simulated time) :func:`run_task` accepts: about 11.6 days.
MAX_SESSION_SECONDS = 1e6


def start_task_space(
    plant: PumaPlant, ctrl: Controller, target: np.ndarray, budget: float = 6.0
) -> None:
    """Bring a fresh station to task space: initialise from the potentiometers, enable the
    motors, move in joint space to ``target`` (3,) m with the tool pointing down, settle,
    and switch to task space. Raises ValueError for an unreachable target and RuntimeError
    if the controller refuses a step or does not settle within ``budget`` s."""
    arm = ctrl.arm
    T = arm.fk(Q_START)
    T[:3, 3] = target
    ik = arm.ik(T, Q_START)
    if not ik.converged:
        raise ValueError(f"task start point {target.tolist()} is not reachable with the tool down")
    runner = LoopRunner(plant, ctrl)
    steps = [ctrl.initialise, ctrl.enable_motors, lambda: ctrl.move_joints(ik.q)]
    t = 0.0
    for step in steps:
        d = step()
        if not d.ok:
            raise RuntimeError(f"station start-up refused: {d.reason}")
        while True:  # wait until the controller is ready for the next step
            runner.run(0.01)
            t += 0.01
            m = ctrl.modes
            if m.mode is not Mode.INIT and not m.moving and m.ready[m.motors].all():
                break
            if t > budget:
                raise RuntimeError("station start-up did not settle in time")
    runner.run(0.2)  # settle
    d = ctrl.task_mode()
    if not d.ok:
        raise RuntimeError(f"task space refused: {d.reason}")


def run_task(
    task: str,
    vf: bool,
    seconds: float,
    seed: int = 0,
    scene: Scene | None = None,
    paced: bool = False,
    controller_config: ControllerConfig | None = None,
    plant_config: PlantConfig | None = None,
    keep_track: bool = False,
    deadline: str = "count",
    deadline_misses: int = 10,
    record: str | None = None,
    fixture: str | None = None,
    operator: Operator | None = None,
    constraints: bool = True,
) -> dict:
    """Run one scripted session; returns deviation metrics (mm), loop timing and safety.

    The task starts and is scored on the scene's plane ``table`` and curve ``circle`` (the
    seed's, from seed_tasks.toml, where the scene has none) and, with ``vf``, runs the
    scene's fixture ``fixture`` (default: the one named like the
    task; any fixture of the scene may run on any task). Its ``[plant]`` and ``[controller]``
    tables apply unless ``plant_config`` / ``controller_config`` are given. ``seed`` drives
    the sensor noise and the scripted operator's tremor. ``operator``: a custom twist source
    instead of the task's scripted operator, called every tick as ``operator(t, T)`` with t
    the time since the task started (s) and T the true tool pose (4, 4) (m), returning the
    commanded twist (6,) [v; ω] (m/s, rad/s) or None (hold); the controller screens it like
    any master's. ``keep_track`` adds ``"track"``: the tool-tip positions (N, 3) m, one per
    tick. ``record`` writes every tick to that .parquet file (docs/recording.md) and adds
    ``"recording"``: its path. ``deadline``/``deadline_misses``: the loop's deadline
    policy (see :class:`~vfkit.station.loop.LoopRunner`). The result's ``"fault"`` is the
    reason of a fault latched during the run (the run stops there), else None.

    The scene's ``[constraints]`` are switched on at the task's start (``constraints``
    False: declared, off); the result then gains ``min_clearance_mm`` (the smallest signed
    distance of the true tool tip to any forbidden region over the run, negative inside)
    and ``constraints`` (the constraint layer's counts: QP solves, failures, the fraction of
    ticks each constraint bound).
    """
    fixture = _session_fixture(fixture, task, vf, operator)
    scene = _session_scene(task, vf, seed, scene, fixture)
    pc, cc = _session_configs(scene, seed, seconds, plant_config, controller_config)
    plant = PumaPlant(pc, q0=Q_START)
    ctrl = Controller(
        station_arm(plant=pc), cc, fixtures=scene.fixtures, constraints=scene.constraints
    )
    plane, curve = scene.planes["table"], scene.curves["circle"]
    op = ScriptedOperator(task, plane, curve, seed=seed, dt=pc.timestep)
    start_task_space(plant, ctrl, op.reference(0.0))
    for name in [n for n, c in scene.constraints.items() if c.start_on and constraints]:
        d = ctrl.constraint_on(name)
        if not d.ok:
            raise RuntimeError(f"constraint {name!r}: {d.reason}")
    if vf:
        d = ctrl.fixture_on(fixture)
        if not d.ok:
            raise RuntimeError(d.reason)
    scorer = TrackScore(task, scene, keep_track=keep_track)
    clear = Clearance(scene.constraints, plant.tip_view)
    meta = None
    if record is not None:
        meta = dict(
            task=task,
            condition="vf" if vf else "no_vf",
            fixture=fixture if vf else None,
            seconds=seconds,
            seed=seed,
            scene=scene.spec.model_dump(mode="json"),
            operator="scripted" if operator is None else _name(operator),
        )
    op.t0 = plant.t
    runner = LoopRunner(
        plant,
        ctrl,
        source=_source(op, plant, operator),
        paced=paced,
        on_tick=(lambda t, pl, c: scorer.add(pl.tip_view))
        if not clear.regions
        else (lambda t, pl, c: (scorer.add(pl.tip_view), clear.add())),
        deadline=deadline,
        deadline_misses=deadline_misses,
        stop_on_fault=True,
        record=record,
        record_metadata=meta,
    )
    stats = runner.run(seconds)
    st = ctrl.status()
    out = {
        **scorer.result(),
        **stats.summary(),
        "task": task,
        "vf": vf,
        "fixture": fixture if vf else None,
        "seconds": seconds,
        "seed": seed,
        "fault": ctrl.fault_log[0][1] if ctrl.fault_log else None,
        "faults": st["faults"],
        "rejected": st["rejected"],
        "mujoco_warnings": plant.warnings(),
    }
    if scene.constraints:
        out["min_clearance_mm"] = clear.min_mm()
        out["constraints"] = st["constraints"]
    if keep_track:
        out["track"] = scorer.track()
    if stats.recording is not None:
        out["recording"] = stats.recording
    return out


class Clearance:
    """The smallest signed distance of the true tool tip ``tip`` (a view the plant updates)
    to the forbidden regions among ``constraints``, over the ticks :meth:`add` is called."""

    def __init__(self, constraints: dict, tip: np.ndarray) -> None:
        self.regions = [c for c in constraints.values() if isinstance(c, ForbiddenRegion)]
        self.tip, self.least = tip, np.inf

    def add(self) -> None:
        self.least = min(self.least, least_clearance(self.regions, self.tip))

    def min_mm(self) -> float | None:
        """The smallest clearance (mm), None without forbidden regions or ticks."""
        return 1e3 * float(self.least) if np.isfinite(self.least) else None


#: A custom operator for :func:`run_task`: (t s, tool pose (4, 4)) -> twist (6,) or None.
Operator = Callable[[float, np.ndarray], object]


def _name(f: object) -> str:
    return getattr(f, "__qualname__", type(f).__name__)


def _session_fixture(fixture: object, task: str, vf: bool, operator: object) -> str:
    """:func:`run_task`'s fixture name (the task's by default) and operator, checked."""
    if operator is not None and not callable(operator):
        raise ValueError(
            f"operator must be a callable (t, T) -> twist (6,), got {type(operator).__name__}"
        )
    if fixture is None:
        return task
    if not isinstance(fixture, str):
        raise ValueError(f"fixture must be the name of a scene fixture, got {fixture!r}")
    if not vf:
        raise ValueError(f"fixture={fixture!r} needs vf=True (the fixture on)")
    return fixture


def _source(op: ScriptedOperator, plant: PumaPlant, operator: Operator | None):
    """The session's twist source: the scripted operator on the true tip, or ``operator``
    on the true tool pose and the time since the task started."""
    tip = plant.tip_view  # the true tip (the operator's kernel reads it)
    if operator is None:
        return lambda t, c: op.twist(t, tip)
    T = np.eye(4)

    def source(t: float, c: Controller) -> object:
        T[:3, :3] = plant.tip_rotation_view.reshape(3, 3)
        T[:3, 3] = tip
        return operator(t - op.t0, T.copy())

    return source


def _session_scene(
    task: str, vf: bool, seed: object, scene: Scene | None, fixture: str | None = None
) -> Scene:
    """:func:`run_task`'s task, seed and scene checked (the packaged seed scene when None):
    a plane ``table``, a curve ``circle`` and, with ``vf``, the fixture ``fixture`` (by
    default the one named like the task)."""
    if task not in TASKS:
        raise ValueError(f"task must be one of {', '.join(TASKS)}, got {task!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    scene = with_task_geometry(scene or packaged_scene())
    fixture = fixture or task
    if vf and fixture not in scene.fixtures:
        have = ", ".join(scene.fixtures) or "none"
        raise ValueError(f"the scene has no fixture named {fixture!r} (it has: {have})")
    return scene


def _session_configs(
    scene: Scene,
    seed: int,
    seconds: float,
    plant_config: PlantConfig | None,
    controller_config: ControllerConfig | None,
) -> tuple[PlantConfig, ControllerConfig]:
    """The session's plant (seeded) and controller settings, checked against each other
    and against ``seconds``."""
    # one code path for scenes: a scene's [plant] and [controller] tables apply unless the
    # caller passes settings explicitly (vfkit run --scene does exactly this call)
    plant_config = plant_config or scene.plant
    controller_config = controller_config or scene.controller
    pc = (plant_config or PlantConfig()).model_copy(update={"seed": seed})
    cc = controller_config or ControllerConfig()
    if "tool_mass" not in cc.model_fields_set:  # the F/T weight compensation's tool: the plant's
        cc = cc.model_copy(update={"tool_mass": pc.tool_mass})
    if abs(cc.dt - pc.timestep) > 1e-12:
        raise ValueError(f"controller.dt = {cc.dt} s must equal plant.timestep = {pc.timestep} s")
    if not (np.isfinite(seconds) and pc.timestep <= seconds <= MAX_SESSION_SECONDS):
        raise ValueError(
            f"seconds must be between one control period ({pc.timestep:g} s) and "
            f"{MAX_SESSION_SECONDS:g} s, got {seconds!r}"
        )
    return pc, cc


class TrackScore:
    """The seed's metrics of a tool-tip track, accumulated in fixed-size chunks so a long
    session needs constant memory (``keep_track`` keeps the points as well)."""

    CHUNK = 4096

    def __init__(self, task: str, scene: Scene, keep_track: bool = False) -> None:
        self.task, self.scene, self.keep = task, scene, keep_track
        self._buf = np.empty((self.CHUNK, 3))
        self._k = 0
        self._kept: list[np.ndarray] = []
        self._n = 0
        self._sums = np.zeros(4)  # Σ|dp|, Σdp², Σdc, Σdc² (mm)
        self._max_dp = 0.0

    def add(self, p: np.ndarray) -> None:
        """One tool-tip position (3,) m."""
        self._buf[self._k] = p
        self._k += 1
        if self._k == self.CHUNK:
            self._flush()

    def add_many(self, pts: np.ndarray) -> None:
        """Many tool-tip positions (N, 3) m, in order."""
        self._flush()
        for i in range(0, len(pts), self.CHUNK):
            self._consume(np.asarray(pts[i : i + self.CHUNK], dtype=np.float64))

    def _flush(self) -> None:
        if self._k:
            self._consume(self._buf[: self._k])
            self._k = 0

    def _consume(self, pts: np.ndarray) -> None:
        dp, dc = deviations(self.task, pts, self.scene)
        self._sums += (dp.sum(), (dp * dp).sum(), dc.sum(), (dc * dc).sum())
        self._max_dp = max(self._max_dp, float(dp.max()))
        self._n += len(pts)
        if self.keep:
            self._kept.append(pts.copy())

    def result(self) -> dict[str, float]:
        """Mean, RMS and max deviations (mm) of every point added so far."""
        self._flush()
        if self._n == 0:
            raise ValueError("no tool-tip samples were recorded (the session ran no tick)")
        sp, sp2, sc, sc2 = self._sums / self._n
        return {
            "mean_dev_plane_mm": float(sp),
            "rms_dev_plane_mm": float(np.sqrt(sp2)),
            "max_dev_plane_mm": self._max_dp,
            "mean_dev_curve_mm": float(sc),
            "rms_dev_curve_mm": float(np.sqrt(sc2)),
            "weighted_dev_mm": float(sc + 0.75 * sp),
        }

    def track(self) -> np.ndarray:
        """The kept points (N, 3) m (``keep_track``)."""
        self._flush()
        return np.vstack(self._kept) if self._kept else np.empty((0, 3))


def deviations(task: str, track: np.ndarray, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """The seed's deviations (Chapter IV) of tool positions (n, 3) m, in mm: from the plane
    ``table`` (|signed distance|), and from the curve ``circle`` **in the plane** (the
    distance of the position's projection onto the plane from the curve), so that the
    weighted deviation, curve + 0.75 × plane, counts the plane deviation once. The seed
    does not say which; it measured both against the plane it drew the curve on. The within
    task counts only deviations outside the contour."""
    plane, curve = scene.planes["table"], scene.curves["circle"]
    dp = np.abs(plane.signed_distance(track)) * 1e3
    if task == "within":  # only deviations outside the contour count (Chapter IV)
        view = curve.planar_view(plane)
        dc = np.maximum(0.0, -view.signed_distances(track)) * 1e3
    else:
        _, d, _ = curve.closest_points(plane.closest_point(track))
        dc = d * 1e3
    return dp, dc


def score(task: str, track: np.ndarray, scene: Scene) -> dict[str, float]:
    """The seed's metrics (Chapter IV) of a tool-tip track (N, 3), in mm."""
    sc = TrackScore(task, scene)
    sc.add_many(as_matrix(track, (None, 3), "track"))
    return sc.result()
