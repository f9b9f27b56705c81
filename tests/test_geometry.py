import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from shapely.geometry import Point, Polygon

from vfkit.geometry import Curve, Plane


def brute_closest(points, closed, p):
    A = points
    B = np.roll(points, -1, axis=0) if closed else points[1:]
    A = A if closed else points[:-1]
    D = B - A
    t = np.clip(np.einsum("ij,ij->i", p - A, D) / np.einsum("ij,ij->i", D, D), 0, 1)
    C = A + t[:, None] * D
    d = np.linalg.norm(C - p, axis=1)
    return float(d.min())


# ----------------------------------------------------------------------------- planes


def test_plane_normal_distance_and_projection():
    pl = Plane([0, 0, 1.0], [[2.0, 1.0], [0.0, 1.0], [0.0, 0.0]])  # non-orthonormal basis
    assert np.allclose(pl.normal, [0, 0, 1])
    assert pl.signed_distance([5, -3, 1.25]) == pytest.approx(0.25)
    assert np.allclose(pl.closest_point([5, -3, 0.5]), [5, -3, 1.0])
    uv = np.array([0.3, -0.7])
    assert np.allclose(pl.coordinates(pl.point_at(uv)), uv)


def test_plane_from_point_normal_is_orthonormal():
    pl = Plane.from_point_normal([1, 2, 3], [0, 1, 1])
    assert np.allclose(pl.normal, np.array([0, 1, 1]) / np.sqrt(2))
    assert np.allclose(pl.basis.T @ pl.basis, np.eye(2))


@pytest.mark.parametrize(
    "basis", [[[1, 2], [0, 0], [0, 0]], [[0, 1], [0, 0], [0, 0]], [[1, 1], [1, 1], [1, 1]]]
)
def test_degenerate_plane_basis_is_refused(basis):
    with pytest.raises(ValueError, match="degenerate"):
        Plane([0, 0, 0], basis)


def test_plane_input_errors():
    with pytest.raises(ValueError, match=r"origin must have shape \(3,\)"):
        Plane([0, 0], np.eye(3)[:, :2])
    with pytest.raises(ValueError, match="finite"):
        Plane([0, np.nan, 0], np.eye(3)[:, :2])
    with pytest.raises(ValueError, match=r"basis must have shape \(3, 2\)"):
        Plane([0, 0, 0], np.eye(3))


# ----------------------------------------------------------------------------- curves

coords = st.floats(-1, 1, allow_nan=False)


@given(
    st.lists(st.tuples(coords, coords, coords), min_size=3, max_size=40),
    st.booleans(),
    st.lists(st.tuples(coords, coords, coords), min_size=1, max_size=10),
)
def test_closest_point_matches_brute_force(pts, closed, queries):
    P = np.array(pts)
    assume(np.all(np.linalg.norm(np.diff(P, axis=0), axis=1) > 1e-6))
    assume(np.linalg.norm(P[-1] - P[0]) > 1e-6)
    c = Curve(P, closed=closed)
    for q in np.array(queries):
        cp = c.closest_point(q)
        assert cp.distance == pytest.approx(brute_closest(c.points, closed, q), abs=1e-12)
        assert np.linalg.norm(cp.point - q) == pytest.approx(cp.distance, abs=1e-12)
        assert np.linalg.norm(cp.tangent) == pytest.approx(1.0)
        assert np.allclose(c.point_at(cp.s), cp.point, atol=1e-9)


def test_closest_point_projects_onto_segments_not_vertices():
    c = Curve([[0, 0, 0], [1, 0, 0]])
    cp = c.closest_point([0.4, 0.3, 0.0])
    assert np.allclose(cp.point, [0.4, 0, 0])
    assert cp.distance == pytest.approx(0.3)
    assert cp.s == pytest.approx(0.4)
    assert np.allclose(cp.tangent, [1, 0, 0])


def test_long_segments_among_short_ones_stay_exact(rng):
    # a dense cluster plus one 10 m segment: the index subdivides the long one
    P = np.vstack([rng.normal(scale=0.001, size=(200, 3)).cumsum(axis=0), [[10.0, 0, 0]]])
    c = Curve(P)
    for q in rng.uniform(-1, 11, size=(50, 3)):
        assert c.closest_point(q).distance == pytest.approx(
            brute_closest(c.points, False, q), abs=1e-12
        )


def test_hundred_thousand_point_curve_is_exact(rng):
    th = np.linspace(0, 2 * np.pi, 100_000, endpoint=False)
    P = np.column_stack([0.05 * np.cos(th), 0.05 * np.sin(th), 0.01 * np.sin(5 * th)])
    c = Curve(P, closed=True)
    Q = rng.normal(scale=0.04, size=(40, 3))
    pts, d, _ = c.closest_points(Q)
    for q, di in zip(Q, d, strict=True):
        assert di == pytest.approx(brute_closest(c.points, True, q), abs=1e-12)


def test_vectorised_closest_points_equal_single_queries(rng):
    c = Curve(rng.normal(size=(50, 3)))
    Q = rng.normal(size=(30, 3))
    pts, d, s = c.closest_points(Q)
    for i, q in enumerate(Q):
        cp = c.closest_point(q)
        assert d[i] == pytest.approx(cp.distance, abs=1e-12)
        assert np.linalg.norm(pts[i] - q) == pytest.approx(d[i], abs=1e-12)
        assert np.allclose(c.point_at(s[i]), pts[i], atol=1e-9)


def test_tangent_at_vertex_is_bisector():
    c = Curve([[0, 0, 0], [1, 0, 0], [1, 1, 0]])
    cp = c.closest_point([1.5, -0.5, 0])
    assert np.allclose(cp.point, [1, 0, 0])
    assert np.allclose(cp.tangent, np.array([1, 1, 0]) / np.sqrt(2))


def test_curve_input_errors():
    with pytest.raises(ValueError, match="at least 2 distinct points"):
        Curve([[0, 0, 0]])
    with pytest.raises(ValueError, match="at least 2 distinct points"):
        Curve([[0, 0, 0], [0, 0, 0]])
    with pytest.raises(ValueError, match="closed curve needs at least 3"):
        Curve([[0, 0, 0], [1, 0, 0]], closed=True)
    with pytest.raises(ValueError, match="finite"):
        Curve([[0, 0, 0], [1, np.inf, 0]])
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        Curve([[0, 0], [1, 0]])


def test_repeated_closing_point_is_dropped():
    c = Curve([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0]], closed=True)
    assert len(c) == 3
    assert c.length == pytest.approx(2 + np.sqrt(2))


# ----------------------------------------------------------------- inside tests

XY = Plane([0, 0, 0.2], [[1, 0], [0, 1], [0, 0]])


def star_polygon(rng, n=40):
    th = np.sort(rng.uniform(0, 2 * np.pi, n))
    th = th[np.diff(np.concatenate([th, [th[0] + 2 * np.pi]])) > 1e-3]
    r = rng.uniform(0.3, 1.0, th.size)
    return np.column_stack([r * np.cos(th), r * np.sin(th), np.full(th.size, 0.2)])


@given(st.integers(0, 10_000))
def test_inside_and_signed_distance_match_shapely(seed):
    rng = np.random.default_rng(seed)
    P = star_polygon(rng)
    poly = Polygon(P[:, :2])
    assume(poly.is_valid)
    c = Curve(P, closed=True)
    for q in rng.uniform(-1.2, 1.2, size=(25, 2)):
        p3 = np.array([q[0], q[1], 0.2 + rng.normal()])  # off the plane: projected
        inside = poly.contains(Point(q))
        dist = poly.exterior.distance(Point(q))
        assume(dist > 1e-9)
        assert c.contains(p3, XY) == inside
        sd = c.signed_distance_in_plane(p3, XY)
        assert sd == pytest.approx(dist if inside else -dist, abs=1e-9)


@given(st.integers(0, 10_000))
def test_signed_distances_of_many_points_are_the_single_points_ones(seed):
    rng = np.random.default_rng(seed)
    P = star_polygon(rng)
    assume(Polygon(P[:, :2]).is_valid)
    view = Curve(P, closed=True).planar_view(XY)
    Q = np.column_stack([rng.uniform(-1.2, 1.2, (40, 2)), 0.2 + rng.normal(size=40)])
    many = view.signed_distances(Q)
    assert many.shape == (40,)
    np.testing.assert_allclose(many, [view.signed_distance(q) for q in Q], rtol=0, atol=1e-12)


def test_clockwise_and_counter_clockwise_contours_agree():
    sq = np.array([[0, 0, 0.2], [1, 0, 0.2], [1, 1, 0.2], [0, 1, 0.2]])
    for pts in (sq, sq[::-1]):
        c = Curve(pts, closed=True)
        assert c.signed_distance_in_plane([0.5, 0.4, 0.2], XY) == pytest.approx(0.4)
        assert c.signed_distance_in_plane([1.5, 0.5, 0.2], XY) == pytest.approx(-0.5)
        # outside near a convex corner: closest point is the vertex
        assert c.signed_distance_in_plane([1.3, 1.4, 0.2], XY) == pytest.approx(-0.5)


def test_self_intersecting_contour_is_refused_for_inside_tests():
    bowtie = Curve([[0, 0, 0.2], [1, 1, 0.2], [1, 0, 0.2], [0, 1, 0.2]], closed=True)
    with pytest.raises(ValueError, match="self-intersects"):
        bowtie.contains([0.5, 0.2, 0.2], XY)


def test_non_planar_contour_is_refused_with_a_plane():
    c = Curve([[0, 0, 0.2], [1, 0, 0.2], [1, 1, 0.25], [0, 1, 0.2]], closed=True)
    with pytest.raises(ValueError, match="not planar within 0.001 m"):
        c.signed_distance_in_plane([0.5, 0.5, 0.2], XY)
    assert c.contains([0.5, 0.5, 0.2], XY, tol=0.1)


def test_open_curve_has_no_inside():
    with pytest.raises(ValueError, match="closed curve"):
        Curve([[0, 0, 0.2], [1, 0, 0.2], [1, 1, 0.2]]).contains([0, 0, 0], XY)


# ---------------------------------------------------------------- resampling


def test_resample_gives_even_arc_length_spacing():
    t = np.linspace(0, 4 * np.pi, 37) ** 1.5  # uneven input spacing along a spiral
    c = Curve(np.column_stack([0.1 * np.cos(t), 0.1 * np.sin(t), 0.01 * t]))
    r = c.resample(spacing=0.01)
    _, d, s = c.closest_points(r.points)
    assert np.allclose(d, 0.0, atol=1e-12)  # new points lie on the old curve
    ds = np.diff(s)
    assert np.allclose(ds, ds.mean(), rtol=1e-6)  # evenly spaced in arc length
    assert abs(ds.mean() - 0.01) < 0.01 / len(ds) + 1e-9
    assert np.allclose(r.points[0], c.points[0]) and np.allclose(r.points[-1], c.points[-1])
    assert np.all(r.segment_lengths <= 0.01 * (1 + 1e-6))


def test_closed_resample_and_smoothing_reduce_noise(rng):
    th = np.linspace(0, 2 * np.pi, 300, endpoint=False)
    clean = np.column_stack([np.cos(th), np.sin(th), np.zeros_like(th)])
    noisy = clean + rng.normal(scale=0.01, size=clean.shape) * [1, 1, 0]
    c = Curve(noisy, closed=True)
    sm = c.smooth(smoothing=300 * 0.01**2, n=200)
    err_noisy = np.abs(np.linalg.norm(noisy[:, :2], axis=1) - 1).mean()
    err_smooth = np.abs(np.linalg.norm(sm.points[:, :2], axis=1) - 1).mean()
    assert sm.closed and len(sm) == 200
    assert err_smooth < 0.5 * err_noisy
    L = sm.segment_lengths
    assert L.max() / L.min() < 1.2


def test_resample_argument_errors():
    c = Curve([[0, 0, 0], [1, 0, 0]])
    with pytest.raises(ValueError, match="exactly one"):
        c.resample()
    with pytest.raises(ValueError, match="spacing must be"):
        c.resample(spacing=-1)


@given(
    st.integers(0, 2**31 - 1),
    st.booleans(),
    st.lists(st.floats(-3.0, 4.0), min_size=1, max_size=20),
)
def test_point_at_of_one_arc_length_is_np_interp_s_number_to_the_bit(seed, closed, fractions):
    """The scalar path (the scripted operator's, every tick) and the array path agree
    with np.interp bit for bit: inside, on the knots, at both ends and beyond them."""
    rng = np.random.default_rng(seed)
    c = Curve(rng.normal(size=(12, 3)), closed=closed)
    knots, pts = c._knots()
    for s in [f * c.length for f in fractions] + list(knots) + [c.length, 0.0, -0.0]:
        ss = np.mod(s, c.length) if closed else s
        want = np.array([np.interp(ss, knots, pts[:, j]) for j in range(3)])
        assert np.array_equal(c.point_at(float(s)), want)
        assert np.array_equal(c.point_at(np.array([s]))[0], want)
