import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from vfkit.robot import (
    IK_PARAMS,
    DHLink,
    RRParams,
    SerialArm,
    dh_chain,
    literature_puma560,
    orientation_error,
    plan_joint_move,
    puma560,
    puma_ik,
    quintic_duration,
    rr_step,
    solve_ik,
    twist_step,
)
from vfkit.robot.dh import INERTIA_MARGIN, inertia_margin, physical_inertia
from vfkit.robot.export import to_mjcf, to_urdf
from vfkit.robot.puma import SEED_DH, seed_frame_map
from vfkit.robot.resolved_rates import _ramp, ik_params, sr_inverse_apply

ROBOT = puma560()
joints = arrays(np.float64, 6, elements=st.floats(-3, 3, allow_nan=False))


def wrap_pi(x):
    return (np.asarray(x) + np.pi) % (2 * np.pi) - np.pi


def in_limits(q, margin=0.2):
    return np.clip(q, ROBOT.q_min + margin, ROBOT.q_max - margin)


# ------------------------------------------------------------------ kinematics


def test_table_iii1_is_the_kinematic_model():
    for link, (d, a, al) in zip(ROBOT.links, SEED_DH, strict=True):
        assert (link.d, link.a, link.alpha) == (d, a, al)
    # q = 0: frame 6 over the table, flange pointing down (0.6718 − 0.4331 − 0.0558 m high)
    T = ROBOT.fk(np.zeros(6))
    assert np.allclose(T[:3, 3], [0.4318 - 0.0203, -0.1501, 0.6718 - 0.4331 - 0.0558])
    assert np.allclose(T[:3, 2], [0, 0, -1])


@given(joints)
def test_pinocchio_fk_equals_dh_product_eq_III2(q):
    assert np.allclose(ROBOT.fk(q), dh_chain(ROBOT.links, q)[-1], atol=1e-12)


@given(joints)
def test_jacobian_matches_finite_differences(q):
    J = ROBOT.jacobian(q)
    T = ROBOT.fk(q)
    h = 1e-7
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        T2 = ROBOT.fk(q + dq)
        v = (T2[:3, 3] - T[:3, 3]) / h
        w = pin.log3(T2[:3, :3] @ T[:3, :3].T) / h
        assert np.allclose(J[:3, i], v, atol=1e-5)
        assert np.allclose(J[3:, i], w, atol=1e-5)
    T3, J3 = ROBOT.fk_jacobian(q)
    assert np.allclose(T3, T) and np.allclose(J3, J)


def test_bad_joint_vector_is_refused():
    with pytest.raises(ValueError, match=r"q must be 6 finite numbers, got shape \(5,\)"):
        ROBOT.fk(np.zeros(5))


# every public method taking joint vectors: (name, argument names)
JOINT_METHODS = [
    ("fk", ("q",)),
    ("jacobian", ("q",)),
    ("fk_jacobian", ("q",)),
    ("frames", ("q",)),
    ("inverse_dynamics", ("q", "qd", "qdd")),
    ("gravity", ("q",)),
    ("mass_matrix", ("q",)),
    ("nonlinear_effects", ("q", "qd")),
    ("friction", ("qd",)),
    ("within_limits", ("q",)),
]


@pytest.mark.parametrize(("method", "names"), JOINT_METHODS)
def test_joint_methods_take_lists_and_name_the_bad_argument(method, names):
    f = getattr(ROBOT, method)
    q = [0.1, 0.4, 0.5, 0.3, 0.6, 0.2]
    ref = f(*[np.array(q)] * len(names))
    for form in (q, tuple(q)):
        got = f(*[form] * len(names))
        if isinstance(ref, tuple | list):
            assert all(np.allclose(a, b) for a, b in zip(got, ref, strict=True))
        else:
            assert np.allclose(got, ref)
    for k, name in enumerate(names):
        args = [list(q) for _ in names]
        args[k] = q[:5]
        with pytest.raises(
            ValueError, match=rf"^{name} must be 6 finite numbers, got shape \(5,\)$"
        ):
            f(*args)
        for bad in (np.nan, np.inf, -np.inf):
            args[k] = np.array(q)
            args[k][2] = bad
            with pytest.raises(
                ValueError, match=rf"^{name} contains a non-finite value at index 2$"
            ):
                f(*args)
        args[k] = "abc"
        with pytest.raises(ValueError, match=rf"^{name} must be 6 finite numbers, got str$"):
            f(*args)


def test_fk_jacobian_accepts_any_real_vector_and_refuses_non_finite():
    q = np.array([0.1, 0.4, 0.5, 0.3, 0.6, 0.2])
    T, J = ROBOT.fk(q), ROBOT.jacobian(q)
    strided = np.repeat(q, 2)[::2]
    assert not strided.flags.c_contiguous
    for form in (q.tolist(), tuple(q), q.astype(np.float32), strided):
        T2, J2 = ROBOT.fk_jacobian(form)
        assert np.allclose(T2, T, atol=1e-6) and np.allclose(J2, J, atol=1e-6)
    T0, _ = ROBOT.fk_jacobian([0.0] * 6)  # used to raise a Boost.Python ArgumentError
    assert np.allclose(T0, ROBOT.fk(np.zeros(6)))
    assert np.allclose(ROBOT.fk_jacobian(np.arange(6))[0], ROBOT.fk(np.arange(6.0)))  # ints
    for i in range(6):  # the float64 fast path still checks every element
        bad = q.copy()
        bad[i] = np.nan
        with pytest.raises(ValueError, match=f"q contains a non-finite value at index {i}"):
            ROBOT.fk_jacobian(bad)
    with pytest.raises(ValueError, match="q contains a non-finite value at index 1"):
        ROBOT.fk_jacobian(np.array([0.0, np.inf, -np.inf, 0, 0, 0]))  # inf − inf: nan sum
    huge = np.full(6, 1e308)  # finite, but its sum overflows: the full check accepts it
    assert np.all(np.isfinite(ROBOT.fk_jacobian(huge)[0]))
    with pytest.raises(ValueError, match=r"got shape \(6, 1\)"):
        ROBOT.fk_jacobian(q.reshape(6, 1))


def test_fk_of_nan_is_refused_not_returned():
    with pytest.raises(ValueError, match="q contains a non-finite value at index 0"):
        ROBOT.fk([np.nan] * 6)


def test_any_dh_table_builds_an_arm():
    arm = SerialArm([DHLink(d=0.1, a=0.5, alpha=0.0), DHLink(d=0.0, a=0.3, alpha=0.0, offset=0.2)])
    q = np.array([0.3, -0.4])
    assert np.allclose(arm.fk(q), dh_chain(arm.links, q)[-1])
    assert arm.jacobian(q).shape == (6, 2)


# ------------------------------------------------------------------ dynamics and mapping


def test_literature_frames_map_onto_the_seed_frames_exactly():
    fmap = seed_frame_map()
    assert fmap.residual < 1e-12
    assert ROBOT.within_limits(np.zeros(6))


@given(joints, joints, joints)
def test_mapped_dynamics_equal_the_literature_model(q, qd, qdd):
    """Same arm, two frame conventions: torques agree exactly under the joint map."""
    fmap = seed_frame_map()
    lit = literature_puma560()
    ql = fmap.sign * q + fmap.offset
    tau_seed = ROBOT.inverse_dynamics(q, qd, qdd)
    tau_lit = lit.inverse_dynamics(ql, fmap.sign * qd, fmap.sign * qdd)
    assert np.allclose(tau_seed, fmap.sign * tau_lit, atol=1e-9)
    assert np.allclose(
        ROBOT.mass_matrix(q), np.outer(fmap.sign, fmap.sign) * lit.mass_matrix(ql), atol=1e-12
    )


def test_inertia_corrections_are_the_documented_ones():
    raw = literature_puma560(physical=False)
    assert np.diag(raw.links[2].inertia)[2] == pytest.approx(0.0125)
    # the raised moments sit a relative margin inside the triangle inequality, not on it
    assert np.diag(ROBOT.links[2].inertia) == pytest.approx([0.066, 0.086, 0.020], abs=1e-5)
    assert np.diag(ROBOT.links[0].inertia) == pytest.approx([0.175, 0.35, 0.175], abs=1e-5)


@pytest.mark.parametrize(
    "arm", [ROBOT, literature_puma560(), puma560(tool=None)], ids=["seed", "literature", "bare"]
)
def test_every_link_inertia_is_a_real_bodys_with_margin(arm):
    # positive definite and inside every triangle inequality by INERTIA_MARGIN of the trace,
    # checked on the model the controller, the plant and the exports share
    for link in arm.links:
        I = np.asarray(link.inertia)
        if not I.any():
            continue
        assert inertia_margin(I) >= INERTIA_MARGIN
    for j in range(1, arm.n + 1):
        I = np.asarray(arm.model.inertias[j].inertia)
        assert inertia_margin(I) >= 0.5 * INERTIA_MARGIN


sym3 = arrays(np.float64, (3, 3), elements=st.floats(-1.0, 1.0, allow_nan=False))


@given(sym3, st.floats(0.0, 0.1))
def test_physical_inertia_always_leaves_the_margin(A, floor):
    I = A @ A.T  # any positive semi-definite matrix, boundary and zero moments included
    if not np.trace(I) > 1e-9:
        return
    out = physical_inertia(I, floor=floor)
    assert np.allclose(out, out.T)
    assert inertia_margin(out) >= INERTIA_MARGIN
    if inertia_margin(I) >= 4 * INERTIA_MARGIN and floor == 0.0:
        np.testing.assert_allclose(out, I, atol=1e-12)  # a real body's inertia is kept


@given(joints, joints, joints)
def test_inverse_dynamics_is_mass_matrix_plus_bias(q, qd, qdd):
    M = ROBOT.mass_matrix(q)
    assert np.allclose(M, M.T)
    assert np.linalg.eigvalsh(M).min() > 0
    tau = ROBOT.inverse_dynamics(q, qd, qdd)
    assert np.allclose(tau, M @ qdd + ROBOT.nonlinear_effects(q, qd), atol=1e-9)


def test_puma_parameters_carry_literature_values():
    links = ROBOT.links
    assert [lk.mass for lk in links] == [0.0, 17.4, 4.8, 0.82, 0.34, 0.09]
    assert [lk.tau_max for lk in links] == [97.6, 186.4, 89.4, 24.2, 20.1, 21.3]
    assert links[0].armature == pytest.approx(200e-6 * 62.6111**2)
    assert links[1].q_min == pytest.approx(np.radians(-45)) and links[1].q_max == pytest.approx(
        np.radians(225)
    )
    assert ROBOT.friction(np.array([1.0, -1, 0, 0, 0, 0]))[0] == pytest.approx(
        1.48e-3 * 62.6111**2 + 0.395 * 62.6111
    )


def test_urdf_export_round_trips_through_pinocchio(tmp_path, rng):
    path = tmp_path / "puma.urdf"
    path.write_text(to_urdf(ROBOT))
    m = pin.buildModelFromUrdf(str(path))
    d = m.createData()
    fid = m.getFrameId("frame6")
    for q in rng.uniform(-2, 2, size=(5, 6)):
        pin.framesForwardKinematics(m, d, q)
        assert np.allclose(d.oMf[fid].homogeneous, ROBOT.fk(q), atol=1e-8)
        assert np.allclose(pin.computeGeneralizedGravity(m, d, q), ROBOT.gravity(q), atol=1e-8)
        M = pin.crba(m, d, q)
        M = np.triu(M) + np.triu(M, 1).T
        assert np.allclose(M + np.diag(ROBOT.model.armature), ROBOT.mass_matrix(q), atol=1e-8)


def test_mjcf_export_loads_in_mujoco_with_the_same_dynamics(rng):
    mujoco = pytest.importorskip("mujoco")
    model = mujoco.MjModel.from_xml_string(to_mjcf(ROBOT))
    data = mujoco.MjData(model)
    site = model.site("frame6").id
    assert model.opt.timestep == pytest.approx(1e-3)
    assert np.allclose(model.actuator_ctrlrange[:, 1], ROBOT.tau_max)
    for q in rng.uniform(-2, 2, size=(5, 6)):
        data.qpos[:] = q
        data.qvel[:] = 0
        mujoco.mj_forward(model, data)
        T = ROBOT.fk(q)
        assert np.allclose(data.site_xpos[site], T[:3, 3], atol=1e-9)
        assert np.allclose(data.site_xmat[site].reshape(3, 3), T[:3, :3], atol=1e-9)
        M = np.zeros((6, 6))
        mujoco.mj_fullM(model, data, M)
        assert np.allclose(M, ROBOT.mass_matrix(q), atol=1e-7)
        assert np.allclose(data.qfrc_bias, ROBOT.gravity(q), atol=1e-9)


# ------------------------------------------------------------------ resolved rates


@given(
    arrays(np.float64, 3, elements=st.floats(-1, 1, allow_nan=False)),
    st.floats(0, np.pi, allow_nan=False),
)
def test_orientation_error_is_robust_near_zero_and_pi(axis, angle):
    n = np.linalg.norm(axis)
    if n < 1e-3:
        axis, n = np.array([0.0, 0.0, 1.0]), 1.0
    for theta in (angle, 1e-9, np.pi - 1e-9, np.pi):
        R = pin.exp3(axis / n * theta)
        w = orientation_error(np.eye(3), R)
        assert np.all(np.isfinite(w))
        assert np.linalg.norm(w) == pytest.approx(theta, abs=1e-6)
        assert np.allclose(pin.exp3(w), R, atol=1e-6)


def test_speed_ramp_eqs_II5_II6():
    vmax, vmin, eps, lam, dt = 0.2, 0.01, 1e-3, 5.0, 1e-3
    assert _ramp(0.5 * eps, eps, lam, vmax, vmin, dt) == 0.0
    assert _ramp(eps * 1.000001, eps, lam, vmax, vmin, dt) == pytest.approx(vmin, rel=1e-4)
    assert _ramp(lam * eps, eps, lam, vmax, vmin, dt) == pytest.approx(vmax)
    assert _ramp(3 * eps, eps, lam, vmax, vmin, dt) == pytest.approx(vmin + (vmax - vmin) * 0.5)
    assert _ramp(1.0, eps, lam, vmax, vmin, dt) == vmax
    assert _ramp(2e-3, eps, lam, vmax, vmin, 0.5) == pytest.approx(2e-3 / 0.5)  # no overshoot


def test_sr_inverse_is_the_inverse_away_from_singularity(rng):
    J = ROBOT.jacobian(np.array([0.1, 0.4, 0.5, 0.3, 0.6, 0.2]))
    x = rng.normal(size=6)
    assert np.allclose(sr_inverse_apply(J, x, 0.0), np.linalg.solve(J, x))
    q_sing = np.zeros(6)  # q5 = 0: wrist singular
    Js = ROBOT.jacobian(q_sing)
    assert np.all(np.isfinite(sr_inverse_apply(Js, x, 1e-6)))


def test_ik_converges_to_reachable_poses(rng):
    for _ in range(25):
        q_goal = in_limits(rng.uniform(-1.5, 1.5, 6))
        q_goal[4] = np.sign(q_goal[4] or 1.0) * max(abs(q_goal[4]), 0.3)  # away from q5 = 0
        q0 = in_limits(q_goal + rng.uniform(-0.4, 0.4, 6), margin=0.05)
        res = ROBOT.ik(ROBOT.fk(q_goal), q0)
        assert res.converged, res
        T = ROBOT.fk(res.q)
        assert np.linalg.norm(T[:3, 3] - ROBOT.fk(q_goal)[:3, 3]) <= 1e-4
        assert np.linalg.norm(orientation_error(T[:3, :3], ROBOT.fk(q_goal)[:3, :3])) <= 1e-3
        assert ROBOT.within_limits(res.q)


def test_ik_ends_without_converging_on_unreachable_pose():
    T = np.eye(4)
    T[:3, 3] = [3.0, 0.0, 0.5]
    res = ROBOT.ik(T, np.zeros(6), max_iter=3000)
    assert not res.converged
    assert res.iterations <= 3000
    assert res.delta_p > 1.5


def test_ik_without_q0_solves_every_random_reachable_pose():
    """From q = 0 resolved rates alone reach about 17 of 30 such poses (joint limits and
    branch changes in the way); the closed-form seed reaches all of them."""
    rng = np.random.default_rng(2024)
    targets = rng.uniform(ROBOT.q_min, ROBOT.q_max, size=(40, 6))
    for q_goal in targets:
        T = ROBOT.fk(q_goal)
        res = ROBOT.ik(T)
        assert res.converged, res
        assert ROBOT.within_limits(res.q)
        Tq = ROBOT.fk(res.q)
        assert np.linalg.norm(Tq[:3, 3] - T[:3, 3]) <= 1e-9
        assert np.linalg.norm(orientation_error(Tq[:3, :3], T[:3, :3])) <= 1e-9
        # q0 = None: the branch nearest q = 0
        S = puma_ik(T)
        assert np.allclose(res.q, S[np.argmin(np.linalg.norm(S, axis=1))], atol=1e-12)
    from_zero = sum(solve_ik(ROBOT, ROBOT.fk(q), np.zeros(6)).converged for q in targets)
    assert from_zero < len(targets)  # the seed matters: plain resolved rates miss some


def test_ik_takes_the_branch_nearest_q0():
    rng = np.random.default_rng(5)
    q_goal = np.array([0.4, 0.9, 0.6, -0.5, 0.8, 1.2])
    T = ROBOT.fk(q_goal)
    S = puma_ik(T)
    assert len(S) >= 4
    for s in S:
        q0 = s + rng.uniform(-0.05, 0.05, 6)
        res = ROBOT.ik(T, q0)
        assert res.converged
        assert np.allclose(res.q, s, atol=1e-9)


def test_ik_uses_the_tool_and_survives_a_payload():
    from vfkit.station import Q_START, station_arm

    arm = station_arm()  # puma560(tool=…).with_payload(…)
    assert arm.has_closed_form_ik
    T = arm.fk(Q_START)
    T[:3, 3] += [0.05, 0.0, 0.0]
    res = arm.ik(T, Q_START)
    assert res.converged and res.iterations == 0  # the closed form is already exact
    assert np.linalg.norm(res.q - Q_START) < 0.2  # the start-up move stays in its branch
    Tq = arm.fk(res.q)
    assert np.allclose(Tq, T, atol=1e-9)


def test_ik_of_other_arms_starts_from_zeros():
    arm = SerialArm([DHLink(d=0.0, a=0.5, alpha=0.0), DHLink(d=0.0, a=0.4, alpha=np.pi / 2)])
    assert not arm.has_closed_form_ik
    T = arm.fk(np.array([0.6, -0.8]))
    res = arm.ik(T, max_iter=200)
    ref = solve_ik(arm, T, np.zeros(2), max_iter=200)
    assert np.array_equal(res.q, ref.q) and res.iterations == ref.iterations
    assert np.array_equal(solve_ik(arm, T, max_iter=200).q, ref.q)


@pytest.mark.parametrize(
    ("T", "q0", "message"),
    [
        (np.diag([1.0, 1.0, 2.0, 1.0]), None, r"T_desired rotation part must be orthonormal"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), None, r"T_desired rotation part .* det \+1"),
        (np.diag([1.0, 1.0, 1.0, 3.0]), None, r"T_desired bottom row must be \[0, 0, 0, 1\]"),
        (np.eye(3), None, r"T_desired must have shape \(4, 4\)"),
        (np.eye(4), [0.0] * 5, r"q0 must have shape \(6,\)"),
        (np.eye(4), [np.nan] * 6, r"q0 must be finite"),
    ],
)
def test_ik_refuses_bad_arguments_by_name(T, q0, message):
    with pytest.raises(ValueError, match=message):
        ROBOT.ik(T, q0)


def test_ik_params_keep_the_ik_speeds_when_only_eps_p_is_given():
    p = ik_params(RRParams(eps_p=5e-5))
    assert (p.v_max, p.w_max, p.eps_p) == (1.0, 3.0, 5e-5)
    assert ik_params(None) == IK_PARAMS == RRParams(v_max=1.0, w_max=3.0)
    assert ik_params(RRParams(v_max=0.5, eps_xi=2e-3)) == RRParams(
        v_max=0.5, w_max=3.0, eps_xi=2e-3
    )
    q_goal = np.array([0.3, 0.7, 0.4, 0.5, 0.9, -0.4])
    q0 = q_goal + np.array([0.4, -0.3, 0.35, -0.4, 0.3, 0.4])
    T = ROBOT.fk(q_goal)
    default = solve_ik(ROBOT, T, q0)
    same_eps = solve_ik(ROBOT, T, q0, params=RRParams(eps_p=IK_PARAMS.eps_p))
    finer = ROBOT.ik(T, q0, params=RRParams(eps_p=5e-5))
    slow = solve_ik(ROBOT, T, q0, params=RRParams(eps_p=5e-5, v_max=0.2, w_max=0.8))
    assert default.converged and same_eps.converged and finer.converged and slow.converged
    assert same_eps.iterations == default.iterations
    assert np.array_equal(same_eps.q, default.q)
    finer_rr = solve_ik(ROBOT, T, q0, params=RRParams(eps_p=5e-5))
    assert finer_rr.converged and finer_rr.delta_p <= 5e-5
    assert finer_rr.iterations <= default.iterations + 5  # as fast as the default
    assert slow.iterations > 2 * finer_rr.iterations  # what dropping the speeds cost


def test_rr_step_respects_joint_limits_and_speed_limits():
    q = ROBOT.q_max - 1e-4
    q[4] = 0.5
    T = ROBOT.fk(np.array([0.0, 0.3, 0.3, 0.0, 0.5, 0.0]))
    step = rr_step(ROBOT, q, T, 0.05, RRParams(v_max=5.0, w_max=20.0))
    assert np.all(step.q <= ROBOT.q_max) and np.all(step.q >= ROBOT.q_min)
    assert np.all(np.abs(step.qd) <= ROBOT.qd_max * (1 + 1e-9))
    q2, qd2, _ = twist_step(
        ROBOT, np.array([0.0, 0.3, 0.3, 0.0, 0.5, 0.0]), np.array([0.01, 0, 0, 0, 0, 0]), 1e-3
    )
    J = ROBOT.jacobian(np.array([0.0, 0.3, 0.3, 0.0, 0.5, 0.0]))
    assert np.allclose(J @ qd2, [0.01, 0, 0, 0, 0, 0], atol=1e-6)


def test_rr_params_are_validated():
    with pytest.raises(ValueError, match="lam must be > 1"):
        RRParams(lam=1.0)
    with pytest.raises(ValueError, match="v_min must be <= v_max"):
        RRParams(v_min=1.0, v_max=0.5)


# ------------------------------------------------------------------ quintic planner


def test_quintic_boundary_conditions_and_derivatives(rng):
    q0, q1 = rng.normal(size=6), rng.normal(size=6)
    tr = plan_joint_move(q0, q1, duration=2.0)
    for t, q_exp in ((0.0, q0), (2.0, q1)):
        q, qd, qdd = tr(t)
        assert np.allclose(q, q_exp) and np.allclose(qd, 0) and np.allclose(qdd, 0)
    h = 1e-6
    for t in (0.3, 1.0, 1.7):
        q, qd, qdd = tr(t)
        assert np.allclose((tr(t + h)[0] - tr(t - h)[0]) / (2 * h), qd, atol=1e-6)
        assert np.allclose((tr(t + h)[1] - tr(t - h)[1]) / (2 * h), qdd, atol=1e-5)
    assert np.allclose(tr(1.0)[0], 0.5 * (q0 + q1))


def test_quintic_duration_from_speed_limits():
    q0, q1 = np.zeros(6), np.array([1.0, 0.5, 0, 0, 0, 2.0])
    tr = plan_joint_move(q0, q1, qd_max=ROBOT.qd_max)
    t = np.linspace(0, tr.duration, 2001)
    _, qd, _ = tr.sample(t)
    peak = np.abs(qd).max(axis=0)
    assert np.all(peak <= ROBOT.qd_max * (1 + 1e-6))
    assert np.any(np.isclose(peak, ROBOT.qd_max, rtol=1e-3))  # the slowest joint is at its limit
    assert quintic_duration(q0, q1, 1.0, qdd_max=0.1) > quintic_duration(q0, q1, 1.0)
    with pytest.raises(ValueError, match="duration"):
        plan_joint_move(q0, q1)


def test_plan_joint_move_refuses_goals_and_starts_outside_the_joint_limits():
    lo, hi = ROBOT.q_min, ROBOT.q_max
    q0 = np.zeros(6)
    goal = np.array([0.5, 0.2, 4.2, 0.0, 0.3, 0.0])  # joint 3 beyond 225°
    with pytest.raises(
        ValueError,
        match=r"goal q1 joint 3 = 4\.2 rad is outside its range \[-0\.785398, 3\.92699\] rad",
    ):
        plan_joint_move(q0, goal, duration=1.0, q_min=lo, q_max=hi)
    start = np.array([0.0, 0.0, 0.0, 0.0, -1.8, 0.0])  # joint 5 below −100°
    with pytest.raises(ValueError, match=r"start q0 joint 5 = -1\.8 rad is outside its range"):
        plan_joint_move(start, q0, qd_max=ROBOT.qd_max, q_min=lo, q_max=hi)
    with pytest.raises(ValueError, match=r"goal q1 joint 1 = 2 rad .* \[-inf, 1\] rad"):
        plan_joint_move(q0, [2.0, 0, 0, 0, 0, 0], duration=1.0, q_max=1.0)
    with pytest.raises(ValueError, match=r"q_min must be <= q_max, joint 1"):
        plan_joint_move(q0, q0, duration=1.0, q_min=1.0, q_max=0.0)
    ok = np.clip(goal, lo, hi)
    tr = plan_joint_move(q0, ok, qd_max=ROBOT.qd_max, q_min=lo, q_max=hi)
    assert np.allclose(tr(tr.duration)[0], ok)
    path = tr.sample(np.linspace(0.0, tr.duration, 201))[0]
    assert all(ROBOT.within_limits(q) for q in path)
    plan_joint_move(q0, goal, duration=1.0)  # without limits: as before, no check


@given(
    arrays(np.float64, 3, elements=st.floats(-1, 1, allow_nan=False)),
    st.floats(0, np.pi, allow_nan=False),
    joints,
)
def test_compiled_orientation_error_matches_log3(axis, angle, q):
    from vfkit.control._kernels import rotation_error as compiled

    n = np.linalg.norm(axis)
    if n < 1e-3:
        axis, n = np.array([1.0, 0.0, 0.0]), 1.0
    T = ROBOT.fk(q)
    for theta in (angle, 0.0, 1e-7, 1e-4, np.pi - 2e-3, np.pi - 1e-6, np.pi):
        R_ref = pin.exp3(axis / n * theta) @ T[:3, :3]
        w = np.empty(3)
        compiled(R_ref, T, w)
        ref = pin.log3(R_ref @ T[:3, :3].T)
        if theta > np.pi - 1e-5:  # at π the axis sign is arbitrary: compare rotations
            assert np.allclose(pin.exp3(w), pin.exp3(ref), atol=1e-5)
            assert np.linalg.norm(w) == pytest.approx(np.linalg.norm(ref), abs=1e-5)
        else:
            assert np.allclose(w, ref, atol=1e-7)


def test_frames_are_the_dh_frames(rng):
    q = rng.uniform(-1, 1, 6)
    for F, D in zip(ROBOT.frames(q), dh_chain(ROBOT.links, q), strict=True):
        assert np.allclose(F, D, atol=1e-12)
