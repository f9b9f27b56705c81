"""Safety scenarios of the simulated station, measured on the simulator's true state.

Each function runs one scenario on a fresh plant and controller and returns what it
measured (SI unless the key says mm or mrad): tool-tip motion from ``plant.tip()``, joint
values and speeds from MuJoCo's ``qpos``/``qvel``, torque steps as fractions of τ_max. The
tests assert the bounds of the safety issue on these numbers; ``vfkit safety`` prints them.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from vfkit.control import Controller, ControllerConfig, Mode
from vfkit.sim import PlantConfig, PumaPlant
from vfkit.station.config import Q_START, station_arm
from vfkit.station.loop import LoopRunner


class Probe:
    """Per-tick recorder of the true state: tip jump, torque step, speed, limit overshoot."""

    def __init__(self, plant: PumaPlant, ctrl: Controller) -> None:
        self.plant, self.ctrl = plant, ctrl
        self.reset()

    def reset(self) -> None:
        self.tips: list[np.ndarray] = []
        self.q: list[np.ndarray] = []
        self.qd: list[np.ndarray] = []
        self.tau: list[np.ndarray] = []
        self.gate: list[np.ndarray] = []

    def __call__(self, t: float, plant: PumaPlant, ctrl: Controller) -> None:
        tr = plant.truth()
        self.tips.append(tr["tip"])
        self.q.append(tr["q"])
        self.qd.append(tr["qd"])
        self.tau.append(ctrl.tau.copy())
        self.gate.append(ctrl.torque_gate.copy())

    def arrays(self):
        return (
            np.array(self.tips),
            np.array(self.q),
            np.array(self.qd),
            np.array(self.tau),
            np.array(self.gate),
        )

    def figures(self, command_speed: float | None = None) -> dict[str, float]:
        """Worst cases over the recording (NaN-aware: a non-finite value is reported inf)."""
        tips, q, qd, tau, gate = self.arrays()
        arm = self.ctrl.arm
        out: dict[str, float] = {}
        if len(tips) < 2:
            return out
        fin = np.isfinite(tips).all() and np.isfinite(q).all() and np.isfinite(tau).all()
        if not fin:
            return {"non_finite": 1.0}
        speed = np.linalg.norm(np.diff(tips, axis=0), axis=1) / self.plant.config.timestep
        driven = (gate[1:] == 1.0) & (gate[:-1] == 1.0)  # the motor drove the joint both ticks
        step = np.abs(np.diff(tau, axis=0)) / self.ctrl.tau_max
        step = np.where(driven, step, 0.0)
        over = np.maximum(q - arm.q_max, arm.q_min - q).max(axis=1)
        out["tip_speed_max"] = float(speed.max())
        out["tip_step_mm_max"] = float(speed.max() * self.plant.config.timestep * 1e3)
        out["torque_step_max"] = float(step.max())
        out["joint_speed_ratio_max"] = float((np.abs(qd) / arm.qd_max).max())
        out["limit_overshoot_mrad"] = float(max(0.0, over.max()) * 1e3)
        out["tip_travel_mm"] = float(np.linalg.norm(tips - tips[0], axis=1).max() * 1e3)
        if command_speed:
            out["speed_ratio"] = float(speed.max() / command_speed)
        return out


def station(
    q0: np.ndarray = Q_START,
    config: ControllerConfig | None = None,
    plant_config: PlantConfig | None = None,
    fixtures: dict | None = None,
) -> tuple[PumaPlant, Controller, LoopRunner]:
    """A fresh simulated station (plant, controller, runner), motors off."""
    pc = plant_config or PlantConfig()
    plant = PumaPlant(pc, q0=q0)
    ctrl = Controller(station_arm(plant=pc), config, fixtures=fixtures)
    return plant, ctrl, LoopRunner(plant, ctrl)


def power_up(ctrl: Controller, runner: LoopRunner, settle: float = 0.6) -> None:
    """Initialise from the potentiometers and enable every motor."""
    ctrl.initialise()
    runner.run(0.1)
    ctrl.enable_motors()
    runner.run(settle)
    if not ctrl.modes.ready.all():
        raise RuntimeError("motors did not become ready")


def enable_sag() -> dict[str, float]:
    """Tip motion (mm) through enable at the start pose, disabling joint 2, re-enabling it."""
    plant, ctrl, runner = station()
    ctrl.initialise()
    runner.run(0.1)
    out = {}
    j2 = np.array([False, True, False, False, False, False])
    for key, action, secs in (
        ("enable_mm", lambda: ctrl.enable_motors(), 0.8),
        ("disable_j2_mm", lambda: ctrl.disable_motors(j2), 0.3),
        ("reenable_j2_mm", lambda: ctrl.enable_motors(), 0.8),
    ):
        tip0 = plant.tip()
        dev = [0.0]
        runner.on_tick = lambda t, p, c, tip0=tip0, dev=dev: dev.__setitem__(
            0, max(dev[0], float(np.linalg.norm(p.tip() - tip0)))
        )
        assert action().ok
        runner.run(secs)
        out[key] = dev[0] * 1e3
    return out


def bad_twists() -> dict[str, float]:
    """Adversarial master twists in task space, no fixture: tip travel and torque steps."""
    plant, ctrl, runner = station()
    power_up(ctrl, runner)
    ctrl.task_mode()
    runner.run(0.1)
    probe = Probe(plant, ctrl)
    runner.on_tick = probe
    inputs = [
        np.array([0.0, 0.0, 0.0, np.inf, 0.0, 0.0]),
        np.array([0.0, 0.0, 0.0, 1e157, 0.0, 0.0]),
        np.array([np.inf, 0.0, 0.0, 0.0, 0.0, 0.0]),
        np.array([1e300, 0.0, 0.0, 0.0, 0.0, 0.0]),
        np.array([np.nan] * 6),
        np.array([0.0, 0.0, -1e3, 0.0, 0.0, 0.0]),
    ]
    for tw in inputs:
        runner.source = lambda t, c, tw=tw: tw
        runner.run(0.2)
    runner.source = None
    runner.run(0.3)
    out = probe.figures()
    out["rejected"] = float(ctrl.rejected)
    out["mode_task"] = float(ctrl.mode is Mode.TASK)
    return out


def _task_run(
    q0: np.ndarray, twist: np.ndarray, seconds: float, fixtures=None
) -> tuple[dict[str, float], Controller, PumaPlant]:
    plant, ctrl, runner = station(q0=q0, fixtures=fixtures)
    power_up(ctrl, runner)
    if not ctrl.task_mode().ok:
        raise RuntimeError("task space refused")
    probe = Probe(plant, ctrl)
    runner.on_tick = probe
    runner.source = lambda t, c: twist
    runner.run(seconds)
    return probe.figures(command_speed=float(np.linalg.norm(twist[:3])) or None), ctrl, plant


def elbow_singularity(speed: float = 0.05) -> dict[str, float]:
    """Outward twist from the start pose until the elbow is straight (the reach boundary)."""
    out, ctrl, _ = _task_run(Q_START, np.array([speed, 0, 0, 0, 0, 0.0]), 8.0)
    out["sigma_min_end"] = float(ctrl.status()["sigma_min"])
    return out


def wrist_singularity(speed: float = 0.05) -> dict[str, float]:
    """Twists at the wrist singularity q5 = 0: worst over a few legal directions."""
    q0 = Q_START.copy()
    q0[4] = 0.0
    worst: dict[str, float] = {}
    for tw in (
        np.array([speed, 0, 0, 0, 0, 0.0]),
        np.array([0, speed, 0, 0, 0, 0.0]),
        np.array([0, 0, -speed, 0, 0, 0.0]),
        np.array([0, 0, 0, 0.3, 0, 0.0]),
        np.array([0, 0, 0, 0, 0.3, 0.0]),
    ):
        out, _, _ = _task_run(q0, tw, 1.5)
        if not tw[:3].any():
            out.pop("speed_ratio", None)
        for k, v in out.items():
            worst[k] = max(worst.get(k, -np.inf), v)
    return worst


def joint_limit_spin(rate: float = 3.0) -> dict[str, float]:
    """Spin about the tool axis into joint 6's limit (task space), and a joint-space move
    onto a limit; worst joint overshoot (mrad) and torque step."""
    arm = station_arm()
    q0 = Q_START.copy()
    q0[5] = arm.q_max[5] - 0.3
    plant, ctrl, runner = station(q0=q0)
    power_up(ctrl, runner)
    ctrl.task_mode()
    probe = Probe(plant, ctrl)
    runner.on_tick = probe
    z = arm.fk(q0)[:3, 2]
    runner.source = lambda t, c: np.concatenate([np.zeros(3), rate * z])
    runner.run(1.5)
    out = probe.figures()
    runner.source = None
    ctrl.joint_mode()
    runner.run(0.5)
    probe.reset()
    target = ctrl.q_d.copy()
    target[3] = arm.q_max[3]
    assert ctrl.move_joints(target).ok
    runner.run(3.0)
    js = probe.figures()
    out["joint_move_overshoot_mrad"] = js["limit_overshoot_mrad"]
    out["joint_move_torque_step_max"] = js["torque_step_max"]
    return out


def gravity_push(force: float = 30.0, joint: int = 4) -> dict[str, float]:
    """Gravity compensation near a joint limit, a hand pushing the joint into it for 1 s:
    overshoot past the limit (mrad) on the true joint values."""
    arm = station_arm()
    q0 = Q_START.copy()
    q0[joint] = arm.q_max[joint] - 0.05
    plant, ctrl, runner = station(q0=q0)
    power_up(ctrl, runner)
    assert ctrl.gravity_on().ok
    runner.run(0.3)
    J = arm.jacobian(q0)
    d = J[:3, joint] / np.linalg.norm(J[:3, joint])  # tip motion direction of +q_joint
    probe = Probe(plant, ctrl)
    runner.on_tick = probe
    plant.push(force * d)
    runner.run(1.0)
    plant.push(np.zeros(3))
    runner.run(0.5)
    out = probe.figures()
    return {"overshoot_mrad": out["limit_overshoot_mrad"], "push_N": force}


def gravity_during_motion(amplitude: float = 1.0) -> dict[str, float]:
    """Gravity compensation requested at the peak speed of a fast joint move (joint 1 by
    ``amplitude`` rad, joints 2-3 with it): the planned stop's duration, the tool speed at
    the request and 50 ms later, and the largest tool speed from 0.6 s after it."""
    plant, ctrl, runner = station()
    power_up(ctrl, runner)
    target = Q_START + amplitude * np.array([1.0, -0.4, 0.6, 0.0, 0.0, 0.0])
    assert ctrl.move_joints(target).ok
    runner.run(round(0.5 * ctrl._traj.duration, 3))
    probe = Probe(plant, ctrl)
    runner.on_tick = probe
    assert ctrl.gravity_on().ok
    stop = ctrl._traj.duration if ctrl._traj is not None else 0.0
    runner.run(1.5)
    tips = np.array(probe.tips)
    sp = np.linalg.norm(np.diff(tips, axis=0), axis=1) / plant.config.timestep
    i50 = int(0.05 / plant.config.timestep)
    i600 = int(0.6 / plant.config.timestep)
    return {
        "speed_at_request": float(sp[0]),
        "speed_at_50ms": float(sp[i50]),
        "speed_after_600ms_max": float(sp[i600:].max()),
        "stop_s": float(stop),
        "gains_out_s": float(stop + ctrl.cfg.gain_fade),
    }


def hold_quality(seconds: float = 2.0, config: ControllerConfig | None = None) -> dict[str, float]:
    """Zero master twist in task space after the joint move to the curve task's start
    point (as ``vfkit run`` starts): peak-to-peak true tip motion (mm, worst axis) over
    ``seconds`` from 1 s after task space is entered."""
    from vfkit.scene import packaged_scene
    from vfkit.station.operator import ScriptedOperator
    from vfkit.station.session import start_task_space

    sc = packaged_scene()
    plant, ctrl, runner = station(config=config, fixtures=sc.fixtures)
    op = ScriptedOperator("curve", sc.planes["table"], sc.curves["circle"])
    start_task_space(plant, ctrl, op.reference(0.0))
    runner.source = lambda t, c: np.zeros(6)
    runner.run(1.0)
    tips = []
    runner.on_tick = lambda t, p, c: tips.append(p.tip())
    runner.run(seconds)
    return {"ptp_mm": float(np.ptp(np.array(tips), axis=0).max() * 1e3)}


def model_gap() -> dict[str, float]:
    """The controller's model against the plant at the start pose: gravity torque and
    friction differences (N m, worst joint)."""
    import mujoco

    plant = PumaPlant(PlantConfig(), q0=Q_START)
    arm = station_arm(plant=plant.config)
    d = plant.data
    d.qvel[:] = 0.0
    mujoco.mj_forward(plant.model, d)
    g_plant = d.qfrc_bias[: plant.n].copy()
    g_ctrl = arm.gravity(Q_START)
    fric_mean = plant.model.dof_frictionloss[: plant.n]
    fric_plant = np.stack([fric_mean + plant._fric_bias, -fric_mean + plant._fric_bias], axis=1)
    return {
        "gravity_gap_Nm": float(np.abs(g_plant - g_ctrl).max()),
        "friction_gap_Nm": float(np.abs(fric_plant - arm.coulomb).max()),
    }


SCENARIOS: dict[str, Callable[[], dict[str, float]]] = {
    "enable_sag": enable_sag,
    "bad_twists": bad_twists,
    "elbow_singularity": elbow_singularity,
    "wrist_singularity": wrist_singularity,
    "joint_limit_spin": joint_limit_spin,
    "gravity_push": gravity_push,
    "gravity_during_motion": gravity_during_motion,
    "hold_quality": hold_quality,
    "model_gap": model_gap,
}
