"""Station core: plant, controller, modes, admittance, loop runner (seed Chapter III)."""

import copy
import time

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from vfkit.control import Controller, ControllerConfig, Mode
from vfkit.fixtures import PlaneFixture
from vfkit.geometry import Plane
from vfkit.scene import packaged_scene as seed_scene
from vfkit.sim import BoxPhantom, PlanePhantom, PlantConfig, PumaPlant
from vfkit.station import Q_START, LoopRunner, ScriptedOperator, station_arm
from vfkit.station.session import start_task_space


def station(fixtures=None, config=None, plant_config=None, q0=Q_START):
    plant = PumaPlant(plant_config or PlantConfig(), q0=q0)
    ctrl = Controller(station_arm(), config, fixtures=fixtures)
    return plant, ctrl, LoopRunner(plant, ctrl)


def start(ctrl, runner, settle=0.5):
    assert ctrl.initialise().ok
    runner.run(0.1)
    assert ctrl.mode is Mode.JOINT
    assert ctrl.enable_motors().ok
    runner.run(settle)
    assert ctrl.modes.ready.all()


# ------------------------------------------------------------------ plant and sensors


def test_initialisation_from_potentiometers_and_quantised_encoders():
    plant, ctrl, runner = station()
    s = plant.read()
    assert np.all(s.encoders == 0)  # incremental: zero at power-on
    step = 1 / plant.counts_per_rad
    assert np.allclose(np.round(s.encoders / step) * step, s.encoders)
    assert np.std(s.potentiometers - Q_START) > 1e-4  # noisy absolute readings
    start(ctrl, runner)
    # 50 potentiometer samples of σ = 2 mrad: the offset is known to ~0.3 mrad
    assert np.max(np.abs(ctrl.q - plant.truth()["q"])) < 1.5e-3


def test_disabled_motors_are_braked_and_enabled_motors_start_softly():
    plant, ctrl, runner = station()
    runner.run(0.5)  # motors off, brakes on: the arm stays put under gravity
    assert np.max(np.abs(plant.truth()["q"] - Q_START)) < 3e-4  # brake compliance only
    ctrl.initialise()
    runner.run(0.1)
    assert ctrl.enable_motors().ok
    runner.run(0.05)
    assert 0 < ctrl.motor_scale[1] < 1  # ramping in
    runner.run(0.5)
    assert np.all(ctrl.motor_scale == 1.0)


def test_phantom_surface_stops_the_tool():
    tip = station_arm().fk(Q_START)[:3, 3]
    pc = PlantConfig(phantom=PlanePhantom(center=(tip[0], tip[1], tip[2] - 0.01)))
    plant, ctrl, runner = station(plant_config=pc)
    start(ctrl, runner)
    assert ctrl.task_mode().ok
    runner.source = lambda t, c: np.array([0, 0, -0.02, 0, 0, 0.0])  # push down 2 cm/s
    runner.run(1.5)
    z = plant.tip()[2]
    assert z > tip[2] - 0.01 - 0.002  # sits on the surface (tip radius 3 mm, soft contact)
    assert plant.contact_force() > 1.0
    box = PumaPlant(
        PlantConfig(phantom=BoxPhantom(center=(0.5, 0, 0.1), half_size=(0.1, 0.1, 0.05)))
    )
    assert box.model.geom("phantom").type == 6  # mjGEOM_BOX


# ------------------------------------------------------------------ control


def test_computed_torque_tracks_a_quintic_joint_trajectory():
    plant, ctrl, runner = station()
    start(ctrl, runner)
    target = Q_START + np.array([0.4, -0.3, 0.3, 0.5, -0.4, 0.6])
    err = []
    runner.on_tick = lambda t, p, c: err.append(np.abs(p.truth()["q"] - c.q_d))
    assert ctrl.move_joints(target, duration=2.0).ok
    runner.run(3.0)
    err = np.array(err)
    assert err.max() < 0.01  # rad: stated bound on tracking error during the move
    # 1 s after the end: within 3 mrad (joint friction, potentiometer initialisation error)
    assert np.max(np.abs(plant.truth()["q"] - target)) < 3e-3


def test_tracking_survives_a_twenty_percent_model_error():
    cfg = ControllerConfig(model_error=0.2, model_seed=3)
    plant, ctrl, runner = station(config=cfg)
    start(ctrl, runner)
    target = Q_START + np.array([0.3, -0.2, 0.2, 0.0, 0.2, 0.0])
    err = []
    runner.on_tick = lambda t, p, c: err.append(np.abs(p.truth()["q"] - c.q_d))
    assert ctrl.move_joints(target, duration=1.5).ok
    runner.run(2.0)
    assert np.max(err) < 0.03


def test_gravity_compensation_holds_the_arm_where_it_was_left():
    plant, ctrl, runner = station()
    start(ctrl, runner)
    assert ctrl.gravity_on().ok
    runner.run(0.2)
    assert ctrl.gain_scale == 0.0
    plant.push([0.0, 15.0, 0.0])  # a hand moves the arm sideways
    runner.run(0.4)
    plant.push([0.0, 0.0, 0.0])
    runner.run(0.3)
    q_left = plant.truth()["q"].copy()
    assert np.max(np.abs(q_left - Q_START)) > 0.01  # it did move
    runner.run(2.0)
    drift = np.max(np.abs(plant.truth()["q"] - q_left))
    assert drift < 2e-3  # rad over 2 s: stated drift bound
    assert ctrl.gravity_off().ok
    runner.run(1.0)
    assert ctrl.mode is Mode.JOINT and ctrl.gain_scale == 1.0


def test_hard_plane_fixture_keeps_the_tool_on_the_plane_under_random_input(rng):
    arm = station_arm()
    tip = arm.fk(Q_START)[:3, 3]
    plane = Plane.from_point_normal(tip, [0, 0, 1])
    fx = {"hard": PlaneFixture(plane, k_tau=0.0, kp_plane=0.01)}
    plant, ctrl, runner = station(fixtures=fx)
    start(ctrl, runner)
    assert ctrl.task_mode().ok and ctrl.fixture_on("hard").ok
    # random master motion, a new direction every 0.1 s, 3 cm/s per axis (also into the plane)
    twists = rng.normal(scale=0.03, size=(40, 6)) * [1, 1, 1, 0, 0, 0]
    t0 = plant.t
    runner.source = lambda t, c: twists[int((t - t0) / 0.1) % 40]
    dist = []
    runner.on_tick = lambda t, p, c: dist.append(plane.signed_distance(p.tip()))
    runner.run(3.0)
    assert np.max(np.abs(dist)) < 1e-3  # m: stated bound (encoder, tracking, deadband)
    moved = np.linalg.norm(plane.closest_point(plant.tip()) - tip)
    assert moved > 0.005  # the in-plane motion was admitted


def test_a_fixture_moves_the_arm_only_while_an_operator_drives_it():
    """The plane law's correction (K_pπ û) pulls the tool onto the plane while a master
    twist comes, even a zero one; with none (a master not engaged) the arm holds."""
    arm = station_arm()
    tip = arm.fk(Q_START)[:3, 3]
    plane = Plane.from_point_normal(tip - [0.0, 0.0, 0.004], [0, 0, 1])  # 4 mm below
    plant, ctrl, runner = station(fixtures={"p": PlaneFixture(plane, kp_plane=0.02)})
    start(ctrl, runner)
    assert ctrl.task_mode().ok and ctrl.fixture_on("p").ok
    p0 = plant.tip()
    runner.source = lambda t, c: None  # nobody drives
    runner.run(1.0)
    assert np.linalg.norm(plant.tip() - p0) < 2e-4  # m: held (tracking noise only)
    assert ctrl.fixture_diag[0] == 2.0  # the law ran (its diagnostics stay live)
    assert not ctrl.desired_twist.any()
    runner.source = lambda t, c: np.zeros(6)  # an engaged master, held still
    runner.run(1.0)
    assert abs(plane.signed_distance(plant.tip())) < 1e-3  # pulled onto the plane
    assert np.linalg.norm(plant.tip() - p0) > 3e-3


def test_admittance_motion_follows_the_applied_force():
    plant, ctrl, runner = station()
    start(ctrl, runner)
    assert ctrl.admittance_on().ok is False  # only in task space
    assert ctrl.task_mode().ok and ctrl.admittance_on().ok
    runner.run(0.2)
    p0 = plant.tip()
    f = np.array([6.0, -4.0, 2.0])
    plant.push(f)
    runner.run(1.0)
    plant.push(np.zeros(3))
    d = plant.tip() - p0
    cos = d @ f / np.linalg.norm(d) / np.linalg.norm(f)
    assert np.linalg.norm(d) > 0.01 and cos > 0.95


def _seed_run(fixtures, name, seconds=1.5):
    """The true joints of a station driven along x and y under fixture ``name``."""
    plant, ctrl, runner = station(fixtures=fixtures)
    start(ctrl, runner)
    assert ctrl.task_mode().ok and ctrl.fixture_on(name).ok
    runner.source = lambda t, c: np.array([0.02 * np.cos(3 * t), 0.02, -0.004, 0.0, 0.0, 0.0])
    qs = []
    runner.on_tick = lambda t, p, c: qs.append(p.data.qpos[:6].copy())
    runner.run(seconds)
    return ctrl, np.array(qs)


@pytest.mark.parametrize("name", ["plane", "curve", "within"])
def test_a_built_in_law_inside_the_task_step_moves_the_arm_as_its_filter_into_does(name):
    """The tick runs a built-in law inside its compiled task step (Fixture.loop_law); a
    subclass that replaces the law's entry is called through filter_into instead. The same
    law both ways gives the same true joints, to the bit."""
    fixtures = seed_scene().fixtures
    fx = fixtures[name]

    class Same(type(fx)):
        def _eval(self, p, tw, out_tw, out_f, diag):  # the same law, through filter_into
            super()._eval(p, tw, out_tw, out_f, diag)

    twin = copy.deepcopy(fx)
    twin.__class__ = Same
    fused, qa = _seed_run({name: fx}, name)
    plain, qb = _seed_run({name: twin}, name)
    assert fx.loop_law()[0] == name and twin.loop_law() is None
    assert fused._fused is not None and plain._fused is None
    assert np.array_equal(qa, qb) and np.ptp(qa, axis=0).max() > 0.01


def test_a_subclass_law_and_a_replaced_fixture_of_the_same_name_are_the_ones_that_run():
    fixtures = seed_scene().fixtures

    class Frozen(type(fixtures["plane"])):
        def _eval(self, p, tw, out_tw, out_f, diag):  # holds the tool wherever it is
            super()._eval(p, tw, out_tw, out_f, diag)
            out_tw[:] = 0.0

    frozen = copy.deepcopy(fixtures["plane"])
    frozen.__class__ = Frozen
    ctrl, q = _seed_run({"plane": frozen}, "plane", seconds=0.5)
    assert np.ptp(q, axis=0).max() < 1e-4  # the subclass's law ran, not the built-in one
    plant, ctrl, runner = station(fixtures={"plane": fixtures["plane"]})
    start(ctrl, runner)
    assert ctrl.task_mode().ok and ctrl.fixture_on("plane").ok
    runner.source = lambda t, c: np.array([0.02, 0.02, 0.0, 0.0, 0.0, 0.0])
    runner.run(0.2)
    assert ctrl.fixture_off().ok and ctrl.set_fixtures({"plane": frozen}).ok
    assert ctrl.fixture_on("plane").ok  # the same name, another fixture
    before = plant.tip()
    runner.run(0.5)
    assert np.linalg.norm(plant.tip() - before) < 2e-3  # stops within its slew, then holds
    runner.run(0.3)
    assert np.linalg.norm(plant.data.qvel[:6]) < 1e-3


def test_fixtures_filter_the_admittance_velocity():
    arm = station_arm()
    tip = arm.fk(Q_START)[:3, 3]
    plane = Plane.from_point_normal(tip, [0, 0, 1])
    plant, ctrl, runner = station(fixtures={"p": PlaneFixture(plane, k_tau=0.0)})
    start(ctrl, runner)
    assert ctrl.task_mode().ok and ctrl.admittance_on().ok and ctrl.fixture_on("p").ok
    plant.push([5.0, 0.0, -8.0])  # pushing into the plane and along it
    runner.run(1.0)
    assert abs(plane.signed_distance(plant.tip())) < 1e-3
    assert plant.tip()[0] - tip[0] > 0.01


# ------------------------------------------------------------------ requests and modes


def test_illegal_requests_are_refused_with_a_reason_and_change_nothing():
    plant, ctrl, runner = station(fixtures=seed_scene().fixtures)
    d = ctrl.enable_motors()
    assert not d.ok and "not initialised" in d.reason and not ctrl.modes.motors.any()
    start(ctrl, runner)
    d = ctrl.fixture_on("plane")
    assert not d.ok and "only in task space" in d.reason and ctrl.modes.fixture is None
    assert ctrl.task_mode().ok
    d = ctrl.fixture_on("nope")
    assert not d.ok and "no fixture named 'nope'" in d.reason
    assert ctrl.gravity_on().ok and ctrl.mode is Mode.GRAVITY
    d = ctrl.task_mode()
    assert not d.ok and "from gravity" in d.reason and ctrl.mode is Mode.GRAVITY
    d = ctrl.joint_mode()
    assert not d.ok and "leave it first" in d.reason
    d = ctrl.move_joints(np.full(6, 10.0))
    assert not d.ok
    d = ctrl.disable_motors([True, False])
    assert not d.ok and "6 booleans" in d.reason and ctrl.modes.motors.all()


def test_disabling_a_motor_leaves_task_space_and_q_d_follows():
    plant, ctrl, runner = station(fixtures=seed_scene().fixtures)
    start(ctrl, runner)
    assert ctrl.task_mode().ok and ctrl.fixture_on("plane").ok
    runner.source = lambda t, c: np.array([0.02, 0, 0, 0, 0, 0])
    runner.run(0.3)
    assert ctrl.disable_motors([False, False, True, False, False, False]).ok
    assert ctrl.mode is Mode.JOINT and ctrl.modes.fixture is None
    runner.run(0.5)
    assert ctrl.q_d[2] == ctrl.q[2] and plant.brakes[2]
    assert not ctrl.task_mode().ok
    assert ctrl.enable_motors().ok
    runner.run(0.5)
    assert ctrl.task_mode().ok


# ------------------------------------------------------------------ loop runner


def test_paced_loop_counts_missed_deadlines():
    plant, ctrl, runner = station()
    runner.paced = True
    slow = {"n": 0}

    def hiccup(t, p, c):
        slow["n"] += 1
        if slow["n"] % 50 == 0:
            time.sleep(0.004)  # a 4 ms stall every 50 ticks

    runner.on_tick = hiccup
    stats = runner.run(0.5)
    assert stats.missed >= 8  # every stall is counted, none absorbed
    assert stats.period_us.max() > 3000


def test_loop_rate_must_match_the_plant():
    plant, ctrl, _ = station()
    with pytest.raises(ValueError, match="does not match"):
        LoopRunner(plant, ctrl, rate=500.0)


def test_prepare_rejects_unreachable_start():
    plant, ctrl, _ = station()
    with pytest.raises(ValueError, match="not reachable"):
        start_task_space(plant, ctrl, np.array([3.0, 0.0, 0.0]))


def test_mesh_phantom_and_torque_saturation():
    tip = station_arm().fk(Q_START)[:3, 3]
    z = tip[2] - 0.005
    verts = [
        (tip[0] - 0.2, tip[1] - 0.2, z),
        (tip[0] + 0.2, tip[1] - 0.2, z),
        (tip[0] + 0.2, tip[1] + 0.2, z),
        (tip[0] - 0.2, tip[1] + 0.2, z),
        (tip[0], tip[1], z - 0.05),
    ]
    faces = [(0, 1, 2), (0, 2, 3), (0, 4, 1), (1, 4, 2), (2, 4, 3), (3, 4, 0)]
    from vfkit.sim import MeshPhantom

    pc = PlantConfig(phantom=MeshPhantom(vertices=verts, faces=faces))
    plant, ctrl, runner = station(plant_config=pc)
    start(ctrl, runner)
    assert ctrl.task_mode().ok
    runner.source = lambda t, c: np.array([0, 0, -0.02, 0, 0, 0.0])
    runner.run(1.0)
    assert plant.tip()[2] > z - 0.002 and plant.contact_force() > 0.5
    # a 1 m joint-space step in 0.05 s asks for far more torque than the motors have
    assert ctrl.joint_mode().ok
    runner.run(0.3)
    peak = []
    runner.on_tick = lambda t, p, c: peak.append((np.abs(c.tau) / c.tau_max).max())
    assert ctrl.move_joints(Q_START + [0.0, 0.0, 0.0, 1.0, 0.0, 1.0], duration=0.05).ok
    runner.run(0.3)
    assert max(peak) == pytest.approx(1.0)  # saturated at, never beyond, τ_max


def test_controller_config_is_validated():
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="non-zero"):
        PlanePhantom(center=(0, 0, 0), normal=(0, 0, 0))
    with pytest.raises(ValidationError, match="model_error"):
        ControllerConfig(model_error=1.5)
    with pytest.raises(ValidationError, match="kp"):
        ControllerConfig(kp=(1.0, 2.0))


def test_plant_reports_mujoco_warnings(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its warnings to ./MUJOCO_LOG.TXT
    plant = PumaPlant(PlantConfig(), q0=Q_START)
    assert plant.warnings() == {}
    plant.step(np.full(6, np.nan))
    assert "mjWARN_BADCTRL" in plant.warnings()
    plant.data.warning[int(mujoco.mjtWarning.mjWARN_BADCTRL)].number = 0  # handled here


def test_track_score_streams_in_constant_memory_and_matches_the_whole_track():
    from vfkit.station.session import TrackScore, deviations

    scene = seed_scene()
    rng = np.random.default_rng(3)
    c = scene.planes["table"].origin
    track = c + rng.normal(scale=0.03, size=(10_001, 3))
    for task in ("plane", "curve", "within"):
        sc = TrackScore(task, scene)
        for p in track:
            sc.add(p)
        assert sc._buf.shape == (TrackScore.CHUNK, 3) and not sc._kept  # nothing grows
        got = sc.result()
        dp, dc = deviations(task, track, scene)
        assert got["mean_dev_plane_mm"] == pytest.approx(dp.mean(), rel=1e-12)
        assert got["rms_dev_curve_mm"] == pytest.approx(np.sqrt(np.mean(dc**2)), rel=1e-12)
        assert got["max_dev_plane_mm"] == dp.max()
        assert got["weighted_dev_mm"] == pytest.approx(dc.mean() + 0.75 * dp.mean(), rel=1e-12)


def test_a_copied_plant_and_controller_act_on_their_own_data():
    import copy

    plant = PumaPlant(PlantConfig(), q0=Q_START)
    twin = copy.deepcopy(plant)
    twin.step(np.full(6, 3.0))
    assert np.allclose(twin.data.ctrl, 3.0) and np.allclose(plant.data.ctrl, 0.0)
    assert np.shares_memory(twin.tip_view, twin.data.site_xpos)
    assert not np.shares_memory(twin.tip_view, plant.data.site_xpos)
    ctrl = Controller(station_arm(plant=PlantConfig()), ControllerConfig())
    other = copy.deepcopy(ctrl)
    pin.computeFrameJacobian(
        other._model, other._data, ctrl.q + 0.3, other._fid, pin.LOCAL_WORLD_ALIGNED
    )
    assert np.allclose(other._oMf.homogeneous, other._data.oMf[other._fid].homogeneous)
    assert not np.allclose(other._oMf.homogeneous, ctrl._oMf.homogeneous)


def test_the_controllers_workspace_is_tiled_by_its_blocks_in_the_documented_order():
    from vfkit.control import _layout as L
    from vfkit.control._tick import ws_views

    for n in (6, 3):
        W = np.arange(L.ws_size(n), dtype=float)
        views = ws_views(W, n)
        assert len(views) == len(L.W_BLOCKS)
        o = 0
        for (name, rows, cols), v in zip(L.W_BLOCKS, views, strict=True):
            size = rows * (n if cols == "n" else cols)
            assert v.size == size and v.ravel()[0] == o and np.shares_memory(v, W), name
            o += size
        assert o == W.size


def test_a_copied_or_pickled_station_ticks_on_its_own_workspace_as_the_original_does():
    """The controller's and the plant's named arrays view their packed buffers in a copy
    too (a deep copy or a pickle copies each array apart), and the copy's tick is the
    original's, to the bit, without touching the original."""
    import copy
    import pickle

    plant, ctrl, runner = station(seed_scene().fixtures)
    start(ctrl, runner)
    assert ctrl.task_mode().ok and ctrl.fixture_on("plane").ok
    runner.source = lambda t, c: np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    runner.run(0.05)
    for make in (copy.deepcopy, lambda x: pickle.loads(pickle.dumps(x))):
        p2, c2 = make(plant), make(ctrl)
        assert np.shares_memory(c2.q, c2._W) and np.shares_memory(c2.force_feedback, c2._W)
        assert np.shares_memory(c2._R_ref, c2._W) and not np.shares_memory(c2._W, ctrl._W)
        assert np.shares_memory(p2.counts_per_rad, p2._S) and np.shares_memory(p2._lock, p2._B)
        before = ctrl._W.copy(), plant.data.qpos.copy()
        r2 = LoopRunner(p2, c2, source=runner.source)
        r2.run(0.05)
        assert np.array_equal(ctrl._W, before[0], equal_nan=True)  # a plane law: NaN to a curve
        assert np.array_equal(plant.data.qpos, before[1])
        runner.run(0.05)
        assert np.array_equal(c2._W, ctrl._W, equal_nan=True)
        assert np.array_equal(p2.data.qpos, plant.data.qpos)
        assert np.array_equal(c2.tau, ctrl.tau) and np.abs(c2.q_d - c2.q).max() < 1e-3


def test_the_scripted_operator_starts_afresh_when_its_start_moves_and_jumps_cheaply():
    from vfkit.scene import packaged_scene

    sc = packaged_scene()
    op = ScriptedOperator("curve", sc.planes["table"], sc.curves["circle"], tremor=0.0, drift=0.0)
    tip = op.reference(0.0)
    for k in range(3000):
        op.twist(k * 1e-3, tip)
    op.t0 = 3.0  # the task starts again: tick 0 is at t = 3 s
    np.testing.assert_allclose(op.twist(3.0, tip)[:3], 0.0, atol=1e-12)  # at its start
    far = op.twist(3.0 + 3600.0, tip)  # an hour ahead: the window follows, memory stays small
    np.testing.assert_allclose(far[:3], op.gain * (op.reference(3600.0) - tip), atol=1e-9)
    assert op._z.shape[0] <= 2 * 8192 + 64 * 1024
