import re

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from vfkit.fixtures import (
    CurveFixture,
    LineFixture,
    PlaneFixture,
    PointFixture,
    ProjectionFixture,
    Terms,
    UnilateralWithinCurveFixture,
    WithinCurveFixture,
    general_law,
    unit_or_zero,
)
from vfkit.geometry import Curve, Plane

XY = Plane([0, 0, 0], [[1, 0], [0, 1], [0, 0]])
vec = arrays(np.float64, 3, elements=st.floats(-0.2, 0.2, allow_nan=False))
twist6 = arrays(np.float64, 6, elements=st.floats(-0.5, 0.5, allow_nan=False))


def circle(r=0.05, n=400, z=0.0):
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return Curve(np.column_stack([r * np.cos(th), r * np.sin(th), np.full(n, z)]), closed=True)


# ------------------------------------------------------------------ eq. II.30


def test_plane_law_hand_derived():
    fx = PlaneFixture(XY, ka=2.0, k_tau=0.1, kp_plane=0.01)
    out = fx.filter([0.1, 0.2, 0.005], [0.3, -0.2, 0.4, 0.1, 0.2, 0.3])
    # K_a (P v + K_τ P̃ v) + K_pπ û with û = (0, 0, −1)
    assert np.allclose(out.twist[:3], [0.6, -0.4, 2.0 * 0.1 * 0.4 - 0.01])
    assert np.allclose(out.twist[3:], [0.1, 0.2, 0.3])  # angular part passes through
    assert out.status == 2 and out.k_soft == pytest.approx(0.1)
    assert out.plane_distance == pytest.approx(0.005)


@st.composite
def planes(draw):
    X = draw(arrays(np.float64, (3, 2), elements=st.floats(-1, 1, allow_nan=False)))
    c = np.cross(X[:, 0], X[:, 1])
    assume(np.linalg.norm(c) > 0.05 * np.linalg.norm(X[:, 0]) * np.linalg.norm(X[:, 1]) + 1e-6)
    return Plane(draw(vec), X)


@given(planes(), vec, twist6)
def test_hard_plane_gives_no_normal_velocity_beyond_correction(plane, p, tw):
    fx = PlaneFixture(plane, k_tau=0.0, kp_plane=0.01)
    out = fx.filter(p, tw)
    vn = out.twist[:3] @ plane.normal
    d = plane.signed_distance(p)
    expected = 0.0 if abs(d) < fx.eps_plane else -np.sign(d) * 0.01
    assert vn == pytest.approx(expected, abs=1e-12)
    # and the in-plane part is exactly K_a P_π ẋ_m
    assert np.allclose(plane.projector @ out.twist[:3], plane.projector @ tw[:3], atol=1e-12)


def test_deadband_removes_plane_correction():
    fx = PlaneFixture(XY)
    assert np.allclose(fx.filter([0, 0, 5e-4], np.zeros(6)).twist, 0.0)
    assert np.allclose(fx.filter([0, 0, 2e-3], np.zeros(6)).twist[:3], [0, 0, -0.01])


# ------------------------------------------------------------------ eq. II.32


def test_curve_law_hand_derived_on_a_straight_curve():
    line = Curve([[-1, 0, 0], [1, 0, 0]])
    fx = CurveFixture(XY, line, ka=1.0, k_tau=0.1, kp_plane=0.01, kp_curve=0.02)
    p = np.array([0.2, 0.01, 0.005])
    v = np.array([1.0, 2.0, 3.0])
    out = fx.filter(p, np.concatenate([v, [0, 0, 0]]))
    vhat = np.array([0, -0.01, -0.005]) / np.hypot(0.01, 0.005)
    expected = np.array([1.0, 0.1 * 2.0, 0.0]) + 0.01 * np.array([0, 0, -1]) + 0.02 * vhat
    assert np.allclose(out.twist[:3], expected)
    assert out.curve_distance == pytest.approx(np.hypot(0.01, 0.005))


# Reference implementations of the seed's laws on the generic law (base abstraction).


class RefPlane(ProjectionFixture):
    def __init__(self, plane, ka, k_tau, kp):
        super().__init__(ka)
        self.plane, self.k_tau, self.kp = plane, k_tau, kp

    def terms(self, p):
        P = self.plane.projector
        return Terms(
            P, np.eye(3) - P, self.k_tau, [(self.kp, self.plane.closest_point(p) - p, 1e-3)]
        )


class RefCurve(ProjectionFixture):
    def __init__(self, plane, curve, ka, k_tau, kpp, kpc, schedule=None):
        super().__init__(ka)
        self.plane, self.curve, self.k_tau, self.kpp, self.kpc = plane, curve, k_tau, kpp, kpc
        self.schedule = schedule

    def terms(self, p):
        cp = self.curve.closest_point(p)
        P = self.plane.projector
        k = self.k_tau
        if self.schedule is not None:  # eq. II.34 of the signed in-plane distance
            pp, a = self.schedule
            x = self.curve.signed_distance_in_plane(p, self.plane)
            k = 0.5 * (1 + np.tanh(pp * (x - a)))
            cp = self.curve.closest_point(self.plane.closest_point(p))
        Pc = np.outer(cp.tangent, cp.tangent)
        return Terms(
            Pc,
            (np.eye(3) - Pc) @ P,
            k,
            [(self.kpp, self.plane.closest_point(p) - p, 1e-3), (self.kpc, cp.point - p, 1e-3)],
        )


@given(vec, twist6)
def test_compiled_plane_law_equals_generic_law(p, tw):
    pl = Plane([0.1, 0, 0.02], [[1, 0.3], [0, 1], [0.2, 0]])
    a, b = PlaneFixture(pl, ka=1.3, k_tau=0.2, kp_plane=0.02), RefPlane(pl, 1.3, 0.2, 0.02)
    assert np.allclose(a.filter(p, tw).twist, b.filter(p, tw).twist, atol=1e-12)


@given(vec, twist6)
def test_compiled_curve_law_equals_generic_law(p, tw):
    c = circle(0.06, 300)
    cp = c.closest_point(p)
    assume(1e-6 < cp.t < 1 - 1e-6)  # tangents at vertices are a bisector in both, but ties differ
    assume(np.linalg.norm(p[:2]) > 1e-3)  # on the axis every curve point ties
    a = CurveFixture(XY, c, ka=0.8, k_tau=0.15, kp_plane=0.01, kp_curve=0.02)
    b = RefCurve(XY, c, 0.8, 0.15, 0.01, 0.02)
    assert np.allclose(a.filter(p, tw).twist, b.filter(p, tw).twist, atol=1e-12)


@given(vec, twist6)
def test_compiled_within_law_equals_generic_law(p, tw):
    c = circle(0.06, 300)
    flat = XY.closest_point(p)
    cp = c.closest_point(flat)
    assume(1e-6 < cp.t < 1 - 1e-6 and cp.distance > 1e-6)
    assume(np.linalg.norm(flat[:2]) > 1e-3)  # at the centre every boundary point ties
    a = WithinCurveFixture(XY, c, ka=1.0, kp_plane=0.01, kp_curve=0.01, tanh_p=100.0)
    b = RefCurve(XY, c, 1.0, None, 0.01, 0.01, schedule=(100.0, a.tanh_a))
    assert np.allclose(a.filter(p, tw).twist, b.filter(p, tw).twist, atol=1e-12)


# ------------------------------------------------------------------ eqs. II.33-34


def test_within_gain_follows_eq_II34_of_signed_distance():
    c = circle(0.05, 2000)
    fx = WithinCurveFixture(XY, c)
    assert fx.tanh_a == pytest.approx(0.005, rel=1e-3)  # one tenth of the radius
    for r in (0.0, 0.02, 0.045, 0.05, 0.055):
        out = fx.filter([r, 0, 0], [0.01, 0.01, 0, 0, 0, 0])
        x = 0.05 * np.cos(np.pi / 2000) - r if r < 0.05 else 0.05 - r
        assert out.curve_distance == pytest.approx(0.05 - r, abs=1e-4)
        assert out.k_soft == pytest.approx(
            0.5 * (1 + np.tanh(100 * (out.curve_distance - fx.tanh_a)))
        )
        assert abs(out.curve_distance - x) < 1e-4


def test_within_motion_across_boundary_is_attenuated_but_along_is_free():
    fx = WithinCurveFixture(XY, circle(0.05, 2000), tanh_p=2000.0, kp_curve=0.0, kp_plane=0.0)
    p = [0.0499, 0.0, 0.0]  # just inside, tangent is +y, outward normal +x
    out = fx.filter(p, [0.1, 0.1, 0.1, 0, 0, 0])
    assert out.k_soft < 1e-3
    assert abs(out.twist[0]) < 2e-3 * 0.1  # across: K_τ,computed ≈ 0 (tangent tilt ≤ π/2000)
    assert out.twist[1] == pytest.approx(0.1, abs=1e-3)
    assert out.twist[2] == pytest.approx(0.0)  # eq. II.33 keeps the plane hard


def test_seed_within_law_drifts_to_boundary_at_rest_and_options_stop_it():
    c = circle(0.05, 1000)
    p = [0.01, 0.0, 0.0]
    seed = WithinCurveFixture(XY, c).filter(p, np.zeros(6))
    assert (
        np.linalg.norm(seed.twist[:3]) == pytest.approx(0.01) and seed.twist[0] > 0.00999
    )  # K_pc v̂ pulls outward at K_pc m/s
    outside_only = WithinCurveFixture(XY, c, curve_correction="outside").filter(p, np.zeros(6))
    assert np.allclose(outside_only.twist, 0.0)
    uni = UnilateralWithinCurveFixture(XY, c).filter(p, np.zeros(6))
    assert np.allclose(uni.twist, 0.0)


def test_unilateral_resists_only_outward_motion():
    fx = UnilateralWithinCurveFixture(XY, circle(0.05, 2000), kp_curve=0.02)
    at_rim = [0.0499, 0.0, 0.0]
    inward = fx.filter(at_rim, [-0.1, 0.05, 0, 0, 0, 0])
    assert np.allclose(inward.twist[:3], [-0.1, 0.05, 0.0], atol=1e-9)
    outward = fx.filter(at_rim, [0.1, 0.05, 0, 0, 0, 0])
    assert outward.twist[0] < 0.1 * 0.5
    assert outward.twist[1] == pytest.approx(0.05, abs=1e-3)
    beyond = fx.filter([0.06, 0.0, 0.0], [0.1, 0.0, 0, 0, 0, 0])
    assert beyond.twist[0] == pytest.approx(-0.02)  # outward removed, pulled back at K_pc
    deep = fx.filter([0.0, 0.01, 0.0], [0.1, 0.05, 0, 0, 0, 0])
    assert np.allclose(deep.twist[:2], [0.1, 0.05], atol=1e-4)  # K(0.04 m) = 0.9991: ~free


def test_within_refuses_open_nonplanar_or_self_intersecting_contours():
    with pytest.raises(ValueError, match="closed curve"):
        WithinCurveFixture(XY, Curve([[0, 0, 0], [1, 0, 0], [1, 1, 0]]))
    with pytest.raises(ValueError, match="not planar"):
        WithinCurveFixture(XY, circle(0.05, 100, z=0.01))
    bowtie = Curve([[0, 0, 0], [1, 1, 0], [1, 0, 0], [0, 1, 0]], closed=True)
    with pytest.raises(ValueError, match="self-intersects"):
        WithinCurveFixture(XY, bowtie)


# ------------------------------------------------------------------ common behaviour


@pytest.mark.parametrize(
    "make",
    [
        lambda: PlaneFixture(XY),
        lambda: CurveFixture(XY, circle()),
        lambda: WithinCurveFixture(XY, circle()),
        lambda: UnilateralWithinCurveFixture(XY, circle()),
        lambda: PointFixture([0, 0, 0]),
        lambda: LineFixture([0, 0, 0], [1, 0, 0]),
    ],
)
def test_nan_twist_gives_zero_and_bad_shapes_are_refused(make):
    fx = make()
    out = fx.filter([0.01, 0.02, 0.03], [np.nan, 0, 0, 0, 0, 0])
    assert np.all(out.twist == 0) and np.all(out.force == 0) and out.status == 0
    with pytest.raises(ValueError, match=r"twist must have shape \(6,\)"):
        fx.filter([0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match=r"p must be a tool position of shape \(3,\)"):
        fx.filter([0, 0], np.zeros(6))


@pytest.mark.parametrize(
    "make",
    [
        lambda: PlaneFixture(XY, k_tau_schedule=(500.0, -0.002), pull_away_ratio=2.0),
        lambda: CurveFixture(XY, circle()),
        lambda: WithinCurveFixture(XY, circle()),
        lambda: LineFixture([0, 0, 0], [1, 1, 0]),
    ],
)
def test_vectorised_evaluation_equals_single_calls(make, rng):
    fx = make()
    P = rng.normal(scale=0.03, size=(300, 3))
    T = rng.normal(scale=0.05, size=(300, 6))
    T[7, 2] = np.nan
    tw, f, diag = fx.filter_many(P, T)
    for i in range(300):
        o = fx.filter(P[i], T[i])
        assert np.allclose(tw[i], o.twist, atol=1e-12)
        assert np.allclose(f[i], o.force)
        assert diag[i, 0] == o.status


def test_activation_distance_passes_twist_through_far_above_plane():
    fx = PlaneFixture(XY, activation_distance=0.01)
    tw = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    far = fx.filter([0, 0, 0.02], tw)
    assert far.status == 1 and np.array_equal(far.twist, tw)
    near = fx.filter([0, 0, 0.005], tw)
    assert near.status == 2 and near.twist[2] != tw[2]


def test_appendix_b_k_tau_schedule_and_pull_away_ratio():
    fx = PlaneFixture(XY, k_tau=0.1, k_tau_schedule=(500.0, -0.002), pull_away_ratio=2.0)
    for d in (0.003, 0.0, -0.002, -0.01):
        o = fx.filter([0, 0, d], [0.0, 0.0, -0.05, 0, 0, 0])  # pushing into the plane
        assert o.k_soft == pytest.approx(0.1 / 2 * (1 + np.tanh(500 * (d + 0.002))))
    away = fx.filter([0, 0, -0.004], [0.0, 0.0, 0.05, 0, 0, 0])
    assert away.k_soft == pytest.approx(0.2)


def test_force_feedback_on_penetration_in_master_frame():
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])  # master frame turned 90° about z
    tilted = Plane([0, 0, 0], [[1, 0], [0, 0], [0, 1]])  # normal along −y
    fx = PlaneFixture(tilted, force_stiffness=500.0, R_master=R)
    below = fx.filter([0, 0.004, 0], np.zeros(6))  # 4 mm on the −normal side
    assert np.allclose(below.force, 500.0 * 0.004 * (R @ tilted.normal))
    assert np.allclose(fx.filter([0, -0.004, 0], np.zeros(6)).force, 0.0)
    with pytest.raises(ValueError, match="rotation"):
        fx.R_master = np.diag([1, 1, -1.0])


def test_gains_are_live_tunable_and_validated():
    fx = PlaneFixture(XY)
    tw = [0, 0, 0.1, 0, 0, 0]
    assert fx.filter([0, 0, 0], tw).twist[2] == pytest.approx(0.01)
    fx.k_tau = 0.5
    assert fx.filter([0, 0, 0], tw).twist[2] == pytest.approx(0.05)
    with pytest.raises(ValueError, match="k_tau must be a finite number >= 0"):
        fx.k_tau = -1
    with pytest.raises(ValueError, match="ka"):
        PlaneFixture(XY, ka=float("nan"))


def test_table_iv1_defaults():
    c = circle()
    p, cu, w = PlaneFixture(XY), CurveFixture(XY, c), WithinCurveFixture(XY, c)
    assert (p.ka, p.k_tau, p.kp_plane) == (1.0, 0.1, 0.01)
    assert (cu.ka, cu.k_tau, cu.kp_plane, cu.kp_curve) == (1.0, 0.1, 0.01, 0.01)
    assert (w.ka, w.kp_plane, w.kp_curve, w.tanh_p) == (1.0, 0.01, 0.01, 100.0)


# ------------------------------------------------------------------ new primitives


def test_point_fixture_pulls_to_target_and_softens_motion():
    fx = PointFixture([0.1, 0, 0], k_tau=0.2, kp=0.01)
    out = fx.filter([0, 0, 0], [0.0, 0.1, 0, 0, 0, 0])
    assert np.allclose(out.twist[:3], [0.01, 0.02, 0.0])


def test_line_fixture_admits_along_and_softens_across():
    fx = LineFixture([0, 0, 0], [0, 0, 2.0], k_tau=0.1, kp=0.0)
    out = fx.filter([0.0, 0.0, 0.3], [0.1, 0.2, 0.3, 0, 0, 0])
    assert np.allclose(out.twist[:3], [0.01, 0.02, 0.3])
    with pytest.raises(ValueError, match="non-zero"):
        LineFixture([0, 0, 0], [0, 0, 0])


def test_a_new_primitive_takes_a_few_lines():
    class Cylinder(ProjectionFixture):  # stay on a vertical cylinder of radius r
        def terms(self, p):
            radial = np.array([p[0], p[1], 0.0])
            n = unit_or_zero(radial, 1e-9)
            P = np.eye(3) - np.outer(n, n)
            return Terms(P, np.outer(n, n), 0.0, [(0.01, (0.1 - np.linalg.norm(radial)) * n, 1e-4)])

    out = Cylinder(ka=1.0).filter([0.2, 0, 0.1], [0.3, 0.1, 0.2, 0, 0, 0])
    assert np.allclose(out.twist[:3], [-0.01, 0.1, 0.2])


def test_general_law_matches_eq_II29():
    P = np.diag([1.0, 1.0, 0.0])
    v = np.array([1.0, 2.0, 3.0])
    out = general_law(2.0, Terms(P, np.eye(3) - P, 0.1, []), v)
    assert np.allclose(out, 2.0 * (P + 0.1 * (np.eye(3) - P)) @ v)


def test_gains_refuse_booleans_and_non_finite_values():
    fx = PlaneFixture(Plane.from_point_normal([0, 0, 0], [0, 0, 1]))
    with pytest.raises(ValueError, match="ka must be a number, got True"):
        fx.ka = True
    with pytest.raises(ValueError, match="kp_plane"):
        fx.set_gain("kp_plane", float("nan"))
    fx.set_gain("kp_plane", 0.02)
    assert fx.gains()["kp_plane"] == 0.02 and fx.kp_plane == 0.02


def test_a_user_fixtures_terms_are_checked_and_a_bad_one_never_counts_as_applied():
    from vfkit.fixtures.base import ProjectionFixture, Terms

    good = Terms(np.eye(3), np.zeros((3, 3)), 0.0, [(0.01, np.array([0.0, 0.0, 0.001]), 0.0)])

    def bad(**change):
        t = Terms(good.allowed.copy(), good.soft.copy(), good.k_soft, list(good.corrections))
        for k, v in change.items():
            setattr(t, k, v)
        return t

    cases = [
        (bad(allowed=np.eye(2)), "allowed must be a (3, 3) projector"),
        (bad(soft=np.full((3, 3), np.nan)), "soft has a non-finite entry"),
        (bad(allowed=np.triu(np.ones((3, 3)))), "allowed must be symmetric"),
        (bad(k_soft=-0.1), "k_soft must be a finite number >= 0"),
        (bad(corrections=[(-0.5, np.zeros(3), 0.0)]), "corrections[0] gain"),
        (bad(corrections=[(0.5, np.zeros(2), 0.0)]), "corrections[0] vector"),
        (bad(corrections=[(0.5, np.zeros(3), np.nan)]), "corrections[0] deadband"),
        (bad(distance=np.inf), "distance must be"),
        (bad(normal=np.array([np.nan, 0.0, 1.0])), "normal must be None or a finite"),
        ("not terms", "must return a Terms"),
    ]

    class Funnel(ProjectionFixture):
        answer = good

        def terms(self, p, v):
            if self.answer == "raise":
                raise ZeroDivisionError("oops")
            return self.answer

    f = Funnel()
    p, tw = np.array([0.5, 0.0, 0.3]), np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert f.filter(p, tw).status == 2  # a good answer: the law applied
    for answer, why in [*cases, ("raise", "raised ZeroDivisionError: oops")]:
        f.answer = answer
        with pytest.raises(ValueError, match=re.escape(f"Funnel.terms: {why}")):
            f.filter(p, tw)
        out_tw, out_f, diag = np.full(6, 7.0), np.full(3, 7.0), np.zeros(4)
        n = f.invalid_terms
        f.filter_into(p, tw, out_tw, out_f, diag)  # the control loop's path: never raises
        assert diag[0] == 0.0 and not out_tw.any() and not out_f.any()
        assert f.invalid_terms == n + 1 and why in f.last_terms_problem


def test_a_user_fixtures_vectorised_terms_are_checked_too():
    from vfkit.fixtures.base import ProjectionFixture, Terms, TermsMany

    class Slab(ProjectionFixture):
        answer = None

        def terms(self, p, v):
            return Terms(np.eye(3), np.zeros((3, 3)), 0.0)

        def terms_many(self, P, V):
            return self.answer(len(P))

    n = 5
    P = np.tile([0.5, 0.0, 0.3], (n, 1))
    T = np.tile([0.01, 0.0, 0.0, 0.0, 0.0, 0.0], (n, 1))
    f = Slab()
    f.answer = lambda m: TermsMany(np.eye(3), np.zeros((m, 3, 3)), np.zeros(m))
    out, _, diag = f.filter_many(P, T)
    assert (diag[:, 0] == 2).all() and np.allclose(out[:, 0], 0.01)
    for answer, why in (
        (lambda m: TermsMany(np.eye(2), np.zeros((3, 3)), 0.0), "allowed must be (3, 3)"),
        (lambda m: TermsMany(np.eye(3), np.full((m, 3, 3), np.nan), 0.0), "soft has a non"),
        (lambda m: TermsMany(np.eye(3), np.zeros((3, 3)), -np.ones(m)), "k_soft must be"),
        (
            lambda m: TermsMany(np.eye(3), np.zeros((3, 3)), 0.0, [(-1.0, np.zeros((m, 3)), 0)]),
            "corrections[0] gain",
        ),
        (
            lambda m: TermsMany(np.eye(3), np.zeros((3, 3)), 0.0, distance=np.zeros(m + 1)),
            "distance",
        ),
        (lambda m: "no", "must return a TermsMany"),
    ):
        f.answer = answer
        with pytest.raises(ValueError, match=re.escape(f"Slab.terms_many: {why}")):
            f.filter_many(P, T)
