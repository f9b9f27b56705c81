"""The station on curved tissue in a real browser: the simulated camera over the dome, its
rate on the page, the tasks' fixtures on the registered surface, and a contour drawn by
clicking on the camera's image."""

import io
import threading
import time

import numpy as np
import pytest

from test_page import IDENTITY, _free_port, browser, wait  # noqa: F401 - the fixture
from vfkit.specify.surface import SurfaceCurveFixture, SurfaceFixture, SurfaceWithinFixture
from vfkit.station.live import LiveStation
from vfkit.teleop import MasterConfig


@pytest.fixture(scope="module")
def dome_station(browser):  # noqa: F811
    st = LiveStation(
        "plane",
        vf=False,
        master=MasterConfig(R_master_to_robot=IDENTITY, timeout=0.25),
        tissue="dome",
    )
    page = st.serve_page(port=_free_port())
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    tab = browser.new_page(viewport={"width": 1280, "height": 800})
    tab.goto(f"http://127.0.0.1:{page.port}/")
    tab.get_by_role("button", name="Emergency stop").wait_for(timeout=60_000)
    yield st, page, tab
    tab.close()
    st.stop()
    th.join(timeout=10)
    st.close()


def test_the_camera_runs_its_rate_is_shown_and_the_fixtures_are_on_the_tissue(dome_station):
    st, page, tab = dome_station
    wait(lambda: (st.status()["camera"] or {}).get("registered"), timeout=60)
    wait(lambda: st.scene_version >= 1, timeout=30)  # the tasks moved onto the surface
    fx = st.scene.fixtures
    assert isinstance(fx["plane"], SurfaceFixture)
    assert isinstance(fx["curve"], SurfaceCurveFixture)
    assert isinstance(fx["within"], SurfaceWithinFixture)
    wait(lambda: st.status()["camera"]["frames"] > 20, timeout=30)
    cam = st.status()["camera"]
    assert cam["target_hz"] == 15.0 and cam["achieved_hz"] > 0 and cam["error"] is None
    assert cam["points"] >= 70 and cam["residual_mm"] < 0.5
    tab.locator("p", has_text="achieved").first.wait_for(timeout=10_000)  # on the page
    # the tool starts on the tissue: the plane law's distance there is the dome's
    assert abs(st.surface.closest_point(st.plant.tip())[2]) < 1e-3
    assert page.errors() == []


def _panel_box(tab):
    """The camera image's panel on the screen: the largest patch of its table's grey."""
    from PIL import Image
    from scipy import ndimage

    img = np.asarray(Image.open(io.BytesIO(tab.screenshot())).convert("RGB")).astype(int)
    grey = np.array([103, 111, 122])  # the rendered table, as the page shows it
    mask = np.all(np.abs(img - grey) < 7, axis=2)
    mask[:, 900:] = False  # the side panel (its own copy of the image)
    lab, n = ndimage.label(ndimage.binary_closing(mask, iterations=3))
    assert n > 0, "the camera panel is not on the screen"
    big = 1 + int(np.argmax(ndimage.sum(mask, lab, range(1, n + 1))))
    ys, xs = np.nonzero(lab == big)
    assert len(xs) > 5000, "the camera panel is not on the screen"
    return xs.min(), ys.min(), xs.max() + 1, ys.max() + 1


def test_a_contour_drawn_on_the_camera_image_lies_on_the_tissue(dome_station):
    from vfkit.vision import mujoco_camera
    from vfkit.vision.scene import VisionScene

    st, _, tab = dome_station
    wait(lambda: st.surface is not None and st.scene_version >= 1, timeout=60)
    wait(lambda: st.status()["camera"]["frames"] > 10, timeout=30)
    time.sleep(1.0)  # the panel's image reaches the browser
    x0, y0, x1, y1 = _panel_box(tab)
    vs = VisionScene()
    true = mujoco_camera(vs.model, vs.data, "cam", 640, 480)
    vs.close()
    top = np.asarray(st.scene.planes["table"].origin)
    # the ring's centre off the image's middle, so that a flipped or mirrored panel shows
    aim = st.surface.intersect_ray(top + [0.012, 0.008, 0.3], [0.0, 0.0, -1.0])
    u0, v0 = true.project(aim[None])[0]
    tab.get_by_text("Contour (draw the region)").click()
    tab.get_by_role("button", name="Draw on the tissue").click()
    time.sleep(0.5)
    for k in range(12):  # a ring of clicks 30 image pixels about the top, on the image
        a = 2 * np.pi * k / 12
        u, v = u0 + 30 * np.cos(a), v0 + 22 * np.sin(a)
        tab.mouse.click(x0 + (u + 0.5) / 640 * (x1 - x0), y0 + (v + 0.5) / 480 * (y1 - y0))
        time.sleep(0.15)
    tab.get_by_role("button", name="Finish drawing").click()
    wait(lambda: st.pending_contour is not None, timeout=15)
    contour, source = st.pending_contour
    assert source == "the page" and contour.surface is not None
    h = np.array([st.surface.closest_point(p)[2] for p in contour.points])
    assert np.abs(h).max() < 1e-6  # on the registered tissue
    c = contour.points.mean(axis=0)
    # about the point clicked round on the image (the screen's panel is found to a few
    # pixels, each about 1.6 mm of tissue); a flipped or mirrored panel would be 20+ mm off
    assert np.linalg.norm(c[:2] - aim[:2]) < 8e-3
    r = np.linalg.norm(contour.points[:, :2] - c[:2], axis=1)
    assert 8e-3 < r.mean() < 25e-3  # 30 px at about 0.5 mm a pixel
    version = st.scene_version
    tab.get_by_role("button", name="Accept new contour").click()
    wait(lambda: st.scene_version == version + 1, timeout=15)
    assert isinstance(st.scene.fixtures["within"], SurfaceWithinFixture)
