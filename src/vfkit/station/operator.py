"""A scripted operator: a stand-in for a person at the master until operator models exist.

It steers towards a reference moving along the task's curve by arc length (any curve, open
or closed) with a proportional law, adds
hand tremor (an Ornstein-Uhlenbeck velocity) and a slow drift across the plane, and looks
at the real tool (what a person sees), not at the controller's estimate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vfkit.geometry import Curve, Plane

#: Tremor draws taken at once (rows of three).
_NOISE_BLOCK = 1024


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
        if self.task == "within" and not self.curve.closed:
            raise ValueError("the within task needs a closed curve (a contour)")
        self._rng = np.random.default_rng(self.seed)
        pts = self.curve.points
        self.center = pts.mean(axis=0)
        self.radius = float(np.mean(np.linalg.norm(pts - self.center, axis=1)))
        # travel direction: the curve's point order; outward normal m = t × n for a contour
        # that runs counter-clockwise about the plane normal, −t × n otherwise
        self._outward_sign = 1.0
        if self.curve.closed:
            u, v = self.plane.coordinates(pts).T  # n = x1 × x2 / |x1 × x2|: same orientation
            area = 0.5 * float(np.sum(u * np.roll(v, -1) - np.roll(u, -1) * v))  # shoelace
            self._outward_sign = 1.0 if area >= 0.0 else -1.0
        self._a = np.exp(-self.dt / self.tremor_tau)
        self._z: list = []  # a block of the tremor's normal draws, and the next one's index
        self._k = _NOISE_BLOCK
        self._normal = [float(x) for x in self.plane.normal]
        self.t0 = 0.0

    def _arc(self, t: float) -> float:
        """Arc length (m) of the reference at time t: round a closed curve, back and forth
        along an open one."""
        s = self.speed * t
        if self.curve.closed:
            return s
        L = self.curve.length
        s = s % (2.0 * L)
        return s if s <= L else 2.0 * L - s

    def _outward(self, s: float) -> np.ndarray:
        h = min(1e-4, 0.01 * self.curve.length)
        tan = self.curve.point_at(s + h) - self.curve.point_at(s - h)
        m = self._outward_sign * np.cross(tan, self.plane.normal)
        return m / np.linalg.norm(m)

    def outward_many(self, s: np.ndarray) -> np.ndarray:
        """The unit in-plane normals (n, 3) pointing out of the curve at arc lengths s (n,)
        m: :meth:`_outward` for many, in one pass."""
        h = min(1e-4, 0.01 * self.curve.length)
        s = np.asarray(s, dtype=np.float64)
        tan = self.curve.point_at(s + h) - self.curve.point_at(s - h)
        m = self._outward_sign * np.cross(tan, self.plane.normal)
        return m / np.linalg.norm(m, axis=1, keepdims=True)

    def reference(self, t: float) -> np.ndarray:
        """Where the operator wants the tool at time t (s) from the start of the task, moving
        along the curve by arc length at ``speed``: on the curve (curve), along the rim and a
        little past it (within: from 9 % of the mean radius inside to 3 % outside), in and out
        between the curve and its centroid (plane). ``reference(0)`` is where the task starts."""
        s = self._arc(t)
        on = self.curve.point_at(s)
        if self.task == "curve":
            return on
        if self.task == "within":
            delta = self.radius * (-0.03 + 0.06 * np.sin(0.7 * t))  # pushes up to 3 % past the rim
            return on + delta * self._outward(s)
        k = 0.75 + 0.25 * np.cos(0.3 * t)
        return self.center + k * (on - self.center)

    def twist(self, t: float, tip: np.ndarray) -> np.ndarray:
        """Commanded twist at time t given the tool tip position (3,) the operator sees.

        Once per control tick: the tremor's normal draws come in blocks (the same stream
        as one draw of three per tick) and the arithmetic is on floats, element by element
        as the array expressions it stands for."""
        a = self._a
        if self._k >= _NOISE_BLOCK:
            self._z = self._rng.standard_normal((_NOISE_BLOCK, 3)).tolist()
            self._k = 0
        z = self._z[self._k]
        self._k += 1
        c = np.sqrt(1 - a * a) * self.tremor
        n = self._noise
        for i in range(3):  # OU tremor: n ← a n + √(1 − a²) σ z
            n[i] = a * n[i] + c * z[i]
        tt = t - self.t0
        r = self.reference(tt)
        w = self.drift * np.sin(0.5 * tt)  # the slow drift along the plane normal
        g, nrm = self.gain, self._normal
        return np.array(
            [(g * (r[i] - tip[i]) + n[i]) + w * nrm[i] for i in range(3)] + [0.0, 0.0, 0.0]
        )
