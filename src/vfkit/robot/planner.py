"""Joint-space planner of the seed's Joint Space subsystem: fifth-order polynomials."""

from __future__ import annotations

import numpy as np

from vfkit._checks import as_vector, positive

#: Peak |q̇| of the rest-to-rest quintic is 15/8 · |Δq| / T; peak |q̈| is 10/√3 · |Δq| / T².
PEAK_VEL = 15.0 / 8.0
PEAK_ACC = 10.0 / np.sqrt(3.0)


class QuinticTrajectory:
    """Rest-to-rest quintic q(t) = q0 + Δq (10 s³ − 15 s⁴ + 6 s⁵), s = t/T, from q0 to q1 (n,).

    Zero velocity and acceleration at both ends. Before t = 0 it holds q0, after T it holds q1.
    """

    def __init__(self, q0: object, q1: object, duration: float) -> None:
        self.q0 = as_vector(q0, np.size(q0), "q0")
        self.q1 = as_vector(q1, self.q0.size, "q1")
        self.duration = positive(duration, "duration")
        self.dq = self.q1 - self.q0

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (rad), velocity (rad/s), acceleration (rad/s²) at time t (s)."""
        T = self.duration
        s = min(max(t / T, 0.0), 1.0)
        pos = 10 * s**3 - 15 * s**4 + 6 * s**5
        vel = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        acc = (60 * s - 180 * s**2 + 120 * s**3) / T**2
        if t <= 0.0 or t >= T:
            vel = acc = 0.0
        return self.q0 + self.dq * pos, self.dq * vel, self.dq * acc

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised evaluation over times t (N,): arrays of shape (N, n)."""
        out = [self(float(ti)) for ti in np.asarray(t, dtype=float)]
        return tuple(np.array(x) for x in zip(*out, strict=True))  # type: ignore[return-value]


def quintic_duration(
    q0: object,
    q1: object,
    qd_max: object,
    qdd_max: object | None = None,
    min_duration: float = 1e-3,
) -> float:
    """Shortest duration (s) keeping every joint within its speed (and acceleration) limit."""
    a = as_vector(q0, np.size(q0), "q0")
    b = as_vector(q1, a.size, "q1")
    vmax = np.broadcast_to(np.asarray(qd_max, float), a.shape)
    if np.any(vmax <= 0):
        raise ValueError("qd_max must be > 0 for every joint")
    dq = np.abs(b - a)
    T = float(np.max(PEAK_VEL * dq / vmax))
    if qdd_max is not None:
        amax = np.broadcast_to(np.asarray(qdd_max, float), a.shape)
        if np.any(amax <= 0):
            raise ValueError("qdd_max must be > 0 for every joint")
        T = max(T, float(np.sqrt(np.max(PEAK_ACC * dq / amax))))
    return max(T, min_duration)


def plan_joint_move(
    q0: object,
    q1: object,
    duration: float | None = None,
    qd_max: object | None = None,
    qdd_max: object | None = None,
) -> QuinticTrajectory:
    """Quintic from q0 to q1; without ``duration`` it is chosen from the joint speed limits."""
    if duration is None:
        if qd_max is None:
            raise ValueError("give a duration (s) or joint speed limits qd_max (rad/s)")
        duration = quintic_duration(q0, q1, qd_max, qdd_max)
    return QuinticTrajectory(q0, q1, duration)
