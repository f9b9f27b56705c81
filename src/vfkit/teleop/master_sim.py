"""``vfkit master-sim``: a simulated haptic master on OpenIGTLink, the reference bridge.

It connects to a station, engages, and streams ``MasterPose`` at ``rate`` Hz while the
operator's hand traces a path; it renders the ``MasterForce`` it receives on the handle: the
hand holds the handle through a spring of stiffness ``hand_stiffness`` (N/m), so the handle
sits at path + force / stiffness and a fixture's force is felt as the handle being pushed
back. A real device's bridge (see :mod:`vfkit.teleop.omega`) has the same loop with the
device's pose read and its force written.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from vfkit.teleop.igtl import DEFAULT_PORT, IGTLClient


def circle_path(radius: float = 0.03, speed: float = 0.02) -> Callable[[float], np.ndarray]:
    """A hand tracing a circle of ``radius`` m at ``speed`` m/s in the master's x-y plane,
    starting at its centre (it first moves out to the rim along +x over one second)."""

    def path(t: float) -> np.ndarray:
        if t < 1.0:
            return np.array([radius * t, 0.0, 0.0])
        w = speed / radius
        a = w * (t - 1.0)
        return np.array([radius * math.cos(a), radius * math.sin(a), 0.0])

    return path


#: Time constant (s) of the simulated hand's yielding to the force it feels.
HAND_LAG = 0.02


def run_master_sim(
    seconds: float = 10.0,
    host: str = "127.0.0.1",
    port: int = DEFAULT_PORT,
    rate: float = 250.0,
    path: Callable[[float], np.ndarray] | None = None,
    hand_stiffness: float = 300.0,
    engage_after: float = 0.2,
    progress: Callable[[str], None] | None = None,
    hand=None,
    passivity: bool = False,
) -> dict:
    """Drive a station for ``seconds``; returns what was sent and felt. ``hand`` (a
    :class:`~vfkit.teleop.hand.HandParams`): the handle is a simulated device held by a
    simulated arm (:mod:`vfkit.teleop.hand`) whose intent traces the path and which feels
    the ``MasterForce`` (in place of the spring of ``hand_stiffness``); the result then has
    the energy the hand put into the device, its lowest value over the run. ``passivity``
    (with ``hand``): the passivity layer's master port (:mod:`vfkit.teleop.passivity`):
    the force rendered is damped where it would give out more than the station's slave port
    took in (its ``energy_in`` with each ``MasterForce``), and the port's own energy goes to
    the station (``MasterEnergy``) with each pose; both sides count afresh at each engage."""
    if passivity and hand is None:
        raise ValueError("passivity needs the simulated hand (hand=HandParams())")
    if not (math.isfinite(rate) and 1.0 <= rate <= 2000.0):
        raise ValueError(f"rate must be in [1, 2000] Hz, got {rate!r}")
    if not (math.isfinite(hand_stiffness) and hand_stiffness > 0):
        raise ValueError(f"hand_stiffness must be > 0 N/m, got {hand_stiffness!r}")
    path = path or circle_path()
    cli = IGTLClient(host, port)
    forces = []
    sent = 0
    T = np.eye(4)
    t0 = time.perf_counter()
    nxt = t0
    period = 1.0 / rate
    engaged = False
    last_say = t0
    give = np.zeros(3)  # m, how far the hand has yielded to the force
    device = None
    if hand is not None:
        from vfkit.teleop.hand import HandDevice

        device = HandDevice(hand, path(0.0))
    layer = None
    last_check, reengaged = t0, 0  # like an operator, the bridge re-engages after a trip
    #: s after an engage before the status is judged: the status it reads left the station
    #: before the engage arrived (behind a delayed link, up to a round trip before)
    settle, engaged_at = 0.5, t0
    told = False  # that the station's master is not OpenIGTLink
    try:
        cli.buttons(engage=False)
        while True:
            now = time.perf_counter()
            t = now - t0
            if t >= seconds:
                break
            if not engaged and t >= engage_after:
                cli.buttons(engage=True)
                engaged, engaged_at = True, now
                layer = _fresh_layer(passivity)
            elif engaged and now - last_check >= 0.1 and now - engaged_at >= settle:
                last_check = now  # tripped: release, engage again
                st = cli.status() or {}
                if st.get("watchdog") == "tripped" or st.get("owner") is None:
                    cli.buttons(engage=False)
                    cli.buttons(engage=True)
                    reengaged, engaged_at = reengaged + 1, now
                    layer = _fresh_layer(passivity)  # a new session: both sides count anew
            f = cli.force()
            f = np.zeros(3) if f is None or not np.isfinite(f).all() else f
            forces.append(float(np.linalg.norm(f)))
            # the hand yields to the force through its compliance, smoothly (a first-order
            # lag of HAND_LAG s): the force arrives in steps at the stream rate, a hand
            # does not jump with them (and the station trips on a jump)
            if device is None:
                a = 1.0 - math.exp(-period / HAND_LAG)
                give += a * (f / hand_stiffness - give)
                T[:3, 3] = path(max(0.0, t - engage_after)) + give
            else:  # the arm moves the handle towards the path; the device renders f
                t_path = max(0.0, t - engage_after)
                T[:3, 3] = _hand_steps(device, path, t_path, period, f, layer, cli.energy_in())
                if layer is not None:
                    cli.energy(layer.master.e_in)
            cli.pose(T, timestamp=time.time())
            sent += 1
            if progress and now - last_say >= 1.0:
                told = _say(progress, cli.status() or {}, t, forces[-1], told)
                last_say = now
            nxt += period
            time.sleep(max(0.0, nxt - time.perf_counter()))
        cli.buttons(engage=False)
        time.sleep(0.05)
        status = cli.status()
        tool = cli.tool()
    finally:
        cli.close()
    fa = np.asarray(forces)
    return {
        "seconds": seconds,
        "poses_sent": sent,
        "messages_received": cli.received,
        "force_max_n": float(fa.max()) if fa.size else 0.0,
        "force_mean_n": float(fa.mean()) if fa.size else 0.0,
        "tool_position_m": None if tool is None else tool[:3, 3].tolist(),
        "reengaged": reengaged,
        "status": status,
        **(
            {}
            if device is None
            else {"hand_energy_min_j": device.energy_min, "hand_energy_j": device.energy}
        ),
        **({} if layer is None else {"passivity": layer.status()}),
    }


def _say(progress: Callable[[str], None], st: dict, t: float, f: float, told: bool) -> bool:
    """A second's progress line from the station's status ``st``; the first time the
    station's master is not OpenIGTLink, why nothing moves. Returns whether that was said."""
    if st.get("master") not in (None, "igtl", "any") and not told:
        told = True
        progress(
            f"the station's master is {st.get('master')!r}: it ignores OpenIGTLink (start it "
            "with --master igtl or --headless)"
        )
    progress(
        f"{t:4.1f} s: |F| {f:.2f} N, mode {st.get('mode')}, watchdog {st.get('watchdog')}, "
        f"engaged {st.get('engaged')}"
    )
    return told


def _fresh_layer(on: bool):
    """The master port's passivity layer for a new session (None: off)."""
    if not on:
        return None
    from vfkit.teleop.passivity import PassivityLayer

    return PassivityLayer(True)


#: The simulated hand's integration step (s): a message period is split into steps of at
#: most this.
HAND_STEP = 1e-3


def _hand_steps(
    device, path, t: float, period: float, f: np.ndarray, layer=None, e_in_slave: float = 0.0
) -> np.ndarray:
    """Advance the hand on the device over one message ``period`` (s) to time ``t`` of the
    path, the force ``f`` (3,) N held over it (through the passivity ``layer``'s master port
    where one is given, with the slave port's ``e_in_slave`` J): the handle's position (3,)."""
    n = max(1, int(math.ceil(period / HAND_STEP)))
    h = period / n
    for k in range(n):
        tk = t - period + (k + 1) * h
        x_i = path(max(0.0, tk))
        v_i = (x_i - path(max(0.0, tk - h))) / h
        fk = f
        if layer is not None:
            fk = layer.master_force(f, device.predict(x_i, v_i, f, h), e_in_slave, h)
        v = device.step(x_i, v_i, fk, h)
        if layer is not None:
            layer.observe_master(fk, v, e_in_slave, h)
    return device.x.copy()
