"""Resolved-rates inverse kinematics, seed Section II.2 (eqs. II.1-II.8).

One step maps the pose error to a desired twist with the λ/ε speed ramp, through the
singularity-robust inverse, to joint rates, and integrates them over Δt with joint-speed
and joint-limit handling. The orientation error uses the matrix logarithm of
R_e = R_d R_cᵀ (``pinocchio.log3``), which stays accurate at θ_e → 0 and θ_e → π where the
axis formula of eq. II.3 divides by sin θ_e = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from vfkit._checks import as_matrix, as_vector, positive
from vfkit._jit import jit


@dataclass(frozen=True)
class RRParams:
    """Resolved-rates settings (SI). Speeds ramp from *_min at ε to *_max at λ·ε.

    These defaults are the control tick's; :func:`solve_ik` lays the fields that differ
    from them over its own :data:`IK_PARAMS` (:func:`ik_params`).
    """

    v_max: float = 0.25  # m/s, linear speed beyond η_p = λ ε_p
    v_min: float = 0.002  # m/s, linear speed at δ_p = ε_p
    w_max: float = 1.0  # rad/s, angular speed beyond η_ξ = λ ε_ξ
    w_min: float = 0.01  # rad/s, angular speed at δ_ξ = ε_ξ
    eps_p: float = 1e-4  # m, position tolerance ε_p
    eps_xi: float = 1e-3  # rad, orientation tolerance ε_ξ
    lam: float = 10.0  # λ > 1
    rho: float = 1e-6  # damping ρ of the singularity-robust inverse (m²)

    def __post_init__(self) -> None:
        for name in ("v_max", "v_min", "w_max", "w_min", "eps_p", "eps_xi"):
            positive(getattr(self, name), name)
        positive(self.rho, "rho", allow_zero=True)
        if not self.lam > 1.0:
            raise ValueError(f"lam must be > 1 (eqs. II.5-II.6), got {self.lam}")
        if self.v_min > self.v_max or self.w_min > self.w_max:
            raise ValueError("v_min must be <= v_max and w_min <= w_max")

    def packed(self) -> np.ndarray:
        return np.array(
            [
                self.v_max,
                self.v_min,
                self.w_max,
                self.w_min,
                self.eps_p,
                self.eps_xi,
                self.lam,
                self.rho,
            ]
        )


#: Settings :func:`solve_ik` runs with: the control tick's RRParams with faster speeds (an IK
#: solve is not a motion, its speeds only size the steps).
IK_PARAMS = RRParams(v_max=1.0, w_max=3.0)
_RR_DEFAULTS = RRParams()


def ik_params(params: RRParams | None) -> RRParams:
    """The settings :func:`solve_ik` uses: :data:`IK_PARAMS` with every field of ``params``
    that differs from the RRParams default laid over it (``dataclasses.replace``), so
    ``RRParams(eps_p=1e-5)`` keeps ik's speeds. A speed equal to the RRParams default
    (v_max = 0.25 m/s, w_max = 1.0 rad/s) therefore reads as "not given"."""
    if params is None:
        return IK_PARAMS
    changes = {
        f.name: getattr(params, f.name)
        for f in fields(RRParams)
        if getattr(params, f.name) != getattr(_RR_DEFAULTS, f.name)
    }
    return replace(IK_PARAMS, **changes)


def desired_pose(T_desired: object, name: str = "T_desired") -> np.ndarray:
    """``T_desired`` as a finite (4, 4) float64 rigid pose (C order), else ValueError."""
    T_d = as_matrix(T_desired, (4, 4), name)
    R = T_d[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0.0:
        raise ValueError(f"{name} rotation part must be orthonormal with det +1 (R Rᵀ = I to 1e-6)")
    if np.any(np.abs(T_d[3] - [0.0, 0.0, 0.0, 1.0]) > 1e-12):
        raise ValueError(f"{name} bottom row must be [0, 0, 0, 1], got {T_d[3].tolist()}")
    return np.ascontiguousarray(T_d)


class RRStep(NamedTuple):
    q: np.ndarray  # (n,) joint values after the step (rad)
    qd: np.ndarray  # (n,) joint rates applied (rad/s)
    delta_p: float  # position error before the step (m), eq. II.1
    delta_xi: float  # orientation error before the step (rad), eq. II.4
    at_limit: bool  # a joint was clamped to its limit


class IKResult(NamedTuple):
    q: np.ndarray  # (n,) joint values
    converged: bool  # δ_p ≤ ε_p and δ_ξ ≤ ε_ξ
    delta_p: float  # residual position error (m)
    delta_xi: float  # residual orientation error (rad)
    iterations: int


def orientation_error(R_c: np.ndarray, R_d: np.ndarray) -> np.ndarray:
    """Rotation vector θ_e m̂_e (3,) of R_e = R_d R_cᵀ.  # eqs. II.2-II.3"""
    return pin.log3(R_d @ R_c.T)  # eq. II.2; log3 = eq. II.3 without the 1/sin θ singularity


@jit(inline="always")
def _ramp(delta, eps, lam, vmax, vmin, dt):
    """Speed of eqs. II.5/II.6, zero inside ε, never overshooting in one Δt."""
    if delta <= eps:
        return 0.0
    if delta / eps > lam:
        s = vmax  # eq. II.5 first case
    else:
        s = (vmax - vmin) / (eps * (lam - 1.0)) * (delta - eps) + vmin  # eq. II.5 ramp
    return min(s, delta / dt)


@jit(inline="always")
def cholesky_shifted(A, r, L):
    """L Lᵀ = A + r I for a symmetric positive semi-definite A (m, m) (its lower triangle
    is read), r > 0; L (m, m) lower triangular is written."""
    m = A.shape[0]
    for j in range(m):
        d = A[j, j] + r
        for k in range(j):
            d -= L[j, k] * L[j, k]
        d = np.sqrt(d if d > 0.0 else 1e-300)
        L[j, j] = d
        for i in range(j + 1, m):
            acc = A[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / d


@jit(inline="always")
def cholesky_solve(L, x, out):
    """Solve L Lᵀ out = x with L from :func:`cholesky_shifted`."""
    m = L.shape[0]
    for i in range(m):  # L y = x
        acc = x[i]
        for k in range(i):
            acc -= L[i, k] * out[k]
        out[i] = acc / L[i, i]
    for i in range(m - 1, -1, -1):  # Lᵀ z = y
        acc = out[i]
        for k in range(i + 1, m):
            acc -= L[k, i] * out[k]
        out[i] = acc / L[i, i]


@jit
def sr_inverse_apply(J, x, rho):
    """q̇ = Jᵀ (J Jᵀ + ρ I)⁻¹ ẋ  for J (m, n), ẋ (m,).  # eq. II.7

    J Jᵀ + ρ I is symmetric positive (semi)definite: it is solved by a Cholesky
    factorisation, with ρ raised to 1e-12 · trace(J Jᵀ) at least so that an exactly
    singular J (ρ = 0) still gives finite rates instead of an exception in the loop.
    """
    m, n = J.shape
    A = np.empty((m, m))
    tr = 0.0
    for i in range(m):
        for j in range(i + 1):
            acc = 0.0
            for k in range(n):
                acc += J[i, k] * J[j, k]
            A[i, j] = acc
        tr += A[i, i]
    r = max(rho, 1e-12 * tr + 1e-300)
    L = np.empty((m, m))
    cholesky_shifted(A, r, L)
    y = np.empty(m)
    cholesky_solve(L, x, y)
    qd = np.zeros(n)
    for k in range(n):  # q̇ = Jᵀ z
        acc = 0.0
        for i in range(m):
            acc += J[i, k] * y[i]
        qd[k] = acc
    return qd  # eq. II.7


@jit
def _integrate(q, qd, dt, q_min, q_max, qd_max, out_q, out_qd):
    """q_i = q_{i−1} + q̇ Δt with uniform speed scaling and limit clamping.  # eq. II.8"""
    scale = 1.0
    for i in range(q.shape[0]):
        r = abs(qd[i]) / qd_max[i]
        if r > scale:
            scale = r
    hit = False
    for i in range(q.shape[0]):
        v = qd[i] / scale
        qi = q[i] + v * dt  # eq. II.8
        if qi > q_max[i]:
            qi = q_max[i]
            hit = True
        elif qi < q_min[i]:
            qi = q_min[i]
            hit = True
        out_qd[i] = (qi - q[i]) / dt
        out_q[i] = qi
    return hit


@jit
def _pose_step(q, T_c, T_d, J, w_e, prm, dt, q_min, q_max, qd_max, out_q, out_qd):
    dpx = T_d[0, 3] - T_c[0, 3]
    dpy = T_d[1, 3] - T_c[1, 3]
    dpz = T_d[2, 3] - T_c[2, 3]
    dp = np.sqrt(dpx * dpx + dpy * dpy + dpz * dpz)  # eq. II.1
    dxi = np.sqrt(w_e[0] * w_e[0] + w_e[1] * w_e[1] + w_e[2] * w_e[2])  # eq. II.4 (θ_e)
    x = np.zeros(6)
    v = _ramp(dp, prm[4], prm[6], prm[0], prm[1], dt)
    if v > 0.0:
        x[0] = v * dpx / dp  # eq. II.5, n̂ = (p_d − p_c)/|p_d − p_c|
        x[1] = v * dpy / dp
        x[2] = v * dpz / dp
    w = _ramp(dxi, prm[5], prm[6], prm[2], prm[3], dt)
    if w > 0.0:
        x[3] = w * w_e[0] / dxi  # eq. II.6 along m̂_e
        x[4] = w * w_e[1] / dxi
        x[5] = w * w_e[2] / dxi
    qd = _limited_rates(q, J, x, prm[7], dt, q_min, q_max)  # eq. II.7
    hit = _integrate(q, qd, dt, q_min, q_max, qd_max, out_q, out_qd)  # eq. II.8
    return dp, dxi, hit


@jit
def _limited_rates(q, J, x, rho, dt, q_min, q_max):
    """Eq. II.7 with joint limits: a joint that would cross its limit in Δt is given the rate
    that lands it on the limit, and the other joints are re-solved for the rest of ẋ."""
    n = q.shape[0]
    Jm = J.copy()
    xr = x.copy()
    fixed = np.zeros(n, dtype=np.bool_)
    fixed_rate = np.zeros(n)
    qd = sr_inverse_apply(Jm, xr, rho)  # eq. II.7
    for _ in range(n):
        changed = False
        for i in range(n):
            if fixed[i]:
                continue
            nxt = q[i] + qd[i] * dt
            lim = q_max[i] if nxt > q_max[i] else (q_min[i] if nxt < q_min[i] else np.nan)
            if not np.isnan(lim):
                fixed[i] = True
                fixed_rate[i] = (lim - q[i]) / dt
                for r in range(6):
                    xr[r] -= Jm[r, i] * fixed_rate[i]
                    Jm[r, i] = 0.0
                changed = True
        if not changed:
            break
        qd = sr_inverse_apply(Jm, xr, max(rho, 1e-9))
    for i in range(n):
        if fixed[i]:
            qd[i] = fixed_rate[i]
    return qd


def rr_step(
    robot,
    q: np.ndarray,
    T_desired: np.ndarray,
    dt: float,
    params: RRParams | None = None,
    _prm: np.ndarray | None = None,
) -> RRStep:
    """One resolved-rates step from q (n,) towards the pose T_desired (4, 4) over dt (s)."""
    prm = _prm if _prm is not None else (params or RRParams()).packed()
    T_c, J = robot.fk_jacobian(q)
    w_e = pin.log3(T_desired[:3, :3] @ T_c[:3, :3].T)  # eqs. II.2-II.3
    out_q = np.empty(robot.n)
    out_qd = np.empty(robot.n)
    dp, dxi, hit = _pose_step(
        q, T_c, T_desired, J, w_e, prm, dt, robot.q_min, robot.q_max, robot.qd_max, out_q, out_qd
    )
    return RRStep(out_q, out_qd, dp, dxi, hit)


def twist_step(
    robot, q: np.ndarray, twist: np.ndarray, dt: float, rho: float = 1e-6
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Joint values and rates after applying a desired twist (6,) for dt.  # eqs. II.7-II.8"""
    _, J = robot.fk_jacobian(q)
    qd = sr_inverse_apply(J, np.ascontiguousarray(twist, dtype=np.float64), rho)
    out_q = np.empty(robot.n)
    out_qd = np.empty(robot.n)
    hit = _integrate(q, qd, dt, robot.q_min, robot.q_max, robot.qd_max, out_q, out_qd)
    return out_q, out_qd, hit


def solve_ik(
    robot,
    T_desired: object,
    q0: object | None = None,
    params: RRParams | None = None,
    max_iter: int = 5000,
    dt: float = 0.01,
    stall_iter: int = 200,
) -> IKResult:
    """Iterate :func:`rr_step` from q0 (n,) rad until δ_p ≤ ε_p and δ_ξ ≤ ε_ξ (Figure II.3).

    ``q0=None`` starts from zeros clipped into the joint limits. ``params`` is merged onto
    :data:`IK_PARAMS` by :func:`ik_params` (fields left at the RRParams defaults take ik's).
    Stops with ``converged=False`` after ``max_iter`` steps, or when the error has not
    improved for ``stall_iter`` steps (an unreachable pose, a joint limit in the way).
    """
    T_d = desired_pose(T_desired)
    if q0 is None:
        q = np.clip(np.zeros(robot.n), robot.q_min, robot.q_max)
    else:
        q = as_vector(q0, robot.n, "q0").copy()
    if max_iter < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter}")
    positive(dt, "dt")
    p = ik_params(params)
    T_c = robot.fk(q)
    dp = float(np.linalg.norm(T_d[:3, 3] - T_c[:3, 3]))  # eq. II.1
    dxi = float(np.linalg.norm(orientation_error(T_c[:3, :3], T_d[:3, :3])))  # eq. II.3
    if dp <= p.eps_p and dxi <= p.eps_xi:  # q0 is already there (a closed-form seed)
        return IKResult(q, True, dp, dxi, 0)
    prm = p.packed()
    best = np.inf
    since = 0
    for it in range(max_iter):
        step = rr_step(robot, q, T_d, dt, _prm=prm)
        if step.delta_p <= p.eps_p and step.delta_xi <= p.eps_xi:
            return IKResult(q, True, step.delta_p, step.delta_xi, it)
        score = step.delta_p / p.eps_p + step.delta_xi / p.eps_xi
        if score < best * (1.0 - 1e-3):
            best = score
            since = 0
        else:
            since += 1
            if since >= stall_iter:
                return IKResult(q, False, step.delta_p, step.delta_xi, it)
        q = step.q
    T_c = robot.fk(q)
    dp = float(np.linalg.norm(T_d[:3, 3] - T_c[:3, 3]))
    dxi = float(np.linalg.norm(orientation_error(T_c[:3, :3], T_d[:3, :3])))
    return IKResult(q, dp <= p.eps_p and dxi <= p.eps_xi, dp, dxi, max_iter)
