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

from typing import Annotated

import numpy as np
import pinocchio as pin
from pydantic import Field

from vfkit._config import ConfigModel
from vfkit._jit import entry
from vfkit.control import _layout as L
from vfkit.control._kernels import screen_twist
from vfkit.control._tick import (
    LOOP_LAWS,
    joint_step,
    task_apply_step,
    task_rates_step,
    task_step,
    tick_begin,
    tick_finish,
    ws_views,
)
from vfkit.control.admittance import HybridAdmittance
from vfkit.control.computed_torque import perturbed_arm
from vfkit.control.constraints import ConstraintLayer
from vfkit.control.modes import Decision, Mode, ModeMachine
from vfkit.fixtures import Fixture
from vfkit.fixtures.constraints import Constraint, ForbiddenRegion, JointLimits
from vfkit.robot import Sensors, SerialArm
from vfkit.robot.planner import (
    QuinticTrajectory,
    quintic_duration,
    stopping_trajectory,
    within_limits_from,
)

#: The tick's Jacobian frame: world axes at the tool point, rows [v; w] (SerialArm.jacobian)
_LWA = pin.LOCAL_WORLD_ALIGNED
#: A constraint's push at the master: this many N per m/s of the tool velocity it removed
CONSTRAINT_FORCE_GAIN = 200.0
#: and the force feedback's norm with it saturated at (N)
CONSTRAINT_FORCE_MAX = 5.0

Gain = Annotated[float, Field(gt=0.0, le=1e6)]
Gain0 = Annotated[float, Field(ge=0.0, le=1e7)]
Accel = Annotated[float, Field(gt=0.0, le=1e3)]
Six = tuple[Gain, Gain, Gain, Gain, Gain, Gain]
Six0 = tuple[Gain0, Gain0, Gain0, Gain0, Gain0, Gain0]
SixAccel = tuple[Accel, Accel, Accel, Accel, Accel, Accel]


class ControllerConfig(ConfigModel):
    """Controller settings (SI), validated: every value finite and in its stated range.

    Defaults: PID with a triple pole at 20 rad/s per joint.
    """

    dt: float = Field(1e-3, gt=0.0, le=0.01)  # s, must equal the plant timestep
    kp: Six = (1200.0,) * 6  # 1/s²   (triple pole at ω = 20 rad/s: 3ω²)
    kd: Six = (60.0,) * 6  # 1/s    (3ω)
    ki: Six0 = (8000.0,) * 6  # 1/s³  (ω³)
    integral_limit: float = Field(0.01, ge=0.0, le=1.0)  # rad s, anti-windup clamp of ∫e dt
    integral_deadband: float = Field(0.0, ge=0.0, le=0.01)  # rad, |e| below: ∫e frozen
    friction_compensation: float = Field(1.0, ge=0.0, le=1.0)  # fraction of model friction
    friction_speed: float = Field(0.05, gt=0.0, le=10.0)  # rad/s, smoothing of the sign
    friction_error_gain: float = Field(100.0, ge=0.0, le=1e4)  # 1/s, see finish_torque
    friction_error_filter: float = Field(0.02, ge=0.0, le=1.0)  # s
    task_accel: float = Field(1.0, gt=0.0, le=100.0)  # m/s², slew limit of the task twist
    task_angular_accel: float = Field(10.0, gt=0.0, le=1000.0)  # rad/s²
    max_linear_speed: float = Field(0.25, gt=0.0, le=2.0)  # m/s, accepted twists saturate
    max_angular_speed: float = Field(1.0, gt=0.0, le=10.0)  # rad/s
    reject_factor: float = Field(10.0, ge=1.0, le=1e3)  # twists above factor × max: rejected
    velocity_filter: float = Field(0.01, ge=0.0, le=1.0)  # s, first-order time constant
    accel_filter: float = Field(0.02, ge=0.0, le=1.0)  # s, task-space q̈_d feed-forward
    init_time: float = Field(0.05, gt=0.0, le=10.0)  # s of potentiometer averaging
    soft_start: float = Field(0.3, gt=0.0, le=10.0)  # s, feedback ramp on enable
    brake_hold: float = Field(0.04, ge=0.0, le=1.0)  # s the torque is held as a brake engages
    torque_ramp_out: float = Field(0.02, gt=0.0, le=1.0)  # s, torque ramp to zero after it
    gain_ramp: float = Field(0.5, gt=0.0, le=10.0)  # s, PD gains back in after gravity comp
    gain_fade: float = Field(0.1, gt=0.0, le=10.0)  # s, PD gains out entering gravity comp
    catch_up_tol: float = Field(0.01, gt=0.0, le=1.0)  # rad, |q_d − q| to leave gravity comp
    catch_up_speed: float = Field(0.05, gt=0.0, le=10.0)  # rad/s, |q̇| to leave it
    qdd_max: SixAccel = (4.0, 4.0, 4.0, 10.0, 10.0, 10.0)  # rad/s², moves and limits
    stop_decel_factor: float = Field(2.0, ge=1.0, le=10.0)  # smooth stops: × qdd_max
    orientation_gain: float = Field(2.0, ge=0.0, le=100.0)  # 1/s, holds the orientation
    orientation_error_max: float = Field(0.05, gt=0.0, le=1.0)  # rad, reference lead bound
    rho: float = Field(1e-6, ge=0.0, le=1.0)  # damping of the SR inverse far from singular
    sigma_eps: float = Field(0.08, ge=0.0, le=10.0)  # singular value where damping begins
    damping_max: float = Field(0.04, ge=0.0, le=10.0)  # λ_max, damping at σ = 0
    limit_band: float = Field(0.003, ge=0.0, le=0.5)  # rad, soft limits start this far in
    limit_softness: float = Field(0.01, gt=0.0, le=1.0)  # rad past the band for τ_max
    limit_brake_speed: float = Field(1.0, gt=0.0, le=10.0)  # rad/s excess speed for τ_max
    limit_hard_softness: float = Field(0.005, gt=0.0, le=1.0)  # rad past a limit for τ_max
    torque_fault: float = Field(20.0, gt=1.0, le=1e6)  # |τ| > this × τ_max: fault
    admittance_gain: float = Field(0.004, ge=0.0, le=1.0)  # m/s per N
    admittance_deadband: float = Field(0.5, ge=0.0, le=100.0)  # N
    tool_mass: float = Field(0.05, ge=0.0, le=50.0)  # kg, for the F/T weight compensation
    model_error: float = Field(0.0, ge=0.0, lt=1.0)  # ± fraction, see perturbed_arm
    model_seed: int = Field(0, ge=0)


class Controller:
    """Trajectory planner + computed-torque controller for a serial arm (see module doc)."""

    def __init__(
        self,
        arm: SerialArm,
        config: ControllerConfig | None = None,
        fixtures: dict[str, Fixture] | None = None,
        constraints: dict[str, Constraint] | None = None,
    ) -> None:
        self.cfg = c = config or ControllerConfig()
        self.arm = perturbed_arm(arm, c.model_error, c.model_seed) if c.model_error else arm
        n = self.n = arm.n
        self.fixtures = dict(fixtures or {})
        #: The declared hard constraints, composed in the task step's QP while switched on
        self.constraints = ConstraintLayer({}, shaft=float(arm.tool[2, 3]))
        self.set_constraints(constraints or {}, on=False)
        self.modes = ModeMachine(n)
        # one workspace for the compiled tick: the arrays below are views into it (layout in
        # vfkit.control._layout)
        self._W = np.zeros(L.ws_size(n))
        self._bind_views()
        coul = self.arm.coulomb
        k_lim = self.arm.tau_max / c.limit_softness
        K = self._K
        K[L.K_KP], K[L.K_KD], K[L.K_KI] = c.kp[:n], c.kd[:n], c.ki[:n]
        K[L.K_QMIN], K[L.K_QMAX], K[L.K_QDMAX] = self.arm.q_min, self.arm.q_max, self.arm.qd_max
        K[L.K_VISC], K[L.K_COUL_POS], K[L.K_COUL_NEG] = self.arm.viscous, coul[:, 0], coul[:, 1]
        K[L.K_QDDMAX] = c.qdd_max[:n]
        K[L.K_LIM_K] = k_lim
        K[L.K_LIM_D] = self.arm.tau_max / c.limit_brake_speed
        K[L.K_TAU_MAX] = self.arm.tau_max
        K[L.K_LIM_HARD] = self.arm.tau_max / c.limit_hard_softness
        self.tau_max = self.arm.tau_max.copy()
        self.admittance = HybridAdmittance(
            c.admittance_gain,
            deadband=c.admittance_deadband,
            tool_mass=c.tool_mass,
            tool_com=float(arm.tool[2, 3]) / 2,
            gravity=tuple(arm.model.gravity.linear),
        )
        # state (all preallocated: the tick allocates as little as possible)
        self.t = 0.0
        self.brakes = self.modes.brakes  # view: the brake command of each joint
        self.brakes_changed = 0  # incremented whenever ``brakes`` changes
        self._gain_target = 1.0
        self._gain_rate = 0.0
        self._fade_after_stop = False
        self._pending = False
        self._gains_moving = False
        self._filter = None
        self._have_prev = False
        self._init_sum = np.zeros(n)
        self._init_count = 0
        self._traj: QuinticTrajectory | None = None
        self._traj_t0 = 0.0
        self._traj_mask = np.zeros(n, dtype=bool)
        self._R_ref[:] = np.eye(3)
        self.T = np.eye(4)  # tool pose (4, 4) from the measured joints, last task-space tick
        self._tw_in = np.zeros(6)
        self._tw_adm = np.zeros(6)
        self._v_min[:] = 1.0 / np.sqrt(6.0)  # smallest singular direction estimate
        self.saturated = False
        # input screening and faults
        self.rejected = 0  # twists refused (non-finite, above the rejection limit, malformed)
        self.rejections: dict[str, int] = {}
        self.last_rejection: str | None = None
        self.fault_log: list[tuple[float, str]] = []  # (t, reason) of every latched fault
        self._fault_cause: str | None = None
        self._encoders_bad = False
        self.deadline_streak = 0  # consecutive missed deadlines, kept by the loop runner
        p = self._prm
        p[L.P_VSAT], p[L.P_WSAT] = c.max_linear_speed, c.max_angular_speed
        p[L.P_VREJ] = c.reject_factor * c.max_linear_speed
        p[L.P_WREJ] = c.reject_factor * c.max_angular_speed
        p[L.P_DT], p[L.P_SOFT_STEP], p[L.P_GAIN] = c.dt, c.dt / c.soft_start, 1.0
        p[L.P_ORIENT_GAIN], p[L.P_RHO], p[L.P_VFILTER] = (
            c.orientation_gain,
            c.rho,
            c.velocity_filter,
        )
        p[L.P_ILIM], p[L.P_IDEAD] = c.integral_limit, c.integral_deadband
        p[L.P_FRIC], p[L.P_FRIC_SPEED] = c.friction_compensation, c.friction_speed
        p[L.P_TASK_ACC], p[L.P_TASK_WACC] = c.task_accel, c.task_angular_accel
        p[L.P_SIGMA_EPS], p[L.P_DAMP_MAX] = c.sigma_eps, c.damping_max
        p[L.P_ORIENT_ERR_MAX] = c.orientation_error_max
        p[L.P_GATE_STEP] = c.dt / c.torque_ramp_out
        p[L.P_LIM_BAND], p[L.P_TORQUE_FAULT] = c.limit_band, c.torque_fault
        p[L.P_AFILTER] = c.accel_filter
        p[L.P_FRIC_ERR] = c.friction_error_gain
        p[L.P_EFILTER] = c.friction_error_filter
        self._driven = False  # whether the last task-space tick had an operator's input
        self._model, self._data = self.arm.model, self.arm.data
        # the tick's kinematics straight from Pinocchio: the tool frame's id, and its pose in
        # the data (a reference that each Jacobian's forward pass updates)
        self._fid = self.arm.tool_frame_id
        self._oMf = self._data.oMf[self._fid]
        self._warm: set[int] = set()
        self._warm_kernels()
        for fx in self.fixtures.values():
            self._warm_up(fx)

    # ---------------------------------------------------------------- requests
    def _bind_views(self) -> None:
        """The named arrays as views into the workspace ``_W`` (bound again in a copy, whose
        arrays would otherwise be copies apart from its workspace)."""
        (
            self._X,
            self._K,
            self._Ms,
            self._prm,
            self._a,
            self.tau,
            self.offset,
            self._tw_raw,
            self._tw,
            self._tw_d,
            self._tw_prev,
            self._R_ref,
            self._task_diag,
            self._v_min,
            self.force_feedback,
            self._diag,
            self._qd_cmd,
        ) = ws_views(self._W, self.n)
        X, K, Ms = self._X, self._K, self._Ms
        self.q, self.qd, self.q_d = X[L.X_Q], X[L.X_QD], X[L.X_QREF]
        self.qd_d, self.qdd_d, self.e_int = X[L.X_QDREF], X[L.X_QDDREF], X[L.X_EINT]
        self._e_filt = X[L.X_EFILT]
        self.kp, self.kd, self.qdd_max = K[L.K_KP], K[L.K_KD], K[L.K_QDDMAX]
        self.motor_scale, self._motor_target = Ms[L.M_SCALE], Ms[L.M_TARGET]
        self._syncing, self.torque_gate = Ms[L.M_SYNC], Ms[L.M_GATE]

    def __setstate__(self, state: dict) -> None:
        """A copy (``copy.deepcopy``, pickle) views its own workspace and reads its tool pose
        from its own data."""
        self.__dict__.update(state)
        self._bind_views()
        self._oMf = self._data.oMf[self._fid]
        self._bind_entries()

    @property
    def v_sat(self) -> float:
        """Accepted master twists saturate at |v| ≤ this (m/s)."""
        return float(self._prm[L.P_VSAT])

    @property
    def w_sat(self) -> float:
        """And at |ω| ≤ this (rad/s)."""
        return float(self._prm[L.P_WSAT])

    @property
    def v_reject(self) -> float:
        """Master twists with |v| above this are rejected (m/s)."""
        return float(self._prm[L.P_VREJ])

    @property
    def w_reject(self) -> float:
        """Or with |ω| above this (rad/s)."""
        return float(self._prm[L.P_WREJ])

    def _do(self, d: Decision, **kw) -> Decision:
        for e in d.effects:
            getattr(self, f"_fx_{e}")(**kw)
        return d

    def initialise(self) -> Decision:
        """Start reading the potentiometers; joint space follows after ``init_time``."""
        return self._do(self.modes.initialise())

    def enable_motors(self, mask: object | None = None) -> Decision:
        """Enable motors (all by default): q_d ← q, brakes off, feedback ramps in."""
        m = self._mask(mask)
        if isinstance(m, Decision):
            return m
        new = m & ~self.modes.motors
        return self._do(self.modes.enable_motors(m), mask=new)

    def disable_motors(self, mask: object | None = None) -> Decision:
        """Disable motors (all by default): brakes on, torque held while they engage, then
        zero; the planner goes to joint space."""
        m = self._mask(mask)
        if isinstance(m, Decision):
            return m
        off = m & self.modes.motors
        return self._do(self.modes.disable_motors(m), mask=off)

    def joint_mode(self) -> Decision:
        return self._do(self.modes.joint_mode())

    def task_mode(self) -> Decision:
        return self._do(self.modes.task_mode())

    def gravity_on(self) -> Decision:
        return self._do(self.modes.gravity_on())

    def gravity_off(self) -> Decision:
        d = self.modes.gravity_off()
        if d.ok:
            self._fade_after_stop = False
        return d

    def fixture_on(self, name: str) -> Decision:
        d = self.modes.fixture_on(name, list(self.fixtures))
        if d.ok:
            self._warm_up(self.fixtures[name])
        return d

    def set_fixtures(self, fixtures: dict[str, Fixture]) -> Decision:
        """Replace the named fixtures (a new scene), refused while a fixture is active. Each
        new one is warmed up here; call :meth:`warm_up` on them first from another thread
        to keep this call short inside a paced loop."""
        if self.modes.fixture is not None:
            return Decision(
                False, f"switch the fixture {self.modes.fixture!r} off before replacing fixtures"
            )
        for fx in fixtures.values():
            self._warm_up(fx)
        self.fixtures = dict(fixtures)
        return Decision(True)

    def warm_up(self, fixture: Fixture) -> None:
        """Load a fixture's compiled code now (milliseconds), before it goes live."""
        self._warm_up(fixture)

    def _warm_kernels(self) -> None:
        """Call each compiled kernel once on a scratch copy of the workspace: their first
        call loads compiled code (tens of ms), which must not happen inside a paced tick."""
        W, flags = self._W.copy(), self.modes.flags.copy()
        T, J = self.arm.fk_jacobian(np.zeros(self.n))
        tick_begin(np.zeros(self.n), W, False, 1)
        task_step(J, T.copy(), W, flags, True, True)
        joint_step(W, flags)
        tick_finish(W, flags, np.zeros(self.n))
        screen_twist(np.zeros(6), 1.0, 1.0, 2.0, 2.0, np.zeros(6))
        self._bind_entries()

    def _bind_entries(self) -> None:
        """The tick's stages on the controller's own buffers, called straight into their
        compiled code (:func:`vfkit._jit.entry`), bound for the types that Pinocchio's
        Jacobian, pose and RNEA return here."""
        W, flags, q = self._W, self.modes.flags, np.zeros(self.n)
        d = self.arm.model.createData()  # the checks' calls leave the controller's data alone
        J = pin.computeFrameJacobian(self._model, d, q, self._fid, _LWA)
        T = d.oMf[self._fid].homogeneous
        tau = pin.rnea(self._model, d, q, q, q)
        task_step(J, T, W.copy(), flags.copy(), True, True)  # the very types of the tick
        task_rates_step(J, T, W.copy(), flags.copy(), True, True)  # with constraints on
        task_apply_step(W.copy(), flags.copy())
        tick_finish(W.copy(), flags.copy(), tau)
        self._task_step = entry(task_step, J, T, W, flags, True, True)
        self._tick_finish = entry(tick_finish, W, flags, tau)
        self._joint_step = entry(joint_step, W, flags)
        self._J0, self._T0 = J, T  # the types the loop laws' task steps are bound for
        # id(fixture) -> (fixture, its loop law's task step, its arrays), bound at warm-up
        self._loop_laws: dict[int, tuple] = {}
        self._filter_fx = None  # the fixture the tick's law entries are bound to
        self._fused = None
        self._fused_args: tuple = ()
        self._enc: np.ndarray | None = None  # the encoders' array tick_begin is bound for
        self._tick_begin = None
        for fx in self.fixtures.values():
            self._bind_loop_law(fx)

    def _bind_loop_law(self, fx: Fixture) -> None:
        """Bind ``fx``'s built-in law inside the task step (:meth:`Fixture.loop_law`), its
        compiled code loaded now (outside the loop) on scratch copies of the state."""
        law = fx.loop_law()
        if law is None or law[0] not in LOOP_LAWS or id(fx) in self._loop_laws:
            return
        k, args = LOOP_LAWS[law[0]], law[1]
        W, flags, J, T = self._W, self.modes.flags, self._J0, self._T0
        k(J, T, W.copy(), flags.copy(), True, *(a.copy() for a in args))
        self._loop_laws[id(fx)] = (fx, entry(k, J, T, W, flags, True, *args), args)

    def _bind_encoders(self, enc: object) -> None:
        """Call :func:`tick_begin` straight into its code for the encoders' array ``enc``
        from now on, if it is a float64 (n,) buffer (a plant's, read each tick)."""
        ok = type(enc) is np.ndarray and enc.dtype == np.float64 and enc.shape == (self.n,)
        if ok and enc.flags.c_contiguous and enc.flags.aligned:
            self._tick_begin = entry(tick_begin, enc, self._W, False, 1)
            self._enc = enc

    def __getstate__(self) -> dict:
        """A copy's state without the bound compiled entries (bound again on arrival)."""
        state = dict(self.__dict__)
        drop = ("_task_step", "_tick_finish", "_joint_step", "_tick_begin", "_enc")
        for k in (*drop, "_loop_laws", "_filter_fx", "_fused", "_fused_args", "_filter"):
            state.pop(k, None)
        return state

    def _warm_up(self, fx: Fixture) -> None:
        """Run a fixture's loop entry once outside the loop: its first call loads compiled
        code (milliseconds), which would otherwise stall the first tick it is active."""
        if getattr(fx, "dt", self.cfg.dt) != self.cfg.dt:
            fx.dt = self.cfg.dt  # terms(p, v, dt) sees this loop's period
        if id(fx) in self._warm:
            return
        p = np.eye(4)[:3, 3]  # a column view, as the tick passes the tool position
        fx.filter_into(p, np.zeros(6), np.zeros(6), np.zeros(3), np.zeros(4))
        fx.filter_into(np.zeros(3), np.zeros(6), np.zeros(6), np.zeros(3), np.zeros(4))
        self._warm.add(id(fx))
        self._bind_loop_law(fx)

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
        try:
            q1 = np.asarray(q_target, dtype=float)
        except Exception:  # noqa: BLE001 - any object may arrive from a page or a device
            return Decision(False, f"q_target must be {self.n} finite joint values")
        if q1.shape != (self.n,) or not np.all(np.isfinite(q1)):
            return Decision(False, f"q_target must be {self.n} finite joint values")
        if duration is not None:
            try:
                duration = float(duration)
            except (TypeError, ValueError):
                return Decision(False, f"duration must be a number of seconds, got {duration!r}")
            if not (np.isfinite(duration) and 0.0 < duration <= 3600.0):
                return Decision(False, f"duration must be in (0, 3600] s, got {duration!r}")
        ok = self.arm.within_limits(q1)
        traj = self._plan_move(q1, duration) if ok else None
        path_ok = traj is None or self._path_within_limits(traj)
        why = self._path_enters_region(traj) if traj is not None and path_ok else None
        if why is not None:
            return Decision(False, why)
        return self._do(self.modes.move_joints(ok, path_ok), traj=traj)

    def _path_enters_region(self, traj: QuinticTrajectory, samples: int = 60) -> str | None:
        """Why the move ``traj`` may not run: its tool (tip or shaft) enters an active
        forbidden region somewhere along it (sampled at ``samples`` points); None if not."""
        layer = self.constraints
        regions = [(n, layer.constraints[n]) for n in layer.active]
        regions = [(n, c) for n, c in regions if isinstance(c, ForbiddenRegion)]
        for k in range(1, samples + 1) if regions else ():
            s = k / samples
            q = traj(s * traj.duration)[0]
            T = self.arm.fk(q)
            st = layer.state(q, T, np.zeros((6, self.n)))
            for name, c in regions:
                d = c.clearance(st)
                if d < 0.0:
                    return (
                        f"the move's path enters the forbidden {c.kind} {name!r} ({-1e3 * d:.1f}"
                        f" mm inside, {100 * s:.0f} % of the way): move around it in task space"
                    )
        return None

    def estop(self) -> Decision:
        """Emergency stop: latches a fault (brakes on, torque out); clear it with
        :meth:`acknowledge`."""
        self.raise_fault("emergency stop requested", cause="estop")
        return Decision(True)

    def raise_fault(self, reason: str, cause: str = "external", cut: bool = False) -> None:
        """Latch a fault: every motor disabled (brakes on; the torque is held while they
        engage, or cut at once with ``cut``), joint space, fixture and admittance off.
        Only :meth:`acknowledge` clears it, and not while its cause persists."""
        if self.modes.fault is None:
            self.fault_log.append((self.t, reason))
            self._fault_cause = cause  # "encoders", "torque", "estop", "deadline", ...
        mask = self.modes.motors.copy()
        self._do(self.modes.latch_fault(reason), mask=mask)
        self.admittance.enabled = False
        self.gain_scale = 1.0  # motors are off: back to the normal gains for re-enabling
        self._gain_target, self._gains_moving, self._fade_after_stop = 1.0, False, False
        if cut:
            self._Ms[L.M_GATE] = 0.0
            self._Ms[L.M_HOLD] = 0.0
            self.tau[:] = 0.0
            # non-finite entries of the state restart (q_d from the measured joints, the rest
            # from zero): whatever made the torque non-finite cannot outlive the fault; finite
            # ones are kept (a disabled joint's q_d slews to q, it never jumps)
            X = self._X
            for row in range(L.X_QD, L.X_ROWS):
                bad = ~np.isfinite(X[row])
                X[row][bad] = self.q[bad] if row == L.X_QREF else 0.0
            self._tw_prev[:] = 0.0

    def acknowledge(self) -> Decision:
        """Clear a latched fault once its cause is gone; motors stay disabled."""
        return self.modes.acknowledge(self._cause_persists())

    def _cause_persists(self) -> str | None:
        """Why a fault cannot be cleared now (whatever its first cause), or None."""
        if self._encoders_bad:
            return "the encoder readings are not finite"
        if self.deadline_streak > 0:
            return "the control loop is still missing its deadlines"
        if not (
            np.isfinite(self._K).all()
            and np.isfinite(self._prm).all()
            and np.isfinite(self.offset).all()
        ):
            return "the controller's gains or settings are not finite"
        return None

    @property
    def fault(self) -> str | None:
        """Reason of the latched fault, or None."""
        return self.modes.fault

    def status(self) -> dict:
        """Snapshot for displays and logs: mode, fault, rejections, saturation, fixture."""
        return {
            "mode": "fault" if self.modes.fault else self.modes.mode.value,
            "fault": self.modes.fault,
            "fault_cause": self._fault_cause if self.modes.fault else None,
            "faults": len(self.fault_log),
            "fixture": self.modes.fixture,
            "rejected": self.rejected,
            "last_rejection": self.last_rejection,
            "rejections": dict(self.rejections),
            "saturated": self.saturated,
            "sigma_min": float(self._task_diag[0]),
            "constraints": self.constraints.status(),
        }

    def constraint_on(self, name: str) -> Decision:
        """Switch a declared constraint on (refused with the reason where the tool is inside
        its forbidden region now); it acts in task space under any fixture or none."""
        T, J = self.arm.fk_jacobian(self.q)
        why = self.constraints.switch_on(name, self.constraints.state(self.q, T, J))
        return Decision(why is None, why or "")

    def set_constraints(self, constraints: dict[str, Constraint], on: bool = True) -> list[str]:
        """Replace the declared constraints (a new scene) and, with ``on``, switch each on;
        returns the reasons of those refused (they stay declared, off). Joint limits left
        without limits get this arm's."""
        self.constraints = ConstraintLayer(constraints, shaft=self.constraints.shaft)
        for k in constraints.values():
            if isinstance(k, JointLimits) and k.q_min is None:
                k.bind(self.arm.q_min, self.arm.q_max, self.arm.qd_max)
        refused = []
        for name in [n for n, k in constraints.items() if k.start_on] if on else ():
            d = self.constraint_on(name)
            if not d.ok:
                refused.append(f"constraint {name!r} stays off: {d.reason}")
        return refused

    def constraint_off(self, name: str) -> Decision:
        why = self.constraints.switch_off(name)
        return Decision(why is None, why or "")

    @property
    def mode(self) -> Mode:
        return self.modes.mode

    def _mask(self, mask: object | None) -> np.ndarray | Decision:
        if mask is None:
            return np.ones(self.n, dtype=bool)
        try:
            m = np.asarray(mask)
        except Exception:  # noqa: BLE001 - any object may arrive from a page or a device
            m = None
        if m is None or m.shape != (self.n,) or m.dtype != np.bool_:
            got = "an unreadable value" if m is None else f"shape {m.shape}, dtype {m.dtype}"
            return Decision(False, f"motor mask must be {self.n} booleans, got {got}")
        return m.copy()

    # ------------------------------------------------------------------ effects
    def _fx_init(self, **_):
        self._init_sum[:] = 0.0
        self._init_count = 0

    def _fx_sync_qd(self, mask, **_):
        # q_d slews to the measured q first (no jump); then the brake releases with the
        # feed-forward on at once, and the soft start ramps the feedback in
        self._syncing[mask] = 1.0
        self._pending = True

    def _fx_motors_off(self, mask, **_):
        self.motor_scale[mask] = 0.0
        self._motor_target[mask] = 0.0
        self._syncing[mask] = 0.0
        self._Ms[L.M_HOLD][mask & ~self.brakes] = self.cfg.brake_hold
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
            a_stop = self.qdd_max * self.cfg.stop_decel_factor
            tr = stopping_trajectory(self.q_d, v, a_stop, a0=acc)
            if not self._path_within_limits(tr):
                # a joint would stop past its limit: stop harder, ending on the limit
                gap = np.abs(np.clip(tr.q1, self.arm.q_min, self.arm.q_max) - self.q_d)
                moving = np.abs(v) > 1e-9
                T = float(np.min(2.0 * gap[moving] / np.abs(v[moving]), initial=tr.duration))
                T = max(T, 1e-3)
                end = np.clip(self.q_d + v * T / 2, self.arm.q_min, self.arm.q_max)
                tr = QuinticTrajectory(self.q_d.copy(), end, T, v0=v, a0=acc)
            self._start(tr)
        else:
            self._traj = None
            self.modes.moving = False
            self.qd_d[:] = 0.0
            self.qdd_d[:] = 0.0
            if self._fade_after_stop:  # a stop replaced by none: fade the gains out now
                self._fade_after_stop = False
                if self.modes.mode is Mode.GRAVITY:
                    self._ramp_gains(0.0, self.cfg.gain_fade)

    def _fx_task_start(self, **_):
        self._traj = None
        self.qd_d[:] = 0.0
        self.qdd_d[:] = 0.0
        self._tw_prev[:] = 0.0
        self._R_ref[:] = self.arm.fk(self.q)[:3, :3]  # hold the measured orientation

    def _fx_fade_gains(self, **_):
        if self._traj is not None:  # fade once the stop has brought the arm to rest
            self._fade_after_stop = True
        else:
            self._ramp_gains(0.0, self.cfg.gain_fade)

    def _plan_move(self, q1: np.ndarray, duration: float | None) -> QuinticTrajectory:
        if duration is None:
            duration = quintic_duration(self.q_d, q1, self.arm.qd_max, self.qdd_max, 0.05)
        if self._traj is None:
            return QuinticTrajectory(self.q_d.copy(), q1, duration)
        # retargeting during a motion: start from the current velocity/acceleration
        return within_limits_from(
            self.q_d.copy(),
            q1,
            duration,
            self.qd_d.copy(),
            self.qdd_d.copy(),
            self.arm.qd_max,
            self.qdd_max,
        )

    def _path_within_limits(self, traj: QuinticTrajectory) -> bool:
        """No joint goes past a limit (or, if it starts past one, further past it)."""
        q, _, _ = traj.sample(np.linspace(0.0, traj.duration, 101))
        lo = np.minimum(self.arm.q_min, traj.q0) - 1e-9
        hi = np.maximum(self.arm.q_max, traj.q0) + 1e-9
        return bool(np.all(q >= lo) and np.all(q <= hi))

    def _fx_move(self, traj, **_):
        self._start(traj)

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
        return float(self._prm[L.P_GAIN])

    @gain_scale.setter
    def gain_scale(self, v: float) -> None:
        self._prm[L.P_GAIN] = v

    # --------------------------------------------------------------------- tick
    def tick(self, s: Sensors, master_twist: np.ndarray | None = None) -> np.ndarray:
        """Joint torques (n,) N m for this period from the sensors and the master's twist.

        ``master_twist`` None means no operator drives the arm this tick (a master not
        engaged, clutched, holding or tripped): in task space it then holds, and an active
        fixture's correction terms do not move it (hand guiding, when on, still drives it).
        Never raises on bad input: a bad twist is rejected and counted, a non-finite
        encoder reading or torque latches a fault (see :meth:`raise_fault`). The returned
        array is the controller's buffer: copy it to keep it.

        Three calls into compiled code around Pinocchio's Jacobian and RNEA: the state and
        the master's screen (:func:`tick_begin`), the task or joint step, the torque's
        finishing (:func:`tick_finish`).
        """
        modes = self.modes
        self.t = s.t
        if modes.initialising:
            if not (np.isfinite(s.potentiometers).all() and np.isfinite(s.encoders).all()):
                return self._sensor_fault()
            self._initialisation(s)
        mode = modes.mode
        master = -1  # not in task space: the twists are left alone
        malformed = False
        if mode is Mode.TASK:
            master = 0
            if master_twist is not None:
                if type(master_twist) is np.ndarray and master_twist.shape == (6,):
                    self._tw_raw[:] = master_twist  # the compiled screen sees one type
                    master = 1
                elif self._take_master(master_twist):
                    master = 1
                else:
                    malformed = True
        W, flags, enc = self._W, modes.flags, s.encoders
        if enc is self._enc:  # the plant's own buffer, whose type is bound
            code = self._tick_begin(enc, W, self._have_prev, master)
        else:
            code = tick_begin(enc, W, self._have_prev, master)
            self._bind_encoders(enc)
        if code < 0:
            return self._sensor_fault()
        self._encoders_bad = False
        self._have_prev = mode is not Mode.INIT
        if self._gains_moving:
            self._step_gains()
        if mode is Mode.INIT:
            self.tau[:] = 0.0
            return self.tau
        if self._pending:
            self._release_brakes()
        if master >= 0:
            self._task_space(s, code, malformed, master == 1)
        else:
            self._joint_space(mode)
            self._joint_step(W, flags)
        tau = pin.rnea(self._model, self._data, self.q, self.qd, self._a)
        code = self._tick_finish(W, flags, tau)
        if code >= L.TAU_NONFINITE:
            bad = self.tau.copy()
            what = "not finite" if code == L.TAU_NONFINITE else "out of range"
            self.raise_fault(
                f"torque {what}: {np.array2string(bad, precision=3)} N m", "torque", cut=True
            )
            self.tau[:] = 0.0
        self.saturated = code == L.TAU_SATURATED
        return self.tau

    def _take_master(self, master_twist: object) -> bool:
        """Copy the master's twist into the workspace's tw_raw: whatever array arrives
        (read-only, unaligned, another dtype, a list), the compiled screen always sees the
        same type (no compile in the loop). False if it is not a (6,) twist."""
        try:
            if type(master_twist) is not np.ndarray:
                master_twist = np.asarray(master_twist, dtype=np.float64)
            if master_twist.shape != (6,):
                return False
            self._tw_raw[:] = master_twist
        except Exception:  # noqa: BLE001 - whatever a device sends, the loop goes on
            return False
        return True

    def _sensor_fault(self) -> np.ndarray:
        self._encoders_bad = True
        self.raise_fault("non-finite encoder or potentiometer reading", "encoders", cut=True)
        self.tau[:] = 0.0
        return self.tau

    def _release_brakes(self) -> None:
        """Release the brakes of enabled joints whose q_d has reached q (feed-forward on)."""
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
                if self._fade_after_stop:
                    self._fade_after_stop = False
                    if mode is Mode.GRAVITY:
                        self._ramp_gains(0.0, self.cfg.gain_fade)
            return
        self.qd_d[:] = 0.0
        self.qdd_d[:] = 0.0
        if mode in (Mode.GRAVITY, Mode.RECOVER):
            # once the PD gains are out, the joint-space planner follows the arm (moved by
            # hand), slewing at q̇_max; while they fade out or back in, q_d holds
            if self._prm[L.P_GAIN] == 0.0:
                step = self.arm.qd_max * self._prm[L.P_DT]
                self.q_d += np.clip(self.q - self.q_d, -step, step)
            if mode is Mode.RECOVER and self._gain_target < 1.0:
                caught = np.max(np.abs(self.q_d - self.q)) < self.cfg.catch_up_tol
                if caught and np.max(np.abs(self.qd)) < self.cfg.catch_up_speed:
                    self._ramp_gains(1.0, self.cfg.gain_ramp)
            elif mode is Mode.RECOVER and self.gain_scale >= 1.0:
                self.modes.recovered()

    def note_rejection(self, why: str, kind: str | None = None) -> None:
        """Count a refused input under ``kind`` (default: ``why``); ``why`` is kept as the
        last rejection (the loop reports a failing twist source this way)."""
        key = kind or why
        if key not in self.rejections and len(self.rejections) >= 64:
            key = "other"  # bounded: a device with varying messages cannot grow this
        self.rejected += 1
        self.rejections[key] = self.rejections.get(key, 0) + 1
        self.last_rejection = why

    def _reject(self, source: str, code: int) -> None:
        if code == 1:
            why = f"{source}: non-finite component"
        elif code == 2:
            why = (
                f"{source}: above the rejection limit (|v| > {self.v_reject:g} m/s or "
                f"|w| > {self.w_reject:g} rad/s)"
            )
        elif code == 3:
            why = f"{source}: not a (6,) twist [v; w]"
        else:
            why = f"{source}: non-finite output"
        self.note_rejection(why)

    def _task_space(self, s: Sensors, code: int, malformed: bool, given: bool) -> None:
        """Task Space subsystem: screened twist → fixture → resolved rates (Figure III.6).

        ``code`` is the master twist's screen (:func:`tick_begin`), ``given`` whether one
        was screened, ``malformed`` whether one came that is not a (6,) twist."""
        # as SerialArm.fk_jacobian without its argument check (tick_begin has checked q)
        J = pin.computeFrameJacobian(self._model, self._data, self.q, self._fid, _LWA)
        self.T = T = self._oMf.homogeneous
        tw = self._tw
        driven = self.admittance.enabled  # the hand guides the arm, or (below) a master twist
        if malformed:
            self._reject("master", 3)
        elif given:
            if code:
                self._reject("master", code)  # a rejected twist leaves tw zero
            else:
                driven = True
        if self.admittance.enabled:
            vs, ws = self.v_sat, self.w_sat
            self.admittance.twist(s.ft, T[:3, :3], self._tw_adm)
            code = screen_twist(self._tw_adm, vs, ws, self.v_reject, self.w_reject, self._tw_in)
            if code:
                self._reject("admittance", code)
            else:
                tw += self._tw_in
            screen_twist(tw, vs, ws, np.inf, np.inf, tw)  # the sum saturates too
        self._driven = driven
        name = self.modes.fixture
        W, flags = self._W, self.modes.flags
        if self.constraints.active:  # the rates, the constraints' QP, then the rest
            rc = self._constrained_step(J, T, name, driven)
        elif name is None:
            rc = self._task_step(J, T, W, flags, driven, False)
        else:
            fx = self.fixtures[name]
            if fx is not self._filter_fx:  # bind the active fixture's loop entries once
                self._bind_filter(fx)
            # the law runs undriven too, for its diagnostics; the task step then holds still
            if self._fused is not None:  # a built-in law inside the task step: one call
                rc = self._fused(J, T, W, flags, driven, *self._fused_args)
            else:
                self._filter(T[:3, 3], tw, self._tw_d, self.force_feedback, self._diag)
                rc = self._task_step(J, T, W, flags, driven, True)
        if rc:  # eqs. II.2-II.3, II.7-II.8, motor ramps, PID law ran; something to report
            if rc & L.TASK_LAW_REFUSED:  # finite input, yet refused: a user law's terms
                problem = getattr(self.fixtures[name], "last_terms_problem", None)
                self.note_rejection(f"fixture {name!r}: invalid terms: {problem}")
            if rc & L.TASK_BAD_TWIST:  # the fixture's output was not finite: a stop
                self._reject(f"fixture {name!r}", 4)

    def _constrained_step(self, J: np.ndarray, T: np.ndarray, name: str | None, driven: bool):
        """The task step with constraints on: the law through its filter_into, the joint
        rates, the QP of the active constraints on them (skipped where they meet every row:
        then exactly the step without constraints), their shaping; the constraints' push
        is added to the force feedback, saturated."""
        W, flags = self._W, self.modes.flags
        if name is not None:
            fx = self.fixtures[name]
            if fx is not self._filter_fx:
                self._bind_filter(fx)
            self._filter(T[:3, 3], self._tw, self._tw_d, self.force_feedback, self._diag)
        else:  # no fixture's force: this tick's is the constraints' alone (never the last's)
            self.force_feedback[:] = 0.0
        rc = task_rates_step(J, T, W, flags, driven, name is not None)
        master = self._tw if driven and name is not None else None
        # the rows at the reference pose q_d, which the rates integrate: the measured pose
        # lags it, and rows there would let the reference drift through a constraint
        Td, Jd = self.arm.fk_jacobian(self.q_d)
        dv = self.constraints.apply(self.q_d, Td, Jd, self._qd_cmd, master)
        task_apply_step(W, flags)
        if dv is None:
            self.constraints.force_scale = 0.0
            return rc
        # what the constraints took away, felt as a viscous push, saturated; each
        # constraint's share of it (ConstraintLayer.shares) is scaled as the sum is
        f = self.force_feedback + CONSTRAINT_FORCE_GAIN * dv
        nf = float(np.linalg.norm(f))
        s = 1.0 if nf <= CONSTRAINT_FORCE_MAX else CONSTRAINT_FORCE_MAX / nf
        self.force_feedback[:] = f * s
        self.constraints.force_scale = s * CONSTRAINT_FORCE_GAIN
        return rc

    def _bind_filter(self, fx: Fixture) -> None:
        """The tick's entries for the active fixture ``fx``: its law inside the task step
        where one was bound at its warm-up, else its :meth:`~Fixture.filter_into`."""
        self._filter_fx, self._filter = fx, fx.filter_into
        bound = self._loop_laws.get(id(fx))
        if bound is not None and bound[0] is fx:
            self._fused, self._fused_args = bound[1], bound[2]
        else:
            self._fused, self._fused_args = None, ()

    @property
    def commanded_twist(self) -> np.ndarray:
        """The last task-space tick's screened master (+ admittance) twist (6,) [v; w],
        before the fixture (zero outside task space). A read-only view."""
        v = self._tw.view()
        v.flags.writeable = False
        return v

    @property
    def desired_twist(self) -> np.ndarray:
        """The last task-space tick's twist after the active fixture (6,), or the commanded
        twist when no fixture is on or no operator drove the tick (no accepted master twist,
        no hand guiding: the arm holds). A read-only view."""
        v = (self._tw_d if self.modes.fixture is not None and self._driven else self._tw).view()
        v.flags.writeable = False
        return v

    @property
    def fixture_diag(self) -> np.ndarray:
        """The active fixture's last (status, k_soft, plane distance m, curve distance m);
        NaN when no fixture is on. A copy."""
        if self.modes.fixture is None:
            return np.full(4, np.nan)
        return self._diag.copy()

    def _step_gains(self) -> None:
        step = self._gain_rate
        if self.gain_scale < self._gain_target:
            self.gain_scale = min(self._gain_target, self.gain_scale + step)
        else:
            self.gain_scale = max(self._gain_target, self.gain_scale - step)
        self._gains_moving = self.gain_scale != self._gain_target
