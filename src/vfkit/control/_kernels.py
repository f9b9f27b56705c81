"""Compiled per-tick array work of the controller (keeps the 1 kHz tick in microseconds).

Array layouts and scalar indices are named in :mod:`vfkit.control._layout`.
"""

from __future__ import annotations

import numpy as np

from vfkit._jit import jit
from vfkit.control._layout import (
    F_BRAKE,
    F_ENABLED,
    F_READY,
    K_COUL_NEG,
    K_COUL_POS,
    K_KD,
    K_KI,
    K_KP,
    K_LIM_D,
    K_LIM_HARD,
    K_LIM_K,
    K_QDDMAX,
    K_QDMAX,
    K_QMAX,
    K_QMIN,
    K_TAU_MAX,
    K_VISC,
    M_GATE,
    M_HOLD,
    M_SCALE,
    M_SYNC,
    M_TARGET,
    P_AFILTER,
    P_DAMP_MAX,
    P_DT,
    P_EFILTER,
    P_FRIC,
    P_FRIC_ERR,
    P_FRIC_SPEED,
    P_GAIN,
    P_GATE_STEP,
    P_IDEAD,
    P_ILIM,
    P_LIM_BAND,
    P_ORIENT_ERR_MAX,
    P_ORIENT_GAIN,
    P_RHO,
    P_SIGMA_EPS,
    P_SOFT_STEP,
    P_TASK_ACC,
    P_TASK_WACC,
    P_TORQUE_FAULT,
    P_VFILTER,
    TAU_NONFINITE,
    TAU_OK,
    TAU_OUT_OF_RANGE,
    TAU_SATURATED,
    X_EFILT,
    X_EINT,
    X_Q,
    X_QD,
    X_QDDREF,
    X_QDREF,
    X_QREF,
)
from vfkit.robot.resolved_rates import cholesky_shifted, cholesky_solve


@jit
def update_state(enc, offset, X, prm, have_prev):
    """q ← offset + encoders; q̇ ← first-order low-pass of the encoder difference.

    Returns False (and changes nothing) if an encoder reading is not finite."""
    for i in range(X.shape[1]):
        if not np.isfinite(enc[i] + offset[i]):
            return False
    dt = prm[P_DT]
    a = dt / (prm[P_VFILTER] + dt)
    for i in range(X.shape[1]):
        qn = offset[i] + enc[i]
        if have_prev:
            v = X[X_QD, i] + a * ((qn - X[X_Q, i]) / dt - X[X_QD, i])
            # flush what decays below 1e-12 rad/s: subnormal numbers slow every later step
            X[X_QD, i] = v if abs(v) > 1e-12 else 0.0
        X[X_Q, i] = qn
    return True


@jit
def motors_ramps_pd(X, K, Ms, flags, prm, a):
    """Per joint: motor state, torque gate and the commanded acceleration ``a`` (n,).

    - A disabled (or still syncing) joint's q_d slews to the measured q at ≤ q̇_max Δt per
      tick (q_d never jumps); a syncing joint whose q_d has arrived starts its soft start.
    - The soft-start scale m ramps towards its target; ``ready`` marks enabled joints at m = 1.
    - Torque gate: 1 while the brake is released (the motor carries the joint: gravity and
      inverse-dynamics feed-forward act from the first tick); after a brake command it stays
      1 for the brake hold time (the brake engages under a held joint), then ramps to 0.
    - a = q̈_d + m s (K_P e + K_D ė + K_I ∫e) on joints the motor drives (0 elsewhere): the
      soft start and the gain scale s act on the feedback only. The integral runs on ready
      joints at full gain outside the deadband |e| ≤ prm[P_IDEAD], is clamped (anti-windup),
      frozen while the gains ramp and cleared once they are zero or the motor is off.
    """
    step = prm[P_SOFT_STEP]
    s_pd = prm[P_GAIN]
    dt = prm[P_DT]
    lim = prm[P_ILIM]
    dead = prm[P_IDEAD]
    kf = dt / (prm[P_EFILTER] + dt)
    for i in range(X.shape[1]):
        en = flags[F_ENABLED, i]
        if not en or Ms[M_SYNC, i] != 0.0:
            lim_v = K[K_QDMAX, i] * dt
            gap = X[X_Q, i] - X[X_QREF, i]
            X[X_QREF, i] += min(lim_v, max(-lim_v, gap))
            X[X_QDREF, i] = 0.0
            X[X_QDDREF, i] = 0.0
            if en and abs(X[X_Q, i] - X[X_QREF, i]) < 1e-9:
                Ms[M_SYNC, i] = 0.0
                Ms[M_TARGET, i] = 1.0
        m = Ms[M_SCALE, i]
        if m < Ms[M_TARGET, i]:
            m = min(Ms[M_TARGET, i], m + step)
        elif m > Ms[M_TARGET, i]:
            m = max(Ms[M_TARGET, i], m - step)
        Ms[M_SCALE, i] = m
        flags[F_READY, i] = en and m >= 1.0
        driven = not flags[F_BRAKE, i]
        if driven:
            Ms[M_GATE, i] = 1.0
            Ms[M_HOLD, i] = 0.0
        elif Ms[M_HOLD, i] > 0.0:
            Ms[M_HOLD, i] = max(0.0, Ms[M_HOLD, i] - dt)
        else:
            Ms[M_GATE, i] = max(0.0, Ms[M_GATE, i] - prm[P_GATE_STEP])
        e = X[X_QREF, i] - X[X_Q, i]
        X[X_EFILT, i] += kf * (e - X[X_EFILT, i])
        if flags[F_READY, i] and s_pd >= 1.0:
            if abs(e) > dead:
                v = X[X_EINT, i] + e * dt
                X[X_EINT, i] = min(lim, max(-lim, v))
        elif s_pd == 0.0 or not en:
            X[X_EINT, i] = 0.0  # gains fully faded out, or motor off: start afresh
        # else (gains fading in or out): the integral is frozen, its term fades with s
        if en and driven:
            pid = (
                K[K_KP, i] * e
                + K[K_KD, i] * (X[X_QDREF, i] - X[X_QD, i])
                + K[K_KI, i] * X[X_EINT, i]
            )
            a[i] = X[X_QDDREF, i] + m * s_pd * pid
        else:
            a[i] = 0.0  # braked or coasting to a stop: no commanded acceleration


#: The task-space reference stops this far (rad) inside a joint limit (the soft limits' band,
#: ControllerConfig.limit_band's default): braking at q̈_max, the joint lags its reference and
#: overshoots where the reference stops (2 mrad for joint 6 reversing in 50 ms bursts at its
#: limit), so the stop is inside the limit by more than that.
LIMIT_MARGIN = 3e-3


@jit(inline="always")
def _brake_speed(d, a, dt):
    """Largest speed (≥ 0) from which a per-tick deceleration a stops within distance d."""
    if d <= 0.0:
        return 0.0
    h = 0.5 * a * dt
    return -h + np.sqrt(h * h + 2.0 * a * d)


@jit
def finish_torque(X, K, Ms, flags, prm, tau):
    """Friction feed-forward, soft limits, torque gate, guard and saturation, in place on τ.

    τ (from the inverse dynamics) += c (B q̇_d + τ_C) on driven joints, the Coulomb term
    τ_C with the smooth sign tanh((q̇_d + λ e_f) / v_s): along the desired motion, and near
    zero speed towards the low-passed position error e_f (of e = q_d − q, over
    prm[P_EFILTER] s), so that a hold does not stick and slip (λ = prm[P_FRIC_ERR]); as
    the PD gains fade out (gravity compensation, weight 1 − s), soft limits act: a damper
    on the speed towards a limit in excess of the speed that stops (at q̈_max) at a band
    inside it, and a spring past the band; in every mode a stiff spring-damper acts past
    the limit itself (or past q_d where q_d is beyond it); the limit torques ramp in with the
    soft start; then τ_i ← gate_i τ_i. Returns TAU_NONFINITE or
    TAU_OUT_OF_RANGE (|τ_i| above prm[P_TORQUE_FAULT] τ_max,i), else saturates at ±τ_max
    and returns TAU_SATURATED or TAU_OK.
    """
    c = prm[P_FRIC]
    vs = prm[P_FRIC_SPEED]
    lam = prm[P_FRIC_ERR]
    dt = prm[P_DT]
    w_lim = 1.0 - prm[P_GAIN]
    band = prm[P_LIM_BAND]
    n = X.shape[1]
    for i in range(n):
        t = tau[i]
        m = Ms[M_SCALE, i]  # limit torques ramp in with the soft start, as the feedback does
        if flags[F_ENABLED, i] and not flags[F_BRAKE, i]:
            if c != 0.0:
                v = X[X_QDREF, i]
                sg = np.tanh((v + lam * X[X_EFILT, i]) / vs)
                coul = K[K_COUL_POS, i] * sg if sg > 0.0 else -K[K_COUL_NEG, i] * sg
                t += c * (K[K_VISC, i] * v + coul)
            if w_lim > 0.0:
                # soft limits: brake motion towards a limit beyond the speed that stops at
                # the limit band with q̈_max, and a spring past the band
                q = X[X_Q, i]
                qd = X[X_QD, i]
                acc = K[K_QDDMAX, i]
                d_hi = K[K_QMAX, i] - band - q
                d_lo = q - K[K_QMIN, i] - band
                v_hi = _brake_speed(d_hi, acc, dt)
                v_lo = -_brake_speed(d_lo, acc, dt)
                f = 0.0
                if qd > v_hi:
                    f += K[K_LIM_D, i] * (qd - v_hi)
                elif qd < v_lo:
                    f += K[K_LIM_D, i] * (qd - v_lo)
                if d_hi < 0.0:
                    f -= K[K_LIM_K, i] * d_hi
                elif d_lo < 0.0:
                    f += K[K_LIM_K, i] * d_lo
                t -= m * w_lim * f
            # in every mode: a stiff spring-damper past the limit itself (a hand pushing
            # against the PID at a limit) — or past q_d where q_d is already beyond the
            # limit (the joint was pushed there while off); inside the range it never acts
            # (the damper grows with the penetration, so neither term steps the torque)
            q = X[X_Q, i]
            qd = X[X_QD, i]
            kh = K[K_LIM_HARD, i]
            h = K[K_TAU_MAX, i] / kh  # penetration at which the spring reaches τ_max
            hi = max(K[K_QMAX, i], X[X_QREF, i])
            lo = min(K[K_QMIN, i], X[X_QREF, i])
            if q > hi:
                p = q - hi
                t -= m * (kh * p + K[K_LIM_D, i] * max(qd, 0.0) * min(1.0, p / h))
            elif q < lo:
                p = lo - q
                t += m * (kh * p - K[K_LIM_D, i] * min(qd, 0.0) * min(1.0, p / h))
        tau[i] = t * Ms[M_GATE, i]
    fault = prm[P_TORQUE_FAULT]
    for i in range(n):
        if not np.isfinite(tau[i]):
            return TAU_NONFINITE
        if abs(tau[i]) > fault * K[K_TAU_MAX, i]:
            return TAU_OUT_OF_RANGE
    code = TAU_OK
    for i in range(n):
        tm = K[K_TAU_MAX, i]
        if tau[i] > tm:
            tau[i] = tm
            code = TAU_SATURATED
        elif tau[i] < -tm:
            tau[i] = -tm
            code = TAU_SATURATED
    return code


@jit
def screen_twist(tw, v_sat, w_sat, v_rej, w_rej, out):
    """Screen a commanded twist (6,) into ``out``: 1 if a component is not finite, 2 if
    |v| > v_rej or |ω| > w_rej (``out`` zero: the slave holds), else 0 with |v| ≤ v_sat and
    |ω| ≤ w_sat by scaling each part (its direction kept)."""
    for i in range(6):
        if not np.isfinite(tw[i]):
            out[:] = 0.0
            return 1
    v = np.sqrt(tw[0] * tw[0] + tw[1] * tw[1] + tw[2] * tw[2])
    w = np.sqrt(tw[3] * tw[3] + tw[4] * tw[4] + tw[5] * tw[5])
    if v > v_rej or w > w_rej:
        out[:] = 0.0
        return 2
    kv = v_sat / v if v > v_sat else 1.0
    kw = w_sat / w if w > w_sat else 1.0
    for i in range(3):
        out[i] = kv * tw[i]
        out[3 + i] = kw * tw[3 + i]
    return 0


@jit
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


@jit
def exp_rotation(wx, wy, wz, R_in, R_out):
    """R_out = exp([w]×) · R_in (Rodrigues' formula, series near θ = 0); R_out may be R_in."""
    th2 = wx * wx + wy * wy + wz * wz
    if th2 < 1e-12:
        A = 1.0 - th2 / 6.0
        B = 0.5 - th2 / 24.0
    else:
        th = np.sqrt(th2)
        A = np.sin(th) / th
        B = (1.0 - np.cos(th)) / th2
    E = np.empty((3, 3))
    E[0, 0] = 1.0 - B * (wy * wy + wz * wz)
    E[1, 1] = 1.0 - B * (wx * wx + wz * wz)
    E[2, 2] = 1.0 - B * (wx * wx + wy * wy)
    E[0, 1] = -A * wz + B * wx * wy
    E[1, 0] = A * wz + B * wx * wy
    E[0, 2] = A * wy + B * wx * wz
    E[2, 0] = -A * wy + B * wx * wz
    E[1, 2] = -A * wx + B * wy * wz
    E[2, 1] = A * wx + B * wy * wz
    tmp = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            tmp[i, j] = E[i, 0] * R_in[0, j] + E[i, 1] * R_in[1, j] + E[i, 2] * R_in[2, j]
    for i in range(3):  # element-wise: a slice copy would compile numba's shape-error text
        for j in range(3):
            R_out[i, j] = tmp[i, j]


@jit
def sr_inverse_damped(J, x, rho, eps, lam_max, v, out):
    """Singularity-robust inverse q̇ = Jᵀ (J Jᵀ + (ρ + λ²) I)⁻¹ ẋ with a variable damping
    λ² = λ_max² (1 − (σ_min/ε)²) for σ_min < ε, else 0 (damped least squares with the
    damping scheduled on the smallest singular value: Nakamura & Hanafusa 1986,
    Chiaverini 1997). Far from singularities this is exactly eq. II.7.  # eq. II.7

    σ_min² is the smallest eigenvalue of J Jᵀ, tracked by two steps of inverse iteration
    from the unit vector ``v`` (m,) (the previous tick's estimate, updated in place) and
    its Rayleigh quotient. Writes ``out`` (n,); returns the σ_min estimate.
    """
    m, n = J.shape
    A = np.empty((m, m))
    for i in range(m):
        for j in range(i + 1):
            acc = 0.0
            for k in range(n):
                acc += J[i, k] * J[j, k]
            A[i, j] = acc
            A[j, i] = acc
    r = max(rho, 1e-12)
    L = np.empty((m, m))
    cholesky_shifted(A, r, L)  # one factorisation for both inverse-iteration steps
    y = np.empty(m)
    for _ in range(2):  # inverse iteration on J Jᵀ + r I
        cholesky_solve(L, v, y)
        nrm = 0.0
        for i in range(m):
            nrm += y[i] * y[i]
        nrm = np.sqrt(nrm)
        if not nrm > 0.0 or not np.isfinite(nrm):
            break
        for i in range(m):
            v[i] = y[i] / nrm
    mu = 0.0  # Rayleigh quotient vᵀ A v ≥ λ_min
    for i in range(m):
        acc = 0.0
        for j in range(m):
            acc += A[i, j] * v[j]
        mu += v[i] * acc
    smin = np.sqrt(max(mu, 0.0))
    lam2 = 0.0
    if smin < eps:
        q = smin / eps
        lam2 = lam_max * lam_max * (1.0 - q * q)
    if lam2 > 0.0:  # near a singularity: refactor with the damping (else L serves, eq. II.7)
        cholesky_shifted(A, max(rho + lam2, 1e-12), L)
    cholesky_solve(L, x, y)
    for k in range(n):  # q̇ = Jᵀ z
        acc = 0.0
        for i in range(m):
            acc += J[i, k] * y[i]
        out[k] = acc
    return smin


@jit
def shape_rates(qd_new, X, K, dt, tau_a):
    """Joint rates of the task-space planner, then q_d ← q_d + q̇_d Δt.  # eq. II.8

    In order: uniform scaling so |q̇_i| ≤ q̇_max,i (the direction of the motion is kept);
    uniform scaling of the change from the last tick's q̇_d so |Δq̇_i| ≤ q̈_max,i Δt; per
    joint, braking before a limit (|q̇_i| ≤ the speed that stops at the limit with
    deceleration q̈_max,i); then the step, clamped into the limits. Writes X's q_d, q̇_d and
    q̈_d (the rate change over Δt, bounded by the scaling, low-passed with time constant
    ``tau_a``: the acceleration feed-forward);
    returns True if a limit bound the rate.
    """
    n = X.shape[1]
    r = 1.0
    for i in range(n):
        r = max(r, abs(qd_new[i]) / K[K_QDMAX, i])
    r2 = 1.0
    for i in range(n):
        r2 = max(r2, abs(qd_new[i] / r - X[X_QDREF, i]) / (K[K_QDDMAX, i] * dt))
    hit = False
    ka = dt / (tau_a + dt)
    for i in range(n):
        prev = X[X_QDREF, i]
        v = prev + (qd_new[i] / r - prev) / r2
        # the reference brakes to stop LIMIT_MARGIN inside a limit: the joint, lagging it,
        # then stops within the limit instead of overshooting a reference that stops on it
        a = K[K_QDDMAX, i]
        q = X[X_QREF, i]
        v_hi = _brake_speed(K[K_QMAX, i] - LIMIT_MARGIN - q, a, dt)
        v_lo = -_brake_speed(q - K[K_QMIN, i] - LIMIT_MARGIN, a, dt)
        if v > v_hi:
            v = v_hi
            hit = True
        elif v < v_lo:
            v = v_lo
            hit = True
        qn = q + v * dt  # eq. II.8
        if q <= K[K_QMAX, i] and qn > K[K_QMAX, i]:  # never steps past a limit (a q_d
            qn = K[K_QMAX, i]  # already past one, e.g. pushed there, only moves inwards)
        elif q >= K[K_QMIN, i] and qn < K[K_QMIN, i]:
            qn = K[K_QMIN, i]
        v = (qn - q) / dt
        # acceleration feed-forward: the (bounded) rate change, low-passed over tau_a
        X[X_QDDREF, i] += ka * ((v - prev) / dt - X[X_QDDREF, i])
        X[X_QDREF, i] = v
        X[X_QREF, i] = qn
    return hit


@jit(inline="always")
def task_rates(J, T, tw_d, tw_prev, R_ref, X, prm, diag, v_min, qd):
    """Task space after the fixture: the filtered twist ``tw_d`` (6,), slew-limited from the
    previous tick's ``tw_prev`` (task-space acceleration limits: no velocity steps when a
    mode or fixture changes; a non-finite twist commands a stop); the reference orientation
    R_ref integrated with the slewed angular velocity and kept within prm[P_ORIENT_ERR_MAX]
    of the measured one (it never runs away when the arm cannot follow); the twist plus the
    orientation feedback k_o log(R_ref R_cᵀ) (eqs. II.2-II.3) through the singularity-robust
    inverse (eq. II.7) and the joint rate, acceleration and limit shaping (eq. II.8); then
    the motor ramps and PID acceleration of :func:`motors_ramps_pd`. This part writes the
    joint rates ``qd`` (n,) before their shaping (:func:`task_apply` does the rest).

    diag (4,) receives σ_min, 1.0 if a joint limit bound the rates (else 0), the
    orientation error fed back (rad), and 1.0 if ``tw_d`` was not finite (else 0); v_min
    (6,) is the SR inverse's singular-direction estimate (state kept across ticks).
    """
    dt = prm[P_DT]
    bad = False
    for i in range(6):
        if not np.isfinite(tw_d[i]):
            bad = True
    x = np.empty(6)
    for i in range(6):
        lim = (prm[P_TASK_ACC] if i < 3 else prm[P_TASK_WACC]) * dt
        target = 0.0 if bad else tw_d[i]
        v = tw_prev[i] + min(lim, max(-lim, target - tw_prev[i]))
        tw_prev[i] = v
        x[i] = v
    exp_rotation(x[3] * dt, x[4] * dt, x[5] * dt, R_ref, R_ref)
    w_fb = np.empty(3)
    rotation_error(R_ref, T, w_fb)  # eqs. II.2-II.3
    e = np.sqrt(w_fb[0] * w_fb[0] + w_fb[1] * w_fb[1] + w_fb[2] * w_fb[2])
    emax = prm[P_ORIENT_ERR_MAX]
    if e > emax:
        k = emax / e
        for i in range(3):
            w_fb[i] *= k
        for i in range(3):  # R_c into R_ref: exp_rotation then compiles for one layout only
            for j in range(3):
                R_ref[i, j] = T[i, j]
        exp_rotation(w_fb[0], w_fb[1], w_fb[2], R_ref, R_ref)
        e = emax
    for i in range(3):
        x[3 + i] += prm[P_ORIENT_GAIN] * w_fb[i]
    eps, lam = prm[P_SIGMA_EPS], prm[P_DAMP_MAX]
    diag[0] = sr_inverse_damped(J, x, prm[P_RHO], eps, lam, v_min, qd)  # eq. II.7
    diag[2] = e
    diag[3] = 1.0 if bad else 0.0


@jit(inline="always")
def task_apply(qd, X, K, Ms, flags, prm, a, diag):
    """The rest of :func:`task_finish` after :func:`task_rates`: the joint rates ``qd``
    shaped and integrated (eq. II.8, diag[1]), then the motor ramps and PID acceleration."""
    diag[1] = 1.0 if shape_rates(qd, X, K, prm[P_DT], prm[P_AFILTER]) else 0.0
    motors_ramps_pd(X, K, Ms, flags, prm, a)


@jit
def task_finish(J, T, tw_d, tw_prev, R_ref, X, K, Ms, flags, prm, a, diag, v_min):
    """:func:`task_rates` then :func:`task_apply` (see them): the task space after the
    fixture's twist ``tw_d`` (6,), in one call."""
    qd = np.empty(X.shape[1])
    task_rates(J, T, tw_d, tw_prev, R_ref, X, prm, diag, v_min, qd)
    task_apply(qd, X, K, Ms, flags, prm, a, diag)
