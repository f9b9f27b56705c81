"""Safe mode transitions (seed III.3) as properties of the closed loop, on the true state.

Any sequence of requests, hand pushes and master twists (smooth, towards singularities and
joint limits, adversarial), made while the arm moves, must keep every per-tick figure of
:class:`vfkit.station.soak.Watch` within :data:`vfkit.station.soak.BOUNDS` — NaN-aware: a
non-finite state or torque is itself a violation. Per 1 ms tick, on the simulator's state:
the true tool tip's speed against what the joint speed limits allow (no jumps), the torque
step of every joint its motor drives, |τ| ≤ τ_max, zero torque on joints whose torque gate
is closed, no q_d jump, true joint overshoot past a limit (≤ 1 mrad with the gains in and no
hand on the tool, a few mrad otherwise), and true joint speed.
"""

import numpy as np
from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from vfkit.control import Mode
from vfkit.scene import packaged_scene as seed_scene
from vfkit.station import Q_START, station_arm
from vfkit.station.safety import station
from vfkit.station.soak import ADVERSARIAL, Driver, Watch, violations

SCENE = seed_scene()
ARM = station_arm()
STARTS = {
    "start": Q_START,
    # wrist near its q5 = 0 singularity, joint 6 close to its upper limit
    "wrist": Q_START + np.array([0.0, 0.0, 0.0, 0.0, -0.45, ARM.q_max[5] - 0.25]),
    # elbow nearly straight (close to the reach boundary)
    "elbow": Q_START + np.array([0.0, -0.3, 1.2, 0.0, 0.0, 0.0]),
}


class Transitions(RuleBasedStateMachine):
    @initialize(
        start=st.sampled_from(sorted(STARTS)), in_task_space=st.booleans(), glitch=st.booleans()
    )
    def power_on(self, start, in_task_space, glitch):
        self.plant, self.ctrl, self.runner = station(q0=STARTS[start], fixtures=SCENE.fixtures)
        self.watch = Watch(self.plant, self.ctrl)
        self.driver = Driver(self.plant, self.ctrl, np.random.default_rng(0))  # sensor glitches
        self.runner.on_tick = self.watch
        self.runner.source = self._source
        self.kind = "smooth"
        self.twist = np.zeros(6)
        self.w = np.array([0.03, -0.02, 0.01])
        if glitch:  # non-finite potentiometer readings while initialising: a fault
            self.driver.glitch, self.driver.glitch_kind = 2, "potentiometers"
        self.ctrl.initialise()
        self.runner.run(0.06)
        if glitch:
            assert self.ctrl.fault is not None and np.isfinite(self.ctrl.offset).all()
            self.runner.run(0.01)
            assert self.ctrl.acknowledge().ok and self.ctrl.initialise().ok
            self.runner.run(0.06)
        if in_task_space:  # half the sequences start where the arm is driven by twists
            self.ctrl.enable_motors()
            self.runner.run(0.6)
            assert self.ctrl.task_mode().ok

    def _source(self, t, c):
        if self.kind == "raise":
            raise RuntimeError("master device error")
        if self.kind == "smooth":  # a smooth master motion (m/s): requests come during motion
            v = self.w * np.array([np.sin(3 * t), np.cos(2 * t), np.sin(t)])
            return np.concatenate([v, [0.0, 0.0, 0.2 * np.sin(t)]])
        return self.twist

    @rule(mask=st.lists(st.booleans(), min_size=6, max_size=6))
    def enable(self, mask):
        self.ctrl.enable_motors(np.array(mask))

    @rule(joint=st.integers(0, 5))
    def disable_one(self, joint):
        m = np.zeros(6, dtype=bool)
        m[joint] = True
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
        self.ctrl.move_joints(np.clip(Q_START + np.array(d), ARM.q_min, ARM.q_max))

    @rule(joint=st.integers(0, 5), upper=st.booleans())
    def move_to_limit(self, joint, upper):
        target = self.ctrl.q_d.copy()
        target[joint] = ARM.q_max[joint] if upper else ARM.q_min[joint]
        self.ctrl.move_joints(target)

    @rule(f=st.lists(st.floats(-20.0, 20.0), min_size=3, max_size=3))
    def push(self, f):
        self.plant.push(np.array(f))

    @rule()
    def release(self):
        self.plant.push(np.zeros(3))

    @rule(
        v=st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3),
        w=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
    )
    def legal_twist(self, v, w):
        self.kind, self.twist = "fixed", np.array([*v, *w])

    @rule(upper=st.booleans(), ms=st.sampled_from([50, 300, 800]))
    def spin_joint6(self, upper, ms):
        # about joint 6's axis at the saturation rate (1 rad/s), for a while: into a limit
        axis = ARM.jacobian(self.ctrl.q)[3:, 5]
        self.kind, self.twist = "fixed", np.concatenate([np.zeros(3), (1 if upper else -1) * axis])
        self.runner.run(ms * 1e-3)

    @rule(ms=st.sampled_from([50, 500, 1500]))
    def outward(self, ms):
        # along the arm, away from the base, for a while: straightens the elbow
        p = ARM.fk(self.ctrl.q)[:3, 3]
        d = np.array([p[0], p[1], 0.0]) / np.hypot(p[0], p[1])
        self.kind, self.twist = "fixed", np.concatenate([0.05 * d, np.zeros(3)])
        self.runner.run(ms * 1e-3)

    @rule(i=st.integers(0, len(ADVERSARIAL) - 1))
    def bad_twist(self, i):
        self.kind, self.twist = "fixed", ADVERSARIAL[i]

    @rule()
    def smooth_twist(self):
        self.kind = "smooth"

    @rule(kind=st.sampled_from(["encoders", "potentiometers", "ft"]), ticks=st.integers(1, 3))
    def sensor_glitch(self, kind, ticks):
        self.driver.glitch, self.driver.glitch_kind = ticks, kind

    @rule()
    def failing_source(self):
        self.kind = "raise"

    @rule()
    def estop(self):
        self.ctrl.estop()

    @rule()
    def acknowledge(self):
        self.ctrl.acknowledge()

    @rule(ms=st.sampled_from([1, 3, 10, 30, 100, 300, 600]))
    def run(self, ms):
        self.runner.run(ms * 1e-3)

    @invariant()
    def within_bounds(self):
        if hasattr(self, "watch"):
            bad = violations(self.watch.report())
            assert not bad, (bad, self.watch.where)

    @invariant()
    def fixtures_only_in_task_space(self):
        if hasattr(self, "ctrl") and self.ctrl.modes.fixture is not None:
            assert self.ctrl.mode is Mode.TASK

    @invariant()
    def a_fault_disables_every_motor(self):
        if hasattr(self, "ctrl") and self.ctrl.fault is not None:
            assert not self.ctrl.modes.motors.any()


# derandomized: CI runs the same request sequences every time (no flaky new finds); the
# random search over more sequences is `vfkit soak` (see docs/benchmarks.md). 80 sequences
# of 40 steps take about 90 s on a 2-core machine under the suite's load
Transitions.TestCase.settings = settings(
    max_examples=80, stateful_step_count=40, deadline=None, derandomize=True
)
test_mode_transitions_are_safe = Transitions.TestCase


def test_joint_6_reversed_in_bursts_at_its_limit_stays_inside_it():
    """The sequence the property test found: joint 6 spun into its upper limit, then
    reversed in 50 ms bursts. Task-space references now stop LIMIT_MARGIN inside a limit;
    a reference that stopped on it let the true joint 1.2 mrad past."""
    from vfkit.control._kernels import LIMIT_MARGIN

    s = Transitions()
    s.power_on(start="wrist", in_task_space=True, glitch=False)
    q_max = ARM.q_max[5]
    peak = [-np.inf]
    ref = [-np.inf]
    watch = s.runner.on_tick

    def tick(t, pl, c):
        watch(t, pl, c)
        peak[0] = max(peak[0], pl.data.qpos[5] - q_max)
        ref[0] = max(ref[0], c.q_d[5] - q_max)

    s.runner.on_tick = tick
    bursts = [(50, False)] * 2 + [(800, True)] + [(50, False)] * 3 + [(50, True)] * 3
    for ms, upper in bursts + [(50, False)]:
        s.spin_joint6(upper=upper, ms=ms)
    assert ref[0] <= -LIMIT_MARGIN + 1e-5  # the reference stopped inside the limit
    assert peak[0] < 0.0  # the true joint too (it reached within a few mrad of it)
    assert peak[0] > -0.01
    assert not violations(s.watch.report())
