"""The station on curved tissue in a real browser: the simulated camera over the dome, its
rate on the page, the tasks' fixtures on the registered surface, and a contour drawn by
clicking on the camera's image."""

import io
import threading
import time

import numpy as np
import pytest

from test_page import _free_port, browser, wait  # noqa: F401 - the fixture
from vfkit.specify.surface import SurfaceCurveFixture, SurfaceFixture, SurfaceWithinFixture
from vfkit.station.config import page_master
from vfkit.station.live import LiveStation


@pytest.fixture(scope="module")
def dome_station(browser):  # noqa: F811
    st = LiveStation(
        "plane",
        vf=False,
        master=page_master(),
        tissue="dome",
    )
    page = st.serve_page(port=_free_port())
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    tab = browser.new_page(viewport={"width": 1280, "height": 800})
    tab.goto(page.url)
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


def _panel_rebuilt(tab):
    """The page rebuilds its panel once it sees the surface scene: wait until one panel
    stands (during the rebuild the old and the new are both on the page)."""
    folder = tab.get_by_text("Contour (draw the region)")
    t0 = time.monotonic()
    stable = 0
    while stable < 5:
        assert time.monotonic() - t0 < 30, "the panel was not rebuilt"
        stable = stable + 1 if folder.count() == 1 else 0
        time.sleep(0.1)


def _stable_panel_homography(tab):
    """The panel's homography once two screenshots in a row agree (the view has settled)."""
    t0 = time.monotonic()
    prev = None
    while True:
        assert time.monotonic() - t0 < 30, "the panel did not settle on the screen"
        to_screen = _panel_homography(tab)
        corners = np.array([to_screen(u, v) for u, v in ((0, 0), (639, 0), (639, 479), (0, 479))])
        if prev is not None and np.abs(corners - prev).max() < 1.0:
            return to_screen
        prev = corners
        time.sleep(0.3)


def _panel_homography(tab):
    """Camera-image pixel → screen point: the homography onto the panel's four corners, found
    as the outline of its table grey in a screenshot."""
    import cv2
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(tab.screenshot())).convert("RGB")).astype(int)
    grey = np.array([103, 111, 122])  # the rendered table, as the page shows it
    mask = np.all(np.abs(img - grey) < 10, axis=2).astype(np.uint8)
    mask[:, 900:] = 0  # the side panel (its own copy of the image)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((15, 15), np.uint8))  # shaded links
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    assert contours, "the camera panel is not on the screen"
    outline = max(contours, key=cv2.contourArea)
    assert cv2.contourArea(outline) > 5000, "the camera panel is not on the screen"
    quad = cv2.approxPolyDP(outline, 0.02 * cv2.arcLength(outline, True), True).reshape(-1, 2)
    assert len(quad) == 4, f"the panel's outline has {len(quad)} corners, not 4"
    c = quad.mean(axis=0)
    order = np.argsort(np.arctan2(quad[:, 1] - c[1], quad[:, 0] - c[0]))  # from top-left
    tl, tr, br, bl = quad[order].astype(np.float32)
    src = np.float32([[-0.5, -0.5], [639.5, -0.5], [639.5, 479.5], [-0.5, 479.5]])
    H = cv2.getPerspectiveTransform(src, np.float32([tl, tr, br, bl]))

    def to_screen(u, v):
        x = H @ np.array([u, v, 1.0])
        return x[0] / x[2], x[1] / x[2]

    return to_screen


def test_a_contour_drawn_on_the_camera_image_lies_on_the_tissue(dome_station):
    from vfkit.vision import mujoco_camera
    from vfkit.vision.scene import VisionScene

    st, _, tab = dome_station
    wait(lambda: st.surface is not None and st.scene_version >= 1, timeout=60)
    wait(lambda: st.status()["camera"]["frames"] > 10, timeout=30)
    _panel_rebuilt(tab)
    vs = VisionScene()
    true = mujoco_camera(vs.model, vs.data, "cam", 640, 480)
    vs.close()
    top = np.asarray(st.scene.planes["table"].origin)
    # a ring 16 x 12 px about a centre 20 px left of and 20 px below the image's centre (the
    # axes a flip mirrors about), near the top's pixel: a panel flipped either way would put
    # the ring 15+ mm from where it was drawn
    u0, v0 = 319.5 - 20.0, 239.5 + 20.0
    assert np.hypot(*(true.project(top[None])[0] - [u0, v0])) < 25.0  # on the dome's cap

    def on_tissue(u, v):
        o, d = true.rays(np.array([[u, v]]))
        return st.surface.intersect_ray(o, d[0])

    aim = on_tissue(u0, v0)
    flipped = [on_tissue(u0, 2 * 239.5 - v0), on_tissue(2 * 319.5 - u0, v0)]
    assert min(np.linalg.norm(f[:2] - aim[:2]) for f in flipped) > 0.015
    tab.get_by_text("Contour (draw the region)").click()
    tab.get_by_role("button", name="Draw on the tissue").click()
    tab.get_by_text("Drawing: click on").wait_for(timeout=30_000)  # clicks draw from now
    to_screen = _stable_panel_homography(tab)  # the view has turned to face the image
    ring = []  # where each click should land on the tissue, through the true camera
    for k in range(12):
        a = 2 * np.pi * k / 12
        u, v = u0 + 16 * np.cos(a), v0 + 12 * np.sin(a)
        ring.append(on_tissue(u, v))
        tab.mouse.click(*to_screen(u, v))
        tab.get_by_text(f"Drawing: {k + 1} point").wait_for(timeout=30_000)
    tab.get_by_role("button", name="Finish drawing").click()
    wait(lambda: st.pending_contour is not None, timeout=15)
    contour, source = st.pending_contour
    assert source == "the page" and contour.surface is not None
    h = np.array([st.surface.closest_point(p)[2] for p in contour.points])
    assert np.abs(h).max() < 1e-6  # on the registered tissue
    # every click lies where it was aimed on the image, to a few screen pixels (about 1 mm
    # of tissue each, on the view that faces the image), and the ring keeps its size
    near = [np.linalg.norm(contour.points[:, :2] - q[:2], axis=1).min() for q in ring]
    assert max(near) < 4e-3, np.round(np.array(near) * 1e3, 1)
    c = contour.points.mean(axis=0)
    r = np.linalg.norm(contour.points[:, :2] - c[:2], axis=1)
    ring = np.array(ring)
    r_true = np.linalg.norm(ring[:, :2] - ring[:, :2].mean(axis=0), axis=1)
    assert abs(r.mean() - r_true.mean()) < 3e-3
    version = st.scene_version
    tab.get_by_role("button", name="Accept new contour").click()
    wait(lambda: st.scene_version == version + 1, timeout=15)
    assert isinstance(st.scene.fixtures["within"], SurfaceWithinFixture)
