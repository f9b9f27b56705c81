"""A scripted operator: a stand-in for a person at the master until operator models exist.

It steers towards a reference moving along the task's curve by arc length (any curve, open
or closed) with a proportional law, adds
hand tremor (an Ornstein-Uhlenbeck velocity) and a slow drift across the plane, and looks
at the real tool (what a person sees), not at the controller's estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vfkit._jit import jit
from vfkit.geometry import Curve, Plane

#: Tremor draws taken at once (rows of three).
_NOISE_BLOCK = 1024
#: Ticks of reference, drift and tremor computed at once.
_WINDOW = 8192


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
        a = float(np.exp(-self.dt / self.tremor_tau))
        # the compiled tick's state: gain, OU factors, plane normal, last row, tremor (3)
        self._state = np.array(
            [self.gain, a, math.sqrt(1 - a * a) * self.tremor, *self.plane.normal, -1, 0, 0, 0],
            dtype=np.float64,
        )
        self._z = np.empty((0, 3))  # the tremor's draws from tick _z_from on
        self._z_from = 0
        self._ref = np.empty((0, 3))  # the window: references, drifts, draws from tick _w0
        self._w0, self._k_now = 0, 0
        self._out = np.zeros(6)
        self._t0 = 0.0

    @property
    def t0(self) -> float:
        """The plant time (s) the task starts at: tick 0 of the reference."""
        return self._t0

    @t0.setter
    def t0(self, value: float) -> None:
        if value == self._t0:
            return
        used = min(self._z.shape[0], max(0, self._k_now + 1 - self._z_from))
        if self._state[6] < 0:
            used = 0  # no tick yet: nothing drawn was used
        self._z, self._z_from = self._z[used:], 0  # the stream goes on from the next draw
        self._ref, self._w0, self._k_now = np.empty((0, 3)), 0, 0
        self._state[6] = -1.0  # the next tick is a new one
        self._t0 = float(value)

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
        return self.references(np.array([float(t)]))[0]

    def references(self, t: np.ndarray) -> np.ndarray:
        """:meth:`reference` at many times t (n,) s: (n, 3) m."""
        t = np.asarray(t, dtype=np.float64)
        s = self.speed * t
        if not self.curve.closed:  # back and forth along an open curve
            L = self.curve.length
            s = np.mod(s, 2.0 * L)
            s = np.where(s <= L, s, 2.0 * L - s)
        on = self.curve.point_at(s)
        if self.task == "curve":
            return on
        if self.task == "within":
            delta = self.radius * (-0.03 + 0.06 * np.sin(0.7 * t))  # up to 3 % past the rim
            return on + delta[:, None] * self.outward_many(s)
        k = 0.75 + 0.25 * np.cos(0.3 * t)
        return self.center + k[:, None] * (on - self.center)

    def twist(self, t: float, tip: np.ndarray) -> np.ndarray:
        """Commanded twist (6,) at time t (s, the plant's) given the tool tip position (3,)
        the operator sees; the operator's buffer, overwritten by the next call (copy it to
        keep it).

        The operator's tick k = round((t − t0)/dt) picks its reference, drift and tremor
        draw from a window of :data:`_WINDOW` ticks computed at once (the tremor's normal
        draws in blocks of :data:`_NOISE_BLOCK`, one row of three per tick); the tremor's
        Ornstein-Uhlenbeck state advances once per tick, whatever the number of calls."""
        k = int(round((t - self.t0) / self.dt))
        k = max(k, self._k_now)  # time runs forwards: an earlier t is the last tick again
        if k >= self._w0 + self._ref.shape[0]:
            self._window(k)
        _scripted_tick(k - self._w0, k, tip, self._ref, self._w, self._zw, self._state, self._out)
        self._k_now = k
        return self._out

    def _window(self, k: int) -> None:
        """References, drifts and tremor draws for ticks k … k + _WINDOW − 1."""
        tt = (k + np.arange(_WINDOW)) * self.dt
        self._ref = np.ascontiguousarray(self.references(tt))
        self._w = self.drift * np.sin(0.5 * tt)  # the slow drift along the plane normal
        while self._z_from + self._z.shape[0] < k + _WINDOW:  # the draws, as one stream
            short = k + _WINDOW - self._z_from - self._z.shape[0]
            rows = _NOISE_BLOCK * min(64, -(-short // _NOISE_BLOCK))  # whole blocks, ≤ 64
            self._z = np.concatenate([self._z, self._rng.standard_normal((rows, 3))])
            drop = min(self._z.shape[0], k - self._z_from)  # rows before tick k: never needed
            if drop > 0:  # a jump ahead costs its draws, not their memory
                self._z, self._z_from = self._z[drop:], self._z_from + drop
        self._zw = np.ascontiguousarray(self._z[k - self._z_from : k - self._z_from + _WINDOW])
        self._z, self._z_from = self._z[k - self._z_from :], k  # what the next window needs
        self._w0 = k


@jit
def _scripted_tick(i, k, tip, ref, w, z, state, out):  # pragma: no cover - compiled
    """Tick k (window row i) of the scripted operator: the tremor's OU state
    n ← a n + √(1 − a²) σ z advanced once for a new tick, then the twist
    g (r − tip) + n + w n̂ (state: [gain, a, √(1 − a²) σ, n̂ (3), last tick, n (3)])."""
    g, a, c = state[0], state[1], state[2]
    if k != state[6]:
        for j in range(3):
            state[7 + j] = a * state[7 + j] + c * z[i, j]
        state[6] = k
    for j in range(3):
        out[j] = (g * (ref[i, j] - tip[j]) + state[7 + j]) + w[i] * state[3 + j]
        out[3 + j] = 0.0
