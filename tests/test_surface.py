"""Curved tissue: the quadric fit, its closest point, normal and tangent plane on a dome."""

import numpy as np
import pytest

from vfkit.specify.surface import QuadricSurface, dome_points

TOP = np.array([0.52, -0.15, 0.40])
R = 0.10  # a 10 cm sphere; the cap's half-angle 0.3 rad: 3 cm across the patch


def sphere_foot(p):
    """The exact closest point and outward normal on the sphere of the dome."""
    c = TOP - [0.0, 0.0, R]
    n = (p - c) / np.linalg.norm(p - c)
    return c + R * n, n


def test_a_dome_is_fitted_within_its_noise_and_the_quadric_limit():
    surf = QuadricSurface.fit(dome_points(TOP, R, 0.3, noise=0.1e-3))
    assert surf.residual_mm < 0.15  # 0.1 mm noise + the sphere's 4th-order term
    assert np.allclose(surf.E[:, 2], [0, 0, 1], atol=1e-2)  # the frame's normal is up


@pytest.mark.parametrize("off", [-0.005, 0.0, 0.002, 0.01])
def test_closest_point_normal_and_tangent_plane_on_the_dome(off):
    surf = QuadricSurface.fit(dome_points(TOP, R, 0.3))
    rng = np.random.default_rng(1)
    for _ in range(50):
        foot, n = sphere_foot(dome_points(TOP, R, 0.25, n=1, seed=int(rng.integers(1e9)))[0])
        p = foot + off * n  # above (off > 0) or below the tissue
        q, m, d = surf.closest_point(p)
        assert np.linalg.norm(q - foot) < 0.3e-3  # the quadric is 0.1 mm off the sphere
        assert np.degrees(np.arccos(min(1.0, m @ n))) < 1.0
        assert d == pytest.approx(off, abs=0.3e-3)
        plane = surf.tangent_plane(p)
        assert abs(plane.signed_distance(p)) == pytest.approx(abs(d), abs=1e-9)
        assert abs(plane.signed_distance(q)) < 1e-9


def test_the_surface_round_trips_through_json_and_refuses_bad_input():
    surf = QuadricSurface.fit(dome_points(TOP, R, 0.3))
    back = QuadricSurface.from_json(surf.to_json())
    uv = np.array([[0.01, -0.02], [0.0, 0.0]])
    assert np.allclose(back.point(uv), surf.point(uv), atol=1e-15)
    with pytest.raises(ValueError, match="at least 6"):
        QuadricSurface.fit(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="collinear"):
        QuadricSurface.fit(np.column_stack([np.linspace(0, 1, 20), np.zeros(20), np.zeros(20)]))
    bad = surf.to_json() | {"frame": np.eye(3).tolist()[:2]}
    with pytest.raises(ValueError, match="frame"):
        QuadricSurface.from_json(bad)


def test_the_plane_law_on_the_dome_passes_the_tangent_and_resists_the_normal():
    from vfkit.specify.surface import SurfaceFixture

    surf = QuadricSurface.fit(dome_points(TOP, R, 0.3))
    fx = SurfaceFixture(surf, k_tau=0.1, kp=0.01)
    foot, n = sphere_foot(TOP + [0.015, 0.01, 0.0])
    t = np.cross(n, [0.0, 1.0, 0.0])
    t /= np.linalg.norm(t)
    out = fx.filter(foot, np.concatenate([0.02 * t, np.zeros(3)])).twist[:3]
    assert np.allclose(out, 0.02 * t, atol=2e-4)  # along the tissue: passes
    out = fx.filter(foot, np.concatenate([-0.02 * n, np.zeros(3)])).twist[:3]
    assert out @ -n == pytest.approx(0.1 * 0.02, rel=0.05)  # into it: k_tau of it
    above = foot + 0.003 * n
    out = fx.filter(above, np.zeros(6)).twist[:3]
    assert out @ n < 0  # 3 mm above: pulled back onto the surface
    assert fx.gains()["k_tau"] == 0.1


def test_on_a_dome_the_true_tool_stays_on_the_tissue_in_the_closed_loop():
    from vfkit.control import Controller, ControllerConfig
    from vfkit.sim import PlantConfig, PumaPlant
    from vfkit.specify.surface import SurfaceFixture
    from vfkit.station.config import Q_START, station_arm
    from vfkit.station.loop import LoopRunner
    from vfkit.station.session import start_task_space

    top = np.array([0.52008, -0.1501, 0.40436])  # the station's start point
    surf = QuadricSurface.fit(dome_points(top, 0.10, 0.4))
    pc = PlantConfig()
    cc = ControllerConfig().model_copy(update={"tool_mass": pc.tool_mass})
    result = {}
    for on in (False, True):
        plant = PumaPlant(pc, q0=Q_START)
        ctrl = Controller(station_arm(plant=pc), cc, fixtures={"dome": SurfaceFixture(surf)})
        start_task_space(plant, ctrl, top)
        if on:
            assert ctrl.fixture_on("dome").ok
        d = []
        LoopRunner(
            plant,
            ctrl,
            source=lambda t, c: np.array([0.02, 0.0, -0.01, 0.0, 0.0, 0.0]),  # across and in
            on_tick=lambda t, pl, c, d=d: d.append(surf.closest_point(pl.tip())[2]),
        ).run(2.0)
        assert not ctrl.fault_log
        result[on] = 1e3 * np.abs(np.array(d))
    assert result[False].mean() > 5.0  # without it the push goes into the tissue
    assert result[True].max() < 0.6  # with it the true tool stays on the dome (mm)
