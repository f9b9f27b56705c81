"""Safety of the station core, measured on the simulator's true state (plant.tip(), qpos).

Each test reruns one row of the safety issue's table (see vfkit.station.safety) and asserts
the bound stated for it.
"""

import json
import time

import numpy as np
import pytest
from pydantic import ValidationError

from vfkit.cli import main
from vfkit.control import Controller, ControllerConfig, Mode, perturbed_arm
from vfkit.control import _layout as L
from vfkit.fixtures import PlaneFixture, ProjectionFixture, Terms
from vfkit.geometry import Plane
from vfkit.robot import Sensors
from vfkit.scene import SceneError, loads_scene
from vfkit.sim import PlantConfig
from vfkit.station import Q_START, LoopRunner, run_task, safety, station_arm
from vfkit.station.soak import soak, violations

# ------------------------------------------------------------------ enable without sag


def test_enable_disable_and_reenable_move_the_true_tip_at_most_half_a_millimetre():
    out = safety.enable_sag()
    assert out["enable_mm"] <= 0.5
    assert out["disable_j2_mm"] <= 0.5
    assert out["reenable_j2_mm"] <= 0.5


def test_feed_forward_acts_from_the_tick_the_brake_releases():
    plant, ctrl, runner = safety.station()
    ctrl.initialise()
    runner.run(0.1)
    ctrl.enable_motors()
    g = station_arm().gravity(ctrl.q)
    seen = []
    runner.on_tick = lambda t, p, c: seen.append((c.brakes.copy(), c.tau.copy()))
    runner.run(0.05)
    first = next(tau for brakes, tau in seen if not brakes[1])
    # joint 2 carries ~full gravity on the first released tick (feedback ramps in later)
    assert abs(first[1] - g[1]) < 0.1 * abs(g[1])


# ------------------------------------------------------------------ input sanitation


def test_adversarial_master_twists_are_rejected_and_the_slave_holds():
    out = safety.bad_twists()
    assert out["rejected"] == 1200  # one per tick of bad input (6 × 0.2 s), none accepted
    assert out["mode_task"] == 1.0  # the loop kept running in task space
    assert out["tip_travel_mm"] < 0.1
    assert out["torque_step_max"] < 0.1


def test_rejections_are_counted_with_their_reason_and_accepted_twists_saturate():
    plant, ctrl, runner = safety.station()
    safety.power_up(ctrl, runner)
    assert ctrl.task_mode().ok
    runner.source = lambda t, c: np.array([0.0, 0.0, 0.0, np.inf, 0.0, 0.0])
    runner.run(0.01)
    st = ctrl.status()
    assert st["rejected"] == 10 and "master: non-finite component" in st["last_rejection"]
    runner.source = lambda t, c: np.array([0.0, 0.0, 100.0, 0.0, 0.0, 0.0])
    runner.run(0.01)
    assert "above the rejection limit" in ctrl.status()["last_rejection"]
    for garbage in ("garbage", np.zeros((3, 2)), [10**400, 0, 0, 0, 0, 0], np.zeros(7)):
        n = ctrl.rejected
        runner.source = lambda t, c, g=garbage: g
        runner.run(0.005)
        assert ctrl.rejected == n + 5 and "not a (6,) twist" in ctrl.last_rejection
    noisy = iter(range(10**6))

    def varying(t, c):
        raise RuntimeError(f"packet {next(noisy)} corrupt")

    runner.source = varying
    runner.run(0.1)
    assert len(ctrl.rejections) < 10  # keyed by kind, not by message
    assert "packet" in ctrl.last_rejection  # the message itself is kept as the last one
    for k in range(200):  # however many kinds arrive, the table stays bounded
        ctrl.note_rejection(f"kind {k}")
    assert len(ctrl.rejections) <= 65 and ctrl.rejections["other"] > 0

    def boom(t, c):
        raise RuntimeError("device unplugged")

    runner.source = boom
    runner.run(0.005)
    assert "device unplugged" in ctrl.last_rejection and ctrl.mode is Mode.TASK
    # a legal but fast twist (2 m/s, below the 2.5 m/s rejection limit) saturates at 0.25
    before = ctrl.rejected
    runner.source = lambda t, c: np.array([2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    tips = []
    runner.on_tick = lambda t, p, c: tips.append(p.tip())
    runner.run(0.6)
    assert ctrl.rejected == before
    speed = np.linalg.norm(np.diff(tips, axis=0), axis=1).max() / 1e-3
    assert 0.15 < speed < 0.25 * 1.1


class _BrokenFixture(ProjectionFixture):
    def terms(self, p):
        return Terms(np.full((3, 3), np.nan), np.eye(3), 0.0)


def test_a_fixture_returning_nan_is_rejected_and_the_slave_holds():
    plant, ctrl, runner = safety.station(fixtures={"broken": _BrokenFixture()})
    safety.power_up(ctrl, runner)
    assert ctrl.task_mode().ok and ctrl.fixture_on("broken").ok
    tip0 = plant.tip()
    runner.source = lambda t, c: np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0])
    runner.run(0.3)
    assert "fixture 'broken': invalid terms: allowed has a non-finite entry" in ctrl.last_rejection
    assert np.linalg.norm(plant.tip() - tip0) < 1e-4


def test_fixtures_given_non_finite_input_return_status_zero():
    plane = Plane.from_point_normal([0.5, 0.0, 0.2], [0, 0, 1])
    fx = PlaneFixture(plane)
    for p, tw in (
        ([np.inf, 0, 0.2], [0.01, 0, 0, 0, 0, 0]),
        ([0.5, 0, 0.2], [0, 0, 0, np.inf, 0, 0]),
        ([np.nan, 0, 0.2], [0.01, 0, 0, 0, 0, 0]),
    ):
        out = fx.filter(p, tw)
        assert out.status == 0 and np.all(out.twist == 0.0)
    out = _BrokenFixture().filter([0.5, 0, 0.2], [np.nan, 0, 0, 0, 0, 0])
    assert out.status == 0 and np.all(out.twist == 0.0)


# ------------------------------------------------------------------ torque guard, faults


def test_a_non_finite_torque_latches_a_fault_with_brakes_on_and_zero_torque():
    plant, ctrl, runner = safety.station()
    safety.power_up(ctrl, runner)
    ctrl._K[L.K_KP, 1] = np.nan  # a corrupted gain: the torque path yields NaN
    taus = []
    runner.on_tick = lambda t, p, c: taus.append(c.tau.copy())
    runner.run(0.05)
    assert ctrl.fault is not None and ctrl.fault.startswith("torque not finite")
    assert ctrl.status()["mode"] == "fault"
    assert plant.brakes.all() and np.all(np.isfinite(taus)) and np.all(taus[-1] == 0.0)
    assert plant.warnings() == {}
    d = ctrl.enable_motors()
    assert not d.ok and "acknowledge it first" in d.reason
    d = ctrl.acknowledge()
    assert not d.ok and "gains or settings are not finite" in d.reason
    ctrl._K[L.K_KP, 1] = 1200.0
    assert ctrl.acknowledge().ok and ctrl.fault is None
    assert ctrl.enable_motors().ok
    runner.run(0.6)
    assert ctrl.modes.ready.all()


def test_a_non_finite_reference_is_reset_by_the_fault_and_can_be_acknowledged():
    plant, ctrl, runner = safety.station()
    safety.power_up(ctrl, runner)
    assert ctrl.task_mode().ok
    ctrl.q_d[2] = np.nan  # corrupted state: the torque goes non-finite
    runner.run(0.05)
    assert ctrl.fault.startswith("torque not finite")
    assert np.isfinite(ctrl.q_d).all() and np.allclose(ctrl.q_d, ctrl.q, atol=1e-3)
    assert ctrl.acknowledge().ok and ctrl.enable_motors().ok
    runner.run(0.6)
    assert ctrl.modes.ready.all() and ctrl.fault is None


def test_an_array_of_any_layout_is_screened_without_a_new_compile():
    from vfkit.control._kernels import screen_twist

    plant, ctrl, runner = safety.station()
    safety.power_up(ctrl, runner)
    assert ctrl.task_mode().ok
    before = len(screen_twist.signatures)
    buf = np.zeros(12)
    readonly = np.frombuffer(np.zeros(6).tobytes())  # read-only, like a network packet
    for tw in (readonly, buf[::2], np.zeros(6, dtype=np.float32), [0.0] * 6):
        runner.source = lambda t, c, tw=tw: tw
        runner.run(0.003)
    assert len(screen_twist.signatures) == before and ctrl.rejected == 0


def test_a_joint_past_its_limit_at_enable_is_not_snapped_back():
    arm = station_arm()
    q0 = Q_START.copy()
    q0[4] = arm.q_max[4] + 0.05  # pushed past its limit while the motors were off
    plant, ctrl, runner = safety.station(q0=q0)
    ctrl.initialise()
    runner.run(0.1)
    probe = safety.Probe(plant, ctrl)
    runner.on_tick = probe
    assert ctrl.enable_motors().ok
    runner.run(0.8)
    f = probe.figures()
    assert f["torque_step_max"] <= 0.1 and f["tip_speed_max"] < 0.05
    assert np.all(np.isfinite(probe.arrays()[3]))


def test_an_encoder_fault_cannot_be_acknowledged_while_it_persists():
    plant, ctrl, runner = safety.station()
    safety.power_up(ctrl, runner)
    s = plant.read()
    bad = Sensors(s.t, np.full(6, np.nan), s.potentiometers.copy(), s.ft.copy())
    tau = ctrl.tick(bad)
    assert np.all(tau == 0.0) and "encoder" in ctrl.fault
    d = ctrl.acknowledge()
    assert not d.ok and "persists" in d.reason
    ctrl.tick(plant.read())
    assert ctrl.acknowledge().ok


def test_a_nan_encoder_during_initialisation_faults_and_initialisation_can_restart():
    plant, ctrl, runner = safety.station()
    ctrl.initialise()
    runner.run(0.049)  # one tick before initialisation completes
    s = plant.read()
    ctrl.tick(Sensors(s.t, np.full(6, np.nan), s.potentiometers.copy(), s.ft.copy()))
    assert ctrl.fault is not None and ctrl.mode is Mode.INIT
    assert np.isfinite(ctrl.offset).all()
    runner.run(0.01)
    assert ctrl.acknowledge().ok and ctrl.initialise().ok
    runner.run(0.1)
    assert ctrl.mode is Mode.JOINT and np.isfinite(ctrl.q).all()
    assert ctrl.enable_motors().ok
    runner.run(0.6)
    assert ctrl.modes.ready.all()


def test_gravity_compensation_fades_even_if_the_stop_is_cut_short():
    plant, ctrl, runner = safety.station()
    safety.power_up(ctrl, runner)
    assert ctrl.move_joints(Q_START + np.array([0.5, 0, 0, 0, 0, 0])).ok
    runner.run(0.3)
    assert ctrl.gravity_on().ok and ctrl._traj is not None  # stopping first
    ctrl.disable_motors()  # the stop is replaced by none
    assert ctrl.enable_motors().ok
    runner.run(0.8)
    assert ctrl.mode is Mode.GRAVITY and ctrl.gain_scale == 0.0


def test_bad_requests_are_refused_not_raised():
    plant, ctrl, runner = safety.station()
    safety.power_up(ctrl, runner)
    for d in (
        ctrl.disable_motors("nope"),
        ctrl.enable_motors([1, 0]),
        ctrl.move_joints(Q_START, duration="x"),
        ctrl.move_joints(object()),
        ctrl.move_joints(Q_START, duration=float("nan")),
    ):
        assert not d.ok and d.reason
    assert ctrl.modes.motors.all()

    def bad_request():
        raise KeyError("no such button")

    runner.at(plant.t + 0.005, bad_request)
    runner.run(0.01)
    assert "event raised KeyError" in ctrl.last_rejection


def test_emergency_stop_latches_until_acknowledged():
    plant, ctrl, runner = safety.station(fixtures={})
    safety.power_up(ctrl, runner)
    assert ctrl.task_mode().ok
    runner.source = lambda t, c: np.array([0.03, 0.0, 0.0, 0.0, 0.0, 0.0])
    runner.run(0.3)
    assert ctrl.estop().ok
    assert ctrl.mode is Mode.JOINT and not ctrl.modes.motors.any()
    assert ctrl.status()["fault_cause"] == "estop" and ctrl.status()["mode"] == "fault"
    tips = []
    runner.on_tick = lambda t, p, c: tips.append(p.tip())
    runner.run(0.3)
    assert np.all(plant.brakes) and np.all(ctrl.tau == 0.0)
    assert np.linalg.norm(tips[-1] - tips[0]) < 5e-3  # braked to a stop within mm
    for request in (ctrl.enable_motors, ctrl.task_mode, ctrl.gravity_on):
        d = request()
        assert not d.ok and "emergency stop" in d.reason
    assert ctrl.acknowledge().ok and ctrl.enable_motors().ok


def test_vfkit_run_exits_non_zero_with_the_reason_on_a_fault(monkeypatch, capsys):
    import vfkit.station

    def faulted(*a, **kw):
        return {"fault": "emergency stop requested", "mujoco_warnings": {}, "task": "plane"}

    monkeypatch.setattr(vfkit.station, "run_task", faulted)
    assert main(["run", "--task", "plane", "--seconds", "0.1"]) == 3
    assert "fault: emergency stop requested" in capsys.readouterr().err


def test_loop_runner_stops_at_a_latched_fault_when_asked():
    def stop_at(t, c):
        if t > 0.2 and c.fault is None:
            c.estop()
        return np.zeros(6)

    plant, ctrl, runner = safety.station()
    runner.stop_on_fault = True
    safety.power_up(ctrl, runner)
    assert ctrl.task_mode().ok
    t0 = plant.t
    runner.source = lambda t, c: stop_at(t - t0, c)
    stats = runner.run(1.0)
    assert ctrl.fault == "emergency stop requested" and stats.ticks < 300


def test_configuration_is_validated_at_the_boundary():
    with pytest.raises(ValidationError, match="kp"):
        ControllerConfig(kp=(float("nan"),) * 6)
    with pytest.raises(ValidationError, match="dt"):
        ControllerConfig(dt=float("inf"))
    with pytest.raises(ValidationError, match="ki"):
        ControllerConfig(ki=(-1.0,) * 6)
    with pytest.raises(ValidationError, match="tool_mass"):
        PlantConfig(tool_mass=float("nan"))
    with pytest.raises(SceneError, match=r"controller\.kp\.0"):
        loads_scene("[controller]\nkp = [nan, 1200, 1200, 1200, 1200, 1200]\n")
    with pytest.raises(SceneError, match=r"controller\.dt = 0\.002 s must equal plant"):
        loads_scene("[controller]\ndt = 0.002\n")
    plant, _, _ = safety.station()
    with pytest.raises(ValueError, match=r"controller\.dt"):
        LoopRunner(plant, Controller(station_arm(), ControllerConfig(dt=0.002)))
    with pytest.raises(ValueError, match=r"controller\.dt"):
        run_task("plane", False, 0.1, controller_config=ControllerConfig(dt=0.002))


def test_scene_with_nan_gain_is_refused_by_vfkit_scene(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text("[controller]\nkp = [nan, 1, 1, 1, 1, 1]\n")
    assert main(["scene", str(f)]) == 2
    assert "controller.kp.0" in capsys.readouterr().err


# ------------------------------------------------------------------ singularities


def test_elbow_singularity_torque_steps_and_tool_speed_are_bounded():
    out = safety.elbow_singularity()
    assert out["tip_travel_mm"] > 200  # it did reach the boundary
    assert out["sigma_min_end"] < 0.01  # at the singularity
    assert out["torque_step_max"] <= 0.1
    assert out["speed_ratio"] <= 2.0
    assert out["joint_speed_ratio_max"] <= 1.0


def test_wrist_singularity_torque_steps_and_tool_speed_are_bounded():
    out = safety.wrist_singularity()
    assert out["torque_step_max"] <= 0.1
    assert out["speed_ratio"] <= 2.0
    assert out["joint_speed_ratio_max"] <= 1.0


def test_sr_inverse_is_eq_ii7_far_from_singularities_and_tracks_sigma_min():
    from vfkit.control._kernels import sr_inverse_damped
    from vfkit.robot.resolved_rates import sr_inverse_apply

    arm = station_arm()
    J = arm.jacobian(Q_START)
    x = np.array([0.01, -0.02, 0.005, 0.1, 0.0, -0.05])
    out = np.empty(6)
    v = np.full(6, 1 / np.sqrt(6))
    for _ in range(5):  # a few ticks at one pose: the inverse iteration converges
        smin = sr_inverse_damped(J, x, 1e-6, 0.08, 0.04, v, out)
    assert smin == pytest.approx(np.linalg.svd(J, compute_uv=False).min(), rel=1e-3)
    assert np.allclose(out, sr_inverse_apply(J, x, 1e-6), atol=1e-12)  # no extra damping
    # along a path into the wrist singularity, one tick per pose, the estimate follows
    for q5 in np.linspace(0.5, 0.0, 200):
        q = Q_START.copy()
        q[4] = q5
        J = arm.jacobian(q)
        smin = sr_inverse_damped(J, x, 1e-6, 0.08, 0.04, v, out)
        true = np.linalg.svd(J, compute_uv=False).min()
        assert abs(smin - true) < 0.02 * max(true, 0.01)
        assert np.all(np.isfinite(out)) and np.abs(out).max() < 5.0


# ------------------------------------------------------------------ joint limits


def test_joint_limits_are_approached_with_braking():
    out = safety.joint_limit_spin()
    assert out["limit_overshoot_mrad"] <= 1.0
    assert out["joint_move_overshoot_mrad"] <= 1.0
    assert out["torque_step_max"] <= 0.1


def test_gravity_compensation_soft_limits_stop_a_hand_push():
    for joint in (1, 2, 4):
        out = safety.gravity_push(force=30.0, joint=joint)
        assert out["overshoot_mrad"] <= 3.0, joint


# ------------------------------------------------------------------ gravity during motion


def test_gravity_compensation_during_a_fast_move_does_not_coast():
    out = safety.gravity_during_motion()
    assert out["speed_at_request"] > 1.0  # it was a fast move
    assert out["gains_out_s"] < 0.6  # the stop ends before the gains fade out
    assert out["speed_after_600ms_max"] <= 0.05


# ------------------------------------------------------------------ hold quality


def test_task_space_hold_after_a_move_stays_within_a_tenth_of_a_millimetre():
    assert safety.hold_quality()["ptp_mm"] <= 0.1
    # without the error-shaped friction compensation the same hold hunts (stick-slip)
    off = safety.hold_quality(config=ControllerConfig(friction_error_gain=0.0))
    assert off["ptp_mm"] > 0.3


# ------------------------------------------------------------------ model fidelity


def test_the_controller_model_carries_the_tool_and_the_plant_friction():
    out = safety.model_gap()
    assert out["gravity_gap_Nm"] < 1e-6
    assert out["friction_gap_Nm"] < 1e-9
    bare = station_arm().links[-1]
    from vfkit.robot import puma560

    assert bare.mass == pytest.approx(puma560().links[-1].mass + PlantConfig().tool_mass)


def test_model_error_perturbs_every_dynamic_parameter():
    arm = station_arm()
    p = perturbed_arm(arm, 0.3, seed=2)
    for a, b in zip(arm.links, p.links, strict=True):
        if a.mass > 0:
            assert a.mass != b.mass
        assert a.com != b.com
        assert a.armature != b.armature and a.viscous != b.viscous
        assert a.coulomb != b.coulomb
        assert np.allclose(a.constant, b.constant)  # kinematics unchanged


# ------------------------------------------------------------------ deadline policy


def _slow_loop(deadline, misses):
    plant, ctrl, runner = safety.station()
    safety.power_up(ctrl, runner)  # in simulated time: no deadlines yet
    runner.paced = True
    runner.deadline, runner.deadline_misses = deadline, misses
    n = {"k": 0}

    def stall(t, p, c):
        n["k"] += 1
        if 100 <= n["k"] < 110:
            time.sleep(0.003)  # ten consecutive stalls of 3 ms

    runner.on_tick = stall
    return plant, ctrl, runner


def test_deadline_policy_count_only_counts():
    plant, ctrl, runner = _slow_loop("count", 3)
    stats = runner.run(0.3)
    assert stats.missed >= 8 and ctrl.fault is None and stats.deadline_faults == 0


def test_acknowledge_is_refused_while_the_loop_still_misses_deadlines():
    plant, ctrl, runner = safety.station()
    safety.power_up(ctrl, runner)  # in simulated time: no deadlines yet
    runner.paced = True
    runner.deadline, runner.deadline_misses = "hold", 3
    ctrl.estop()  # a first fault of another cause
    answers = []

    def slow(t, p, c):
        time.sleep(0.003)  # every tick overruns: the loop keeps missing
        answers.append(c.acknowledge())

    runner.on_tick = slow
    runner.run(0.05)
    later = answers[5:]  # once the streak has begun, every acknowledge is refused
    assert later and all(not d.ok and "missing its deadlines" in d.reason for d in later)
    assert ctrl.fault is not None and not ctrl.modes.motors.any()
    runner.on_tick = None
    runner.run(0.05)  # on time again
    assert ctrl.acknowledge().ok


def test_deadline_policy_hold_faults_after_k_consecutive_misses():
    plant, ctrl, runner = _slow_loop("hold", 3)
    stats = runner.run(0.3)
    assert stats.longest_miss_streak >= 3 and stats.deadline_faults >= 1
    assert ctrl.fault.startswith("deadline") and not ctrl.modes.motors.any()
    assert plant.brakes.all()
    assert ctrl.acknowledge().ok  # the loop is on time again
    assert stats.summary()["deadline_policy"] == "hold"


def test_cli_run_reports_the_deadline_policy(capsys):
    rc = main(["run", "--task", "plane", "--seconds", "0.2", "--json", "--paced"])
    out = json.loads(capsys.readouterr().out)
    assert out["deadline_policy"] == "count" and "missed_deadlines" in out
    assert out["fault"] is None and rc == 0
    assert "faults" in out and out["mujoco_warnings"] == {}


# ------------------------------------------------------------------ soak (short)


def test_short_soak_of_random_requests_and_adversarial_inputs():
    rep = soak(20_000, seed=7)
    assert rep["exceptions"] == 0 and rep["mujoco_warnings"] == {}
    assert rep["non_finite_ticks"] == 0
    assert rep["rejected"] > 0  # the adversarial inputs arrived and were refused
    assert not violations({**rep["worst"], "non_finite_ticks": 0}), rep["worst"]


def test_cli_soak_and_safety_commands(capsys):
    assert main(["soak", "--ticks", "3000", "--seed", "1", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["ticks"] == 3000 and set(rep["worst"]) >= {"torque_step", "limit_overshoot"}
    assert main(["safety", "--only", "model_gap", "enable_sag", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["enable_sag"]["enable_mm"] <= 0.5
    assert main(["safety", "--only", "nope"]) == 2
    assert "unknown scenario 'nope'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["soak", "--ticks", "0"])
