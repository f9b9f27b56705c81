"""Compiled per-tick array work of the controller (keeps the 1 kHz tick in microseconds)."""

from __future__ import annotations

import numba as nb
import numpy as np

from vfkit.robot.resolved_rates import _integrate, sr_inverse_apply


@nb.njit(cache=True)
def update_state(enc, offset, q, qd, dt, tau_f, have_prev):
    """q ← offset + encoders; q̇ ← first-order low-pass of the encoder difference."""
    a = dt / (tau_f + dt)
    for i in range(q.shape[0]):
        qn = offset[i] + enc[i]
        if have_prev:
            v = qd[i] + a * ((qn - q[i]) / dt - qd[i])
            # flush what decays below 1e-12 rad/s: subnormal numbers slow every later step
            qd[i] = v if abs(v) > 1e-12 else 0.0
        q[i] = qn


@nb.njit(cache=True)
def motors_ramps_pd(motors, q, qd, q_d, qd_d, qdd_d, scale, target, ready, step, kp, kd, s_pd, a):
    """Disabled joints follow the measured q; motor torque scales ramp towards their
    targets by ``step`` per tick; ``ready`` marks enabled joints at full torque; then the
    PD acceleration a = q̈_d + s (K_P e + K_D ė) of the computed-torque law."""
    for i in range(q.shape[0]):
        if not motors[i]:
            q_d[i] = q[i]
            qd_d[i] = 0.0
            qdd_d[i] = 0.0
        s = scale[i]
        if s < target[i]:
            s = min(target[i], s + step)
        elif s > target[i]:
            s = max(target[i], s - step)
        scale[i] = s
        ready[i] = motors[i] and s >= 1.0
        a[i] = qdd_d[i] + s_pd * (kp[i] * (q_d[i] - q[i]) + kd[i] * (qd_d[i] - qd[i]))


@nb.njit(cache=True)
def relative_rotation(R_ref, T, out):
    """out = R_ref · R_cᵀ with R_c the rotation block of T (4, 4).  # eq. II.2"""
    for i in range(3):
        for j in range(3):
            out[i, j] = R_ref[i, 0] * T[j, 0] + R_ref[i, 1] * T[j, 1] + R_ref[i, 2] * T[j, 2]


@nb.njit(cache=True)
def task_rates(J, tw_d, w_fb, k_ori, rho, dt, q_d, qd_d, qdd_d, q_min, q_max, qd_max):
    """Resolved rates for the filtered twist plus the orientation feedback, in place on q_d,
    q̇_d (eqs. II.7-II.8); a NaN twist commands no motion."""
    x = np.empty(6)
    bad = False
    for i in range(6):
        if np.isnan(tw_d[i]):
            bad = True
    for i in range(6):
        x[i] = 0.0 if bad else tw_d[i]
    for i in range(3):
        x[3 + i] += k_ori * w_fb[i]
    qd = sr_inverse_apply(J, x, rho)  # eq. II.7
    _integrate(q_d, qd, dt, q_min, q_max, qd_max, q_d, qd_d)  # eq. II.8
    for i in range(qdd_d.shape[0]):
        qdd_d[i] = 0.0
