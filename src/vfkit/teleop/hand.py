"""A simulated master with a hand on it: the device's handle and the operator's arm.

The handle (the device's moving mass ``device_mass``) is held by a human arm modelled, as
haptics commonly does at the hand, as a mass–spring–damper between the operator's intended
hand position x_i and the handle x (``arm_mass``, ``arm_damping``, ``arm_stiffness``): the
arm's muscles pull the hand towards x_i through K_h and B_h, the arm's own mass moving with
the handle. The device renders a force F_m on the handle. In each axis,

    (m_d + M_h) ẍ = K_h (x_i − x) + B_h (ẋ_i − ẋ) + F_m,

and the hand's force on the handle is F_hand = m_d ẍ − F_m (the handle's own equation).
:class:`HandDevice` integrates it (semi-implicit Euler at the loop's period) and counts the
energy the hand has put into the device, E_hand = ∫ F_hand · ẋ dt, from its own force and
velocity (at each step's mean velocity, so the handle's mass stores exactly its kinetic
energy): a passive teleoperator never gives the hand more energy than it received, so
E_hand stays ≥ 0 from rest.

Sources (docs/teleop.md): the arm's M_h = 0.554 kg, B_h = 6.45 N s/m, K_h = 135 N/m are the
mass–damper–spring fit of a person's arm holding a haptic handle in van Beek, Bergmann Tiest,
Mugge & Kappers (2015), "Haptic perception of force magnitude and its relation to postural
arm dynamics in 3D", Sci. Rep. 5:18004 (their Fig. 3's example trial). Force Dimension
publishes no moving mass for the omega.7 (its data sheet gives the workspace, 12 N, 14.5 N/mm
and the resolution): ``device_mass`` = 0.2 kg is vfkit's estimate for a delta handle of its
size. The force is saturated at the station's ``--force-max`` default, 8 N.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from vfkit._config import ConfigModel


class HandParams(ConfigModel):
    """The master's handle and the arm holding it (SI; sources in the module docstring)."""

    device_mass: float = Field(0.2, gt=0.0, le=20.0)  # kg, the handle's moving mass (estimate)
    arm_mass: float = Field(0.554, ge=0.0, le=20.0)  # kg, van Beek et al. 2015
    arm_damping: float = Field(6.45, ge=0.0, le=500.0)  # N s/m
    arm_stiffness: float = Field(135.0, ge=0.0, le=1e4)  # N/m
    force_max: float = Field(8.0, gt=0.0, le=100.0)  # N, the rendered force's saturation


class HandDevice:
    """The handle and the hand (see the module docstring), in the robot's frame: ``x0`` (3,)
    m is where the handle starts, at rest, with the hand's intent there."""

    def __init__(self, params: HandParams | None = None, x0: np.ndarray | None = None) -> None:
        self.params = params or HandParams()
        self.x = np.zeros(3) if x0 is None else np.array(x0, dtype=float)
        self.v = np.zeros(3)
        self.f_hand = np.zeros(3)  # N, the hand's force on the handle this tick
        self.f_rendered = np.zeros(3)  # N, the device's force on the handle this tick
        self.energy = 0.0  # J, ∫ F_hand · v dt: what the hand has put into the device
        self.energy_min = 0.0  # J, its lowest value so far

    def saturate(self, f: np.ndarray) -> np.ndarray:
        """``f`` (3,) N saturated in norm at ``force_max`` (a new array)."""
        f = np.asarray(f, dtype=float)
        n = float(np.linalg.norm(f))
        cap = self.params.force_max
        return f * (cap / n) if n > cap else f.copy()

    def predict(self, x_i: np.ndarray, v_i: np.ndarray, f: np.ndarray, dt: float) -> np.ndarray:
        """The handle's velocity (3,) m/s after a step of ``dt`` s under the force ``f`` (3,)
        N, without taking it (the passivity controller's look ahead)."""
        return self.v + dt * self._accel(x_i, v_i, f)

    def step(self, x_i: np.ndarray, v_i: np.ndarray, f: np.ndarray, dt: float) -> np.ndarray:
        """One step of ``dt`` s with the hand's intent at ``x_i`` (3,) m moving at ``v_i``
        (3,) m/s and the device rendering ``f`` (3,) N: the handle's new velocity (3,)."""
        a = self._accel(x_i, v_i, f)
        v0 = self.v
        self.v = v0 + dt * a
        self.x = self.x + dt * self.v
        self.f_rendered = np.asarray(f, dtype=float).copy()
        self.f_hand = self.params.device_mass * a - self.f_rendered
        # the power at the step's mean velocity: the handle's own mass then stores exactly
        # its kinetic energy (m a · v̄ dt = Δ(½ m v²)), so nothing is counted that was not done
        self.energy += float(self.f_hand @ (0.5 * (v0 + self.v))) * dt
        self.energy_min = min(self.energy_min, self.energy)
        return self.v

    def _accel(self, x_i, v_i, f) -> np.ndarray:
        p = self.params
        muscle = p.arm_stiffness * (np.asarray(x_i) - self.x) + p.arm_damping * (
            np.asarray(v_i) - self.v
        )
        return (muscle + f) / (p.device_mass + p.arm_mass)
