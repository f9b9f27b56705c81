"""The controller's tick in three compiled stages on its workspace W (one float64 buffer,
``vfkit.control._layout.W_BLOCKS``): each stage is one call from Python, passing W instead
of a dozen arrays, around Pinocchio's Jacobian and RNEA. The arithmetic is in
:mod:`vfkit.control._kernels`.
"""

from __future__ import annotations

from vfkit._jit import jit
from vfkit.control._kernels import (
    finish_torque,
    motors_ramps_pd,
    screen_twist,
    task_apply,
    task_rates,
    update_state,
)
from vfkit.control._layout import (
    K_ROWS,
    M_ROWS,
    P_SIZE,
    P_VREJ,
    P_VSAT,
    P_WREJ,
    P_WSAT,
    TASK_BAD_TWIST,
    TASK_LAW_REFUSED,
    X_ROWS,
)
from vfkit.fixtures._kernels import curve_law, plane_law, within_law


@jit(inline="always")
def ws_views(W, n):
    """The workspace W (``_layout.ws_size(n)``,) cut into its arrays, as views, in the order
    of ``_layout.W_BLOCKS``: X, K, Ms, prm, a, tau, offset, tw_raw, tw, tw_d, tw_prev, R_ref,
    task_diag, v_min, force, diag, qd_cmd."""
    o = 0
    X = W[o : o + X_ROWS * n].reshape((X_ROWS, n))
    o += X_ROWS * n
    K = W[o : o + K_ROWS * n].reshape((K_ROWS, n))
    o += K_ROWS * n
    Ms = W[o : o + M_ROWS * n].reshape((M_ROWS, n))
    o += M_ROWS * n
    prm = W[o : o + P_SIZE]
    o += P_SIZE
    a = W[o : o + n]
    tau = W[o + n : o + 2 * n]
    offset = W[o + 2 * n : o + 3 * n]
    o += 3 * n
    tw_raw = W[o : o + 6]
    tw = W[o + 6 : o + 12]
    tw_d = W[o + 12 : o + 18]
    tw_prev = W[o + 18 : o + 24]
    o += 24
    R_ref = W[o : o + 9].reshape((3, 3))
    o += 9
    task_diag = W[o : o + 4]
    v_min = W[o + 4 : o + 10]
    force = W[o + 10 : o + 13]
    diag = W[o + 13 : o + 17]
    qd_cmd = W[o + 17 : o + 17 + n]
    return (X, K, Ms, prm, a, tau, offset, tw_raw, tw, tw_d, tw_prev, R_ref, task_diag, v_min,
            force, diag, qd_cmd)  # fmt: skip


@jit
def tick_begin(enc, W, have_prev, master):
    """The tick's first stage: :func:`update_state` from the encoders ``enc`` (n,); then,
    in task space, the master's twist: ``master`` 1 screens the twist copied into tw_raw
    into tw (:func:`screen_twist` with prm's limits), 0 (no twist) zeroes tw, −1 (not in
    task space) leaves the twists alone. Returns −1 (nothing changed) if an encoder reading
    is not finite, else the screen's code (0 when nothing was screened)."""
    X, _, _, prm, _, _, offset, tw_raw, tw, _, _, _, _, _, _, _, _ = ws_views(W, enc.shape[0])
    if not update_state(enc, offset, X, prm, have_prev):
        return -1
    if master == 1:
        return screen_twist(tw_raw, prm[P_VSAT], prm[P_WSAT], prm[P_VREJ], prm[P_WREJ], tw)
    if master == 0:
        tw[:] = 0.0
    return 0


@jit
def task_step(J, T, W, flags, driven, law):
    """Task space after the fixture's law (``law``: one is on and wrote tw_d and diag):
    :func:`task_rates_step`, then :func:`task_apply_step` on its joint rates. Returns the
    bits TASK_LAW_REFUSED (the law gave status 0) and TASK_BAD_TWIST (its twist was not
    finite: a stop was commanded, the force feedback zeroed)."""
    rc = task_rates_step(J, T, W, flags, driven, law)
    task_apply_step(W, flags)
    return rc


@jit
def task_rates_step(J, T, W, flags, driven, law):
    """The task step up to the joint rates, into W's qd_cmd (:func:`task_rates`): on tw_d
    where an operator drove the tick (``driven``) and a law is on, else on tw (undriven,
    the arm holds: the law's correction terms do not move it). Returns task_step's bits."""
    n = J.shape[1]
    X, _, _, prm, _, _, _, _, tw, tw_d, tw_prev, R_ref, task_diag, v_min, force, diag, qd = (
        ws_views(W, n)
    )
    rc = 0
    if law and diag[0] == 0.0:
        rc |= TASK_LAW_REFUSED
    src = tw_d if law and driven else tw
    task_rates(J, T, src, tw_prev, R_ref, X, prm, task_diag, v_min, qd)
    if task_diag[3] != 0.0:
        rc |= TASK_BAD_TWIST
        force[:] = 0.0
    return rc


@jit
def task_apply_step(W, flags):
    """The rest of the task step (:func:`task_apply`): W's joint rates qd_cmd shaped and
    integrated (eq. II.8), the motor ramps and the PID acceleration."""
    X, K, Ms, prm, a, _, _, _, _, _, _, _, task_diag, _, _, _, qd = ws_views(W, flags.shape[1])
    task_apply(qd, X, K, Ms, flags, prm, a, task_diag)


@jit
def joint_step(W, flags):
    """Joint space's compiled part: :func:`motors_ramps_pd` on W's arrays."""
    X, K, Ms, prm, a, _, _, _, _, _, _, _, _, _, _, _, _ = ws_views(W, flags.shape[1])
    motors_ramps_pd(X, K, Ms, flags, prm, a)


@jit
def tick_finish(W, flags, tau_id):
    """The tick's last stage: τ ← the inverse dynamics' ``tau_id`` (n,), then
    :func:`finish_torque` on it (its return code)."""
    X, K, Ms, prm, _, tau, _, _, _, _, _, _, _, _, _, _, _ = ws_views(W, tau_id.shape[0])
    tau[:] = tau_id
    return finish_torque(X, K, Ms, flags, prm, tau)


# The built-in laws inside the task step (Fixture.loop_law): the law on the tool position
# T[:3, 3] and the screened twist into tw_d, force and diag, then task_step, in one call.


@jit
def task_plane(J, T, W, flags, driven, G):
    """:func:`task_step` after the plane law (eq. II.30) of a PlaneFixture's ``G``."""
    _, _, _, _, _, _, _, _, tw, tw_d, _, _, _, _, force, diag, _ = ws_views(W, J.shape[1])
    plane_law(T[:3, 3], tw, G, tw_d, force, diag)
    return task_step(J, T, W, flags, driven, True)


@jit
def task_curve(J, T, W, flags, driven, G, F, Iv, hint, S, Wl):
    """:func:`task_step` after the curve law (eq. II.32) of a CurveFixture's arrays."""
    _, _, _, _, _, _, _, _, tw, tw_d, _, _, _, _, force, diag, _ = ws_views(W, J.shape[1])
    hint[0] = curve_law(T[:3, 3], tw, G, F, Iv, hint[0], S, Wl, tw_d, force, diag)
    return task_step(J, T, W, flags, driven, True)


@jit
def task_within(J, T, W, flags, driven, G, F, Iv, C, hint, S, Wl):
    """:func:`task_step` after the stay-within law (eqs. II.33-II.34) of a
    WithinCurveFixture's arrays."""
    _, _, _, _, _, _, _, _, tw, tw_d, _, _, _, _, force, diag, _ = ws_views(W, J.shape[1])
    hint[0] = within_law(T[:3, 3], tw, G, F, Iv, C, hint[0], S, Wl, tw_d, force, diag)
    return task_step(J, T, W, flags, driven, True)


#: Fixture.loop_law's names → the task step that runs that law inside it.
LOOP_LAWS = {"plane": task_plane, "curve": task_curve, "within": task_within}
