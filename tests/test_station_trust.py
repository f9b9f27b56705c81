"""A station a person can trust, over OpenIGTLink: one owner of the master, a fresh engage
after every transition, screening no message can poison, recovery without a restart, and
streams no client can freeze. Every bound is on the simulator's true tool position
(docs/safety.md lists each row with its test)."""

import contextlib
import socket
import struct
import threading
import time

import numpy as np
import pytest

from test_igtl import Hand, reaches, tip, wait_for, wait_status
from vfkit.station.live import LiveStation
from vfkit.teleop import MasterConfig
from vfkit.teleop.igtl import IGTLClient, parse_allow, string_message, transform_message

STILL = 0.0005  # m: the most the tool may move where the owner commanded nothing


@pytest.fixture(scope="module")
def station():
    # a 0.3 s watchdog: the hands stream from threads of the loop's own process (test_igtl)
    st = LiveStation("plane", vf=True, master=MasterConfig(timeout=0.3))
    net = st.serve_igtl(port=0, rate=250.0, max_clients=4, header_timeout=0.5)
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    yield st, net.port
    st.stop()
    th.join(timeout=10)
    st.close()


def fresh_engage(st, hand):
    hand.cli.buttons(engage=False)
    wait_for(lambda: not st.engaged)
    hand.cli.buttons(engage=True)
    wait_for(lambda: st.engaged and st.link.watchdog == "ok")


@contextlib.contextmanager
def engaged_hand(st, port):
    """A hand streaming on its own connection that owns the master after a fresh engage;
    closed afterwards."""
    hand = Hand(port)
    try:
        fresh_engage(st, hand)
        yield hand
    finally:
        hand.close()


def back_to_task_space(st):
    """After an e-stop: acknowledge, motors on (their soft start), task space."""
    m = st.ctrl.modes
    st.request("ack", st.ctrl.acknowledge)
    wait_for(lambda: m.fault is None)
    st.request("motors", st.ctrl.enable_motors)
    wait_for(lambda: m.motors.all() and m.ready.all() and not m.moving)  # the soft start
    st.request("task", st.ctrl.task_mode)
    wait_for(lambda: st.ctrl.modes.mode.value == "task")


def drops(st, reason):
    return st.dropped().get(reason, 0)


def test_a_second_client_neither_moves_the_arm_nor_takes_the_buttons(station):
    st, port = station
    owner, other = Hand(port), Hand(port)
    try:
        other.p = np.array([0.008, 0.0, 0.0])  # 8 mm from the owner's pose
        fresh_engage(st, owner)
        assert st.status()["owner"] == "igtl"
        foreign0 = drops(st, "foreign")
        held = tip(st)
        other.cli.buttons(engage=False)  # any connection's buttons used to disengage
        other.cli.buttons(engage=True)
        other.move([0.01, 0.0, 0.0], 0.5)
        time.sleep(0.2)
        assert np.linalg.norm(tip(st) - held) < STILL
        assert st.engaged  # the owner is still engaged
        assert drops(st, "foreign") > foreign0 + 50  # its poses and buttons, counted
        other.cli.command({"motors": False})  # only the owner may command...
        time.sleep(0.2)
        assert st.ctrl.modes.mode.value == "task"
        owner.move([0.01, 0.0, 0.0], 0.5)  # ...and drive
        reaches(st, held, 0, -0.01)
    finally:
        owner.close()
        other.close()


def test_the_owners_disconnect_trips_and_a_new_owner_needs_its_own_engage(station):
    st, port = station
    first = Hand(port)
    fresh_engage(st, first)
    first.close()  # gone while engaged
    wait_for(lambda: st.link.watchdog == "tripped" and st.status()["owner"] is None)
    second = Hand(port)
    try:
        held = tip(st)
        second.cli.buttons(engage=True)  # its own first engage is a fresh act: it owns
        wait_for(lambda: st.engaged)
        second.move([0.0, 0.01, 0.0], 0.5)
        reaches(st, held, 1, -0.01)
    finally:
        second.close()


def test_an_absurd_timestamp_is_dropped_and_does_not_lock_the_master_out(station):
    st, port = station
    with engaged_hand(st, port) as hand:
        skew0 = drops(st, "timestamp skew")
        hand.cli.pose(np.eye(4), timestamp=float(0xFFFFFFFF))
        wait_for(lambda: drops(st, "timestamp skew") > skew0)
        p0 = tip(st)
        hand.move([0.0, 0.01, 0.0], 0.5)
        reaches(st, p0, 1, -0.01)  # still driving


@pytest.mark.parametrize("kind", ["100 mm", "170 deg"])
def test_an_engaged_jump_trips_instead_of_being_accepted_late(station, kind):
    st, port = station
    with engaged_hand(st, port) as hand:
        time.sleep(0.1)
        held = tip(st)
        hand.on = False  # the streamer pauses; the jumped pose is streamed from here
        T = np.eye(4)
        T[:3, 3] = hand.p
        if kind == "100 mm":
            T[0, 3] += 0.1
        else:
            c, s = np.cos(np.radians(170)), np.sin(np.radians(170))
            T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:  # held at the jump for 0.5 s
            hand.cli.pose(T, timestamp=time.time())
            time.sleep(0.005)
        assert np.linalg.norm(tip(st) - held) < STILL
        s = wait_status(hand.cli, lambda s: s["watchdog"] == "tripped")
        assert not s["engaged"]
        why = "pose jump too fast" if kind == "100 mm" else "rotation jump too fast"
        assert drops(st, why) >= 1


def test_headless_recovery_from_an_estop_and_no_motion_until_a_fresh_engage(station):
    st, port = station
    with engaged_hand(st, port) as hand:
        hand.cli.command({"estop": True})
        s = wait_status(hand.cli, lambda s: s["fault"] is not None)
        assert not s["engaged"] and not st.engaged  # cleared at once
        n0 = st.refused_total
        hand.cli.command({"space": "task"})  # refused while the fault is latched...
        wait_for(lambda: st.refused_total > n0)
        wait_status(hand.cli, lambda s: any("acknowledge" in r[1] for r in s["refused"]))
        for cmd, done in (
            ({"ack": True}, lambda s: s["fault"] is None),
            ({"motors": True}, lambda s: s["mode"] == "joint"),
        ):
            hand.cli.command(cmd)
            wait_status(hand.cli, done)
        time.sleep(0.8)  # the soft start
        hand.cli.command({"space": "task"})
        wait_status(hand.cli, lambda s: s["mode"] == "task")
        hand.cli.command({"fixture": "plane"})
        wait_status(hand.cli, lambda s: s["fixture"] == "plane")
        held = tip(st)
        hand.move([0.015, 0.0, 0.0], 0.5)  # engage still held since before the e-stop
        time.sleep(0.3)
        assert np.linalg.norm(tip(st) - held) < STILL
        assert not st.engaged
        fresh_engage(st, hand)
        p0 = tip(st)
        hand.move([-0.01, 0.0, 0.0], 0.5)
        reaches(st, p0, 0, 0.01)


def test_an_estop_from_any_connection_is_honoured(station):
    st, port = station
    owner = Hand(port)
    bystander = IGTLClient(port=port)
    try:
        fresh_engage(st, owner)
        bystander.command({"estop": True})
        wait_for(lambda: st.ctrl.modes.fault is not None)
        wait_for(lambda: not st.engaged, timeout=0.5)  # in the same tick as the stop
    finally:
        owner.close()
        bystander.close()
    back_to_task_space(st)  # for the tests after this one


def test_an_estop_gets_through_even_when_every_slot_is_held(station):
    """Found by the attack review: clients holding every slot kept an e-stop out; the
    re-check found silent sockets beyond the limit could hold that way shut too."""
    st, port = station
    from vfkit.teleop.igtl import ESTOP_ONLY_MAX

    holders = [IGTLClient(port=port) for _ in range(4)]  # each says Hello: proven, kept
    late, hogs = None, []
    try:
        for h in holders:
            wait_for(lambda h=h: h.status() is not None)
        refused0 = drops(st, "refused: connection limit")
        late = _raw(port)
        late.sendall(string_message("StationCommand", {"motors": False}))  # only a stop
        wait_for(lambda: drops(st, "refused: connection limit") > refused0)
        assert _closed_by_peer(late) and st.ctrl.modes.fault is None
        assert st.ctrl.modes.mode.value == "task"  # the motors stayed on
        late.close()
        hogs = [_raw(port) for _ in range(ESTOP_ONLY_MAX)]  # silent, beyond the limit
        late = _raw(port)  # the newest displaces the oldest silent one
        late.sendall(
            string_message("Hello", {}) + string_message("StationCommand", {"estop": True})
        )
        wait_for(lambda: st.ctrl.modes.fault is not None)
        assert _closed_by_peer(late) and _closed_by_peer(hogs[0])
    finally:
        for h in holders:
            h.close()
        if late is not None:
            late.close()
        for h in hogs:
            h.close()
    back_to_task_space(st)


def test_while_a_page_is_in_charge_openigtlink_can_only_stop(station):
    # a page client controls the station (nobody owns the master): a connection that never
    # engaged cannot switch the fixture off, the motors off, or clear a stop; the e-stop it
    # may still send (test_an_estop_from_any_connection_is_honoured)
    st, port = station
    st.request("fixture", lambda: st.execute({"cmd": "fixture", "name": "plane"}))
    wait_for(lambda: st.ctrl.modes.fixture == "plane")
    fixture, mode = st.ctrl.modes.fixture, st.ctrl.modes.mode.value
    assert mode == "task"
    st.request("controller", lambda: st.execute({"cmd": "controller", "client": 7}))
    wait_for(lambda: st.page_controller == 7)
    stranger = IGTLClient(port=port)
    try:
        foreign0, refused0 = drops(st, "foreign"), st.refused_total
        for payload in ({"fixture": "off"}, {"motors": False}, {"space": "joint"}, {"ack": True}):
            stranger.command(payload)
        wait_for(lambda: st.refused_total >= refused0 + 4)
        assert st.ctrl.modes.fixture == fixture and st.ctrl.modes.mode.value == mode
        assert drops(st, "foreign") >= foreign0 + 4
        assert all("only the e-stop" in why for _, why in list(st.refused)[-4:])
    finally:
        stranger.close()
        st.request("controller", lambda: st.execute({"cmd": "controller", "client": None}))
        wait_for(lambda: st.page_controller is None)


def test_while_a_device_owns_the_master_openigtlink_can_only_stop(station):
    st, port = station
    fixture = st.ctrl.modes.fixture
    st.request("owner", lambda: setattr(st, "_owner", "device"))  # as _admit makes it
    wait_for(lambda: st.status()["owner"] == "device")
    stranger = IGTLClient(port=port)
    try:
        refused0 = st.refused_total
        stranger.command({"fixture": "off"})
        wait_for(lambda: st.refused_total > refused0)
        assert st.ctrl.modes.fixture == fixture
        assert "the device owns the master" in st.refused[-1][1]
    finally:
        stranger.close()
        st.request("owner", lambda: setattr(st, "_owner", None))
        wait_for(lambda: st.status()["owner"] is None)


def _raw(port, rcvbuf=None):
    s = socket.socket()
    if rcvbuf:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.connect(("127.0.0.1", port))
    return s


def _closed_by_peer(s, timeout=5.0):
    s.settimeout(0.2)
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            if s.recv(65536) == b"":
                return True
        except TimeoutError:
            pass
        except OSError:
            return True
    return False


def test_idle_slow_and_flooding_clients_cannot_hold_the_slots(station):
    st, port = station
    good = IGTLClient(port=port)  # says Hello: a valid message, so it keeps its slot
    try:
        wait_for(lambda: good.status() is not None)
        refused0 = drops(st, "refused: connection limit")
        idle = [_raw(port) for _ in range(10)]  # far more than the 4 slots
        loris = _raw(port)
        header = struct.pack(">H12s20sIIQQ", 1, b"STRING", b"MasterPose", 0, 0, 10, 0)
        for b in header[:5]:  # a byte at a time, never a whole message
            try:
                loris.send(bytes([b]))
            except OSError:
                break
            time.sleep(0.1)
        assert all(_closed_by_peer(s) for s in idle)  # displaced, refused or timed out
        assert _closed_by_peer(loris)
        assert drops(st, "closed: header timeout") >= 1
        assert (
            drops(st, "refused: connection limit")
            + drops(st, "closed: displaced (no valid message yet)")
            > refused0
        )
        n0 = good.received
        wait_for(lambda: good.received > n0 + 100)  # the good client was never displaced
        for s in [*idle, loris]:
            s.close()
    finally:
        good.close()


def test_a_client_that_never_reads_is_dropped_and_the_others_keep_their_stream(station):
    st, port = station
    good = IGTLClient(port=port)
    lazy = _raw(port, rcvbuf=4096)
    try:
        lazy.sendall(string_message("Hello", {"I": "never read"}))
        slow0 = drops(st, "closed: slow reader")
        t0 = time.monotonic()
        seen = []
        while drops(st, "closed: slow reader") == slow0:
            assert time.monotonic() - t0 < 15.0, "the non-reading client was never dropped"
            n = good.received
            time.sleep(0.25)
            seen.append(good.received - n)
        assert min(seen) > 0  # the good client's stream never stopped
        s = good.status()
        wait_status(good, lambda x: x["loop"]["ticks"] > s["loop"]["ticks"])  # fresh status
    finally:
        good.close()
        lazy.close()


def test_the_allow_list_refuses_other_addresses_and_names_bad_entries():
    from vfkit.teleop.igtl import IGTLServer

    srv = IGTLServer(lambda *a: None, lambda r: None, port=0, allow=parse_allow(["10.0.0.0/24"]))
    try:
        assert srv._allowed("10.0.0.7") and srv._allowed("127.0.0.1")
        assert not srv._allowed("10.0.1.7") and not srv._allowed("192.168.1.2")
    finally:
        srv.close()
    with pytest.raises(ValueError, match="not an address"):
        parse_allow(["10.0.0.300"])


def test_a_pose_from_a_connection_that_never_engaged_moves_nothing(station):
    st, port = station
    cli = IGTLClient(port=port)
    try:
        wait_for(lambda: cli.status() is not None)
        held = tip(st)
        T = np.eye(4)
        for k in range(100):
            T[0, 3] = 0.0002 * k
            cli.send(transform_message("MasterPose", T, time.time()))
            time.sleep(0.005)
        time.sleep(0.1)
        assert np.linalg.norm(tip(st) - held) < STILL and not st.engaged
    finally:
        cli.close()
