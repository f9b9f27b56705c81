"""Compiled per-tick array work of the controller (keeps the 1 kHz tick in microseconds)."""

from __future__ import annotations

import numba as nb
import numpy as np

from vfkit.robot.resolved_rates import _integrate, sr_inverse_apply

# Packed controller state X (6, n): rows q, q̇, q_d, q̇_d, q̈_d, ∫e dt (rad, rad/s, rad/s², rad s).
# K (9, n): K_P, K_D, q_min, q_max, q̇_max, K_I, viscous, Coulomb +, Coulomb − (joint side).
# Ms (3, n): motor torque scale, its target, and 1 while an enabled joint's q_d still
#   slews to the measured q (its soft start begins once they agree). flags (2, n) bool:
#   enabled, ready.
# prm (11,): dt, soft-start step, gain scale s, orientation gain, SR damping ρ, velocity
#   filter time constant, integral limit, friction compensation fraction, its speed scale,
#   task-space linear and angular acceleration limits (m/s², rad/s²).
X_ROWS, K_ROWS, PRM_SIZE = 6, 9, 11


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
    """Disabled (and pending) joints slew q_d to the measured q at ≤ q̇_max Δt per tick (q_d
    never jumps); a pending joint whose q_d has arrived starts its soft start; motor torque
    scales ramp towards their targets; ``ready`` marks enabled joints at full torque; then the
    acceleration a = m s (q̈_d + K_P e + K_D ė + K_I ∫e) of the computed-torque law (m the
    joint's motor scale, s the gain scale); the
    integral runs only on ready joints at full gain, is clamped (anti-windup), frozen while
    the gains ramp and cleared once they are zero."""
    step = prm[1]
    s_pd = prm[2]
    dt = prm[0]
    lim = prm[6]
    for i in range(X.shape[1]):
        if not flags[0, i] or Ms[2, i] != 0.0:
            lim_v = K[4, i] * dt
            gap = X[0, i] - X[2, i]
            X[2, i] += min(lim_v, max(-lim_v, gap))
            X[3, i] = 0.0
            X[4, i] = 0.0
            if flags[0, i] and abs(X[0, i] - X[2, i]) < 1e-9:
                Ms[2, i] = 0.0
                Ms[1, i] = 1.0
        s = Ms[0, i]
        if s < Ms[1, i]:
            s = min(Ms[1, i], s + step)
        elif s > Ms[1, i]:
            s = max(Ms[1, i], s - step)
        Ms[0, i] = s
        flags[1, i] = flags[0, i] and s >= 1.0
        e = X[2, i] - X[0, i]
        if flags[1, i] and s_pd >= 1.0:
            v = X[5, i] + e * dt
            X[5, i] = min(lim, max(-lim, v))
        elif s_pd == 0.0 or not flags[0, i]:
            X[5, i] = 0.0  # gains fully faded out, or motor off: start afresh
        # else (gains fading in or out): the integral is frozen, its term fades with s_pd
        # scaled by the joint's motor scale: a joint whose motor is off (or still ramping
        # in) commands no (less) acceleration, which would otherwise couple into the other
        # joints' torques through M(q)
        pid = X[4, i] + K[0, i] * e + K[1, i] * (X[3, i] - X[1, i]) + K[5, i] * X[5, i]
        a[i] = s * s_pd * pid


@nb.njit(cache=True)
def finish_torque(X, K, prm, scale, tau_max, tau):
    """Friction feedforward, motor scales and saturation, in place on τ; True if saturated.

    τ += c (B q̇_d + τ_C(q̇_d)) with a smooth sign tanh(q̇_d / v_s) compensates the model's
    joint friction along the desired motion (c = prm[7], v_s = prm[8]); then
    τ_i ← clip(scale_i τ_i, ±τ_max,i).
    """
    c = prm[7]
    vs = prm[8]
    sat = False
    for i in range(X.shape[1]):
        t = tau[i]
        if c != 0.0:
            v = X[3, i]
            sg = np.tanh(v / vs)
            coul = K[7, i] * sg if sg > 0.0 else -K[8, i] * sg
            t += c * (K[6, i] * v + coul)
        t *= scale[i]
        if t > tau_max[i]:
            t = tau_max[i]
            sat = True
        elif t < -tau_max[i]:
            t = -tau_max[i]
            sat = True
        tau[i] = t
    return sat


@nb.njit(cache=True)
def rotation_error(R_ref, T, w):
    """w = θ_e m̂_e of R_e = R_ref · R_cᵀ, R_c the rotation block of T (4, 4).  # eqs. II.2-II.3

    Eq. II.3 divides by sin θ_e; here θ/(2 sin θ) uses its series near θ = 0, and near
    θ = π the axis comes from the diagonal of R_e (sign from the off-diagonal terms), so
    the result is accurate over [0, π] (tests compare it with ``pinocchio.log3``).
    """
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = R_ref[i, 0] * T[j, 0] + R_ref[i, 1] * T[j, 1] + R_ref[i, 2] * T[j, 2]
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    c = min(1.0, max(-1.0, c))
    th = np.arccos(c)  # eq. II.3, angle
    vx = R[2, 1] - R[1, 2]
    vy = R[0, 2] - R[2, 0]
    vz = R[1, 0] - R[0, 1]
    if th < 1e-4:
        k = 0.5 * (1.0 + th * th / 6.0)  # θ / (2 sin θ) → 1/2
        w[0], w[1], w[2] = k * vx, k * vy, k * vz
    elif th < np.pi - 1e-3:
        k = th / (2.0 * np.sin(th))  # eq. II.3, axis scaled by the angle
        w[0], w[1], w[2] = k * vx, k * vy, k * vz
    else:  # near π: m_i² = (R_ii − cos θ) / (1 − cos θ); signs from R + Rᵀ and the vee
        d = 1.0 - c
        mx = np.sqrt(max(0.0, (R[0, 0] - c) / d))
        my = np.sqrt(max(0.0, (R[1, 1] - c) / d))
        mz = np.sqrt(max(0.0, (R[2, 2] - c) / d))
        if mx >= my and mx >= mz:
            my = np.copysign(my, R[0, 1] + R[1, 0])
            mz = np.copysign(mz, R[0, 2] + R[2, 0])
            if vx < 0.0:
                mx, my, mz = -mx, -my, -mz
        elif my >= mz:
            mx = np.copysign(mx, R[0, 1] + R[1, 0])
            mz = np.copysign(mz, R[1, 2] + R[2, 1])
            if vy < 0.0:
                mx, my, mz = -mx, -my, -mz
        else:
            mx = np.copysign(mx, R[0, 2] + R[2, 0])
            my = np.copysign(my, R[1, 2] + R[2, 1])
            if vz < 0.0:
                mx, my, mz = -mx, -my, -mz
        n = np.sqrt(mx * mx + my * my + mz * mz)
        w[0], w[1], w[2] = th * mx / n, th * my / n, th * mz / n


@nb.njit(cache=True)
def task_finish(J, T, tw_d, tw_prev, R_ref, X, K, Ms, flags, prm, a):
    """Task space: the filtered twist, slew-limited from the previous tick's ``tw_prev``
    (task-space acceleration limits: no velocity steps when a mode or fixture changes), plus
    the orientation feedback k_o · log(R_ref R_cᵀ) (eqs. II.2-II.3, R_c from the tool pose
    T), through resolved rates in place on q_d, q̇_d (eqs. II.7-II.8;
    a NaN twist commands no motion); then the motor ramps and PD acceleration of
    :func:`motors_ramps_pd`."""
    x = np.empty(6)
    bad = False
    for i in range(6):
        if np.isnan(tw_d[i]):
            bad = True
    dt = prm[0]
    for i in range(6):
        lim = (prm[9] if i < 3 else prm[10]) * dt
        target = 0.0 if bad else tw_d[i]
        v = tw_prev[i] + min(lim, max(-lim, target - tw_prev[i]))
        tw_prev[i] = v
        x[i] = v
    w_fb = np.empty(3)
    rotation_error(R_ref, T, w_fb)  # eqs. II.2-II.3
    for i in range(3):
        x[3 + i] += prm[3] * w_fb[i]
    qd = sr_inverse_apply(J, x, prm[4])  # eq. II.7
    q_d = X[2]
    _integrate(q_d, qd, prm[0], K[2], K[3], K[4], q_d, X[3])  # eq. II.8
    for i in range(X.shape[1]):
        X[4, i] = 0.0
    motors_ramps_pd(X, K, Ms, flags, prm, a)
