"""Rate-device masters: a 3Dconnexion SpaceMouse, the station's terminal keyboard, a gamepad.

A rate device commands a *velocity*, not a pose. Each master here reads its device in its own
thread at ``rate`` Hz (default 200, at least 100), maps every reading through its pure
:meth:`RateDevice.step` to (velocity (6,) [vx, vy, vz, wx, wy, wz] in m/s and rad/s, engage,
clutch), and feeds that to a :class:`~vfkit.teleop.master.RateMaster`, which integrates it into
a virtual handle pose for a :class:`~vfkit.teleop.master.MasterLink`. Clutch, watchdog,
scaling, the master-to-robot rotation and the screening therefore apply unchanged.

**Heartbeat.** The thread pushes a sample every tick, also while the device is still (zero
velocity): the link's watchdog (``MasterConfig.timeout``, default 50 ms) trips when it stops.
A device that fails (unplugged, a read error) ends the thread; :attr:`RateDevice.error` keeps
the exception, the samples stop, and the watchdog trips: the slave holds.

**Master frame.** Every rate device commands its velocity in the frame of the omega.7's base,
the frame the link's default ``R_master_to_robot`` is written for: x towards the operator,
y to the operator's right, z up. Pushing a SpaceMouse cap or a stick away from you therefore
moves the tool as moving the omega.7's handle away from you would.

**Speeds.** Each axis is normalised to [-1, 1], a deadband is removed and the rest rescaled
(so full deflection still gives full speed and the response starts at zero), then scaled by
``max_linear`` (m/s) or ``max_angular`` (rad/s); the linear and the angular parts are each
saturated in norm, so no combination of axes exceeds those speeds.

The browser station's page-based keyboard will come with the browser station;
:class:`KeyboardMaster` reads the terminal the station runs in.
"""

from __future__ import annotations

import math
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, Literal, TextIO

import numpy as np
from pydantic import Field

from vfkit._config import ConfigModel
from vfkit.teleop.master import MasterLink, RateMaster

StepResult = tuple[np.ndarray, bool, bool]  # (velocity (6,), engage, clutch)


class RateDeviceConfig(ConfigModel):
    """Settings shared by the rate devices (SI units)."""

    rate: float = Field(200.0, ge=100.0, le=2000.0)  # Hz, device thread (the heartbeat)
    max_linear: float = Field(0.05, gt=0.0, le=0.5)  # m/s at full deflection
    max_angular: float = Field(0.5, gt=0.0, le=math.pi)  # rad/s at full deflection
    deadband: float = Field(0.05, ge=0.0, le=0.5)  # fraction of full deflection ignored


def shape_axis(u: float, deadband: float) -> float:
    """One axis reading in [-1, 1] → command in [-1, 1]: clipped, ``deadband`` removed and the
    rest rescaled to the full range; a non-finite reading gives 0."""
    u = float(u)
    if not math.isfinite(u):
        return 0.0
    a = min(abs(u), 1.0)
    if a <= deadband:
        return 0.0
    return math.copysign((a - deadband) / (1.0 - deadband), u)


def saturate(v: np.ndarray, limit: float) -> np.ndarray:
    """``v`` scaled down so that its norm is at most ``limit``."""
    n = float(np.linalg.norm(v))
    return v if n <= limit else v * (limit / n)


class RateDevice:
    """Base of the rate-device masters: the device thread and the push into the link.

    Subclasses provide :meth:`step` (pure: one raw reading → velocity, engage, clutch) and the
    device I/O (:meth:`_open`, :meth:`_read`, :meth:`_close`). ``clock`` (s) stamps samples;
    it defaults to the link's clock.
    """

    name = "rate device"

    def __init__(
        self,
        link: MasterLink,
        *,
        rate: float = 200.0,
        max_linear: float = 0.05,
        max_angular: float = 0.5,
        deadband: float = 0.05,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self.cfg = RateDeviceConfig(
            rate=rate, max_linear=max_linear, max_angular=max_angular, deadband=deadband
        )
        self.link = link
        self.rate_master = RateMaster(link)
        self.clock = clock or link.clock
        self.error: BaseException | None = None  # why the device thread ended, if it failed
        self.ticks = 0  # samples pushed
        self._thread: threading.Thread | None = None
        self._halt = threading.Event()
        self._opened = False

    # ------------------------------------------------------------- the pure mapping
    def step(self, t: float, raw: Any) -> StepResult:
        """One raw device reading at time ``t`` (s) → (velocity (6,) m/s, rad/s in the master
        frame, engage, clutch). No I/O."""
        raise NotImplementedError

    def _scale(self, lin: np.ndarray, ang: np.ndarray) -> np.ndarray:
        """Normalised commands (3,), (3,) → velocity (6,), each part saturated in norm."""
        c = self.cfg
        v = np.empty(6)
        v[:3] = saturate(np.asarray(lin, dtype=float) * c.max_linear, c.max_linear)
        v[3:] = saturate(np.asarray(ang, dtype=float) * c.max_angular, c.max_angular)
        return v

    # ------------------------------------------------------------- into the link
    def push_raw(self, raw: Any, t: float | None = None) -> StepResult:
        """Map one raw reading (at ``t``, default now) and push it to the link."""
        t = self.clock() if t is None else t
        v, engage, clutch = self.step(t, raw)
        self.rate_master.update(t, v, engage, clutch)
        self.ticks += 1
        return v, engage, clutch

    def poll(self) -> StepResult:
        """Read the device once and push the sample (one tick of the device thread)."""
        return self.push_raw(self._read())

    # ------------------------------------------------------------- device I/O
    def _open(self) -> None:
        """Open the device (raises RuntimeError with the reason when it cannot)."""

    def _read(self) -> Any:
        """The device's current raw reading (must not block for long)."""
        raise NotImplementedError

    def _close(self) -> None:
        """Release the device."""

    # ------------------------------------------------------------- the thread
    @property
    def running(self) -> bool:
        """True while the device thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """Open the device and start its thread (pushing at ``rate`` Hz)."""
        if self.running:
            return
        self._halt.clear()
        self._open()
        self._opened = True
        self.error = None
        self._thread = threading.Thread(target=self._run, name=f"vfkit-{self.name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        period = 1.0 / self.cfg.rate
        nxt = time.perf_counter()
        while not self._halt.is_set():
            try:
                self.poll()
            except Exception as e:  # the device failed: stop pushing, the watchdog trips
                self.error = e
                return
            nxt += period
            now = time.perf_counter()
            if nxt < now - period:  # fell behind (a stall): resynchronise, no burst
                nxt = now
            self._halt.wait(max(0.0, nxt - now))

    def stop(self) -> None:
        """Stop the thread and release the device (idempotent)."""
        self._halt.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._opened:
            self._opened = False
            self._close()

    def __enter__(self) -> RateDevice:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


# =============================================================================== SpaceMouse

SPACEMOUSE_MISSING = (
    "the SpaceMouse master needs pyspacemouse: pip install pyspacemouse "
    "(and the device's HID permissions, see its docs)"
)


class SpaceMouseMaster(RateDevice):
    """A 3Dconnexion SpaceMouse through the optional ``pyspacemouse`` library.

    The raw reading is pyspacemouse's state object, read by attribute: ``x, y, z`` and
    ``roll, pitch, yaw`` in [-1, 1] and ``buttons`` (a list of 0/1), the fields of the state
    it returns from ``device.read()`` (``SpaceMouseState`` in pyspacemouse 2, the
    ``SpaceNavigator`` namedtuple before). pyspacemouse ≥ 2 is opened with
    ``AxisConvention.HID_Z_UP`` (x right, y away from the user, z up; roll, pitch, yaw about
    x, y, z, right-handed): ``convention="z_up"``. An older one, without axis conventions,
    reports its legacy axes (translations as HID_Z_UP; roll and pitch swapped, yaw flipped):
    ``convention="legacy"``, converted here. Either way, in the master frame (x towards the
    operator, y right, z up)::

        v = max_linear · (−y, x, z),    ω = max_angular · (−pitch, roll, yaw)

    after the deadband, each part saturated in norm. Buttons: with ``engage_mode="toggle"``
    (the default) a press of button 0 toggles engage, so the cap can be released without
    holding a button; with ``"hold"`` engage is button 0 held. Clutch is button 1 held. After
    a watchdog trip the link waits for engage false → true: press button 0 twice (toggle), or
    release and press it (hold).
    """

    name = "spacemouse"

    def __init__(
        self,
        link: MasterLink,
        *,
        engage_mode: Literal["toggle", "hold"] = "toggle",
        convention: Literal["z_up", "legacy"] = "z_up",
        reads_per_tick: int = 16,
        **kwargs: Any,
    ) -> None:
        super().__init__(link, **kwargs)
        if engage_mode not in ("toggle", "hold"):
            raise ValueError(f"engage_mode must be 'toggle' or 'hold', got {engage_mode!r}")
        if convention not in ("z_up", "legacy"):
            raise ValueError(f"convention must be 'z_up' or 'legacy', got {convention!r}")
        if not 1 <= int(reads_per_tick) <= 256:
            raise ValueError(f"reads_per_tick must be in [1, 256], got {reads_per_tick!r}")
        self.engage_mode = engage_mode
        self.convention = convention
        self.reads_per_tick = int(reads_per_tick)
        self.engaged = False  # the toggled engage state
        self._b0 = False
        self._device: Any = None

    def step(self, t: float, raw: Any) -> StepResult:
        db = self.cfg.deadband
        x, y, z = (shape_axis(getattr(raw, k), db) for k in ("x", "y", "z"))
        roll, pitch, yaw = (shape_axis(getattr(raw, k), db) for k in ("roll", "pitch", "yaw"))
        if self.convention == "legacy":  # legacy labels → HID_Z_UP's roll, pitch, yaw
            roll, pitch, yaw = -pitch, roll, -yaw
        buttons = list(getattr(raw, "buttons", None) or [])
        b0 = bool(buttons[0]) if len(buttons) > 0 else False
        b1 = bool(buttons[1]) if len(buttons) > 1 else False
        if self.engage_mode == "hold":
            self.engaged = b0
        elif b0 and not self._b0:
            self.engaged = not self.engaged
        self._b0 = b0
        v = self._scale(np.array([-y, x, z]), np.array([-pitch, roll, yaw]))
        return v, self.engaged, b1

    def _open(self) -> None:
        try:
            import pyspacemouse
        except ImportError:
            raise RuntimeError(SPACEMOUSE_MISSING) from None
        conv = getattr(getattr(pyspacemouse, "AxisConvention", None), "HID_Z_UP", None)
        try:
            if conv is not None:
                dev = pyspacemouse.open(nonblocking=True, axis_convention=conv)
                self.convention = "z_up"
            else:
                dev = pyspacemouse.open()
                self.convention = "legacy"
        except Exception as e:  # pyspacemouse 2 raises when no device is found
            raise RuntimeError(f"no SpaceMouse could be opened: {e}") from e
        if not dev or not hasattr(dev, "read"):  # pyspacemouse 1 returns None
            raise RuntimeError(
                "no SpaceMouse could be opened: none found (is it plugged in, and readable "
                "by this user? see pyspacemouse's docs on HID permissions)"
            )
        self._device = dev
        self.engaged = False
        self._b0 = False

    def _read(self) -> Any:
        # each read() takes at most one pending HID report: drain them, keep the newest
        state = self._device.read()
        last = getattr(state, "t", None)
        for _ in range(self.reads_per_tick - 1):
            state = self._device.read()
            t = getattr(state, "t", None)
            if t == last:
                break
            last = t
        return state

    def _close(self) -> None:
        dev, self._device = self._device, None
        if dev is not None and hasattr(dev, "close"):
            try:
                dev.close()
            except Exception:
                pass


# ================================================================================= keyboard

#: Key → (velocity index, sign) in the master frame (x towards the operator, y right, z up):
#: w / s away from / towards you, a / d left / right, r / f up / down, q / e yaw left / right.
KEYMAP: dict[str, tuple[int, float]] = {
    "w": (0, -1.0),
    "s": (0, 1.0),
    "a": (1, -1.0),
    "d": (1, 1.0),
    "r": (2, 1.0),
    "f": (2, -1.0),
    "q": (5, 1.0),
    "e": (5, -1.0),
}
KEYBOARD_HELP = (
    "keyboard master: w/s away/towards, a/d left/right, r/f up/down, q/e yaw left/right; "
    "space engage on/off, c clutch on/off; x emergency stop; Ctrl-C stops"
)
# terminal escape sequences (arrow and function keys): never read as letters
_ESCAPE = re.compile(r"\x1b(\[[0-?]*[ -/]*[@-~]|O.|.)?", re.DOTALL)


class KeyboardMaster(RateDevice):
    """The station's terminal as a rate device: stdin in cbreak mode (termios / tty), the
    terminal's settings restored by :meth:`stop`. Ctrl-C still interrupts (cbreak keeps
    signals).

    Keys (:data:`KEYMAP`, upper case too): w / s move away from / towards the operator
    (∓x of the master frame), a / d left / right (∓y), r / f up / down (±z), q / e yaw left /
    right (±wz). A key press commands its axis at ``max_linear`` (m/s) or ``max_angular``
    (rad/s) for ``hold`` s (default 0.15); the terminal's key repeat keeps it alive while the
    key is held (its first repeat comes after the repeat delay, typically 0.25-0.6 s, so a held
    key moves, pauses briefly, then moves steadily; a tap moves max_linear · hold). The latest
    key of an axis wins. Space toggles engage, c toggles clutch; the keyboard has no deadband.
    After a watchdog trip, press space twice (off, on) to resume. ``keys`` maps further
    characters to callables (the station maps x to its emergency stop).

    The terminal, not the page, is where the keyboard is read: the page's toolkit (viser)
    delivers no key events.
    """

    name = "keyboard"
    HELP = KEYBOARD_HELP

    def __init__(
        self,
        link: MasterLink,
        *,
        hold: float = 0.15,
        stdin: TextIO | None = None,
        keys: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(link, **kwargs)
        if not (math.isfinite(hold) and 0.0 < hold <= 2.0):
            raise ValueError(f"hold must be in (0, 2] s, got {hold!r}")
        self.hold = float(hold)
        self.keys = dict(keys or {})
        self.engaged = False
        self.clutched = False
        self._until: dict[int, tuple[float, float]] = {}  # axis → (sign, expiry time s)
        self._term = _Terminal(stdin)

    def step(self, t: float, raw: str) -> StepResult:
        """``raw``: the characters typed since the previous tick (may be empty)."""
        for ch in _ESCAPE.sub("", raw or ""):
            k = ch.lower()
            if k in KEYMAP:
                axis, sign = KEYMAP[k]
                self._until[axis] = (sign, t + self.hold)
            elif ch == " ":
                self.engaged = not self.engaged
            elif k == "c":
                self.clutched = not self.clutched
            elif k in self.keys:
                self.keys[k]()
        cmd = np.zeros(6)
        for axis, (sign, until) in list(self._until.items()):
            if t < until:
                cmd[axis] = sign
            else:
                del self._until[axis]
        return self._scale(cmd[:3], cmd[3:]), self.engaged, self.clutched

    def _open(self) -> None:
        self._term.open("the keyboard master")
        self.engaged = self.clutched = False
        self._until.clear()

    def _read(self) -> str:
        return self._term.read()

    def _close(self) -> None:
        self._term.close()


class _Terminal:
    """The station's terminal in cbreak mode (termios / tty); settings restored on close."""

    def __init__(self, stdin: TextIO | None = None) -> None:
        self._stdin = stdin
        self._fd: int | None = None
        self._saved: Any = None

    def open(self, who: str) -> None:
        stream = self._stdin if self._stdin is not None else sys.stdin
        try:
            tty_ok = stream is not None and stream.isatty()
        except (AttributeError, ValueError):
            tty_ok = False
        if not tty_ok:
            raise RuntimeError(
                f"{who} reads the station's terminal, but stdin is not a TTY "
                "(run the station in a terminal, not with its input redirected)"
            )
        import termios
        import tty

        try:
            fd = stream.fileno()
            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd)
        except (termios.error, OSError, ValueError) as e:
            raise RuntimeError(f"{who} cannot set up the terminal: {e}") from e
        self._fd = fd

    def read(self) -> str:
        """The characters typed since the last call ("" if none); RuntimeError once the
        terminal has closed."""
        import select

        fd = self._fd
        if fd is None:
            return ""
        ready, _, _ = select.select([fd], [], [], 0.0)
        if not ready:
            return ""
        data = os.read(fd, 1024)
        if not data:  # end of input: the terminal went away
            raise RuntimeError("the station's terminal closed")
        return data.decode("utf-8", errors="ignore")

    def close(self) -> None:
        fd, saved = self._fd, self._saved
        self._fd = self._saved = None
        if fd is not None and saved is not None:
            import termios

            try:
                termios.tcsetattr(fd, termios.TCSADRAIN, saved)
            except (termios.error, OSError):
                pass


class TerminalKeys:
    """Keys of the station's terminal mapped to actions, read by a thread at 50 Hz while
    another master drives the station (the station maps x to its emergency stop)."""

    def __init__(self, keys: dict[str, Any], stdin: TextIO | None = None) -> None:
        self.keys = dict(keys)
        self._term = _Terminal(stdin)
        self._halt = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Take the terminal (RuntimeError when stdin is not a TTY) and start reading."""
        self._term.open("the terminal keys")
        self._thread = threading.Thread(target=self._run, name="terminal-keys", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self._halt.wait(0.02):
                for ch in _ESCAPE.sub("", self._term.read()):
                    fn = self.keys.get(ch.lower())
                    if fn is not None:
                        fn()
        except RuntimeError:  # the terminal went away: nothing more to read
            pass

    def stop(self) -> None:
        self._halt.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self._term.close()


# ================================================================================== gamepad

INPUTS_MISSING = (
    "the gamepad master needs inputs: pip install inputs (and read access to the gamepad's "
    "input device, e.g. membership of the 'input' group on Linux)"
)


class GamepadMaster(RateDevice):
    """A gamepad through the optional ``inputs`` library.

    A reader thread takes the pad's events (``inputs.devices.gamepads[0].read()``, which
    blocks) and keeps the newest state of every code; the device thread maps that state at
    ``rate`` Hz. Codes and ranges are those of Linux evdev (an Xbox-style pad): sticks
    ``ABS_X, ABS_Y, ABS_RX, ABS_RY`` in ±``stick_range`` with y positive when pulled
    towards you, triggers ``ABS_Z, ABS_RZ`` in [0, ``trigger_range``], buttons ``BTN_SOUTH``
    (A), ``BTN_EAST`` (B), ``BTN_TL`` / ``BTN_TR`` (bumpers). ``invert_y=True`` flips both
    sticks' y for pads that report up as positive. Mapping, in the master frame (x towards the
    operator, y right, z up), after the deadband::

        vx = max_linear · left y (pull towards you: +x),   vy = max_linear · left x
        vz = max_linear · right stick pushed up
        wz = max_angular · (left trigger − right trigger + left bumper − right bumper)

    (yaw left with the left hand), the linear part saturated in norm. Engage: A held. Clutch:
    B held. :meth:`stop` cannot interrupt a blocked read; the reader ends at the pad's next
    event (it is a daemon thread).
    """

    name = "gamepad"

    def __init__(
        self,
        link: MasterLink,
        *,
        stick_range: float = 32768.0,
        trigger_range: float = 255.0,
        invert_y: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(link, **kwargs)
        for nm, val in (("stick_range", stick_range), ("trigger_range", trigger_range)):
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f"{nm} must be > 0, got {val!r}")
        self.stick_range = float(stick_range)
        self.trigger_range = float(trigger_range)
        self.invert_y = bool(invert_y)
        self._state: dict[str, float] = {}
        self._pad: Any = None
        self._reader_error: BaseException | None = None
        self._generation = 0  # a reader thread runs while its generation is current

    def step(self, t: float, raw: Mapping[str, float]) -> StepResult:
        """``raw``: the newest state of each event code (code → value in device units)."""
        db = self.cfg.deadband

        def stick(code: str) -> float:
            return shape_axis(float(raw.get(code, 0.0)) / self.stick_range, db)

        def trigger(code: str) -> float:
            return max(0.0, shape_axis(float(raw.get(code, 0.0)) / self.trigger_range, db))

        def button(code: str) -> bool:
            v = raw.get(code, 0)
            return bool(v) and math.isfinite(float(v))

        flip = -1.0 if self.invert_y else 1.0
        lin = np.array([flip * stick("ABS_Y"), stick("ABS_X"), -flip * stick("ABS_RY")])
        yaw = trigger("ABS_Z") - trigger("ABS_RZ")
        yaw += float(button("BTN_TL")) - float(button("BTN_TR"))
        ang = np.array([0.0, 0.0, max(-1.0, min(1.0, yaw))])
        return self._scale(lin, ang), button("BTN_SOUTH"), button("BTN_EAST")

    def _open(self) -> None:
        try:
            import inputs
        except ImportError:
            raise RuntimeError(INPUTS_MISSING) from None
        try:
            pads = list(inputs.devices.gamepads)
        except Exception as e:
            raise RuntimeError(f"no gamepad could be opened: {e}") from e
        if not pads:
            raise RuntimeError("no gamepad could be opened: none found (is it plugged in?)")
        self._pad = pads[0]
        self._state = {}
        self._reader_error = None
        self._generation += 1
        threading.Thread(
            target=self._read_events,
            args=(self._pad, self._generation),
            name="vfkit-gamepad-events",
            daemon=True,
        ).start()

    def _read_events(self, pad: Any, generation: int) -> None:
        try:
            while not self._halt.is_set() and generation == self._generation:
                for ev in pad.read():
                    if getattr(ev, "ev_type", None) in ("Absolute", "Key"):
                        self._state[str(ev.code)] = float(ev.state)
        except Exception as e:  # unplugged or a read error: the device thread stops too
            self._reader_error = e

    def _read(self) -> dict[str, float]:
        if self._reader_error is not None:
            raise RuntimeError(f"the gamepad was lost: {self._reader_error}")
        return dict(self._state)

    def _close(self) -> None:
        self._pad = None
        self._generation += 1  # a reader blocked in read() ends at the pad's next event


__all__ = [
    "KEYBOARD_HELP",
    "KEYMAP",
    "GamepadMaster",
    "KeyboardMaster",
    "RateDevice",
    "RateDeviceConfig",
    "SpaceMouseMaster",
    "TerminalKeys",
    "saturate",
    "shape_axis",
]
