"""Rate-device masters (SpaceMouse, terminal keyboard, gamepad) and the omega.7 bridge: the pure
mappings, the RateMaster integration on a fake clock, the device thread, and the errors when an
optional backend or its device is missing. No hardware needed."""

import io
import math
import os
import sys
import threading
import time
import types
from dataclasses import dataclass, field

import numpy as np
import pytest

from vfkit.teleop import R_OMEGA_TO_ROBOT, MasterConfig, MasterLink
from vfkit.teleop.devices import (
    INPUTS_MISSING,
    KEYMAP,
    SPACEMOUSE_MISSING,
    GamepadMaster,
    KeyboardMaster,
    SpaceMouseMaster,
    shape_axis,
)
from vfkit.teleop.omega import (
    FORCEDIMENSION_MISSING,
    OmegaBridge,
    clamp_force,
    open_omega,
    run_omega_bridge,
)

R = np.array(R_OMEGA_TO_ROBOT)


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


@dataclass
class SMState:
    """pyspacemouse's state: axes in [-1, 1] and buttons."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    buttons: list = field(default_factory=lambda: [0, 0])
    t: float = 0.0


def link_at(clock, **cfg):
    return MasterLink(MasterConfig(**cfg), clock=clock)


# ------------------------------------------------------------------------ pure mappings
def test_shape_axis_removes_the_deadband_rescales_and_clips():
    assert shape_axis(0.04, 0.05) == 0.0
    assert shape_axis(-0.05, 0.05) == 0.0
    assert shape_axis(0.525, 0.05) == pytest.approx(0.5)
    assert shape_axis(-0.525, 0.05) == pytest.approx(-0.5)
    assert shape_axis(1.0, 0.05) == 1.0
    assert shape_axis(3.0, 0.05) == 1.0
    assert shape_axis(-3.0, 0.05) == -1.0
    assert shape_axis(float("nan"), 0.05) == 0.0
    assert shape_axis(float("inf"), 0.05) == 0.0


@pytest.mark.parametrize(
    "raw, index, sign, speed",
    [
        (SMState(y=-1.0), 0, 1.0, 0.05),  # pulled towards you: master +x
        (SMState(y=1.0), 0, -1.0, 0.05),
        (SMState(x=1.0), 1, 1.0, 0.05),  # right: +y
        (SMState(z=1.0), 2, 1.0, 0.05),  # up: +z
        (SMState(pitch=1.0), 3, -1.0, 0.5),  # about the away axis (−x)
        (SMState(roll=1.0), 4, 1.0, 0.5),  # about the right axis (+y)
        (SMState(yaw=1.0), 5, 1.0, 0.5),  # counter-clockwise from above
    ],
)
def test_spacemouse_axes_map_into_the_master_frame_with_their_signs(raw, index, sign, speed):
    sm = SpaceMouseMaster(link_at(Clock()))
    v, _, _ = sm.step(0.0, raw)
    expect = np.zeros(6)
    expect[index] = sign * speed
    assert v == pytest.approx(expect)


def test_spacemouse_legacy_axes_are_converted_to_the_same_rotations():
    sm = SpaceMouseMaster(link_at(Clock()), convention="legacy")
    # legacy (roll, pitch, yaw) = (HID_Z_UP pitch, −HID_Z_UP roll, −HID_Z_UP yaw)
    assert sm.step(0.0, SMState(roll=1.0))[0] == pytest.approx([0, 0, 0, -0.5, 0, 0])
    assert sm.step(0.0, SMState(pitch=1.0))[0] == pytest.approx([0, 0, 0, 0, -0.5, 0])
    assert sm.step(0.0, SMState(yaw=1.0))[0] == pytest.approx([0, 0, 0, 0, 0, -0.5])
    assert sm.step(0.0, SMState(y=-1.0))[0] == pytest.approx([0.05, 0, 0, 0, 0, 0])


def test_spacemouse_deadband_and_saturation():
    sm = SpaceMouseMaster(link_at(Clock()), max_linear=0.1, max_angular=1.0, deadband=0.1)
    still = SMState(x=0.09, y=-0.1, z=0.05, roll=0.08, pitch=-0.02, yaw=0.1)
    assert sm.step(0.0, still)[0] == pytest.approx(np.zeros(6))
    half = sm.step(0.0, SMState(x=0.55))[0]
    assert half[1] == pytest.approx(0.05)  # (0.55 − 0.1) / 0.9 of 0.1 m/s
    full = sm.step(0.0, SMState(1.0, 1.0, 1.0, 1.0, 1.0, 1.0))[0]
    assert np.linalg.norm(full[:3]) == pytest.approx(0.1)  # saturated in norm, not √3 · 0.1
    assert np.linalg.norm(full[3:]) == pytest.approx(1.0)
    over = sm.step(0.0, SMState(x=7.0, z=float("nan")))[0]
    assert over == pytest.approx([0, 0.1, 0, 0, 0, 0])


def test_spacemouse_button_0_toggles_engage_and_button_1_holds_the_clutch():
    sm = SpaceMouseMaster(link_at(Clock()))
    seq = [[0, 0], [1, 0], [1, 0], [0, 0], [0, 1], [1, 1], [0, 0], []]
    got = [sm.step(0.0, SMState(buttons=b))[1:] for b in seq]
    assert got == [
        (False, False),
        (True, False),  # press: on
        (True, False),  # still held: no second toggle
        (True, False),  # released: stays on
        (True, True),  # clutch while held
        (False, True),  # press again: off
        (False, False),
        (False, False),  # a device without buttons
    ]


def test_spacemouse_hold_mode_engages_only_while_button_0_is_held():
    sm = SpaceMouseMaster(link_at(Clock()), engage_mode="hold")
    got = [sm.step(0.0, SMState(buttons=b))[1] for b in ([1, 0], [1, 0], [0, 0], [1, 0])]
    assert got == [True, True, False, True]


def test_keyboard_keys_command_their_axis_and_sign():
    expect = {
        "w": (0, -0.05),  # away from the operator
        "s": (0, 0.05),
        "a": (1, -0.05),  # left
        "d": (1, 0.05),
        "r": (2, 0.05),  # up
        "f": (2, -0.05),
        "q": (5, 0.5),  # yaw left
        "e": (5, -0.5),
    }
    assert set(expect) == set(KEYMAP)
    for key, (index, value) in expect.items():
        for k in (key, key.upper()):
            kb = KeyboardMaster(link_at(Clock()))
            v, engage, clutch = kb.step(0.0, k)
            want = np.zeros(6)
            want[index] = value
            assert v == pytest.approx(want), k
            assert (engage, clutch) == (False, False)


def test_keyboard_press_lasts_the_hold_time_and_a_repeat_extends_it():
    kb = KeyboardMaster(link_at(Clock()), hold=0.15)
    assert kb.step(0.0, "s")[0][0] == pytest.approx(0.05)
    assert kb.step(0.10, "")[0][0] == pytest.approx(0.05)
    assert kb.step(0.149, "")[0][0] == pytest.approx(0.05)
    assert kb.step(0.151, "")[0][0] == 0.0  # expired
    kb.step(0.2, "s")
    kb.step(0.3, "s")  # the terminal's key repeat
    assert kb.step(0.44, "")[0][0] == pytest.approx(0.05)
    assert kb.step(0.46, "")[0] == pytest.approx(np.zeros(6))


def test_keyboard_latest_key_of_an_axis_wins_and_axes_combine_within_the_speed():
    kb = KeyboardMaster(link_at(Clock()))
    assert kb.step(0.0, "ws")[0][0] == pytest.approx(0.05)
    v = kb.step(0.01, "dr")[0]
    assert np.linalg.norm(v[:3]) == pytest.approx(0.05)  # three axes, saturated in norm
    assert v[:3] == pytest.approx(0.05 / math.sqrt(3) * np.array([1, 1, 1]))


def test_keyboard_space_toggles_engage_c_toggles_clutch_escape_sequences_are_ignored():
    kb = KeyboardMaster(link_at(Clock()))
    assert kb.step(0.0, " ")[1:] == (True, False)
    assert kb.step(0.01, "c")[1:] == (True, True)
    assert kb.step(0.02, "C")[1:] == (True, False)
    assert kb.step(0.03, "  ")[1:] == (True, False)  # two toggles
    v, engage, clutch = kb.step(0.04, "\x1b[A\x1b[D\x1bOC\x1b[15~x")  # arrows, F5, unknown
    assert v == pytest.approx(np.zeros(6)) and (engage, clutch) == (True, False)
    assert kb.step(0.05, " ")[1] is False


def test_gamepad_sticks_triggers_and_buttons():
    gp = GamepadMaster(link_at(Clock()))
    assert gp.step(0.0, {})[0] == pytest.approx(np.zeros(6))
    assert gp.step(0.0, {"ABS_Y": 32767})[0][0] == pytest.approx(0.05, rel=1e-3)  # pulled back
    assert gp.step(0.0, {"ABS_X": -32768})[0][1] == pytest.approx(-0.05)  # left
    assert gp.step(0.0, {"ABS_RY": -32768})[0][2] == pytest.approx(0.05)  # right stick up
    assert gp.step(0.0, {"ABS_Z": 255})[0][5] == pytest.approx(0.5)  # left trigger: yaw left
    assert gp.step(0.0, {"ABS_RZ": 255})[0][5] == pytest.approx(-0.5)
    assert gp.step(0.0, {"BTN_TL": 1})[0][5] == pytest.approx(0.5)
    assert gp.step(0.0, {"BTN_TR": 1, "ABS_RZ": 255})[0][5] == pytest.approx(-0.5)  # clipped
    assert gp.step(0.0, {"ABS_X": 1000, "ABS_Z": 10})[0] == pytest.approx(np.zeros(6))  # deadband
    assert gp.step(0.0, {"BTN_SOUTH": 1})[1:] == (True, False)
    assert gp.step(0.0, {"BTN_EAST": 1})[1:] == (False, True)
    inv = GamepadMaster(link_at(Clock()), invert_y=True)
    assert inv.step(0.0, {"ABS_Y": 32767})[0][0] == pytest.approx(-0.05, rel=1e-3)
    assert inv.step(0.0, {"ABS_RY": 32767})[0][2] == pytest.approx(0.05, rel=1e-3)


def test_settings_are_validated():
    link = link_at(Clock())
    with pytest.raises(ValueError):
        SpaceMouseMaster(link, rate=50.0)  # below the watchdog's heartbeat
    with pytest.raises(ValueError):
        SpaceMouseMaster(link, deadband=0.9)
    with pytest.raises(ValueError):
        GamepadMaster(link, max_linear=-1.0)
    with pytest.raises(ValueError):
        SpaceMouseMaster(link, engage_mode="sometimes")
    with pytest.raises(ValueError):
        KeyboardMaster(link, hold=0.0)


# ------------------------------------------------------- through RateMaster, fake clock
def drive(device, clock, raw_at, seconds, device_rate=200.0, start=0):
    """Tick the link at 1 kHz for `seconds` from tick `start`, the device pushing
    raw_at(t, tick) at `device_rate`; returns the integrated commanded twist (6,)."""
    moved = np.zeros(6)
    every = int(round(1000.0 / device_rate))
    for i in range(start, start + int(round(seconds * 1000))):
        clock.t = i / 1000.0
        if i % every == 0:
            device.push_raw(raw_at(clock.t, i))
        moved += device.link.twist() * 1e-3
    return moved


def spacemouse_full_x(t, i, clutch=False):
    return SMState(y=-1.0 if t < 1.0 else 0.0, buttons=[1, int(clutch)])


def keyboard_full_x(t, i):
    # engage at once; 's' every 50 ms up to 0.85 s, expiring at 1.0 s (hold 0.15 s)
    return (" " if i == 0 else "") + ("s" if i % 50 == 0 and i <= 850 else "")


def gamepad_full_x(t, i):
    return {"ABS_Y": 32768.0 if t < 1.0 else 0.0, "BTN_SOUTH": 1}


@pytest.mark.parametrize(
    "make, raw_at",
    [
        (lambda link: SpaceMouseMaster(link, engage_mode="hold"), spacemouse_full_x),
        (KeyboardMaster, keyboard_full_x),
        (GamepadMaster, gamepad_full_x),
    ],
    ids=["spacemouse", "keyboard", "gamepad"],
)
def test_full_x_held_for_one_second_moves_the_slave_by_scale_R_max_speed(make, raw_at):
    clock = Clock()
    link = link_at(clock, scale=0.5)
    dev = make(link)
    moved = drive(dev, clock, raw_at, 1.3)
    expect = 0.5 * R @ np.array([0.05, 0.0, 0.0]) * 1.0  # scale · R · max_linear · x̂ · 1 s
    assert moved[:3] == pytest.approx(expect, abs=0.015 * 0.025)
    assert moved[3:] == pytest.approx(np.zeros(3), abs=1e-9)
    assert link.watchdog == "ok" and not link.dropped


def test_rotation_rate_integrates_to_max_angular_times_the_time():
    clock = Clock()
    link = link_at(clock)
    sm = SpaceMouseMaster(link, engage_mode="hold")
    moved = drive(sm, clock, lambda t, i: SMState(yaw=float(t < 1.0), buttons=[1, 0]), 1.3)
    assert moved[3:] == pytest.approx(R @ [0, 0, 0.5], abs=0.01)


@pytest.mark.parametrize(
    "make, raw_at",
    [
        (
            lambda link: SpaceMouseMaster(link, engage_mode="hold"),
            lambda t, i: spacemouse_full_x(t, i, clutch=True),
        ),
        (KeyboardMaster, lambda t, i: (" c" if i == 0 else "") + ("s" if i % 50 == 0 else "")),
        (GamepadMaster, lambda t, i: {"ABS_Y": 32768.0, "BTN_SOUTH": 1, "BTN_EAST": 1}),
    ],
    ids=["spacemouse", "keyboard", "gamepad"],
)
def test_with_the_clutch_held_the_slave_does_not_move(make, raw_at):
    clock = Clock()
    link = link_at(clock)
    dev = make(link)
    moved = drive(dev, clock, raw_at, 1.0)
    assert moved == pytest.approx(np.zeros(6), abs=1e-12)
    assert link.watchdog == "ok"


def test_not_engaged_the_slave_does_not_move():
    clock = Clock()
    link = link_at(clock)
    moved = drive(GamepadMaster(link), clock, lambda t, i: {"ABS_Y": 32768.0}, 1.0)
    assert moved == pytest.approx(np.zeros(6), abs=1e-12)


def test_a_device_that_stops_pushing_trips_the_watchdog():
    clock = Clock()
    link = link_at(clock, timeout=0.05)
    sm = SpaceMouseMaster(link, engage_mode="hold")
    drive(sm, clock, lambda t, i: SMState(buttons=[1, 0]), 0.3)  # still, but pushing
    assert link.watchdog == "ok" and link.engaged
    for i in range(300, 360):  # the device is silent for 60 ms
        clock.t = i / 1000.0
        cmd = link.twist()
    assert link.watchdog == "tripped"
    assert cmd == pytest.approx(np.zeros(6))
    assert link.force(np.array([1.0, 0.0, 0.0])) == pytest.approx(np.zeros(3))
    # pushing again is not enough: engage must go false → true
    for i in range(360, 420):
        clock.t = i / 1000.0
        if i % 5 == 0:
            sm.push_raw(SMState(y=-1.0, buttons=[1, 0]))
        link.twist()
    assert link.watchdog == "tripped"
    release_then_press = lambda t, i: SMState(buttons=[int(i >= 430), 0])  # noqa: E731
    drive(sm, clock, release_then_press, 0.1, start=420)
    assert link.watchdog == "ok" and link.engaged
    moved = drive(sm, clock, lambda t, i: SMState(y=-1.0, buttons=[1, 0]), 0.2, start=520)
    assert moved[0] < -0.005  # moving again (towards robot −x)


# ---------------------------------------------------------- the device thread, real time
class FakeSpaceMouse:
    def __init__(self, state):
        self.state = state
        self.closed = False
        self.fail = None

    def read(self):
        if self.fail is not None:
            raise self.fail
        return self.state

    def close(self):
        self.closed = True


def fake_pyspacemouse(monkeypatch, opener):
    mod = types.ModuleType("pyspacemouse")
    mod.open = opener
    monkeypatch.setitem(sys.modules, "pyspacemouse", mod)
    return mod


def wait_for(cond, timeout=2.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def test_device_thread_keeps_the_heartbeat_while_still_and_a_failure_trips_the_watchdog(
    monkeypatch,
):
    dev = FakeSpaceMouse(SMState(buttons=[1, 0]))
    fake_pyspacemouse(monkeypatch, lambda: dev)  # pyspacemouse 1: open() → device
    link = MasterLink(MasterConfig(timeout=0.25))  # real clock; generous for a loaded machine
    sm = SpaceMouseMaster(link, rate=200.0)
    sm.start()
    try:
        assert sm.convention == "legacy"
        assert wait_for(lambda: sm.ticks >= 20)
        link.twist()
        assert link.watchdog == "ok" and link.accepted >= 20
        dev.fail = OSError("unplugged")
        assert wait_for(lambda: not sm.running)
        assert isinstance(sm.error, OSError)
        time.sleep(0.35)
        assert link.twist() == pytest.approx(np.zeros(6))
        assert link.watchdog == "tripped"
    finally:
        sm.stop()
    assert dev.closed


def test_spacemouse_opens_pyspacemouse_2_with_the_z_up_convention(monkeypatch):
    calls = []
    dev = FakeSpaceMouse(SMState())

    def opener(**kw):
        calls.append(kw)
        return dev

    mod = fake_pyspacemouse(monkeypatch, opener)
    mod.AxisConvention = types.SimpleNamespace(HID_Z_UP="hid_z_up")
    with SpaceMouseMaster(link_at(Clock()), convention="legacy") as sm:
        assert sm.convention == "z_up"
    assert calls == [{"nonblocking": True, "axis_convention": "hid_z_up"}]
    assert dev.closed and not sm.running


def test_spacemouse_read_drains_pending_reports_and_keeps_the_newest():
    sm = SpaceMouseMaster(link_at(Clock()), reads_per_tick=8)
    reports = iter([SMState(x=0.1, t=1.0), SMState(x=0.2, t=2.0), SMState(x=0.3, t=3.0)])

    class Dev:
        last = SMState(x=0.3, t=3.0)

        def read(self):
            self.last = next(reports, self.last)
            return self.last

    sm._device = Dev()
    assert sm._read().x == 0.3


def test_keyboard_reads_a_terminal_in_cbreak_mode_and_restores_it():
    termios = pytest.importorskip("termios")
    master, slave = os.openpty()
    term = os.fdopen(slave, "r")
    try:
        before = termios.tcgetattr(slave)
        link = MasterLink(MasterConfig(timeout=0.25))
        kb = KeyboardMaster(link, stdin=term)
        kb.start()
        try:
            during = termios.tcgetattr(slave)
            assert not during[3] & termios.ICANON and not during[3] & termios.ECHO
            os.write(master, b" ")
            assert wait_for(lambda: kb.engaged)
            os.write(master, b"s")
            assert wait_for(lambda: kb.rate_master.pose[0, 3] > 0.0)
        finally:
            kb.stop()
        assert termios.tcgetattr(slave) == before
    finally:
        term.close()
        os.close(master)


class FakePad:
    def __init__(self, events):
        self.events = list(events)
        self.gone = threading.Event()

    def read(self):
        if self.events:
            return [self.events.pop(0)]
        if self.gone.wait(0.01):
            raise OSError("unplugged")
        return []


def test_gamepad_reader_thread_feeds_the_mapping(monkeypatch):
    ev = lambda code, state, kind="Absolute": types.SimpleNamespace(  # noqa: E731
        ev_type=kind, code=code, state=state
    )
    pad = FakePad([ev("ABS_Y", 32767), ev("BTN_SOUTH", 1, "Key"), ev("SYN_REPORT", 0, "Sync")])
    mod = types.ModuleType("inputs")
    mod.devices = types.SimpleNamespace(gamepads=[pad])
    monkeypatch.setitem(sys.modules, "inputs", mod)
    link = MasterLink(MasterConfig(timeout=0.25))
    gp = GamepadMaster(link)
    gp.start()
    try:
        assert wait_for(lambda: gp.rate_master.pose[0, 3] > 1e-3)
        assert "SYN_REPORT" not in gp._state
        pad.gone.set()
        assert wait_for(lambda: not gp.running)
        assert "gamepad was lost" in str(gp.error)
    finally:
        gp.stop()


# ------------------------------------------------------------- missing backends, no device
def test_spacemouse_without_pyspacemouse_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyspacemouse", None)
    sm = SpaceMouseMaster(link_at(Clock()))
    with pytest.raises(RuntimeError) as e:
        sm.start()
    assert str(e.value) == SPACEMOUSE_MISSING
    assert "pip install pyspacemouse" in str(e.value) and "HID permissions" in str(e.value)
    assert not sm.running


def test_spacemouse_without_a_device_says_so(monkeypatch):
    def none_found(**kw):
        raise RuntimeError("No connected or supported devices found.")

    mod = fake_pyspacemouse(monkeypatch, none_found)
    mod.AxisConvention = types.SimpleNamespace(HID_Z_UP="hid_z_up")
    with pytest.raises(RuntimeError, match="no SpaceMouse could be opened"):
        SpaceMouseMaster(link_at(Clock())).start()
    fake_pyspacemouse(monkeypatch, lambda: None)  # pyspacemouse 1 returns None
    with pytest.raises(RuntimeError, match="no SpaceMouse could be opened"):
        SpaceMouseMaster(link_at(Clock())).start()


def test_gamepad_without_inputs_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "inputs", None)
    with pytest.raises(RuntimeError) as e:
        GamepadMaster(link_at(Clock())).start()
    assert str(e.value) == INPUTS_MISSING and "pip install inputs" in str(e.value)


def test_gamepad_without_a_gamepad_says_so(monkeypatch):
    mod = types.ModuleType("inputs")
    mod.devices = types.SimpleNamespace(gamepads=[])
    monkeypatch.setitem(sys.modules, "inputs", mod)
    with pytest.raises(RuntimeError, match="no gamepad"):
        GamepadMaster(link_at(Clock())).start()


def test_keyboard_without_a_terminal_says_so(monkeypatch):
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    kb = KeyboardMaster(link_at(Clock()))
    with pytest.raises(RuntimeError, match="stdin is not a TTY"):
        kb.start()
    assert not kb.running


def test_the_emergency_stop_key_in_the_keyboard_master_and_the_terminal():
    import os
    import threading

    from vfkit.teleop.devices import TerminalKeys

    pressed = []
    kb = KeyboardMaster(link_at(Clock()), keys={"x": lambda: pressed.append("kb")})
    kb.step(0.0, "X")  # upper case too
    assert pressed == ["kb"] and not kb.engaged  # no other effect
    # the terminal keys, on a real pseudo-terminal (cbreak: no Enter needed)
    master, slave = os.openpty()
    tty_in = os.fdopen(slave, "r")
    hit = threading.Event()
    keys = TerminalKeys({"x": hit.set}, stdin=tty_in)
    try:
        keys.start()
        os.write(master, b"ab")
        assert not hit.wait(0.2)  # other keys do nothing
        os.write(master, b"x")
        assert hit.wait(2.0)
    finally:
        keys.stop()
        tty_in.close()
        os.close(master)
    with pytest.raises(RuntimeError, match="stdin is not a TTY"):
        TerminalKeys({}, stdin=io.StringIO("")).start()


# --------------------------------------------------------------------------- omega.7 bridge
def test_omega_bridge_without_forcedimension_core_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "forcedimension_core", None)
    with pytest.raises(RuntimeError) as e:
        open_omega()
    assert str(e.value) == FORCEDIMENSION_MISSING
    assert "pip install forcedimension-core" in str(e.value)
    with pytest.raises(RuntimeError, match="forcedimension-core"):
        run_omega_bridge("127.0.0.1", 1, client=lambda h, p: pytest.fail("connected"))


class FakeOmega:
    def __init__(self, pos=(0.01, -0.02, 0.03), button=True, grip=0.4):
        c, s = math.cos(0.3), math.sin(0.3)
        self.rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        self.pos, self.button, self.grip = np.array(pos), button, grip
        self.forces = []
        self.closed = False
        self.interrupt_after = None

    def read(self):
        if self.interrupt_after is not None and len(self.forces) >= self.interrupt_after:
            raise KeyboardInterrupt
        return self.pos.copy(), self.rot.copy(), self.button, self.grip

    def set_force(self, f):
        self.forces.append(np.array(f, dtype=float))

    def close(self):
        self.closed = True


class FakeClient:
    def __init__(self, force=(3.0, 4.0, 12.0)):
        self.sent = []
        self.f = None if force is None else np.array(force)
        self.received = 0
        self.closed = False

    def buttons(self, engage, clutch=False):
        self.sent.append(("buttons", engage, clutch))

    def pose(self, T, timestamp=None):
        self.sent.append(("pose", np.array(T), timestamp))

    def force(self):
        self.received += 1  # the station keeps streaming
        return self.f

    def close(self):
        self.closed = True


def test_omega_bridge_iteration_sends_buttons_and_pose_and_applies_the_clamped_force():
    dev, cli = FakeOmega(), FakeClient(force=(3.0, 4.0, 12.0))  # |F| = 13 N
    bridge = OmegaBridge(dev, cli, force_max=8.0)
    f = bridge.step(now=10.0, timestamp=123.5)
    assert cli.sent[0] == ("buttons", True, False)  # button held, gripper open
    kind, T, stamp = cli.sent[1]
    assert kind == "pose" and stamp == 123.5
    assert T[:3, 3] == pytest.approx(dev.pos) and T[:3, :3] == pytest.approx(dev.rot)
    assert T[3] == pytest.approx([0, 0, 0, 1])
    assert f == pytest.approx(np.array([3.0, 4.0, 12.0]) * 8.0 / 13.0)
    assert dev.forces[-1] == pytest.approx(f)
    # unchanged buttons are not resent; a squeezed gripper clutches
    bridge.step(now=10.001, timestamp=123.501)
    assert [s[0] for s in cli.sent] == ["buttons", "pose", "pose"]
    dev.grip = 0.05
    bridge.step(now=10.002, timestamp=123.502)
    assert cli.sent[3] == ("buttons", True, True)


def test_omega_bridge_zeroes_bad_and_stale_forces():
    assert clamp_force([1.0, float("nan"), 0.0], 8.0) == pytest.approx(np.zeros(3))
    assert clamp_force([1.0, 2.0], 8.0) == pytest.approx(np.zeros(3))
    assert clamp_force([1.0, 2.0, 2.0], 8.0) == pytest.approx([1.0, 2.0, 2.0])
    dev = FakeOmega()
    assert OmegaBridge(dev, FakeClient(force=None)).step(0.0) == pytest.approx(np.zeros(3))

    class SilentClient(FakeClient):
        def force(self):
            return self.f  # nothing new arrives

    cli = SilentClient(force=(1.0, 0.0, 0.0))
    bridge = OmegaBridge(dev, cli, force_timeout=0.1)
    assert bridge.step(0.0) == pytest.approx([1.0, 0.0, 0.0])
    assert bridge.step(0.05) == pytest.approx([1.0, 0.0, 0.0])
    assert bridge.step(0.2) == pytest.approx(np.zeros(3))  # the station went silent


def test_run_omega_bridge_one_iteration_then_closes_everything():
    dev, cli = FakeOmega(), FakeClient(force=(0.0, 0.0, 2.0))
    connected = []

    def connect(host, port):
        connected.append((host, port))
        return cli

    out = run_omega_bridge("10.0.0.2", 18999, device=lambda: dev, client=connect, iterations=1)
    assert connected == [("10.0.0.2", 18999)]
    assert out["poses_sent"] == 1 and out["force_max_n"] == pytest.approx(2.0)
    assert not out["interrupted"]
    assert dev.forces[0] == pytest.approx([0.0, 0.0, 2.0])
    assert dev.forces[-1] == pytest.approx(np.zeros(3)) and dev.closed
    assert cli.sent[-1] == ("buttons", False, False) and cli.closed


def test_run_omega_bridge_stops_cleanly_on_ctrl_c():
    dev, cli = FakeOmega(), FakeClient()
    dev.interrupt_after = 3
    out = run_omega_bridge(device=lambda: dev, client=lambda h, p: cli, rate=1000.0)
    assert out["interrupted"] and out["poses_sent"] == 3
    assert dev.closed and cli.closed and dev.forces[-1] == pytest.approx(np.zeros(3))


def test_run_omega_bridge_validates_its_settings():
    with pytest.raises(ValueError):
        run_omega_bridge(force_max=20.0, device=lambda: pytest.fail("opened"))
    with pytest.raises(ValueError):
        run_omega_bridge(rate=50.0, device=lambda: pytest.fail("opened"))
