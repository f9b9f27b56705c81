"""The station on curved tissue, without a browser: the camera's registration and report
as commands, the tasks' fixtures moved onto the surface, contours drawn on it, and the
true tool held on the dome by the surface plane law in the live loop."""

import threading
import time

import numpy as np
import pytest

from vfkit.specify.surface import QuadricSurface, SurfaceFixture, SurfaceWithinFixture, dome_points
from vfkit.station.live import LiveStation
from vfkit.teleop.netproc import Channel

TOP = np.array([0.52008, -0.1501, 0.40436])  # the station's start point, the dome's top


@pytest.fixture
def dome():
    st = LiveStation("plane", vf=False, tissue="dome")
    ch = Channel()
    st.attach(ch)
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    yield st, ch
    st.stop()
    th.join(timeout=10)
    st.close()
    ch.close(unlink=True)


def wait(pred, timeout=10.0):
    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < timeout, "condition not reached"
        time.sleep(0.02)


def test_a_bad_tissue_or_camera_rate_is_refused_by_name():
    with pytest.raises(ValueError, match="tissue must be one of plane, dome"):
        LiveStation("plane", tissue="bowl")
    with pytest.raises(ValueError, match="camera rate"):
        LiveStation("plane", tissue="dome", camera_rate=0.0)


def test_a_registered_surface_moves_the_tasks_onto_the_tissue(dome):
    st, ch = dome
    assert abs(st.plant.tip()[2] - TOP[2]) < 1e-3  # it starts on the dome's top
    surf = QuadricSurface.fit(dome_points(TOP, 0.10, 0.4, 400, 0, 1e-4))
    ch.put_command({"cmd": "surface", "surface": {"type": "quadric"}})  # malformed
    wait(lambda: st.refused_total == 1)
    assert "origin, frame, coefficients" in st.refused[-1][1]
    ch.put_command({"cmd": "surface", "surface": surf.to_json()})
    wait(lambda: st.scene_version == 1)
    assert isinstance(st.scene.fixtures["plane"], SurfaceFixture)
    assert isinstance(st.scene.fixtures["within"], SurfaceWithinFixture)
    assert st.status()["surface"]["residual_mm"] == pytest.approx(surf.residual_mm)
    # a re-registration in the same frame reaches the active fixtures; another frame does not
    moved = QuadricSurface.fit(dome_points(TOP, 0.10, 0.4, 400, 1, 1e-4), (surf.origin, surf.E))
    ch.put_command({"cmd": "surface", "surface": moved.to_json()})
    wait(lambda: np.allclose(st.scene.fixtures["plane"].surface.c, moved.c))
    other = QuadricSurface.fit(dome_points(TOP + [0.01, 0, 0], 0.10, 0.4, 400, 2))
    ch.put_command({"cmd": "surface", "surface": other.to_json()})
    wait(lambda: st.refused_total == 2)
    assert "first registration's frame" in st.refused[-1][1]
    # the camera's report is checked and shown
    ch.put_command({"cmd": "camera_report", "target_hz": 15.0, "achieved_hz": float("nan")})
    wait(lambda: st.refused_total == 3)
    ch.put_command({"cmd": "camera_report", "target_hz": 15.0, "achieved_hz": 14.2, "frames": 9})
    wait(lambda: st.status()["camera"] is not None)
    assert st.status()["camera"]["achieved_hz"] == 14.2 and st.status()["tissue"] == "dome"
    # a contour drawn on the tissue is a contour on the surface
    th = np.linspace(0, 2.1 * np.pi, 300)
    uv = moved.uv(TOP) + np.column_stack([0.02 * np.cos(th), 0.015 * np.sin(th)])
    ch.put_command({"cmd": "contour_propose", "points": moved.point(uv).tolist()})
    wait(lambda: st.pending_contour is not None)
    c, _ = st.pending_contour
    assert c.surface is not None and np.abs(moved.height_residuals(c.points)).max() < 1e-9
    # the plane law on the dome holds the true tool on it while the hand pushes in
    ch.put_command({"cmd": "fixture", "name": "plane"})
    ch.put_command({"cmd": "admittance", "on": True})
    wait(lambda: st.ctrl.modes.fixture == "plane" and st.ctrl.modes.admittance)
    center = TOP - [0.0, 0.0, 0.10]
    depth = []
    t_end = time.monotonic() + 1.5
    while time.monotonic() < t_end:  # the hand 3 cm into the tissue and 2 cm across
        tip = st.plant.tip()
        ch.put_command({"cmd": "hand", "position": (tip + [0.02, 0.0, -0.03]).tolist()})
        depth.append(0.10 - np.linalg.norm(st.plant.tip() - center))
        time.sleep(1 / 30)
    assert max(depth) < 1.5e-3  # the true tip stays within 1.5 mm of the true dome
    assert np.linalg.norm(st.plant.tip()[:2] - TOP[:2]) > 2e-3  # it moved along the tissue


def test_a_plane_station_refuses_a_surface():
    st = LiveStation("plane", vf=False)
    surf = QuadricSurface.fit(dome_points(TOP, 0.10, 0.4))
    st.execute({"cmd": "surface", "surface": surf.to_json()})
    assert "tissue is a plane" in st.refused[-1][1]
    st.close()


def test_with_the_task_fixture_on_the_first_registration_swaps_it_for_its_surface_law():
    st = LiveStation("plane", vf=True, tissue="dome")
    ch = Channel()
    st.attach(ch)
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    try:
        assert st.ctrl.modes.fixture == "plane"
        surf = QuadricSurface.fit(dome_points(TOP, 0.10, 0.4, 400, 0, 1e-4))
        ch.put_command({"cmd": "surface", "surface": surf.to_json()})
        wait(lambda: st.scene_version == 1)
        assert st.ctrl.modes.fixture == "plane"  # still on, now the surface law
        assert isinstance(st.ctrl.fixtures["plane"], SurfaceFixture)
        assert st.ctrl.fixtures["plane"] is st.scene.fixtures["plane"]
        # a report with a bad count is refused, the rest of the station goes on
        n = st.refused_total
        ch.put_command({"cmd": "camera_report", "target_hz": 15, "achieved_hz": 1, "frames": -1})
        wait(lambda: st.refused_total == n + 1)
        assert "frames must be a count" in st.refused[-1][1]
        assert st.ctrl.mode.value == "task" and st.ctrl.fault is None
    finally:
        st.stop()
        th.join(timeout=10)
        st.close()
        ch.close(unlink=True)


def test_a_dome_phantom_is_a_sphere_in_the_plant():
    from vfkit.sim import DomePhantom, PlantConfig, PumaPlant

    plant = PumaPlant(PlantConfig(phantom=DomePhantom(top=tuple(TOP), radius=0.1)))
    g = plant.model.geom("phantom")
    assert plant.model.geom_type[g.id] == 2  # mjGEOM_SPHERE
    assert plant.model.geom_size[g.id][0] == pytest.approx(0.1)
    assert np.allclose(plant.data.geom_xpos[g.id], TOP - [0, 0, 0.1])
    with pytest.raises(ValueError, match="radius"):
        DomePhantom(top=tuple(TOP), radius=-1.0)


def test_the_registered_tissue_is_declared_a_forbidden_surface_that_follows_the_camera(dome):
    """The first registration declares the constraint ``tissue`` (off: the tasks trace on
    the tissue itself), and each registration after, in the same frame, moves it."""
    from vfkit.fixtures.constraints import ForbiddenSurface

    st, ch = dome
    surf = QuadricSurface.fit(dome_points(TOP, 0.10, 0.4, 400, 0, 1e-4))
    ch.put_command({"cmd": "surface", "surface": surf.to_json()})
    wait(lambda: st.status()["constraints"] is not None)
    c = st.status()["constraints"]
    assert "tissue" in c["clearance_mm"] and c["active"] == []
    tissue = st.ctrl.constraints.constraints["tissue"]
    assert isinstance(tissue, ForbiddenSurface) and tissue.margin == 2e-3
    moved = QuadricSurface.fit(dome_points(TOP, 0.10, 0.4, 400, 1, 1e-4), (surf.origin, surf.E))
    ch.put_command({"cmd": "surface", "surface": moved.to_json()})
    wait(lambda: np.allclose(tissue.surface.c, moved.c))
