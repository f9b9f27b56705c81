"""The PUMA controller: trajectory planner subsystems + PD/inverse dynamics (Figure III.2).

One :meth:`Controller.tick` per control period reads the plant's sensors and returns joint
torques. The trajectory planner has the seed's three subsystems (Figure III.5):

- Initialisation: joint values from the absolute potentiometers (averaged), which fixes
  the offset of the incremental encoders;
- Joint Space: quintic moves, holds, and smooth stops;
- Task Space: commanded twist (master and/or hybrid admittance) → virtual fixture →
  resolved rates (eqs. II.7-II.8) → q_d, q̇_d.

Requests (enable motors, change mode, enable a fixture, ...) go through
:class:`vfkit.control.modes.ModeMachine`; a refused request returns its reason and changes
nothing.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from pydantic import BaseModel, ConfigDict, Field

from vfkit.control._kernels import (
    K_ROWS,
    PRM_SIZE,
    X_ROWS,
    finish_torque,
    motors_ramps_pd,
    task_finish,
    update_state,
)
from vfkit.control.admittance import HybridAdmittance
from vfkit.control.computed_torque import perturbed_arm
from vfkit.control.modes import Decision, Mode, ModeMachine
from vfkit.fixtures import Fixture
from vfkit.robot import Sensors, SerialArm
from vfkit.robot.planner import (
    QuinticTrajectory,
    quintic_duration,
    stopping_trajectory,
    within_limits_from,
)

Six = tuple[float, float, float, float, float, float]


class ControllerConfig(BaseModel):
    """Controller settings (SI). Defaults: PID with a triple pole at 20 rad/s per joint."""

    model_config = ConfigDict(extra="forbid")
    dt: float = Field(1e-3, gt=0.0)
    kp: Six = (1200.0,) * 6  # 1/s²   (triple pole at ω = 20 rad/s: 3ω²)
    kd: Six = (60.0,) * 6  # 1/s    (3ω)
    ki: Six = (8000.0,) * 6  # 1/s³  (ω³)
    integral_limit: float = Field(0.01, ge=0.0)  # rad s, anti-windup clamp of ∫e dt
    friction_compensation: float = Field(1.0, ge=0.0, le=1.0)  # fraction of model friction
    friction_speed: float = Field(0.05, gt=0.0)  # rad/s, smoothing of the Coulomb sign
    task_accel: float = Field(1.0, gt=0.0)  # m/s², slew limit of the task-space twist
    task_angular_accel: float = Field(10.0, gt=0.0)  # rad/s²
    velocity_filter: float = Field(0.01, ge=0.0)  # s, first-order time constant
    init_time: float = Field(0.05, gt=0.0)  # s of potentiometer averaging
    soft_start: float = Field(0.3, gt=0.0)  # s, motor torque ramp on enable
    gain_ramp: float = Field(0.5, gt=0.0)  # s, PD gains back in after gravity comp
    gain_fade: float = Field(0.1, gt=0.0)  # s, PD gains out entering gravity comp
    catch_up_tol: float = Field(0.01, gt=0.0)  # rad, |q_d − q| to leave gravity comp
    catch_up_speed: float = Field(0.05, gt=0.0)  # rad/s, |q̇| to leave gravity comp
    qdd_max: Six = (4.0, 4.0, 4.0, 10.0, 10.0, 10.0)  # rad/s², joint moves and stops
    orientation_gain: float = Field(2.0, ge=0.0)  # 1/s, holds the commanded orientation
    rho: float = Field(1e-6, ge=0.0)  # damping of the SR inverse, eq. II.7
    admittance_gain: float = Field(0.004, ge=0.0)  # m/s per N
    admittance_deadband: float = Field(0.5, ge=0.0)  # N
    tool_mass: float = Field(0.05, ge=0.0)  # kg, for the F/T weight compensation
    model_error: float = Field(0.0, ge=0.0, lt=1.0)  # ± fraction on link masses/inertias
    model_seed: int = 0


class Controller:
    """Trajectory planner + computed-torque controller for a serial arm (see module doc)."""

    def __init__(
        self,
        arm: SerialArm,
        config: ControllerConfig | None = None,
        fixtures: dict[str, Fixture] | None = None,
    ) -> None:
        self.cfg = c = config or ControllerConfig()
        self.arm = perturbed_arm(arm, c.model_error, c.model_seed) if c.model_error else arm
        n = self.n = arm.n
        self.fixtures = dict(fixtures or {})
        self.modes = ModeMachine(n)
        # packed arrays for the compiled tick (attributes below are views into them)
        coul = self.arm.coulomb
        self._K = np.vstack(
            [
                c.kp[:n],
                c.kd[:n],
                self.arm.q_min,
                self.arm.q_max,
                self.arm.qd_max,
                c.ki[:n],
                self.arm.viscous,
                coul[:, 0],
                coul[:, 1],
            ]
        ).astype(float)
        self.kp, self.kd = self._K[0], self._K[1]
        self.tau_max = self.arm.tau_max.copy()
        self.qdd_max = np.array(c.qdd_max[:n], dtype=float)
        self.admittance = HybridAdmittance(
            c.admittance_gain,
            deadband=c.admittance_deadband,
            tool_mass=c.tool_mass,
            tool_com=float(arm.tool[2, 3]) / 2,
            gravity=tuple(arm.model.gravity.linear),
        )
        # state (all preallocated: the tick allocates as little as possible)
        self.t = 0.0
        self._X = np.zeros((6, n))
        self.q, self.qd, self.q_d, self.qd_d, self.qdd_d, self.e_int = self._X
        self.tau = np.zeros(n)
        self.offset = np.zeros(n)
        self.brakes = np.ones(n, dtype=bool)
        self.brakes_changed = 0  # incremented whenever ``brakes`` changes
        self._gain_target = 1.0
        self._gain_rate = 0.0
        self._Ms = np.zeros((3, n))
        self.motor_scale, self._motor_target, self._syncing = self._Ms
        self._pending = False
        self._gains_moving = False
        self._filter_name: str | None = None
        self._filter = None
        self._a = np.zeros(n)
        self._have_prev = False
        self._init_sum = np.zeros(n)
        self._init_count = 0
        self._traj: QuinticTrajectory | None = None
        self._traj_t0 = 0.0
        self._traj_mask = np.zeros(n, dtype=bool)
        self._R_ref = np.eye(3)
        self.T = np.eye(4)  # tool pose (4, 4) from the measured joints, last task-space tick
        self._tw = np.zeros(6)
        self._tw_adm = np.zeros(6)
        self._tw_d = np.zeros(6)
        self._diag = np.zeros(4)
        self.force_feedback = np.zeros(3)
        self.saturated = False
        self._prm = np.array(
            [
                c.dt,
                c.dt / c.soft_start,
                1.0,
                c.orientation_gain,
                c.rho,
                c.velocity_filter,
                c.integral_limit,
                c.friction_compensation,
                c.friction_speed,
                c.task_accel,
                c.task_angular_accel,
            ]
        )
        self._tw_prev = np.zeros(6)  # slew-limited task-space twist of the last tick
        self._model, self._data = self.arm.model, self.arm.data
        # the compiled kernels index these layouts without bounds checks
        assert self._K.shape == (K_ROWS, n) and self._X.shape == (X_ROWS, n)
        assert self._prm.shape == (PRM_SIZE,)

    # ---------------------------------------------------------------- requests
    def _do(self, d: Decision, **kw) -> Decision:
        for e in d.effects:
            getattr(self, f"_fx_{e}")(**kw)
        return d

    def initialise(self) -> Decision:
        """Start reading the potentiometers; joint space follows after ``init_time``."""
        return self._do(self.modes.initialise())

    def enable_motors(self, mask: object | None = None) -> Decision:
        """Enable motors (all by default): q_d ← q, brakes off, torque ramps in."""
        m = self._mask(mask)
        new = m & ~self.modes.motors
        return self._do(self.modes.enable_motors(m), mask=new)

    def disable_motors(self, mask: object | None = None) -> Decision:
        """Disable motors (all by default): zero torque, brakes on, planner to joint space."""
        m = self._mask(mask)
        off = m & self.modes.motors
        return self._do(self.modes.disable_motors(m), mask=off)

    def joint_mode(self) -> Decision:
        return self._do(self.modes.joint_mode())

    def task_mode(self) -> Decision:
        return self._do(self.modes.task_mode())

    def gravity_on(self) -> Decision:
        return self._do(self.modes.gravity_on())

    def gravity_off(self) -> Decision:
        return self._do(self.modes.gravity_off())

    def fixture_on(self, name: str) -> Decision:
        return self.modes.fixture_on(name, list(self.fixtures))

    def fixture_off(self) -> Decision:
        self.force_feedback[:] = 0.0
        return self.modes.fixture_off()

    def admittance_on(self) -> Decision:
        d = self.modes.admittance_on()
        self.admittance.enabled = self.modes.admittance
        return d

    def admittance_off(self) -> Decision:
        d = self.modes.admittance_off()
        self.admittance.enabled = False
        return d

    def move_joints(self, q_target: object, duration: float | None = None) -> Decision:
        """Quintic joint-space move from the current q_d; duration from the speed limits."""
        q1 = np.asarray(q_target, dtype=float)
        if q1.shape != (self.n,) or not np.all(np.isfinite(q1)):
            return Decision(False, f"q_target must be {self.n} finite joint values")
        ok = self.arm.within_limits(q1)
        return self._do(self.modes.move_joints(ok), q1=q1, duration=duration)

    @property
    def mode(self) -> Mode:
        return self.modes.mode

    def _mask(self, mask: object | None) -> np.ndarray:
        if mask is None:
            return np.ones(self.n, dtype=bool)
        m = np.asarray(mask, dtype=bool)
        if m.shape != (self.n,):
            raise ValueError(f"motor mask must have {self.n} booleans, got shape {m.shape}")
        return m

    # ------------------------------------------------------------------ effects
    def _fx_init(self, **_):
        self._init_sum[:] = 0.0
        self._init_count = 0

    def _fx_sync_qd(self, mask, **_):
        # q_d slews to the measured q first (no jump); the tick then releases the brake
        # and the soft start ramps the torque in
        self._syncing[mask] = 1.0
        self._pending = True

    def _fx_motors_off(self, mask, **_):
        self.motor_scale[mask] = 0.0
        self._motor_target[mask] = 0.0
        self._syncing[mask] = 0.0
        self.brakes[mask] = True
        self.brakes_changed += 1
        self._fx_stop()

    def _fx_stop(self, **_):
        self.admittance.enabled = False
        self.force_feedback[:] = 0.0
        en = self.modes.motors
        v = np.where(en, self.qd_d, 0.0)
        acc = np.where(en, self.qdd_d, 0.0)
        if np.any(np.abs(v) > 1e-9) or np.any(np.abs(acc) > 1e-9):
            self._start(stopping_trajectory(self.q_d, v, self.qdd_max, a0=acc))
        else:
            self._traj = None
            self.modes.moving = False
            self.qd_d[:] = 0.0
            self.qdd_d[:] = 0.0

    def _fx_task_start(self, **_):
        self._traj = None
        self.qd_d[:] = 0.0
        self.qdd_d[:] = 0.0
        self._tw_prev[:] = 0.0
        self._R_ref = self.arm.fk(self.q)[:3, :3].copy()  # hold the measured orientation

    def _fx_fade_gains(self, **_):
        self._ramp_gains(0.0, self.cfg.gain_fade)

    def _fx_move(self, q1, duration, **_):
        if duration is None:
            duration = quintic_duration(self.q_d, q1, self.arm.qd_max, self.qdd_max, 0.05)
        if self._traj is None:
            self._start(QuinticTrajectory(self.q_d, q1, duration))
        else:  # retargeting during a motion: start from the current velocity/acceleration
            self._start(
                within_limits_from(
                    self.q_d.copy(),
                    q1,
                    duration,
                    self.qd_d.copy(),
                    self.qdd_d.copy(),
                    self.arm.qd_max,
                    self.qdd_max,
                )
            )

    def _start(self, traj: QuinticTrajectory) -> None:
        self._traj = traj
        self._traj_t0 = self.t
        self._traj_mask = self.modes.motors & (self._syncing == 0.0)
        self.modes.moving = True

    def _ramp_gains(self, target: float, duration: float) -> None:
        self._gain_target = target
        self._gain_rate = abs(target - self.gain_scale) / duration * self.cfg.dt
        if self._gain_rate == 0.0:
            self.gain_scale = target
        self._gains_moving = self.gain_scale != self._gain_target

    @property
    def gain_scale(self) -> float:
        """Scale s of the PD gains: 1 normally, 0 in gravity compensation, ramps between."""
        return float(self._prm[2])

    @gain_scale.setter
    def gain_scale(self, v: float) -> None:
        self._prm[2] = v

    # --------------------------------------------------------------------- tick
    def tick(self, s: Sensors, master_twist: np.ndarray | None = None) -> np.ndarray:
        """Joint torques (n,) N m for this period from the sensors and the master's twist.

        The returned array is the controller's buffer: copy it to keep it.
        """
        modes = self.modes
        if modes.initialising:
            self._initialisation(s)
        prm = self._prm
        update_state(s.encoders, self.offset, self._X, prm[0], prm[5], self._have_prev)
        mode = modes.mode
        self._have_prev = mode is not Mode.INIT
        self.t = s.t
        if self._gains_moving:
            self._step_gains()
        if mode is Mode.TASK:
            self._task_space(s, master_twist)  # ends with the motor ramps and PD law
        elif mode is Mode.INIT:
            self.tau[:] = 0.0
            return self.tau
        else:
            self._joint_space(mode)
            motors_ramps_pd(self._X, self._K, self._Ms, modes.flags, prm, self._a)
        if self._pending:
            self._release_brakes()
        self.tau[:] = pin.rnea(self._model, self._data, self.q, self.qd, self._a)
        self.saturated = finish_torque(
            self._X, self._K, prm, self.motor_scale, self.tau_max, self.tau
        )
        return self.tau

    def _release_brakes(self) -> None:
        """Release the brakes of enabled joints whose q_d has reached q (soft start on)."""
        go = self.modes.motors & (self._syncing == 0.0) & self.brakes
        if go.any():
            self.brakes[go] = False
            self.brakes_changed += 1
        self._pending = bool(np.any(self._syncing))

    def _initialisation(self, s: Sensors) -> None:
        """Initialisation subsystem: average potentiometers − encoders for ``init_time``."""
        self._init_sum += s.potentiometers - s.encoders
        self._init_count += 1
        if self._init_count * self.cfg.dt >= self.cfg.init_time:
            self.offset[:] = self._init_sum / self._init_count
            self.modes.initialised()
            self.q[:] = self.offset + s.encoders
            self.q_d[:] = self.q
            self.qd[:] = 0.0

    def _joint_space(self, mode: Mode) -> None:
        """Joint Space subsystem (moves, holds, stops) and the gravity-compensation follow."""
        if self._traj is not None:  # a move or a smooth stop (also into gravity comp)
            tr = self._traj
            te = self.t - self._traj_t0
            q, v, a = tr(te)
            # only joints whose motor ran when the trajectory started and still runs follow
            # it; the others follow their measured q (tick kernel) or hold where they synced
            live = self._traj_mask & self.modes.motors & (self._syncing == 0.0)
            self.q_d[live], self.qd_d[live], self.qdd_d[live] = q[live], v[live], a[live]
            if te >= tr.duration:
                self._traj = None
                self.modes.moving = False
            return
        self.qd_d[:] = 0.0
        self.qdd_d[:] = 0.0
        if mode in (Mode.GRAVITY, Mode.RECOVER):
            # once the PD gains are out, the joint-space planner follows the arm (moved by
            # hand), slewing at q̇_max; while they fade out or back in, q_d holds
            if self._prm[2] == 0.0:
                step = self.arm.qd_max * self._prm[0]
                self.q_d += np.clip(self.q - self.q_d, -step, step)
            if mode is Mode.RECOVER and self._gain_target < 1.0:
                caught = np.max(np.abs(self.q_d - self.q)) < self.cfg.catch_up_tol
                if caught and np.max(np.abs(self.qd)) < self.cfg.catch_up_speed:
                    self._ramp_gains(1.0, self.cfg.gain_ramp)
            elif mode is Mode.RECOVER and self.gain_scale >= 1.0:
                self.modes.recovered()

    def _task_space(self, s: Sensors, master_twist: np.ndarray | None) -> None:
        """Task Space subsystem: twist → fixture → resolved rates (Figure III.6)."""
        if master_twist is not None and type(master_twist) is not np.ndarray:
            master_twist = np.asarray(master_twist, dtype=np.float64)
        T, J = self.arm.fk_jacobian(self.q)
        self.T = T
        tw = self._tw
        if self.admittance.enabled or master_twist is None:
            tw[:] = 0.0 if master_twist is None else master_twist
            if self.admittance.enabled:
                tw += self.admittance.twist(s.ft, T[:3, :3], self._tw_adm)
        else:
            tw = master_twist  # read only: the filter writes into its own buffers
        name = self.modes.fixture
        if name is not None:
            if name is not self._filter_name:  # bind the active fixture's loop entry once
                self._filter_name = name
                self._filter = self.fixtures[name].filter_into
            self._filter(T[:3, 3], tw, self._tw_d, self.force_feedback, self._diag)
            tw_d = self._tw_d
        else:
            tw_d = tw
        # orientation: integrate the commanded angular velocity and close the loop on it
        if tw_d[3] or tw_d[4] or tw_d[5]:
            if not np.isnan(tw_d[3:]).any():
                self._R_ref = pin.exp3(tw_d[3:] * self._prm[0]) @ self._R_ref
        task_finish(
            J,
            T,
            tw_d,
            self._tw_prev,
            self._R_ref,
            self._X,
            self._K,
            self._Ms,
            self.modes.flags,
            self._prm,
            self._a,
        )  # eqs. II.7-II.8, motor ramps, PD law

    def _step_gains(self) -> None:
        step = self._gain_rate
        if self.gain_scale < self._gain_target:
            self.gain_scale = min(self._gain_target, self.gain_scale + step)
        else:
            self.gain_scale = max(self._gain_target, self.gain_scale - step)
        self._gains_moving = self.gain_scale != self._gain_target
