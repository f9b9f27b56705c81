"""Compiled per-tick array work of the controller (keeps the 1 kHz tick in microseconds)."""

from __future__ import annotations

import numba as nb
import numpy as np

from vfkit.robot.resolved_rates import _integrate, sr_inverse_apply

# Packed controller state X (5, n): rows q, q̇, q_d, q̇_d, q̈_d (rad, rad/s, rad/s²).
# K (4, n): K_P, K_D, joint lower limit, upper limit; plus q̇_max in row 4 -> K is (5, n).
# Ms (2, n): motor torque scale and its target. flags (2, n) bool: enabled, ready.
# prm (6,): dt, soft-start step, PD gain scale s, orientation gain, SR damping ρ, q̇_d filter.


@nb.njit(cache=True)
def update_state(enc, offset, X, dt, tau_f, have_prev):
    """q ← offset + encoders; q̇ ← first-order low-pass of the encoder difference."""
    a = dt / (tau_f + dt)
    for i in range(X.shape[1]):
        qn = offset[i] + enc[i]
        if have_prev:
            v = X[1, i] + a * ((qn - X[0, i]) / dt - X[1, i])
            # flush what decays below 1e-12 rad/s: subnormal numbers slow every later step
            X[1, i] = v if abs(v) > 1e-12 else 0.0
        X[0, i] = qn


@nb.njit(cache=True)
def motors_ramps_pd(X, K, Ms, flags, prm, a):
    """Disabled joints follow the measured q; motor torque scales ramp towards their
    targets by the soft-start step; ``ready`` marks enabled joints at full torque; then the
    PD acceleration a = q̈_d + s (K_P e + K_D ė) of the computed-torque law."""
    step = prm[1]
    s_pd = prm[2]
    for i in range(X.shape[1]):
        if not flags[0, i]:
            X[2, i] = X[0, i]
            X[3, i] = 0.0
            X[4, i] = 0.0
        s = Ms[0, i]
        if s < Ms[1, i]:
            s = min(Ms[1, i], s + step)
        elif s > Ms[1, i]:
            s = max(Ms[1, i], s - step)
        Ms[0, i] = s
        flags[1, i] = flags[0, i] and s >= 1.0
        a[i] = X[4, i] + s_pd * (K[0, i] * (X[2, i] - X[0, i]) + K[1, i] * (X[3, i] - X[1, i]))


@nb.njit(cache=True)
def relative_rotation(R_ref, T, out):
    """out = R_ref · R_cᵀ with R_c the rotation block of T (4, 4).  # eq. II.2"""
    for i in range(3):
        for j in range(3):
            out[i, j] = R_ref[i, 0] * T[j, 0] + R_ref[i, 1] * T[j, 1] + R_ref[i, 2] * T[j, 2]


@nb.njit(cache=True)
def task_finish(J, tw_d, w_fb, X, K, Ms, flags, prm, a):
    """Task space: resolved rates for the filtered twist plus the orientation feedback, in
    place on q_d, q̇_d (eqs. II.7-II.8; a NaN twist commands no motion), then the motor
    ramps and PD acceleration of :func:`motors_ramps_pd`."""
    x = np.empty(6)
    bad = False
    for i in range(6):
        if np.isnan(tw_d[i]):
            bad = True
    for i in range(6):
        x[i] = 0.0 if bad else tw_d[i]
    for i in range(3):
        x[3 + i] += prm[3] * w_fb[i]
    qd = sr_inverse_apply(J, x, prm[4])  # eq. II.7
    q_d = X[2]
    _integrate(q_d, qd, prm[0], K[2], K[3], K[4], q_d, X[3])  # eq. II.8
    for i in range(X.shape[1]):
        X[4, i] = 0.0
    motors_ramps_pd(X, K, Ms, flags, prm, a)
