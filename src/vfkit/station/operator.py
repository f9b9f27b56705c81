"""A scripted operator: a stand-in for a person at the master until operator models exist.

It steers towards a reference moving along the task's path with a proportional law, adds
hand tremor (an Ornstein-Uhlenbeck velocity) and a slow drift across the plane, and looks
at the real tool (what a person sees), not at the controller's estimate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vfkit.geometry import Curve, Plane


@dataclass
class ScriptedOperator:
    """Commanded master twists (6,) for following ``task`` on ``plane``/``curve``."""

    task: str
    plane: Plane
    curve: Curve
    gain: float = 4.0  # 1/s, tracking gain towards the reference
    tremor: float = 0.01  # m/s, OU tremor standard deviation
    tremor_tau: float = 0.1  # s, tremor correlation time
    drift: float = 0.004  # m/s, amplitude of the slow drift along the plane normal
    speed: float = 0.02  # m/s, reference speed along the path
    dt: float = 1e-3
    seed: int = 0
    _noise: np.ndarray = field(default_factory=lambda: np.zeros(3), repr=False)

    def __post_init__(self) -> None:
        if self.task not in ("plane", "curve", "within"):
            raise ValueError(f"task must be 'plane', 'curve' or 'within', got {self.task!r}")
        self._rng = np.random.default_rng(self.seed)
        pts = self.curve.points
        self.center = pts.mean(axis=0)
        self.radius = float(np.mean(np.linalg.norm(pts - self.center, axis=1)))
        e1 = pts[0] - self.center
        self._e1 = e1 / np.linalg.norm(e1)
        self._e2 = np.cross(self.plane.normal, self._e1)
        self._a = np.exp(-self.dt / self.tremor_tau)
        self.t0 = 0.0

    def reference(self, t: float) -> np.ndarray:
        """Where the operator wants the tool at time t (s) from the start of the task:
        round the circle (curve), along the rim and a little past it (within), in and out over the
        plane (plane). ``reference(0)`` is where the task starts."""
        w = self.speed / self.radius
        if self.task == "curve":
            k = 1.0
        elif self.task == "within":
            k = 0.97 + 0.06 * np.sin(0.7 * t)  # pushes up to 1.5 mm past the rim
        else:
            k = 0.75 + 0.25 * np.cos(0.3 * t)
        r = self.radius * k
        return self.center + r * (np.cos(w * t) * self._e1 + np.sin(w * t) * self._e2)

    def twist(self, t: float, tip: np.ndarray) -> np.ndarray:
        """Commanded twist at time t given the tool tip position (3,) the operator sees."""
        a = self._a
        self._noise = a * self._noise + np.sqrt(
            1 - a * a
        ) * self.tremor * self._rng.standard_normal(3)
        tt = t - self.t0
        v = self.gain * (self.reference(tt) - tip) + self._noise
        v = v + self.drift * np.sin(0.5 * tt) * self.plane.normal
        return np.concatenate([v, np.zeros(3)])
