"""Safe mode transitions (seed III.3) as properties of the closed loop.

Any sequence of requests, made while the arm moves, must keep the commanded joint positions
continuous and the torque of every enabled motor free of jumps: per 1 ms tick

- |Δq_d,i| ≤ max(q̇_max,i Δt, |Δq_i|) (a planner step, or following the measured joint), and
- |Δτ_i| ≤ TAU_STEP_BOUND · τ_max,i for joints whose motor stays enabled over the tick,

and a disabled motor's torque is exactly zero.
"""

import numpy as np
from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from vfkit.control import Controller, Mode
from vfkit.scene import packaged_scene as seed_scene
from vfkit.sim import PlantConfig, PumaPlant
from vfkit.station import Q_START, LoopRunner, station_arm

#: Largest torque change per tick of an enabled motor, as a fraction of its peak torque.
TAU_STEP_BOUND = 0.04
SCENE = seed_scene()


class Transitions(RuleBasedStateMachine):
    @initialize()
    def power_on(self):
        self.plant = PumaPlant(PlantConfig(), q0=Q_START)
        self.ctrl = Controller(station_arm(), fixtures=SCENE.fixtures)
        self.runner = LoopRunner(self.plant, self.ctrl, source=self._source)
        self.runner.on_tick = self._check
        self.prev = None
        self.worst_tau = 0.0
        self.violations: list[str] = []
        self.cut = np.zeros(6, dtype=bool)  # disabled since the last tick (torque → 0 there)
        self.w = np.array([0.03, -0.02, 0.01])
        self.ctrl.initialise()
        self.runner.run(0.06)

    def _source(self, t, c):
        # a smooth master motion (m/s), always running: requests come during motion
        v = self.w * np.array([np.sin(3 * t), np.cos(2 * t), np.sin(t)])
        return np.concatenate([v, [0.0, 0.0, 0.2 * np.sin(t)]])

    def _check(self, t, plant, c):
        now = (c.q_d.copy(), c.q.copy(), c.tau.copy(), c.modes.motors.copy())
        if self.prev is not None:
            qd0, q0, tau0, en0 = self.prev
            qd1, q1, tau1, en1 = now
            step = np.maximum(c.arm.qd_max * 1e-3, np.abs(q1 - q0)) * 1.01 + 1e-9
            if np.any(np.abs(qd1 - qd0) > step):
                self.violations.append(f"q_d jump {np.abs(qd1 - qd0).max():.3g} at {t:.3f}")
            both = en0 & en1 & ~self.cut
            jump = np.abs(tau1 - tau0)[both] / c.tau_max[both]
            if jump.size:
                self.worst_tau = max(self.worst_tau, float(jump.max()))
                if jump.max() > TAU_STEP_BOUND:
                    self.violations.append(f"torque jump {jump.max():.3g} τ_max at {t:.3f}")
            if np.any(tau1[~en1] != 0.0):
                self.violations.append("disabled motor with torque")
        self.prev = now
        self.cut[:] = False

    @rule(mask=st.lists(st.booleans(), min_size=6, max_size=6))
    def enable(self, mask):
        self.ctrl.enable_motors(np.array(mask))

    @rule(joint=st.integers(0, 5))
    def disable_one(self, joint):
        m = np.zeros(6, dtype=bool)
        m[joint] = True
        self.cut |= m & self.ctrl.modes.motors
        self.ctrl.disable_motors(m)

    @rule()
    def enable_all(self):
        self.ctrl.enable_motors()

    @rule()
    def task(self):
        self.ctrl.task_mode()

    @rule()
    def joint(self):
        self.ctrl.joint_mode()

    @rule()
    def gravity_on(self):
        self.ctrl.gravity_on()

    @rule()
    def gravity_off(self):
        self.ctrl.gravity_off()

    @rule(name=st.sampled_from(["plane", "curve", "within", "nope"]))
    def fixture(self, name):
        self.ctrl.fixture_on(name)

    @rule()
    def fixture_off(self):
        self.ctrl.fixture_off()

    @rule()
    def admittance(self):
        self.ctrl.admittance_on()

    @rule(d=st.lists(st.floats(-0.3, 0.3), min_size=6, max_size=6))
    def move(self, d):
        self.ctrl.move_joints(Q_START + np.array(d))

    @rule(ms=st.integers(1, 400))
    def run(self, ms):
        self.runner.run(ms * 1e-3)

    @invariant()
    def no_jumps(self):
        if hasattr(self, "violations"):
            assert not self.violations, self.violations[:3]

    @invariant()
    def fixtures_only_in_task_space(self):
        if hasattr(self, "ctrl") and self.ctrl.modes.fixture is not None:
            assert self.ctrl.mode is Mode.TASK


# derandomized: CI runs the same 150 request sequences every time (no flaky new finds);
# the largest jump seen over 300 random sequences during development was 0.028 τ_max
Transitions.TestCase.settings = settings(
    max_examples=150, stateful_step_count=30, deadline=None, derandomize=True
)
test_mode_transitions_are_smooth = Transitions.TestCase
