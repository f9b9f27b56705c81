"""The station's command interface (what the page sends through shared memory), the
simulated hand of hybrid admittance, live scene loading, and the page's drawing helpers."""

import math
import threading
import time
from importlib import resources

import numpy as np
import pytest

from vfkit.station.live import HAND_FORCE_MAX, LiveStation
from vfkit.teleop.netproc import NET_DROPS, Channel


@pytest.fixture
def running():
    """A live station (curve task, fixtures off) in its paced loop, with a channel attached
    the way the page's is; yields (station, channel)."""
    st = LiveStation("plane", vf=False)
    ch = Channel()
    st.attach(ch)
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    yield st, ch
    st.stop()
    th.join(timeout=10)
    st.close()
    ch.close(unlink=True)


def wait(pred, timeout=5.0):
    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < timeout, "condition not reached"
        time.sleep(0.02)


def hold_hand(ch, position, seconds, rate=30.0):
    """The page's hand messages: the same position sent at ``rate`` Hz."""
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        ch.put_command({"cmd": "hand", "position": [float(x) for x in position]})
        time.sleep(1.0 / rate)


BAD = [
    ({"cmd": "nope"}, "unknown command"),
    ("estop", "unknown command"),
    ({"cmd": "gravity", "on": 1}, "'on' must be true or false"),
    ({"cmd": "move_joints", "targets": {"7": 0.1}}, "joint index must be 0-5"),
    ({"cmd": "move_joints", "targets": {"0": math.nan}}, "must be a finite number"),
    ({"cmd": "move_joints", "targets": []}, "'targets' must map"),
    ({"cmd": "gain", "fixture": "zzz", "gain": "ka", "value": 1.0}, "unknown fixture"),
    ({"cmd": "gain", "fixture": "plane", "gain": "k_tau", "value": -1.0}, "k_tau must be"),
    ({"cmd": "gain", "fixture": "plane", "gain": "k_tau", "value": "big"}, "must be a number"),
    ({"cmd": "gain", "fixture": "plane", "gain": "ka", "value": 1e300}, "ka must be in [0, 10]"),
    ({"cmd": "gain", "fixture": "plane", "gain": "k_tau", "value": 1.5}, "k_tau must be in [0, 1]"),
    ({"cmd": "gain", "fixture": "plane", "gain": "kp_plane", "value": 5.0}, "in [0, 1]"),
    ({"cmd": "scale", "value": 0.0}, "scale must be in (0, 10]"),
    ({"cmd": "scale", "value": True}, "scale must be a number"),
    ({"cmd": "hand", "position": [0.0, 0.0, "a"]}, "'position' must be [x, y, z]"),
    ({"cmd": "hand", "position": [0.0, 0.0, 9.0]}, "within ±5 m"),
    ({"cmd": "fixture", "name": 5}, "'name' must be a fixture name"),
    ({"cmd": "fixture", "name": "nope"}, "nope"),
    ({"cmd": "motor_enables", "on": [True] * 5}, "'on' must be 6 booleans"),
    ({"cmd": "record_start", "path": ""}, "'path' must be a file name"),
    ({"cmd": "record_stop"}, "not recording"),
    ({"cmd": "load_scene"}, "'path' must be a scene .toml file"),
    ({"cmd": "master", "source": "mouse"}, "master source must be one of"),
    ({"cmd": "master", "source": "device"}, "no rate device is attached"),
]


@pytest.mark.parametrize("cmd, reason", BAD, ids=[str(i) for i in range(len(BAD))])
def test_a_bad_command_is_refused_with_its_reason_and_changes_nothing(cmd, reason):
    st = LiveStation("plane", vf=True)
    before = (st.ctrl.modes.mode, st.ctrl.modes.fixture, st.link.cfg.scale, st.scene.fixtures)
    gains = st.scene.fixtures["plane"].gains()
    st.execute(cmd)  # never raises
    assert st.refused_total == 1 and reason in st.refused[-1][1], list(st.refused)
    after = (st.ctrl.modes.mode, st.ctrl.modes.fixture, st.link.cfg.scale, st.scene.fixtures)
    assert after == before and st.scene.fixtures["plane"].gains() == gains
    assert st.status()["refused"][-1][1] == st.refused[-1][1]


def test_good_commands_go_through_the_mode_machine():
    st = LiveStation("plane", vf=True)
    st.execute({"cmd": "gain", "fixture": "plane", "gain": "k_tau", "value": 0.2})
    assert st.scene.fixtures["plane"].k_tau == 0.2
    assert st.status()["gains"]["plane"]["k_tau"] == 0.2  # the page reads it from here
    st.execute({"cmd": "scale", "value": 0.5})
    assert st.link.cfg.scale == 0.5
    st.execute({"cmd": "estop"})
    assert st.ctrl.modes.fault is not None
    st.execute({"cmd": "task_space", "label": "task space"})  # refused while latched
    assert st.refused[-1][0] == "task space" and "acknowledge" in st.refused[-1][1]
    st.execute({"cmd": "ack"})
    assert st.ctrl.modes.fault is None and st.refused_total == 1


def test_the_selected_master_alone_drives_the_link_after_a_fresh_engage():
    from vfkit.teleop.master import MasterSample
    from vfkit.teleop.netproc import POSE

    st = LiveStation("plane", vf=True, master_source="igtl")
    ch = Channel()
    st.attach(ch)
    k = [0]

    def page(engage):  # one handle sample from the page, then one tick
        k[0] += 1
        ch.put(POSE, time.perf_counter(), float(k[0]), engage, False, np.eye(4))
        st._source(0.0, st.ctrl)

    def device(engage):
        k[0] += 1
        gate.push(MasterSample(float(k[0]), np.eye(4), engage, False))
        st._source(0.0, st.ctrl)

    try:
        st._source(0.0, st.ctrl)
        page(True)
        assert st.link.dropped == {"not the selected master": 1} and st.link.accepted == 0
        gate = st.device_link()  # a rate device of the station's host
        device(True)
        assert st.link.dropped["not the selected master"] == 2
        st.execute({"cmd": "master", "source": "page"})
        assert st.master_source == "page" and st.status()["master"] == "page"
        page(True)  # engage held through the change of master: not a fresh act
        assert st.status()["owner"] is None and not st.engaged
        page(False)
        page(True)  # released and pressed again: the page owns the master
        assert st.status()["owner"] == "page" and st.engaged
        st.execute({"cmd": "master", "source": "device"})
        device(True)
        assert st.status()["owner"] is None and st.status()["disengaged_by"] == "master"
        device(False)
        device(True)
        assert st.status()["owner"] == "device" and st.engaged
    finally:
        ch.close(unlink=True)


@pytest.fixture
def stepped():
    """A page-mastered live station stepped by hand: yields (station, page), page(engage)
    sending one handle sample and running the master's source once."""
    from vfkit.teleop.netproc import POSE

    st = LiveStation("plane", vf=True, master_source="page")
    ch = Channel()
    st.attach(ch)
    k = [0]

    def page(engage):
        k[0] += 1
        ch.put(POSE, time.perf_counter(), float(k[0]), engage, False, np.eye(4))
        st._source(0.0, st.ctrl)

    st._source(0.0, st.ctrl)
    yield st, page
    ch.close(unlink=True)


def test_every_transition_clears_engagement_at_once(stepped):
    st, page = stepped
    for cmd, why in (
        ({"cmd": "admittance", "on": True}, "admittance"),
        ({"cmd": "admittance", "on": False}, "admittance"),
        ({"cmd": "controller", "client": 3}, "controller"),
        ({"cmd": "joint_space"}, "mode"),
        ({"cmd": "estop"}, "mode, fault, motors"),
    ):
        page(False)
        page(True)
        assert st.engaged, cmd
        st.execute(cmd)
        st._source(0.0, st.ctrl)
        assert not st.engaged and st.status()["disengaged_by"] == why, cmd
        page(True)  # still held: nothing
        assert not st.engaged, cmd
        if cmd["cmd"] == "joint_space":
            for req in ("motors_on", "task_space"):
                st.execute({"cmd": req})
            st._source(0.0, st.ctrl)


def test_an_engage_during_a_stop_or_outside_task_space_is_refused_with_the_recovery(stepped):
    st, page = stepped
    st.execute({"cmd": "estop"})
    st._source(0.0, st.ctrl)
    page(False)
    page(True)
    assert not st.engaged and st.status()["owner"] is None
    assert st.refused[-1][0] == "engage" and "acknowledge first" in st.refused[-1][1]
    st.execute({"cmd": "ack"})
    st._source(0.0, st.ctrl)
    page(False)
    page(True)  # acknowledged, but the stop turned the motors off
    assert not st.engaged and "press Motors on, then Task space" in st.refused[-1][1]
    n = st.refused_total
    page(True)  # held on: no new press, no new refusal
    assert st.refused_total == n
    from vfkit.station.loop import LoopRunner

    loop = LoopRunner(st.plant, st.ctrl, source=st._source)
    st.execute({"cmd": "motors_on"})
    loop.run(0.6)  # the motors ramp in
    page(False)
    page(True)  # motors on, in joint space
    assert not st.engaged and "joint space: press Task space" in st.refused[-1][1]
    st.execute({"cmd": "task_space"})
    loop.run(0.01)
    assert st.ctrl.mode.value == "task", st.refused[-1]
    page(True)  # still the old press: nothing
    assert not st.engaged
    page(False)
    page(True)  # a fresh press in task space: engaged
    assert st.engaged and st.status()["owner"] == "page"


def test_every_primitive_of_the_station_scene_can_be_switched_on():
    st = LiveStation("plane", vf=False)
    assert set(st.scene.fixtures) == {
        "plane",
        "curve",
        "within",
        "within_unilateral",
        "point",
        "line",
    }
    for name in st.scene.fixtures:
        st.execute({"cmd": "fixture", "name": name})
        assert st.ctrl.modes.fixture == name, list(st.refused)
        st.execute({"cmd": "fixture", "name": None})
    st.execute({"cmd": "motors_off"})
    assert not st.ctrl.modes.motors.any() and st.refused_total == 0


def test_the_simulated_hand_pushes_the_arm_under_hybrid_admittance(running):
    st, ch = running
    ch.put_command({"cmd": "admittance", "on": True})
    wait(lambda: st.ctrl.admittance.enabled)
    p0 = st.plant.tip().copy()
    hold_hand(ch, p0 + [0.03, 0.0, 0.0], 2.0)
    moved = st.plant.tip() - p0
    assert moved[0] > 0.01, moved  # the tool followed the hand (true state)
    assert 0.0 < np.linalg.norm(st.hand_force) <= HAND_FORCE_MAX + 1e-9
    # the page goes silent: the hand lets go within its timeout, the arm stops
    wait(lambda: not st.hand_force.any() and not st.plant.pushing, timeout=1.0)
    p1 = st.plant.tip().copy()
    time.sleep(0.5)
    assert np.linalg.norm(st.plant.tip() - p1) < 0.002


def test_the_hand_is_filtered_by_the_active_fixture(running):
    st, ch = running
    plane = st.scene.planes["table"]
    for c in ({"cmd": "fixture", "name": "plane"}, {"cmd": "admittance", "on": True}):
        ch.put_command(c)
    wait(lambda: st.ctrl.admittance.enabled and st.ctrl.modes.fixture == "plane")
    p0 = st.plant.tip().copy()
    hold_hand(ch, p0 + [0.03, 0.0, 0.03], 2.0)  # half of the pull leaves the plane
    tip = st.plant.tip()
    assert tip[0] - p0[0] > 0.01
    assert abs(plane.signed_distance(tip)) < 0.001  # held on the plane


def test_the_hand_does_nothing_without_hybrid_admittance(running):
    st, ch = running
    p0 = st.plant.tip().copy()
    hold_hand(ch, p0 + [0.03, 0.0, 0.0], 0.5)
    assert not st.hand_force.any() and not st.plant.pushing
    assert np.linalg.norm(st.plant.tip() - p0) < 0.001


def test_a_scene_is_loaded_live_only_with_the_fixture_off(running, tmp_path):
    st, ch = running
    text = resources.files("vfkit").joinpath("scenes/seed_tasks.toml").read_text()
    path = tmp_path / "wider.toml"
    path.write_text(text.replace("radius = 0.05", "radius = 0.07"))
    ch.put_command({"cmd": "fixture", "name": "plane"})
    wait(lambda: st.ctrl.modes.fixture == "plane")
    ch.put_command({"cmd": "load_scene", "path": str(path)})
    wait(lambda: st.refused_total == 1)
    assert "off before replacing" in st.refused[-1][1] and st.scene_version == 0
    ch.put_command({"cmd": "fixture", "name": None})
    ch.put_command({"cmd": "load_scene", "path": str(path)})
    wait(lambda: st.scene_version == 1)
    r = np.linalg.norm(st.scene.curves["circle"].points - st.scene.planes["table"].origin, axis=1)
    assert np.allclose(r, 0.07) and st.ctrl.fixtures is not None
    assert st.ctrl.fixtures["curve"] is st.scene.fixtures["curve"]
    assert st.status()["scene"] == {"version": 1, "path": str(path), "contour": None}
    ch.put_command({"cmd": "fixture", "name": "curve"})  # the new fixture goes live
    wait(lambda: st.ctrl.modes.fixture == "curve")
    bad = tmp_path / "bad.toml"
    bad.write_text("[fixtures.x]\ntype = 'plane'\nplane = 'none'\n")
    ch.put_command({"cmd": "fixture", "name": None})
    ch.put_command({"cmd": "load_scene", "path": str(bad)})
    wait(lambda: st.refused_total == 2)
    assert "unknown plane 'none'" in st.refused[-1][1] and st.scene_version == 1
    plugin = tmp_path / "newcode.py"  # a page may not make the station run new code
    plugin.write_text("raise SystemExit('must not run')\n")
    (tmp_path / "code.toml").write_text(f"imports = ['{plugin.name}']\n" + text)
    ch.put_command({"cmd": "load_scene", "path": str(tmp_path / "code.toml")})
    wait(lambda: st.refused_total == 3)
    assert "may not run new code" in st.refused[-1][1] and "--plugin" in st.refused[-1][1]
    assert st.scene_version == 1


def test_recording_is_started_and_stopped_by_command(running, tmp_path):
    from vfkit.station.recording import read_recording

    st, ch = running
    path = tmp_path / "trial.parquet"
    ch.put_command({"cmd": "gain", "fixture": "plane", "gain": "k_tau", "value": 0.25})
    wait(lambda: st.status()["gains"]["plane"]["k_tau"] == 0.25)
    ch.put_command({"cmd": "record_start", "path": str(path)})
    wait(lambda: st.status()["recording"] is not None)
    assert st.status()["recording"] == str(path.absolute())
    wait(lambda: st.status()["recording_s"] > 0.3)  # the length so far, in loop time
    live = st.status()["gains"]
    ch.put_command({"cmd": "record_stop"})
    wait(lambda: st.status()["recording"] is None)
    assert st.status()["recordings"] == [str(path.absolute())]
    wait(lambda: path.exists(), timeout=10)
    table, meta = read_recording(path)
    assert table.num_rows > 100 and meta["source"] == "page"
    assert meta["gains"] == live  # the gains as run (tuned live, the station's force stiffness)
    assert meta["gains"]["plane"]["k_tau"] == 0.25
    assert meta["gains"]["plane"]["force_stiffness"] > 0.0


def test_the_command_ring_keeps_order_and_counts_what_it_cannot_read():
    ch = Channel()
    try:
        for i in range(5):
            ch.put_command({"cmd": "x", "i": i})
        assert [c["i"] for c in ch.commands()] == list(range(5))
        assert list(ch.commands()) == []
        with pytest.raises(ValueError, match="at most 65536 bytes"):
            ch.put_command({"cmd": "x", "pad": "a" * 70_000})
        for i in range(100):  # more than the ring holds before the reader comes
            ch.put_command({"cmd": "x", "i": i})
        got = [c["i"] for c in ch.commands()]
        assert got == list(range(100 - 64, 100))
        assert ch.drops[NET_DROPS.index("ring overflow")] == 100 - 64  # counted
    finally:
        ch.close(unlink=True)


def test_the_drawn_robot_is_the_urdf_export_and_matches_the_model():
    import viser

    from vfkit.station.config import station_arm
    from vfkit.station.page import RobotView

    arm = station_arm()
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        view = RobotView(server.scene, arm)
        assert len(view.frames) >= 5
        rng = np.random.default_rng(3)
        for _ in range(20):
            q = rng.uniform(arm.q_min, arm.q_max)
            poses = view.poses(q)  # the URDF's own kinematics at q
            tool = view.urdf.get_transform("frame6")
            assert np.allclose(tool, arm.fk(q), atol=1e-9)  # the tool frame = the model's
            # the drawn link6 carries the tool: fixed to it, whatever q is
            rel = np.linalg.inv(poses["link6"]) @ tool
            if _ == 0:
                rel0 = rel
            assert np.allclose(rel, rel0, atol=1e-9)
    finally:
        server.stop()


def test_deviation_colours_run_from_green_to_red():
    from vfkit.station.page import deviation_colours

    c = deviation_colours(np.array([0.0, 0.0025, 0.005, 0.05]))
    assert c[0, 1] > 200 and c[0, 0] == 0  # green at 0
    assert c[1, 0] > 200 and c[1, 1] > 200  # yellow halfway
    assert c[2, 0] > 200 and c[2, 1] == 0 and (c[3] == c[2]).all()  # red from 5 mm on


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_station_command_line_prints_strict_json():
    import json
    import subprocess
    import sys

    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "vfkit",
            "station",
            "--headless",
            "--seconds",
            "1",
            "--json",
            "--igtl-port",
            str(_free_port()),
            "--realtime",
            "off",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr

    def no_nan(c):
        raise ValueError(f"not strict JSON: {c}")

    out = json.loads(r.stdout, parse_constant=no_nan)
    assert out["ticks"] == 1000 and out["master"] == "igtl" and out["realtime"] is False
    assert out["pose_to_twist_us_p50"] is None  # no master sent anything: nothing measured


def test_sigterm_ends_the_station_cleanly_with_its_recording_closed(tmp_path):
    import json
    import signal
    import subprocess
    import sys

    rec = tmp_path / "run.parquet"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "vfkit",
            "station",
            "--headless",
            "--seconds",
            "120",
            "--json",
            "--igtl-port",
            str(_free_port()),
            "--realtime",
            "off",
            "--record",
            str(rec),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        t0 = time.monotonic()
        partial = rec.with_name(rec.name + ".partial")
        while not partial.exists():  # the recording opens when the station is up
            assert time.monotonic() - t0 < 120 and proc.poll() is None, "did not start"
            time.sleep(0.1)
        time.sleep(4.0)  # OpenIGTLink's process starts, then the loop runs
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-2000:]
    res = json.loads(out)
    assert 500 < res["ticks"] < 110_000 and res["recordings"] == [str(rec)]
    assert "leaked shared_memory" not in err
    from vfkit.station.recording import read_recording

    assert not partial.exists()
    assert len(read_recording(rec)[0]) > 100  # the rows recorded before the stop are kept


def test_a_new_contour_replaces_the_active_one_only_when_accepted(running):
    st, ch = running
    c = st.scene.planes["table"].origin
    th = np.linspace(0.0, 2.1 * np.pi, 400)
    pts = np.column_stack([c[0] + 0.03 * np.cos(th), c[1] + 0.02 * np.sin(th), np.full(400, c[2])])
    ch.put_command({"cmd": "contour_accept"})  # nothing waits yet
    wait(lambda: st.refused_total == 1)
    assert "no contour is waiting" in st.refused[-1][1]
    ch.put_command({"cmd": "contour_propose", "points": pts.tolist(), "source": "a test"})
    wait(lambda: st.pending_contour is not None)
    view = st.status()["contour"]["pending"]
    assert view["source"] == "a test" and len(view["points"]) <= 150
    old = st.scene.curves["circle"]
    ch.put_command({"cmd": "fixture", "name": "within"})
    wait(lambda: st.ctrl.modes.fixture == "within")
    ch.put_command({"cmd": "contour_accept"})  # refused while the fixture acts
    wait(lambda: st.refused_total == 2)
    assert "off before the contour changes" in st.refused[-1][1]
    assert st.scene.curves["circle"] is old
    ch.put_command({"cmd": "fixture", "name": None})
    ch.put_command({"cmd": "contour_accept"})
    wait(lambda: st.scene_version == 1)
    new = st.scene.curves["circle"]
    r = np.linalg.norm(new.points - c, axis=1)
    assert 0.019 < r.min() and r.max() < 0.031 and st.pending_contour is None
    assert st.ctrl.fixtures["within"] is st.scene.fixtures["within"]
    assert st.status()["scene"]["contour"]["source"] == "a test"
    ch.put_command({"cmd": "fixture", "name": "within"})  # the drawn region as the fixture
    wait(lambda: st.ctrl.modes.fixture == "within")
    ch.put_command({"cmd": "contour_propose", "points": (c + [[0, 0, 0]] * 5).tolist()})
    wait(lambda: st.refused_total == 3)
    assert "too short" in st.refused[-1][1]
    far = np.column_stack(
        [c[0] + 200.0 * np.cos(th), c[1] + 200.0 * np.sin(th), np.full(400, c[2])]
    )
    ch.put_command({"cmd": "contour_propose", "points": far.tolist()})  # a horizon click's
    wait(lambda: st.refused_total == 4)
    assert "200.00 m from the task" in st.refused[-1][1] and st.pending_contour is None
    ch.put_command({"cmd": "contour_reject"})
    wait(lambda: st.refused_total == 5)
    assert "no contour is waiting" in st.refused[-1][1]


def test_a_fixture_applied_far_from_the_tool_moves_nothing_until_engaged(running):
    """A contour drawn 6 cm from the tool and applied as the follow-curve fixture: its
    correction would pull the tool there, but nobody drives the master, so the arm holds
    (measured on the plant)."""
    st, ch = running
    tip = st.plant.tip().copy()
    c = st.scene.planes["table"].closest_point(tip) + [0.06, 0.0, 0.0]
    th = np.linspace(0.0, 2.0 * np.pi, 200)
    pts = np.column_stack([c[0] + 0.02 * np.cos(th), c[1] + 0.02 * np.sin(th), np.full(200, c[2])])
    ch.put_command({"cmd": "contour_propose", "points": pts.tolist(), "source": "a test"})
    wait(lambda: st.pending_contour is not None)
    ch.put_command({"cmd": "contour_accept"})
    wait(lambda: st.scene_version == 1)
    ch.put_command({"cmd": "fixture", "name": "curve"})
    wait(lambda: st.ctrl.modes.fixture == "curve")
    assert not st.engaged
    t_end = st.ctrl.t + 1.0  # a second of control time, however slowly the machine runs it
    worst = 0.0
    while st.ctrl.t < t_end:
        worst = max(worst, float(np.linalg.norm(st.plant.tip() - tip)))
        time.sleep(0.01)
    assert worst < 5e-4, f"the tool moved {worst * 1e3:.2f} mm with nobody engaged"
    assert st.ctrl.fixture_diag[0] == 2.0  # the law is active (and reported)


def test_a_late_page_holds_the_arm_and_resumes_a_silent_one_trips():
    """vfkit station's browser master (page_master): the page's heartbeat late by 0.5 s
    holds the true tool still and the drive resumes without a re-engage; silent past the
    watchdog's 1 s it trips."""
    import json

    from vfkit.station.config import PAGE_HOLD, PAGE_TIMEOUT, page_master
    from vfkit.teleop.netproc import POSE

    st = LiveStation("plane", vf=True, master=page_master(), master_source="page")
    ch = Channel()
    st.attach(ch)
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    T = st.ctrl.arm.fk(st.plant.data.qpos[:6].copy()).copy()

    def beat(engage=True, seconds=0.0, speed=0.0):  # the page's 30 Hz heartbeat
        end = time.monotonic() + seconds
        while True:
            ch.put(POSE, time.perf_counter(), time.monotonic(), engage, False, T)
            if time.monotonic() >= end:
                return
            time.sleep(1 / 30)
            T[0, 3] += speed / 30

    try:
        assert (PAGE_HOLD, PAGE_TIMEOUT) == (0.25, 1.0)
        beat(False, 0.2)
        beat(True, 0.3)
        wait(lambda: st.engaged)
        x0 = st.plant.tip()[0]
        beat(True, 1.0, speed=0.02)  # 20 mm/s
        wait(lambda: st.plant.tip()[0] - x0 > 0.01)
        quiet = time.monotonic()  # the page goes quiet: held from 0.25 s on
        wait(lambda: st.status()["holding"], timeout=5)
        s = st.status()
        json.dumps(s)  # the status (what the page reads) stays serialisable while held
        assert time.monotonic() - quiet >= PAGE_HOLD - 0.01  # not before its 0.25 s
        assert s["holding"] and s["watchdog"] == "ok" and st.engaged
        held = st.plant.tip().copy()
        time.sleep(0.3)  # 0.3 s more of silence: still held, the true tool still
        assert np.linalg.norm(st.plant.tip() - held) < 5e-4
        assert st.link.watchdog == "ok"
        x1 = st.plant.tip()[0]
        beat(True, 0.5, speed=0.02)  # the page again: it drives on, no re-engage
        wait(lambda: st.plant.tip()[0] - x1 > 0.003)
        assert st.status()["holds"] >= 1 and not st.status()["holding"]
        quiet = time.monotonic()  # silent past the watchdog: it trips
        wait(lambda: st.link.watchdog == "tripped", timeout=10)
        assert time.monotonic() - quiet >= PAGE_TIMEOUT - 0.01 and not st.engaged
    finally:
        st.stop()
        th.join(timeout=10)
        st.close()
        ch.close(unlink=True)


def test_without_the_fifo_class_the_loop_thread_runs_above_the_page_process(monkeypatch):
    """realtime="auto" refused the FIFO class: the loop's thread takes a nice value below
    the page process's where the OS allows it (and gives it back after the run)."""
    import os

    from vfkit.station.pageproc import PAGE_NICE, raise_priority

    def refused(*_a):
        raise PermissionError("no rtprio here")

    monkeypatch.setattr(os, "sched_setscheduler", refused)
    allowed = {}
    probe = threading.Thread(target=lambda: allowed.update(ok=raise_priority(PAGE_NICE - 2)))
    probe.start()
    probe.join()
    st = LiveStation("plane", vf=False)
    seen = []
    st.tick_hook = lambda *_a: seen.append(os.getpriority(os.PRIO_PROCESS, 0)) if not seen else None
    out = {}

    def run():
        out["before"] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        st.run(0.05, realtime="auto")
        out["after"] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    try:
        th = threading.Thread(target=run)
        th.start()
        th.join(timeout=60)
        assert not st.realtime and seen
        assert (seen[0] <= PAGE_NICE - 2) == allowed["ok"]  # above the page, where allowed
        assert out["after"] == out["before"]  # given back
    finally:
        st.close()


def test_a_status_too_large_for_its_slot_still_arrives_whole_and_valid():
    import json

    from vfkit.teleop.netproc import STATUS_STRING_MAX, fit_status

    small = {"fault": None, "mode": "task"}
    assert json.loads(fit_status(small, 1000)) == small  # fits: untouched
    long = {**small, "refused": [["fixture", "unknown fixture " + "x" * 40_000]]}
    got = json.loads(fit_status(long, 2000))
    assert got["mode"] == "task" and len(got["refused"][0][1]) == STATUS_STRING_MAX + 1
    many = {**small, "points": [[1.0, 2.0, 3.0]] * 100, "names": ["y" * 200] * 30}
    b = fit_status(many, 3000)
    got = json.loads(b)
    assert len(b) <= 3000 and got["cut"] == ["names"] and got["mode"] == "task"


def test_a_refusal_quoting_a_huge_name_is_cut_and_the_page_status_keeps_flowing():
    import json

    from vfkit.station.live import REFUSAL_MAX

    st = LiveStation("plane", vf=True)
    ch = Channel()
    st.attach(ch)
    try:
        d = st.execute({"cmd": "fixture", "name": "z" * 9000})
        assert d is None or not getattr(d, "ok", True)
        st._source(0.0, st.ctrl)
        name, why = st.refused[-1]
        assert len(why) <= REFUSAL_MAX + 1 and why.endswith("…")
        ch.write_status(st.status())
        text = ch.read_snapshot()[3]
        assert json.loads(text)["refused"][-1][1] == why  # whole JSON, the refusal in it
    finally:
        ch.close(unlink=True)
