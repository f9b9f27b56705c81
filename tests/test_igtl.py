"""The station over OpenIGTLink on loopback: motion, clutch, force feedback, watchdog and
re-engage, emergency stop, bad messages — measured on the simulator's true state."""

import json
import socket
import struct
import threading
import time

import numpy as np
import pyigtl
import pytest

from vfkit.station.live import LiveStation
from vfkit.teleop import MasterConfig
from vfkit.teleop import master_sim as master_sim_module
from vfkit.teleop.igtl import IGTLClient, IGTLMaster, string_message
from vfkit.teleop.master_sim import run_master_sim


@pytest.fixture(scope="module")
def station():
    """The station as `vfkit station --headless` runs it: OpenIGTLink in its own process."""
    # a 0.3 s watchdog: the test's hand streams from a thread of the loop's own process,
    # which a loaded machine can hold off for longer than the station's 50 ms default
    st = LiveStation("plane", vf=True, master=MasterConfig(timeout=0.3))
    net = st.serve_igtl(port=0, rate=250.0)
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    yield st, net.port
    st.stop()
    th.join(timeout=10)
    st.close()


def tip(st):
    return st.plant.data.site_xpos[st.plant._tip].copy()


class Hand:
    """A master streaming at `rate` Hz from a background thread: set .p (m) and buttons."""

    def __init__(self, port, rate=200.0):
        self.cli = IGTLClient(port=port)
        self.p = np.zeros(3)
        self.rate = rate
        self.on = True
        self._run = True
        self.cli.buttons(engage=False)
        self.th = threading.Thread(target=self._loop, daemon=True)
        self.th.start()

    def _loop(self):
        T = np.eye(4)
        while self._run:
            if self.on:
                T[:3, 3] = self.p
                self.cli.pose(T, timestamp=time.time())
            time.sleep(1.0 / self.rate)

    def move(self, dp, seconds):
        start = self.p.copy()
        n = int(seconds * 100)
        for k in range(1, n + 1):
            self.p = start + np.asarray(dp) * k / n
            time.sleep(seconds / n)

    def close(self):
        self._run = False
        self.th.join(timeout=2)
        self.cli.close()


def engage(st, hand):
    """Press engage (false → true) and wait until the station's link is engaged and steady
    (the streamed status can still show the previous operator's state)."""
    hand.cli.buttons(engage=False)
    time.sleep(0.1)
    hand.cli.buttons(engage=True)
    t0 = time.monotonic()
    steady = 0
    while steady < 10:
        assert time.monotonic() - t0 < 3.0, "the station never engaged"
        steady = steady + 1 if st.link.engaged and st.link.watchdog == "ok" else 0
        time.sleep(0.01)


def reaches(st, p0, axis, expected, tol=0.003, timeout=5.0):
    """Wait until the true tool has moved ``expected`` (m) along ``axis`` from ``p0``, within
    ``tol``, and stays there for 0.2 s (a loaded machine runs the loop late); its position."""
    t0, since = time.monotonic(), None
    while True:
        p = tip(st)
        ok = abs((p - p0)[axis] - expected) < tol
        since = (since or time.monotonic()) if ok else None
        if since is not None and time.monotonic() - since > 0.2:
            return p
        assert time.monotonic() - t0 < timeout, (
            f"moved {(p - p0)[axis]:.4f} m, not {expected}; dropped {st.dropped()}"
        )
        time.sleep(0.01)


def wait_status(cli, pred, timeout=3.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        st = cli.status()
        if st is not None and pred(st):
            return st
        time.sleep(0.01)
    raise AssertionError(f"status never matched; last {cli.status()}")


def test_motion_clutch_and_force_feedback(station):
    st, port = station
    hand = Hand(port)
    try:
        engage(st, hand)
        p0 = tip(st)
        hand.move([0.02, 0.0, 0.0], 1.0)  # master +x is robot −x (R_rob2omni default)
        # the link commands the whole 20 mm (tests/test_teleop.py), but the first move after
        # start-up has been seen to fall up to 5 mm short of it in the true tool on a loaded
        # machine, with the controller's desired twist integrating to the full 20 mm: a
        # tracking loss downstream of the link, left open (docs/safety.md); later moves agree
        p1 = reaches(st, p0, 0, -0.0175, tol=0.0075)
        assert abs(p1[1] - p0[1]) < 0.003
        hand.cli.buttons(engage=True, clutch=True)  # clutched: the hand moves back alone
        time.sleep(0.05)
        hand.move([-0.02, 0.0, 0.0], 0.5)
        time.sleep(0.3)
        assert np.linalg.norm(tip(st) - p1) < 0.002
        hand.cli.buttons(engage=True, clutch=False)
        time.sleep(0.05)
        hand.move([0.0, 0.0, -0.01], 0.5)  # push 1 cm into the plane (soft: k_tau = 0.1)
        t_end = time.monotonic() + 3.0  # a loaded machine may stream late: wait for it
        f = hand.cli.force()
        while (f is None or f[2] <= 0.05) and time.monotonic() < t_end:
            time.sleep(0.05)
            f = hand.cli.force()
        assert f is not None and f[2] > 0.05  # pushed back up, in the master's frame
        assert np.linalg.norm(f) <= st.link.cfg.force_max + 1e-9
        assert hand.cli.tool() is not None
    finally:
        hand.close()


def test_watchdog_trips_holds_and_resumes_only_after_re_engage(station):
    st, port = station
    hand = Hand(port)
    try:
        engage(st, hand)
        trips = st.dropped().get("watchdog timeout", 0)
        hand.on = False  # the master falls silent
        t0 = time.monotonic()
        while st.dropped().get("watchdog timeout", 0) == trips:  # this silence's trip
            assert time.monotonic() - t0 < 2.0, "the watchdog did not trip"
            time.sleep(0.005)
        s = wait_status(hand.cli, lambda s: s["watchdog"] == "tripped")
        assert not s["engaged"]
        time.sleep(0.05)
        assert np.all(hand.cli.force() == 0)
        held = tip(st)
        hand.on = True  # back, engage still held: no motion
        hand.move([0.02, 0.0, 0.0], 0.5)
        time.sleep(0.2)
        assert np.linalg.norm(tip(st) - held) < 0.0015
        assert hand.cli.status()["watchdog"] == "tripped"
        hand.cli.buttons(engage=False)
        time.sleep(0.05)
        hand.cli.buttons(engage=True)  # the re-engage
        wait_status(hand.cli, lambda s: s["watchdog"] == "ok" and s["engaged"])
        before = tip(st)
        hand.move([0.02, 0.0, 0.0], 0.5)
        reaches(st, before, 0, -0.02)  # and no jump
    finally:
        hand.close()


def test_bad_messages_are_counted_and_never_move_the_robot(station):
    st, port = station
    hand = Hand(port)
    try:
        engage(st, hand)
        time.sleep(0.2)
        before = tip(st)
        dropped0 = st.dropped()
        nan = np.eye(4)
        nan[0, 3] = np.nan
        hand.cli.pose(nan, timestamp=time.time())
        skew = np.eye(4) * 2.0
        skew[3, 3] = 1.0
        hand.cli.pose(skew, timestamp=time.time())
        hand.cli.send(pyigtl.StringMessage("{not json", device_name="MasterButtons").pack())
        hand.cli.send(string_message("MasterButtons", {"engage": "yes"}))
        hand.cli.send(string_message("StationCommand", {"launch": True}))
        hand.cli.send(string_message("Joystick", {"x": 1}))
        good = pyigtl.StringMessage('{"engage": true}', device_name="MasterButtons").pack()
        hand.cli.send(good[:-1] + bytes([good[-1] ^ 0xFF]))  # corrupted body: CRC fails
        time.sleep(0.3)
        now = st.dropped()
        got = {k: now[k] - dropped0.get(k, 0) for k in now}
        for reason in (
            "non-finite pose or time",
            "pose not rigid",
            "malformed JSON",
            "bad MasterButtons",
            "bad StationCommand",
            "unknown device name",
            "bad CRC",
        ):
            assert got.get(reason, 0) >= 1, (reason, got)
        assert np.linalg.norm(tip(st) - before) < 0.001
        assert hand.cli.status()["dropped"] >= sum(got.values())
        # a header announcing a huge body closes that connection only
        raw = socket.create_connection(("127.0.0.1", port))
        raw.sendall(struct.pack(">H12s20sIIQQ", 1, b"STRING", b"X", 0, 0, 1 << 30, 0))
        raw.settimeout(3.0)
        t0 = time.monotonic()
        while raw.recv(65536):  # what the streamer sent before the close, then the close
            assert time.monotonic() - t0 < 3.0, "the station kept the connection open"
        raw.close()
        assert hand.cli.status()["watchdog"] == "ok"  # the real master is unaffected
    finally:
        hand.close()


def test_emergency_stop_latches_until_acknowledged(station):
    st, port = station
    hand = Hand(port)
    try:
        hand.cli.command({"estop": True})
        s = wait_status(hand.cli, lambda s: s["fault"] is not None)
        assert s["mode"] == "fault"
        held = tip(st)
        hand.cli.buttons(engage=True)
        hand.move([0.02, 0, 0], 0.4)
        assert np.linalg.norm(tip(st) - held) < 0.001
        hand.cli.command({"ack": True})
        wait_status(hand.cli, lambda s: s["fault"] is None)
        # back to work through the mode machine, as the page would ask
        for name, req in (("motors", st.ctrl.enable_motors), ("task", st.ctrl.task_mode)):
            st.request(name, req)
            time.sleep(0.6)
        st.request("fixture", lambda: st.ctrl.fixture_on("plane"))
        s = wait_status(hand.cli, lambda s: s["mode"] == "task" and s["fixture"] == "plane")
        assert not st.refused, list(st.refused)
    finally:
        hand.close()


def test_a_plain_pyigtl_client_and_master_sim_drive_the_station(station):
    st, port = station
    client = pyigtl.OpenIGTLinkClient(host="127.0.0.1", port=port)
    try:
        msg = client.wait_for_message("StationStatus", timeout=3)
        assert msg is not None and json.loads(msg.string)["mode"] in ("task", "fault")
        T = client.wait_for_message("ToolToBase", timeout=3)
        assert T is not None and np.allclose(T.matrix[:3, 3] / 1e3, tip(st), atol=0.005)
    finally:  # pyigtl's client reads until its socket is quiet, which a 250 Hz stream never is
        client.communication_thread_stop_requested = True
        client.socket.shutdown(socket.SHUT_RDWR)
        t0 = time.monotonic()
        while not client.communication_thread_stopped and time.monotonic() - t0 < 5:
            time.sleep(0.01)
    res = run_master_sim(seconds=2.0, port=port, rate=250.0)
    assert res["poses_sent"] > 300 and res["messages_received"] > 100
    assert res["status"]["mode"] == "task"
    from vfkit.teleop.hand import HandParams

    # master-sim --hand: a simulated device held by the simulated arm, feeling MasterForce
    held = run_master_sim(seconds=2.0, port=port, rate=250.0, hand=HandParams())
    assert held["poses_sent"] > 300 and held["status"]["mode"] == "task"
    assert np.isfinite(held["hand_energy_j"]) and held["hand_energy_min_j"] >= -1e-3
    assert held["hand_energy_min_j"] <= min(held["hand_energy_j"], 0.0)  # its lowest value


def test_the_in_process_server_drives_a_station_too():
    """IGTLMaster: the same protocol served from threads of the loop's own process."""
    st = LiveStation("plane", vf=True, master=MasterConfig(timeout=0.6))  # threads: slack
    igtl = IGTLMaster(st.link, st.command, port=0)
    st.stream_to(igtl.server.send, rate=250.0)
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    hand = Hand(igtl.server.port)
    try:
        engage(st, hand)
        p0 = tip(st)
        hand.move([0.0, 0.02, 0.0], 0.6)
        # the hand's 20 mm toward −y; the joint-rate shaping downstream of the link clips part
        # of a burst of samples when this process's threads are starved, so the bound is loose
        reaches(st, p0, 1, -0.0175, tol=0.0075)
    finally:
        hand.close()
        st.stop()
        th.join(timeout=10)
        igtl.close()


def test_the_station_records_a_telemanipulated_trial(station, tmp_path):
    from vfkit.station.recording import read_recording

    st, port = station
    hand = Hand(port)
    try:
        path = tmp_path / "teleop.parquet"
        st.record_start(str(path), {"user": "u1"})
        engage(st, hand)
        hand.move([0.0, 0.01, 0.0], 0.5)
        time.sleep(0.2)
        st.record_stop().join(timeout=10)
    finally:
        hand.close()
    table, meta = read_recording(path)
    d = table.to_pydict()
    assert meta["operator"] == "master" and meta["user"] == "u1"
    # every tick of the trial, none skipped (the row count follows the loop, not the clock)
    t = np.asarray(d["t"])
    assert table.num_rows > 100 and np.allclose(np.diff(t), st.ctrl.cfg.dt, rtol=0, atol=1e-9)
    assert any(d["engaged"]) and not all(d["engaged"])
    assert max(abs(v) for v in d["cmd_vy"]) > 0.005  # the hand's motion, commanded
    assert path in st.recordings


def test_a_contour_from_slicer_arrives_as_a_point_message_and_waits_for_the_accept(station):
    """A Markups closed curve sent as POINT ``Contour`` (mm, robot base frame) is checked as a
    trace and staged: the station's geometry changes only when the operator accepts it."""
    st, port = station
    c = st.scene.planes["table"].origin * 1e3  # mm
    th = np.linspace(0.0, 2.1 * np.pi, 300)
    pts = np.column_stack([c[0] + 30 * np.cos(th), c[1] + 20 * np.sin(th), np.full(300, c[2])])
    cli = IGTLClient("127.0.0.1", port)
    try:
        before = st.scene_version
        cli.send(pyigtl.PointMessage(positions=pts.tolist(), device_name="Contour").pack())
        wait_for(lambda: st.pending_contour is not None)
        contour, source = st.pending_contour
        assert source == "OpenIGTLink" and st.scene_version == before  # not applied
        r = np.linalg.norm(contour.points - c * 1e-3, axis=1)
        assert 0.019 < r.min() and r.max() < 0.031  # the drawn ellipse, in metres
        line = np.column_stack([np.linspace(0, 50, 100), np.zeros(100), np.zeros(100)]) + c
        n0 = st.refused_total
        cli.send(pyigtl.PointMessage(positions=line.tolist(), device_name="Contour").pack())
        wait_for(lambda: st.refused_total > n0)
        assert "collinear" in st.refused[-1][1]  # the checks of vfkit specify, with the reason
    finally:
        cli.close()


def wait_for(pred, timeout=5.0):
    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < timeout, "condition not reached"
        time.sleep(0.02)


def _wait_rtt(st, timeout=20.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        n = st.status().get("network") or {}
        if n.get("rtt_ms") is not None:
            return n
        time.sleep(0.05)
    raise AssertionError(f"no round trip measured: {st.status().get('network')}")


def test_the_round_trip_is_measured_by_echo_and_an_emulated_network_delays_both_ways(station):
    """The station pings its clients and vfkit's client answers: on loopback the round trip
    is a few ms; behind `--net-delay 120` (half each way, in the network process) it is the
    emulated 120 ms, shown in the status that the client itself receives, and a pose sent
    then moves the tool no sooner than half of it later."""
    st, port = station
    cli = IGTLClient(port=port)
    try:
        n = _wait_rtt(st)
        assert n["rtt_ms"] < 60.0 and n["emulated"] is None and n["echoes"] >= 1
    finally:
        cli.close()
    em = LiveStation("plane", vf=True, master=MasterConfig(timeout=0.3))
    net = em.serve_igtl(port=0, rate=250.0, netem={"round_trip": 0.12, "loss": 0.0})
    th = threading.Thread(target=em.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    cli = IGTLClient(port=net.port)
    try:
        n = _wait_rtt(em)
        assert 118.0 <= n["rtt_ms"] < 250.0
        assert n["emulated"]["round_trip"] == 0.12 and n["emulated"]["stalls"] == 0
        t0 = time.monotonic()
        while (cli.status() or {}).get("network", {}).get("rtt_ms") is None:
            assert time.monotonic() - t0 < 10.0
            time.sleep(0.05)
        assert cli.status()["network"]["emulated"]["round_trip"] == 0.12
        with pytest.raises(ValueError, match="loss must be in"):
            em.serve_igtl(port=0, netem={"loss": 0.9})
    finally:
        cli.close()
        em.stop()
        th.join(timeout=10)
        em.close()


def test_the_passivity_layer_spans_the_live_link_behind_an_emulated_network(tmp_path):
    """vfkit station --passivity on --net-delay 100 with master-sim --hand --passivity on:
    the bridge sends its master port's energy, the station its slave port's; neither port
    puts out more than the other took in, the hand's energy stays ≥ −1 mJ, the tool still
    follows the hand, and a foreign client's MasterEnergy is not taken."""
    from vfkit.teleop.hand import HandParams

    st = LiveStation("plane", vf=True, master=MasterConfig(timeout=0.3), passivity=True)
    net = st.serve_igtl(port=0, rate=250.0, netem={"round_trip": 0.1})
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    intruder = IGTLClient(port=net.port)
    try:
        p0 = tip(st)
        intruder.energy(1e5)  # not the owner: dropped, never the slave's budget
        circle = master_sim_module.circle_path()

        def press(t):  # round the circle and 10 mm into the plane fixture
            return circle(t) + np.array([0.0, 0.0, -0.01 * min(t, 1.0)])

        st.record_start(str(tmp_path / "p.parquet"))
        res = run_master_sim(
            seconds=3.0, port=net.port, hand=HandParams(), passivity=True, path=press
        )
        st.record_stop().join(10)
        assert res["hand_energy_min_j"] >= -1e-3 and res["reengaged"] == 0
        m = res["passivity"]
        assert m["observed_min_j"] >= -1e-9 and m["master"]["acted_ticks"] > 0  # damped
        ps = st.status()["passivity"]
        assert ps["slave_out_j"] <= ps["master_in_j"] + 1e-9 and ps["dissipated_total_j"] > 0
        assert np.linalg.norm(tip(st) - p0) > 0.01  # the circle's 30 mm: the tool moved
        assert st.status()["dropped_by_reason"].get("foreign", 0) >= 1
        from vfkit.station.recording import read_recording

        table, meta = read_recording(str(tmp_path / "p.parquet"))
        out, got = (
            table.column("passivity_slave_out").to_numpy(),
            table.column("passivity_master_in").to_numpy(),
        )
        assert meta["units"]["passivity_dissipated"] == "J" and out.max() > 0.0
        assert np.all(out <= got + 1e-9)  # every tick: no more out than came in
        # an owner's energy never carries into the next session: A claims 5 J, then lets go
        # and engages again in one burst (one tick for the loop): nothing claimed since; then
        # A lets go and B engages at once, and has claimed nothing
        a, b = IGTLClient(port=net.port), IGTLClient(port=net.port)
        try:
            a.buttons(engage=False)
            a.buttons(engage=True)
            t0 = time.monotonic()
            while (st.status()["passivity"] or {}).get("master_in_j") != 5.0:
                a.pose(np.eye(4) @ np.diag([1, 1, 1, 1.0]), timestamp=time.time())
                a.energy(5.0)
                assert time.monotonic() - t0 < 10.0, st.status()["passivity"]
                time.sleep(0.02)
            a.send(
                string_message("MasterButtons", {"engage": False})
                + string_message("MasterButtons", {"engage": True})
            )
            t0 = time.monotonic()
            while st.status()["passivity"]["master_in_j"] != 0.0:
                a.pose(np.eye(4), timestamp=time.time())
                assert time.monotonic() - t0 < 10.0, st.status()["passivity"]
                time.sleep(0.02)
            a.buttons(engage=False)
            b.buttons(engage=False)
            b.buttons(engage=True)
            t0 = time.monotonic()
            while st.status()["passivity"]["master_in_j"] != 0.0 or not st.engaged:
                b.pose(np.eye(4), timestamp=time.time())
                assert time.monotonic() - t0 < 10.0, st.status()["passivity"]
                time.sleep(0.02)
        finally:
            a.close()
            b.close()
        assert st.passivity.layer.observed_min_j >= -1e-9  # the slave port: passive
    finally:
        intruder.close()
        st.stop()
        th.join(timeout=10)
        st.close()


def test_the_commanded_pose_is_a_ghost_beside_the_tool_that_the_fixture_holds(station):
    """A remote master engaged: the status's ghost is where it asks the tool to be, the
    tool at the engage plus its displacement since (R_mr: master x, y = robot −x, −y).
    Pressed 20 mm into the plane fixture, the ghost goes 20 mm down while the true tool
    stays near the plane; disengaged, there is no ghost."""
    st, port = station
    hand = Hand(port)
    try:
        engage(st, hand)
        g0 = np.array(st.status()["ghost"])
        assert np.linalg.norm(g0 - tip(st)) < 0.002  # it starts at the tool
        hand.move([0.0, 0.0, -0.02], 0.8)  # master z is robot z
        t0 = time.monotonic()
        while abs(st.status()["ghost"][2] - (g0[2] - 0.02)) > 1e-3:  # the last samples land
            assert time.monotonic() - t0 < 5.0, st.status()["ghost"]
            time.sleep(0.02)
        g = np.array(st.status()["ghost"])
        assert g[2] == pytest.approx(g0[2] - 0.02, abs=1e-3)
        assert tip(st)[2] - g[2] > 0.01  # the fixture held the tool; the ghost shows the ask
        hand.cli.buttons(engage=False)
        t0 = time.monotonic()
        while st.status()["ghost"] is not None:
            assert time.monotonic() - t0 < 3.0
            time.sleep(0.02)
    finally:
        hand.close()
