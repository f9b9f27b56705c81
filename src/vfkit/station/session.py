"""A headless task-space session: the seed's tasks on the simulated station.

Sequence: initialise from the potentiometers, enable the motors, move in joint space to the
task's start point, switch to task space, enable the task's fixture (``vf=True``), and let
the scripted operator work for ``seconds``. Deviations are scored on the real tool tip.
"""

from __future__ import annotations

import numpy as np

from vfkit.control import Controller, ControllerConfig, Mode
from vfkit.scene import Scene, packaged_scene
from vfkit.sim import PlantConfig, PumaPlant
from vfkit.station.config import Q_START, station_arm
from vfkit.station.loop import LoopRunner
from vfkit.station.operator import ScriptedOperator

TASKS = ("plane", "curve", "within")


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
) -> dict:
    """Run one scripted session; returns deviation metrics (mm), loop timing and safety.

    The scene needs a plane ``table``, a curve ``circle`` and (with ``vf``) a fixture named
    like the task; its ``[plant]`` and ``[controller]`` tables apply unless ``plant_config`` /
    ``controller_config`` are given. ``seed`` drives the sensor noise and the operator's tremor.
    ``keep_track`` adds ``"track"``: the tool-tip positions (N, 3) m, one per tick.
    ``deadline``/``deadline_misses``: the loop's deadline policy (see
    :class:`~vfkit.station.loop.LoopRunner`). The result's ``"fault"`` is the reason of a
    fault latched during the run (the run stops there), else None.
    """
    if task not in TASKS:
        raise ValueError(f"task must be one of {', '.join(TASKS)}, got {task!r}")
    scene = scene or packaged_scene()
    if "table" not in scene.planes:
        raise ValueError("the scene needs a plane named 'table'")
    if "circle" not in scene.curves:
        raise ValueError("the scene needs a curve named 'circle'")
    if vf and task not in scene.fixtures:
        raise ValueError(f"the scene has no fixture named {task!r}")
    plane, curve = scene.planes["table"], scene.curves["circle"]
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
    plant = PumaPlant(pc, q0=Q_START)
    ctrl = Controller(station_arm(plant=pc), cc, fixtures=scene.fixtures)
    op = ScriptedOperator(task, plane, curve, seed=seed, dt=pc.timestep)
    start_task_space(plant, ctrl, op.reference(0.0))
    if vf:
        d = ctrl.fixture_on(task)
        if not d.ok:
            raise RuntimeError(d.reason)
    n = int(round(seconds / pc.timestep))
    track = np.empty((n, 3))
    k = [0]

    def record(t, pl, c):
        if k[0] < n:
            track[k[0]] = pl.tip()
            k[0] += 1

    op.t0 = plant.t
    runner = LoopRunner(
        plant,
        ctrl,
        source=lambda t, c: op.twist(t, plant.tip()),
        paced=paced,
        on_tick=record,
        deadline=deadline,
        deadline_misses=deadline_misses,
        stop_on_fault=True,
    )
    stats = runner.run(seconds)
    st = ctrl.status()
    out = {
        **score(task, track[: k[0]], scene),
        **stats.summary(),
        "task": task,
        "vf": vf,
        "seconds": seconds,
        "seed": seed,
        "fault": ctrl.fault_log[0][1] if ctrl.fault_log else None,
        "faults": st["faults"],
        "rejected": st["rejected"],
        "mujoco_warnings": plant.warnings(),
    }
    if keep_track:
        out["track"] = track[: k[0]]
    return out


def score(task: str, track: np.ndarray, scene: Scene) -> dict[str, float]:
    """The seed's metrics (Chapter IV) of a tool-tip track (N, 3), in mm."""
    plane, curve = scene.planes["table"], scene.curves["circle"]
    dp = np.abs(plane.signed_distance(track)) * 1e3
    if task == "within":  # only deviations outside the contour count (Chapter IV)
        view = curve.planar_view(plane)
        dc = np.array([max(0.0, -view.signed_distance(p)) for p in track]) * 1e3
    else:
        _, d, _ = curve.closest_points(track)
        dc = d * 1e3
    return {
        "mean_dev_plane_mm": float(dp.mean()),
        "rms_dev_plane_mm": float(np.sqrt(np.mean(dp**2))),
        "max_dev_plane_mm": float(dp.max()),
        "mean_dev_curve_mm": float(dc.mean()),
        "rms_dev_curve_mm": float(np.sqrt(np.mean(dc**2))),
        "weighted_dev_mm": float(dc.mean() + 0.75 * dp.mean()),
    }
