"""The controller's operating modes and their safe transitions (seed Section III.3).

A pure state machine: each request is checked against the current mode and readiness, and
either refused with a reason (nothing changes) or accepted with the *effects* the
controller must carry out (resetting q_d, stopping, ramping gains, ...). Rules:

- motors can be enabled only after initialisation; q_d is brought to the measured q first
  (slewed, so it never jumps), then the brake releases and the torque ramps in (soft start);
- disabling any motor (always allowed) engages its brake and switches the planner to
  joint space; a disabled joint's q_d follows its measured q;
- entering gravity compensation switches the planner to joint space and fades the PD gains
  out; leaving it waits until q_d has caught up with q and the arm is slow, then ramps the
  gains back in;
- task space needs every motor enabled and ready and no joint-space motion; virtual
  fixtures and hybrid admittance can be enabled only in task space and are switched off on
  leaving it, where a smooth stop brings the joint velocities to zero;
- a fault (or an emergency stop) disables every motor, leaves task space and latches: every
  request but disabling motors and switching fixtures or admittance off is refused until
  the fault is acknowledged, which is refused while its cause persists.
"""

from __future__ import annotations

from enum import StrEnum
from typing import NamedTuple

import numpy as np

from vfkit.control._layout import F_BRAKE, F_ENABLED, F_READY, F_ROWS


class Mode(StrEnum):
    INIT = "init"  # joint values not yet known (potentiometers being read)
    JOINT = "joint"  # joint-space planner (quintic moves, hold)
    TASK = "task"  # task-space planner: twist -> fixture -> resolved rates
    GRAVITY = "gravity"  # gravity compensation: PD gains zero, arm moved by hand
    RECOVER = "recover"  # leaving gravity compensation: catching up, ramping gains


class Decision(NamedTuple):
    ok: bool
    reason: str = ""
    effects: tuple[str, ...] = ()


def _no(reason: str) -> Decision:
    return Decision(False, reason)


class ModeMachine:
    """Mode, motor and subsystem flags, with guarded requests (see the module docstring)."""

    def __init__(self, n: int = 6) -> None:
        self.n = n
        self.mode = Mode.INIT
        self.initialising = False
        self.flags = np.zeros((F_ROWS, n), dtype=bool)  # packed for the compiled tick
        self.flags[F_BRAKE] = True  # power-on: every brake engaged
        self.motors = self.flags[F_ENABLED]  # enabled
        self.ready = self.flags[F_READY]  # enabled and soft start finished
        self.brakes = self.flags[F_BRAKE]  # brake commanded on
        self.moving = False  # a joint-space move or stop is in progress
        self.fixture: str | None = None
        self.admittance = False
        self.fault: str | None = None  # latched fault reason

    def _latched(self) -> Decision | None:
        if self.fault is not None:
            return _no(f"fault latched ({self.fault}): acknowledge it first")
        return None

    # ------------------------------------------------------------------ requests
    def initialise(self) -> Decision:
        if (no := self._latched()) is not None:
            return no
        if self.mode is not Mode.INIT:
            return _no("already initialised")
        if self.initialising:
            return _no("initialisation already running")
        self.initialising = True
        return Decision(True, effects=("init",))

    def enable_motors(self, mask: np.ndarray) -> Decision:
        if (no := self._latched()) is not None:
            return no
        if self.mode is Mode.INIT:
            return _no("not initialised: joint values unknown (request initialise first)")
        new = mask & ~self.motors
        if not new.any():
            return Decision(True)
        self.motors |= new
        return Decision(True, effects=("sync_qd",))

    def disable_motors(self, mask: np.ndarray) -> Decision:
        off = mask & self.motors
        if not off.any():
            return Decision(True)
        self.motors &= ~off
        self.ready &= ~off
        effects = ["motors_off"]
        if self.mode is Mode.TASK:
            self.mode = Mode.JOINT
            self.fixture = None
            self.admittance = False
            effects += ["stop"]
        return Decision(True, effects=tuple(effects))

    def joint_mode(self) -> Decision:
        if (no := self._latched()) is not None:
            return no
        if self.mode is Mode.INIT:
            return _no("not initialised")
        if self.mode in (Mode.GRAVITY, Mode.RECOVER):
            return _no("in gravity compensation: leave it first")
        if self.mode is Mode.TASK:
            self.mode = Mode.JOINT
            self.fixture = None
            self.admittance = False
            return Decision(True, effects=("stop",))
        return Decision(True)

    def task_mode(self) -> Decision:
        if (no := self._latched()) is not None:
            return no
        if self.mode is Mode.TASK:
            return Decision(True)
        if self.mode is not Mode.JOINT:
            return _no(f"task space is entered from joint space, not from {self.mode.value}")
        if not self.ready.all():
            return _no("task space needs every motor enabled and ready")
        if self.moving:
            return _no("a joint-space motion is in progress")
        self.mode = Mode.TASK
        return Decision(True, effects=("task_start",))

    def gravity_on(self) -> Decision:
        if (no := self._latched()) is not None:
            return no
        if self.mode is Mode.GRAVITY:
            return Decision(True)
        if self.mode not in (Mode.JOINT, Mode.TASK, Mode.RECOVER):
            return _no("not initialised")
        if not self.motors.any():
            return _no("gravity compensation needs enabled motors")
        self.mode = Mode.GRAVITY
        self.fixture = None
        self.admittance = False
        return Decision(True, effects=("stop", "fade_gains"))

    def gravity_off(self) -> Decision:
        if (no := self._latched()) is not None:
            return no
        if self.mode is not Mode.GRAVITY:
            return _no("not in gravity compensation")
        self.mode = Mode.RECOVER
        return Decision(True)  # the tick waits for q_d to catch up, then ramps the gains in

    def fixture_on(self, name: str, available: list[str]) -> Decision:
        if (no := self._latched()) is not None:
            return no
        if self.mode is not Mode.TASK:
            return _no("virtual fixtures can be enabled only in task space")
        if name not in available:
            have = ", ".join(available) or "none"
            return _no(f"no fixture named {name!r} (have: {have})")
        self.fixture = name
        return Decision(True)

    def fixture_off(self) -> Decision:
        self.fixture = None
        return Decision(True)

    def admittance_on(self) -> Decision:
        if (no := self._latched()) is not None:
            return no
        if self.mode is not Mode.TASK:
            return _no("hybrid admittance can be enabled only in task space")
        self.admittance = True
        return Decision(True)

    def admittance_off(self) -> Decision:
        self.admittance = False
        return Decision(True)

    def move_joints(self, within_limits: bool, path_within_limits: bool = True) -> Decision:
        if (no := self._latched()) is not None:
            return no
        if self.mode is not Mode.JOINT:
            return _no(f"joint moves need joint space, not {self.mode.value}")
        if not self.ready.all():
            return _no("joint moves need every motor enabled and ready")
        if not within_limits:
            return _no("target outside the joint limits")
        if not path_within_limits:
            return _no(
                "from the current motion that move would pass a joint limit: retarget later "
                "or wait for the motion to end"
            )
        self.moving = True
        return Decision(True, effects=("move",))

    def latch_fault(self, reason: str) -> Decision:
        """Latch a fault: every motor off, joint space, fixture and admittance off."""
        if self.fault is None:
            self.fault = reason
        was = self.motors.copy()
        self.motors[:] = False
        self.ready[:] = False
        if self.mode is Mode.INIT:
            self.initialising = False
        elif self.mode is not Mode.JOINT:
            self.mode = Mode.JOINT
        self.fixture = None
        self.admittance = False
        return Decision(True, effects=("motors_off",) if was.any() else ())

    def acknowledge(self, cause_persists: str | None) -> Decision:
        """Clear the latched fault, unless ``cause_persists`` says why it cannot be."""
        if self.fault is None:
            return Decision(True)
        if cause_persists:
            return _no(f"fault not cleared, its cause persists: {cause_persists}")
        self.fault = None
        return Decision(True)

    # ------------------------------------------------- progress reported by the tick
    def initialised(self) -> None:
        self.initialising = False
        self.mode = Mode.JOINT

    def recovered(self) -> None:
        if self.mode is Mode.RECOVER:
            self.mode = Mode.JOINT
