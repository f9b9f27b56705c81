"""The link of a bilateral teleoperator in simulated time: the master with its hand, the two
directions of a delayed network and the passivity layer on its ports.

:class:`BilateralLink` is stepped by a slave loop (:class:`~vfkit.station.loop.LoopRunner`):
:meth:`~BilateralLink.source` is its twist source, :meth:`~BilateralLink.after_tick` its
observer after each tick. Each tick:

1. The master side takes what has arrived from the slave (:class:`~vfkit.teleop.delay.
   DelayLine`, half the round trip each way): the force fed back, the energy the slave port
   has taken in, and the slave's tool tip (the operator's view of it, as late as video).
2. The operator's ``intent`` gives the hand's intended velocity from the tip it sees; the
   intended position integrates it.
3. The device renders the force, saturated and, with passivity on, damped where it would give
   out more energy than the slave side took in (:mod:`vfkit.teleop.passivity`); the hand and
   the handle move (:mod:`vfkit.teleop.hand`).
4. The handle's velocity goes down the link with the master port's energy (master frame =
   robot frame, scale 1); at the slave, passivity on, what the slave port may not put out is
   removed from it, and given back later as the energy allows (``drift``); it is the slave
   controller's master twist. After the tick the slave's force, energy and tip go back up.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from vfkit.teleop.delay import DelayLine
from vfkit.teleop.hand import HandDevice, HandParams
from vfkit.teleop.passivity import PassivityLayer

#: 1/s: the rate at which the slave gives back the displacement its passivity controller held
#: back (position drift compensation, as Chawda & O'Malley 2015 do for the time-domain
#: passivity approach), the energy allowing ...
DRIFT_RATE = 5.0
#: ... at no more than this speed (m/s).
DRIFT_SPEED = 0.02


def _drift_velocity(drift: np.ndarray) -> np.ndarray:
    """The velocity (3,) m/s that gives back the held-back displacement ``drift`` (3,) m."""
    v = DRIFT_RATE * drift
    n = float(np.linalg.norm(v))
    return v * (DRIFT_SPEED / n) if n > DRIFT_SPEED else v


class SlavePort:
    """The slave's side of the link with its passivity layer: :meth:`command` shapes the
    velocity received from the master before the controller takes it (the layer's slave
    controller, with the displacement it held back given back as the energy allows),
    :meth:`after` counts the port's power after the tick and keeps the force fed back.
    The simulated link and the live station (``vfkit station --passivity on``) both use it.

    ``layer``: the :class:`~vfkit.teleop.passivity.PassivityLayer` (its master side is the
    bridge's, at the live station)."""

    def __init__(self, layer: PassivityLayer, dt: float) -> None:
        self.layer, self.dt = layer, dt
        self.f = np.zeros(3)  # N, the slave's force fed back at the end of the last tick
        self.v_cmd = np.zeros(3)  # m/s, this tick's commanded velocity
        self.e_in_master = 0.0  # J, the master port's E_in as last received
        #: m, the displacement the slave's passivity controller has held back from what the
        #: master sent: given back (DRIFT_RATE) as the energy allows, so the slave does not
        #: drift from the master for good
        self.drift = np.zeros(3)

    def command(self, v: np.ndarray, e_in_master: float) -> np.ndarray:
        """The velocity (3,) m/s to command given the master's ``v`` (3,) received and its
        E_in (J) received with it."""
        self.e_in_master = e_in_master
        want = v + _drift_velocity(self.drift)
        self.v_cmd = self.layer.slave_velocity(want, self.f, e_in_master, self.dt)
        self.drift += self.dt * (v - self.v_cmd)
        return self.v_cmd

    def after(self, force: np.ndarray) -> None:
        """After the tick: count the port's power with the velocity commanded and the force
        it was shaped against, then keep the tick's ``force`` (3,) N fed back."""
        self.layer.observe_slave(self.v_cmd, self.f, self.e_in_master, self.dt)
        self.f = np.array(force, dtype=float)


class BilateralLink:
    """The master side, the link and the passivity layer of one run (the module docstring's
    steps 1–4); :meth:`source` is the slave loop's twist source, :meth:`after_tick` its
    observer."""

    def __init__(
        self,
        delay_ms: float,
        passivity: bool,
        x0: np.ndarray,
        intent: Callable[[int, np.ndarray], tuple[np.ndarray, np.ndarray]],
        dt: float,
        seed: int = 0,
        hand: HandParams | None = None,
        jitter_ms: float = 0.0,
        loss: float = 0.0,
    ) -> None:
        if not (math.isfinite(delay_ms) and 0.0 <= delay_ms <= 2000.0):
            raise ValueError(f"the round trip must be in [0, 2000] ms, got {delay_ms!r}")
        one_way = 0.5e-3 * delay_ms
        jit = 0.5e-3 * jitter_ms
        ss = np.random.SeedSequence(seed).generate_state(2)
        x0 = np.asarray(x0, dtype=float)
        # master -> slave: [v (3), w (3), E_in master]; slave -> master: [F (3), E_in slave,
        # tip (3)] (the operator's view of the tool comes back with the slave's state)
        self.fwd = DelayLine(7, dt, one_way, jit, loss, seed=int(ss[0]))
        self.back = DelayLine(7, dt, one_way, jit, loss, seed=int(ss[1]), initial=[0, 0, 0, 0, *x0])
        self.layer = PassivityLayer(passivity)
        self.hand = HandDevice(hand, x0)
        self.intent = intent
        self.dt = dt
        self.x_i = x0.copy()  # the intended hand position (m)
        self.k = 0
        self.slave = SlavePort(self.layer, dt)
        self._twist = np.zeros(6)

    def source(self, t: float, ctrl) -> np.ndarray:
        """The slave's master twist (6,) for this tick (module docstring, steps 1–4)."""
        dt, hand, layer = self.dt, self.hand, self.layer
        got = self.back.out
        f_fb, e_in_slave, seen = got[:3], float(got[3]), got[4:7]
        v_i, w = self.intent(self.k, seen)
        self.x_i = self.x_i + dt * v_i
        f = hand.saturate(f_fb)
        f = layer.master_force(f, hand.predict(self.x_i, v_i, f, dt), e_in_slave, dt)
        v = hand.step(self.x_i, v_i, f, dt)
        layer.observe_master(f, v, e_in_slave, dt)
        out = self.fwd.step(np.concatenate([v, w, [layer.master.e_in]]))
        self._twist[:3] = self.slave.command(out[:3], float(out[6]))
        self._twist[3:] = out[3:6]
        self.k += 1
        return self._twist

    def after_tick(self, ctrl, tip: np.ndarray) -> None:
        """The slave's side after its tick: count its port's power, send its force, energy and
        tool tip back."""
        self.slave.after(ctrl.force_feedback)
        self.back.step(np.concatenate([self.slave.f, [self.layer.slave.e_in], tip]))
