"""Force feedback kept passive under delay: a time-domain passivity observer and controller
on both ports of the link (Ryu, Artigas & Preusche 2010, "A passive bilateral control scheme
for a teleoperator with time-varying communication delay", Mechatronics 20(7):812–823).

The link between the master and the slave is a two-port. At the **master port** the network
takes the handle's velocity v_m and gives the force F_m the device renders; the power it
gives the operator is P_m = F_m · v_m. At the **slave port** it gives the slave the
commanded velocity v_s and takes the force F_s fed back (the fixture's and the constraints'
push on the operator); the power it gives the slave is P_s = −F_s · v_s. Each port counts
the energy that went **into** the network there (E_in, from P < 0) and **out** of it (E_out,
from P > 0), and sends its E_in to the other side with its samples. The network is passive
when neither side ever puts out more than the other side put in:

    E_out,m(k) ≤ E_in,s(k − T_back),    E_out,s(k) ≤ E_in,m(k − T_fwd)

(the observer: W = E_in received − E_out, ≥ 0). Where a tick's output would break it, the
controller dissipates the excess, and only it: at the master, a damping force along the
handle's velocity, F_m' = F_m − α v_m with α = (P_m − P_allowed)/|v_m|²; at the slave, a
velocity along the fed back force, v_s' = v_s + β F_s with β = (P_s − P_allowed)/|F_s|²,
P_allowed = (E_in received − E_out)/Δt ≥ 0. Either leaves the other components untouched,
and neither ever raises the magnitude of what it shapes. The fixtures act on the slave's own
state (:mod:`vfkit.control`), so the slave's controller shaping its command to the network's
energy does not loosen them.

Pure NumPy: :class:`PassivityLayer` is stepped by whoever runs the link (the in-simulation
rig of :mod:`vfkit.experiments.teleop`).
"""

from __future__ import annotations

import numpy as np


class PortEnergy:
    """One port's energy counts (J): into the network, out of it, dissipated by its
    controller, and the ticks it acted."""

    def __init__(self) -> None:
        self.e_in = 0.0
        self.e_out = 0.0
        self.dissipated = 0.0
        self.acted = 0

    def observe(self, p_out: float, dt: float) -> None:
        """Count a tick's power ``p_out`` (W) out of the network at this port."""
        if p_out > 0.0:
            self.e_out += p_out * dt
        else:
            self.e_in -= p_out * dt

    def allowed(self, e_in_other: float, dt: float) -> float:
        """The power (W) this port may put out this tick: what the other side put in, less
        what this side has put out, spread over the tick (never negative)."""
        return max(e_in_other - self.e_out, 0.0) / dt

    def as_dict(self) -> dict:
        return {
            "in_j": self.e_in,
            "out_j": self.e_out,
            "dissipated_j": self.dissipated,
            "acted_ticks": self.acted,
        }


class PassivityLayer:
    """The observer on both ports and, with ``on``, the controller (module docstring)."""

    def __init__(self, on: bool = True) -> None:
        self.on = bool(on)
        self.master = PortEnergy()
        self.slave = PortEnergy()
        self.observed_min_j = 0.0  # the lowest W seen at either port (J; < 0: energy made)

    def master_force(
        self, f: np.ndarray, v: np.ndarray, e_in_slave: float, dt: float
    ) -> np.ndarray:
        """The force (3,) N to render given the fed back ``f`` (3,) N, the handle's velocity
        ``v`` (3,) m/s over this tick and the slave's E_in received (J): ``f`` itself, or with
        the excess output damped (controller on)."""
        f = np.asarray(f, dtype=float)
        v = np.asarray(v, dtype=float)
        p = float(f @ v)
        if self.on and p > 0.0:
            allow = self.master.allowed(e_in_slave, dt)
            vv = float(v @ v)
            if p > allow and vv > 0.0:
                f = f - ((p - allow) / vv) * v  # eq. of the module docstring: α v
                self.master.dissipated += (p - allow) * dt
                self.master.acted += 1
        return f

    def observe_master(self, f: np.ndarray, v: np.ndarray, e_in_slave: float, dt: float) -> None:
        """Count the tick's master-port power F · v with the force rendered and the velocity
        the handle had over it."""
        self.master.observe(float(np.dot(f, v)), dt)
        self.observed_min_j = min(self.observed_min_j, e_in_slave - self.master.e_out)

    def slave_velocity(
        self, v: np.ndarray, f: np.ndarray, e_in_master: float, dt: float
    ) -> np.ndarray:
        """The velocity (3,) m/s to command the slave given the master's ``v`` (3,) received,
        the slave's last fed back force ``f`` (3,) N and the master's E_in received (J): ``v``
        itself, or with the excess output removed along ``f`` (controller on)."""
        v = np.asarray(v, dtype=float)
        f = np.asarray(f, dtype=float)
        p = -float(f @ v)
        if self.on and p > 0.0:
            allow = self.slave.allowed(e_in_master, dt)
            ff = float(f @ f)
            if p > allow and ff > 0.0:
                v = v + ((p - allow) / ff) * f  # β F_s
                self.slave.dissipated += (p - allow) * dt
                self.slave.acted += 1
        return v

    def observe_slave(self, v: np.ndarray, f: np.ndarray, e_in_master: float, dt: float) -> None:
        """Count the tick's slave-port power −F · v with the velocity commanded and the force
        the slave fed back over it."""
        self.slave.observe(-float(np.dot(f, v)), dt)
        self.observed_min_j = min(self.observed_min_j, e_in_master - self.slave.e_out)

    def status(self) -> dict:
        """The counts for a status, a recording's metadata or a report."""
        return {
            "on": self.on,
            "master": self.master.as_dict(),
            "slave": self.slave.as_dict(),
            "dissipated_j": self.master.dissipated + self.slave.dissipated,
            "observed_min_j": self.observed_min_j,
        }
