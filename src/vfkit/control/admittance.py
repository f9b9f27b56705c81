"""Hybrid admittance for hands-on guiding (seed Figure III.7).

The wrist force/torque reading is rotated into the base frame, the tool's own weight is
removed, and the remaining hand force times a gain is the commanded velocity ẋ_m, which the
virtual fixtures then filter exactly as a master's command.
"""

from __future__ import annotations

import numpy as np


class HybridAdmittance:
    """ẋ_m = K · f_hand (m/s per N) beyond a deadband; angular part K_w · m_hand."""

    def __init__(
        self,
        gain: float = 0.004,
        angular_gain: float = 0.0,
        deadband: float = 0.5,
        tool_mass: float = 0.05,
        tool_com: float = 0.05,
        gravity: tuple[float, float, float] = (0.0, 0.0, -9.81),
    ) -> None:
        if gain < 0 or angular_gain < 0 or deadband < 0 or tool_mass < 0:
            raise ValueError("admittance gains, deadband and tool mass must be >= 0")
        self.gain = float(gain)
        self.angular_gain = float(angular_gain)
        self.deadband = float(deadband)
        self.weight = tool_mass * np.asarray(gravity, dtype=float)  # N, base frame
        self.tool_com = float(tool_com)  # m from the sensor along the tool axis
        self.enabled = False

    def hand_wrench(self, ft: np.ndarray, R_sensor: np.ndarray) -> np.ndarray:
        """Hand force and moment (6,) in the base frame from a sensor reading (6,).

        The sensor reports what the tool transmits to the flange, in its own frame; the hand
        force is its negative minus the tool's weight.
        """
        f = -(R_sensor @ ft[:3]) - self.weight
        lever = R_sensor[:, 2] * self.tool_com
        m = -(R_sensor @ ft[3:]) - np.cross(lever, self.weight)
        return np.concatenate([f, m])

    def twist(self, ft: np.ndarray, R_sensor: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Commanded twist (6,) from the F/T reading; zero when disabled."""
        if not self.enabled:
            out[:] = 0.0
            return out
        w = self.hand_wrench(ft, R_sensor)
        f = w[:3]
        n = float(np.linalg.norm(f))
        if n > self.deadband:
            out[:3] = self.gain * f * (1.0 - self.deadband / n)  # Figure III.7-b
        else:
            out[:3] = 0.0
        out[3:] = self.angular_gain * w[3:]
        return out
