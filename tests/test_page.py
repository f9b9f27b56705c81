"""The station page in a real browser: Debian's chromium driven by Playwright."""

import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from playwright.sync_api import TimeoutError as PlaywrightTimeout
from playwright.sync_api import sync_playwright

from vfkit.station.chromium import CHROMIUM_ARGS, chromium_path, handle_arrow, screenshot
from vfkit.station.config import page_master
from vfkit.station.live import LiveStation

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = chromium_path()


@pytest.fixture(scope="module")
def browser():
    """Debian's chromium driven by Playwright, shared by the module's tests."""
    assert CHROMIUM, "the page tests need Debian's chromium (.ci/run installs it)"
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
        yield b
        b.close()


@pytest.fixture(scope="module")
def page_station(browser):
    st = LiveStation("plane", vf=True, master=page_master())
    page = st.serve_page(port=_free_port())  # its own process
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    tab = browser.new_page(viewport={"width": 1280, "height": 800})
    tab.page_errors = []  # the page's uncaught script errors, checked at the end
    tab.on("pageerror", lambda e: tab.page_errors.append(str(e)))
    tab.goto(page.url)
    tab.get_by_role("button", name="Emergency stop").wait_for(timeout=60_000)
    yield st, page, tab
    tab.close()
    st.stop()
    th.join(timeout=10)
    st.close()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait(pred, timeout=5.0, show=None):
    """Poll ``pred`` until true; after ``timeout`` s fail, saying what ``show()`` returns."""
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 >= timeout:
            raise AssertionError(f"condition not reached{': ' + str(show()) if show else ''}")
        time.sleep(0.02)


def text_input(tab, label: str):
    """A viser text box by its label (viser's label does not point at its input)."""
    return tab.locator(
        f"xpath=//label[text()='{label}']/ancestor::div[contains(@class, 'Flex-root')][1]//input"
    )


def status_text(tab):
    """The page's readouts (tool, fixture, deviation, force, loop, mode; a fault first)."""
    return tab.locator("p", has_text="Tool x").first.inner_text()


BANNER = re.compile(
    r"^(OBSERVER|NOT ENGAGED|ENGAGED|ENGAGING|CLUTCHED|WATCHDOG TRIPPED|HANDLE JUMPED|FAULT|E-STOP|"
    r"[A-Z]+ SPACE|MASTER)"
)


def banner(tab) -> str:
    """The drive panel's state banner, as a person reads it."""
    return tab.get_by_role("button").filter(has_text=BANNER).first.inner_text()


def dropdown(tab, label: str):
    """A viser dropdown by its label (what it shows: ``.input_value()``)."""
    return tab.get_by_role("textbox", name=label, exact=True)


def choose(tab, label: str, option: str) -> None:
    """Pick ``option`` in the viser dropdown labelled ``label``, as a person would."""
    dropdown(tab, label).click()
    tab.get_by_role("option", name=option, exact=True).click()


def test_the_page_loads_and_shows_the_station(page_station):
    st, _, tab = page_station
    wait(lambda: "Mode task" in status_text(tab) and "Fixture plane" in status_text(tab))
    for name in ("Acknowledge", "Task space", "Joint space", "Motors on", "Apply fixture"):
        assert tab.get_by_role("button", name=name, exact=True).is_visible(), name
    wait(lambda: banner(tab).startswith("NOT ENGAGED"))


def test_emergency_stop_latches_and_a_refused_action_shows_its_reason(page_station):
    st, _, tab = page_station
    assert dropdown(tab, "Fixture").input_value() == "plane"
    tab.get_by_role("button", name="Emergency stop").click()
    tab.get_by_text("FAULT:").wait_for(timeout=5000)
    assert st.ctrl.modes.fault is not None
    wait(lambda: banner(tab).startswith("E-STOP"))
    # the dropdown follows the station: the stop switched the fixture off
    wait(lambda: dropdown(tab, "Fixture").input_value() == "off")
    # refused while the fault latches
    tab.get_by_role("button", name="Task space", exact=True).click()
    refused = tab.locator("p", has_text="Refused — task space").first
    refused.wait_for(timeout=5000)
    assert "acknowledge it first" in refused.inner_text()  # the mode machine's reason
    assert st.ctrl.modes.fault is not None  # still latched: nothing cleared it
    tab.get_by_role("button", name="Acknowledge", exact=True).click()
    wait(lambda: st.ctrl.modes.fault is None)
    wait(lambda: "FAULT" not in status_text(tab))
    # the next success clears the refusal line; the banner names the next step
    wait(lambda: tab.locator("p", has_text="Refused —").count() == 0)
    wait(lambda: "SPACE" in banner(tab))


def test_switching_to_task_space_and_enabling_a_fixture(page_station):
    st, _, tab = page_station
    tab.get_by_role("button", name="Motors on", exact=True).click()
    wait(lambda: st.status()["motors_ready"], timeout=10)
    tab.get_by_role("button", name="Task space", exact=True).click()
    wait(lambda: st.ctrl.modes.mode.value == "task", timeout=10)
    choose(tab, "Fixture", "plane")
    tab.get_by_role("button", name="Apply fixture").click()
    wait(lambda: st.ctrl.modes.fixture == "plane")
    wait(lambda: "Mode task" in status_text(tab) and "Fixture plane" in status_text(tab))
    wait(lambda: banner(tab).startswith("NOT ENGAGED"))


def test_the_handle_dragged_while_not_engaged_leaves_the_tool_and_snaps_back(page_station):
    st, _, tab = page_station
    wait(lambda: banner(tab).startswith("NOT ENGAGED") and not st.engaged)
    tab.get_by_label("Show trace").uncheck()
    wait(lambda: "Handle at the tool" in status_text(tab))
    p0 = st.plant.tip().copy()
    grab, d = _handle_arrow(tab)
    tab.mouse.move(*grab)
    tab.mouse.down()
    apart = None
    for k in range(1, 300):  # keep moving (a still handle counts as let go) until it is apart
        tab.mouse.move(*(grab + min(3 * k, 90) * d + (k % 2) * np.array([0.0, 1.0])))
        m = re.search(r"Handle ([\d.]+) mm from the tool", status_text(tab))
        if m and float(m.group(1)) > 10.0:
            apart = float(m.group(1))
            assert banner(tab).startswith("NOT ENGAGED")
            break
        time.sleep(0.03)
    tab.mouse.up()
    assert apart is not None, "the dragged handle never left the tool"
    assert np.linalg.norm(st.plant.tip() - p0) < 5e-4  # the tool stayed: nothing engaged
    wait(lambda: "Handle at the tool" in status_text(tab), timeout=10)  # it snapped back
    assert np.linalg.norm(st.plant.tip() - p0) < 5e-4
    tab.get_by_label("Show trace").check()


def test_a_watchdog_trip_shows_on_the_banner_and_one_press_engages_again(page_station):
    st, _, tab = page_station
    wait(lambda: st.ctrl.modes.mode.value == "task")
    tab.get_by_role("button", name="Engage", exact=True).click()
    wait(lambda: st.engaged)
    wait(lambda: banner(tab).startswith("ENGAGED"), show=lambda: (banner(tab), st.status()))
    tab.get_by_label("Clutch").check()
    wait(lambda: banner(tab).startswith("CLUTCHED"))
    tab.get_by_label("Clutch").uncheck()
    wait(lambda: banner(tab).startswith("ENGAGED"))
    st.request("trip", lambda: st.link.trip("watchdog timeout"))  # as the watchdog trips
    wait(lambda: not st.engaged)
    wait(lambda: banner(tab).startswith("WATCHDOG TRIPPED"))
    # the button's label follows in the same update as the banner (a message apart)
    tab.get_by_role("button", name="Engage", exact=True).wait_for(timeout=5000)  # not ticked
    tab.get_by_role("button").filter(has_text=BANNER).first.click()  # one press
    wait(lambda: st.engaged)
    wait(lambda: banner(tab).startswith("ENGAGED"))
    tab.get_by_role("button", name="Disengage").click()
    wait(lambda: not st.engaged)
    wait(lambda: banner(tab).startswith("NOT ENGAGED"))


def panel_left(tab) -> float:
    """The control panel's left edge on screen (px): the 3D view is left of it."""
    return tab.get_by_role("button", name="Emergency stop").bounding_box()["x"]


def _handle_arrow(tab) -> tuple[np.ndarray, np.ndarray]:
    """Where to grab the handle's red (x) arrow on screen, and the arrow's direction (px)."""
    return handle_arrow(screenshot(tab), int(panel_left(tab)) - 10)


def drag_handle(tab, pixels: float) -> None:
    """Drag the handle gizmo along its red (x) arrow by about ``pixels`` on screen (the
    trace should be hidden: its colours would look like arrows)."""
    time.sleep(0.3)
    grab, d = _handle_arrow(tab)
    tab.mouse.move(*(grab - 2 * d))
    time.sleep(0.2)
    tab.mouse.move(*grab)
    time.sleep(0.3)
    tab.mouse.down()
    time.sleep(0.2)
    n = max(1, int(pixels / 3))
    for k in range(1, n + 1):  # along the arrow, 3 px a step
        tab.mouse.move(*(grab + 3 * k * d))
        time.sleep(0.03)
    tab.mouse.up()


def test_dragging_the_handle_moves_the_tool_and_the_fixture_holds_the_plane(page_station):
    st, page, tab = page_station
    wait(lambda: st.ctrl.modes.mode.value == "task" and st.ctrl.modes.fixture == "plane")
    tab.get_by_role("button", name="Engage", exact=True).click()  # one fresh engage
    wait(lambda: st.engaged)
    wait(lambda: banner(tab).startswith("ENGAGED"))  # the station's state, on the page
    tab.get_by_label("Show trace").uncheck()  # the trace's colours would look like arrows
    p0 = st.plant.tip().copy()
    drag_handle(tab, 90)
    wait(lambda: st.plant.tip()[0] - p0[0] > 0.01, timeout=5)  # the true tool follows
    moved = st.plant.tip() - p0
    plane = st.scene.planes["table"]
    assert abs(plane.signed_distance(st.plant.tip())) < 0.001  # held on the plane
    assert abs(moved[1]) < 0.005
    tab.get_by_role("button", name="Disengage").click()
    wait(lambda: not st.engaged)
    tab.get_by_label("Show trace").check()


def test_gains_are_edited_live_and_a_bad_value_is_refused_with_its_reason(page_station):
    st, _, tab = page_station
    fx = st.scene.fixtures["plane"]
    before = fx.k_tau
    tab.get_by_text("Gains: plane").click()
    box = tab.get_by_label("k_tau", exact=True).first
    box.wait_for(timeout=15_000)  # generous: the whole suite loads the two cores
    box.fill("-1")
    box.press("Enter")
    refused = tab.locator("p", has_text="Refused — gain plane.k_tau").first
    refused.wait_for(timeout=15_000)
    assert "k_tau must be" in refused.inner_text() and fx.k_tau == before
    # at the top, and in the folder of the box that was edited
    wait(lambda: tab.locator("p", has_text="Refused — gain plane.k_tau").count() == 2)
    box.fill("0.2")
    box.press("Enter")
    wait(lambda: fx.k_tau == 0.2, timeout=15)  # the law uses it from the next tick


def test_the_joint_space_panel_moves_a_joint_with_the_planner(page_station):
    st, _, tab = page_station
    tab.get_by_role("button", name="Joint space", exact=True).click()
    wait(lambda: st.ctrl.modes.mode.value == "joint")
    tab.get_by_text("Joint space", exact=True).last.click()  # open the folder
    q6 = float(np.degrees(st.plant.data.qpos[5]))
    box = tab.get_by_label("q6 (deg)", exact=True)
    box.wait_for(timeout=5000)
    box.fill(f"{q6 + 10.0:.2f}")
    box.press("Enter")
    time.sleep(0.3)
    tab.get_by_role("button", name="Go (quintic)").click()
    q_before = st.plant.data.qpos[:6].copy()
    wait(lambda: abs(np.degrees(st.plant.data.qpos[5]) - (q6 + 10.0)) < 0.5, timeout=10)
    assert not [r for r in st.refused if r[0] == "joint move"]
    # the joints nobody edited stay where they were (their targets follow the arm)
    assert np.abs(np.degrees(st.plant.data.qpos[:5] - q_before[:5])).max() < 0.5


def test_record_scene_admittance_and_plots_from_the_page(page_station, tmp_path):
    st, _, tab = page_station
    tab.get_by_text("Trial recording", exact=True).click()  # open the folder
    box = text_input(tab, "File (.parquet)")
    assert box.input_value() == "out/trial-{time}.parquet"  # the default: a folder made
    tab.get_by_role("button", name="Record", exact=True).click()  # the default path works
    wait(lambda: st.status()["recording"] is not None)
    default = Path(st.status()["recording"])
    assert default.parent.resolve() == (Path.cwd() / "out").resolve()
    tab.get_by_role("button", name="Stop recording").click()
    wait(lambda: default.exists(), timeout=10)
    listed = tab.locator("p", has_text="Recorded:").filter(has_text=str(default))
    listed.first.wait_for(timeout=10_000)
    default.unlink()
    template = tmp_path / "not-yet" / "trial-{time}.parquet"  # a folder that does not exist
    box.fill(str(template))
    box.press("Enter")
    pressed = time.time()
    tab.get_by_role("button", name="Record", exact=True).click()
    wait(lambda: st.status()["recording"] is not None)
    trial = Path(st.status()["recording"])
    stamp = time.mktime(time.strptime(trial.stem.removeprefix("trial-"), "%Y%m%d-%H%M%S"))
    assert trial.parent == template.parent and pressed - 1 <= stamp <= time.time()
    tab.locator("p", has_text="recording").first.wait_for(timeout=5000)
    time.sleep(0.3)
    tab.get_by_role("button", name="Stop recording").click()
    wait(lambda: trial.exists(), timeout=10)
    listed = tab.locator("p", has_text="Recorded:").filter(has_text=str(trial))
    listed.first.wait_for(timeout=10_000)
    # the same name again is refused, never overwritten
    box.fill(str(trial))
    box.press("Enter")
    tab.get_by_role("button", name="Record", exact=True).click()
    tab.locator("p", has_text="exists already").first.wait_for(timeout=10_000)
    assert st.status()["recording"] is None
    # a scene that cannot be read is refused with its reason; the running one stays
    tab.get_by_text("Scene", exact=True).first.click()
    box = text_input(tab, "Scene file (.toml)")
    box.fill("/nonexistent/scene.toml")
    box.press("Enter")
    tab.get_by_role("button", name="Load scene").click()
    refused = tab.locator("p", has_text="Refused — load scene").first
    refused.wait_for(timeout=5000)
    assert "cannot read scene file" in refused.inner_text() and st.scene_version == 0
    # hybrid admittance is switched from the page (task space first)
    tab.get_by_role("button", name="Task space", exact=True).click()
    wait(lambda: st.ctrl.modes.mode.value == "task", timeout=10)
    tab.get_by_text("Hybrid admittance (simulated hand)").click()
    tab.get_by_label("Hybrid admittance", exact=True).check()
    wait(lambda: st.ctrl.admittance.enabled)
    tab.get_by_label("Hybrid admittance", exact=True).uncheck()
    wait(lambda: not st.ctrl.admittance.enabled)
    # the live plots are an image in the panel, redrawn by the page process
    import io

    from PIL import Image

    def plot():
        for im in tab.locator("img").all():
            b = im.bounding_box()
            if b and b["width"] > 200:
                return im
        return None

    wait(lambda: plot() is not None)
    im = np.asarray(Image.open(io.BytesIO(plot().screenshot())).convert("L"))
    assert im.std() > 10  # drawn curves and axes, not the blank placeholder


def test_the_panel_confirms_a_fixture_and_offers_only_what_applies(page_station):
    st, _, tab = page_station
    folder = tab.get_by_text("Contour (draw the region)")
    folder.click()  # open (it starts closed), and closed again below for the later tests
    accept = tab.get_by_role("button", name="Accept new contour")
    accept.wait_for(timeout=15_000)
    if st.status()["contour"].get("pending") is None:  # nothing drawn: nothing to accept
        assert accept.is_disabled()
        assert tab.get_by_role("button", name="Reject new contour").is_disabled()
    folder.click()
    apply_fx = tab.get_by_role("button", name="Apply fixture")
    apply_fx.scroll_into_view_if_needed()
    apply_fx.click()
    done = tab.locator("p", has_text="Done — fixture").first
    done.wait_for(timeout=15_000)  # beside the button that asked for it
    assert f"fixture {st.status()['fixture'] or 'off'}" in done.inner_text()  # as it is now


def test_a_screenshot_shows_the_page(page_station):
    _, _, tab = page_station
    out = ROOT / "out"
    out.mkdir(exist_ok=True)
    path = out / "station.png"
    tab.screenshot(path=str(path))
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    img = np.frombuffer(tab.screenshot(), dtype=np.uint8)
    assert img.std() > 10  # not a blank page
    errors = page_station[1].errors()
    assert not errors, errors  # the view refreshed cleanly
    assert not tab.page_errors, tab.page_errors  # and the page ran without a script error


def test_a_live_study_is_prompted_and_started_from_the_page(browser, tmp_path):
    from vfkit.station.questionnaire import TLX_SCALES
    from vfkit.study.live import LiveStudy
    from vfkit.study.protocol import StudyConfig

    st = LiveStation("plane", vf=False, master=page_master())
    study = LiveStudy(st, StudyConfig(users=1, trials=2, seconds=0.3, seed=1), tmp_path / "s")
    page = st.serve_page(port=_free_port())
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()

    def trial() -> None:
        """Start trial, wait at the start point, Engage: the recording begins."""
        tab.get_by_role("button", name="Start trial").click()
        tab.locator("p", has_text="At the start.").first.wait_for(timeout=20_000)
        assert study.state == "ready" and not st.engaged
        assert tab.get_by_role("button", name="Start trial").is_disabled()
        tab.get_by_role("button", name="Engage", exact=True).click()

    try:
        tab = browser.new_page(viewport={"width": 1280, "height": 800})
        tab.goto(page.url)
        prompt = tab.locator("p", has_text="Next:").first
        prompt.wait_for(timeout=60_000)
        assert "trial 1 of 12" in prompt.inner_text() and "blue circle" in prompt.inner_text()
        assert prompt.bounding_box()["y"] < 300  # the study at the top of the panel
        assert tab.get_by_role("button", name="Abort trial").is_disabled()
        trial()
        wait(lambda: len(study.results) == 1, timeout=20)
        tab.locator("p", has_text="1/12 trials written").first.wait_for(timeout=10_000)
        assert "weighted deviation" in tab.locator("p", has_text="1/12 trials").first.inner_text()
        assert "trial 2 of 12" in tab.locator("p", has_text="Next:").first.inner_text()
        submit = tab.get_by_role("button", name="Submit questionnaire")
        assert not submit.is_visible()  # asked only once a block is done
        trial()
        wait(lambda: study.state == "questionnaire", timeout=20)
        tab.locator("p", has_text="Questionnaire:").first.wait_for(timeout=10_000)
        submit.wait_for(state="visible", timeout=10_000)
        submit.click()  # nothing moved yet: the page says which
        tab.locator("p", has_text="Move every slider first").first.wait_for(timeout=5000)
        sliders = tab.get_by_role("slider")
        for i in range(len(TLX_SCALES)):
            sliders.nth(i).focus()
            tab.keyboard.press("ArrowRight")  # 50 -> 55
            tab.wait_for_timeout(150)  # beyond the page's 50 ms sender
        check = tab.locator("p", has_text="Check:").first

        def checked() -> bool:  # Submit again until the station holds every slider's move
            submit.click()
            tab.wait_for_timeout(300)
            if check.is_visible():
                return True
            for i in range(len(TLX_SCALES)):  # a move a loaded page lost: sent again (55)
                sliders.nth(i).focus()
                tab.keyboard.press("ArrowLeft")
                tab.wait_for_timeout(100)
                tab.keyboard.press("ArrowRight")
                tab.wait_for_timeout(150)
            return False

        wait(checked, timeout=30)
        assert check.inner_text().count("55") == len(TLX_SCALES)
        out = ROOT / "out"
        out.mkdir(exist_ok=True)
        tab.screenshot(path=str(out / "study_tlx.png"))
        tab.get_by_role("button", name="Confirm ratings").click()
        wait(lambda: study.state == "waiting", timeout=20)
        assert study.tlx["u01-plane-no_vf"]["raw_tlx"] == 55.0  # what the page showed
        tab.locator("p", has_text="trial 3 of 12").first.wait_for(timeout=10_000)
        submit.wait_for(state="hidden", timeout=10_000)
        tab.close()
    finally:
        st.stop()
        th.join(timeout=10)
        st.close()


def test_a_contour_is_drawn_on_the_plane_shown_and_accepted(page_station):
    st, _, tab = page_station
    wait(lambda: st.ctrl.modes.mode.value == "task", timeout=10)
    tab.get_by_text("Contour (draw the region)").click()
    tab.get_by_role("button", name="Draw on the plane").click()
    tab.get_by_text("Drawing: click on").wait_for(timeout=30_000)  # clicks draw from now
    box = tab.locator("canvas").first.bounding_box()
    cx, cy = box["x"] + box["width"] * 0.35, box["y"] + box["height"] * 0.55
    lost = 0
    for k in range(10):  # a ring of clicks about the tool, on the plane
        a = 2 * np.pi * k / 10
        for attempt in range(3):  # a click the loaded browser lost is clicked again
            tab.mouse.click(cx + 70 * np.cos(a), cy + 40 * np.sin(a))
            try:
                tab.get_by_text(f"Drawing: {k + 1} point").wait_for(timeout=10_000)
                break
            except PlaywrightTimeout:
                assert attempt < 2, f"click {k + 1} never drew a point: {status_text(tab)}"
                lost += 1
    assert lost <= 2, lost  # a couple of clicks lost under load at most
    tab.get_by_role("button", name="Finish drawing").click()
    wait(lambda: st.pending_contour is not None, timeout=10)
    tab.locator("p", has_text="New contour").first.wait_for(timeout=5000)
    contour, source = st.pending_contour
    plane = st.scene.planes["table"]
    assert source == "the page" and np.abs(plane.signed_distance(contour.points)).max() < 1e-6
    fx_before = st.ctrl.modes.fixture
    st.execute({"cmd": "fixture", "name": None}) if fx_before else None
    version = st.scene_version
    tab.get_by_role("button", name="Accept new contour").click()
    wait(lambda: st.scene_version == version + 1, timeout=10)
    assert np.allclose(st.scene.curves["circle"].points, contour.points)
    tab.locator("p", has_text="Tool x").first.wait_for(timeout=10_000)  # panel rebuilt


def test_text_quoting_a_client_is_shown_as_text_never_run_in_the_tab(page_station):
    """Found by the attack review: viser compiles markdown as MDX, so a fixture name in a
    refusal (sent by any client, or by OpenIGTLink) ran as JavaScript in every tab; the
    re-check found a markdown link to javascript: that ran on a click."""
    st, _, tab = page_station
    payload = "x{document.title='PWNED'}<img src=q onerror=alert(1)>[ln](javascript:void(1))"
    refused = tab.locator("p", has_text="Refused —")

    def shown() -> bool:  # sent again until its refusal is on the page (a success clears it)
        if refused.count() and "{document.title='PWNED'}" in refused.first.inner_text():
            return True
        st.request("fixture", lambda: st.execute({"cmd": "fixture", "name": payload}))
        tab.wait_for_timeout(1000)
        return False

    wait(shown, timeout=40)  # shown as text
    assert tab.title() != "PWNED" and tab.locator("img[src=q]").count() == 0
    assert tab.locator("a[href^='javascript']").count() == 0  # no link to click either
    assert not tab.page_errors


def test_a_users_fixture_from_a_scene_with_imports_runs_at_the_page(page_station, tmp_path):
    """docs/guide/your-fixture.md at the page: a scene whose imports the station imported at
    start-up (as `vfkit station --plugin examples/funnel.py`) is loaded live, its fixture
    chosen and applied in the panel."""
    from vfkit.fixtures import unregister_fixture
    from vfkit.plugins import import_plugin

    st, _, tab = page_station
    funnel = ROOT / "examples" / "funnel.py"
    import_plugin(str(funnel))  # what --plugin did at start-up (its types registered again)
    scene = tmp_path / "funnel.toml"
    scene.write_text(
        f'imports = ["{funnel}"]\n[fixtures.funnel]\ntype = "fast_funnel"\n'
        "entry = [0.52, -0.15, 0.42]\naxis = [0.0, 0.0, -1.0]\ndepth = 0.03\n"
    )
    try:
        st.request("fixture off", st.ctrl.fixture_off)
        version = st.scene_version
        st.request("scene", lambda: st.execute({"cmd": "load_scene", "path": str(scene)}))
        wait(lambda: st.scene_version == version + 1, timeout=20, show=lambda: st.refused)

        def offered() -> bool:  # the panel is rebuilt for the new scene's fixtures
            dropdown(tab, "Fixture").click()
            tab.wait_for_timeout(200)
            found = tab.get_by_role("option", name="funnel", exact=True).count() > 0
            tab.keyboard.press("Escape")
            return found

        wait(offered, timeout=30)
        choose(tab, "Fixture", "funnel")
        tab.get_by_role("button", name="Apply fixture").click()
        wait(lambda: st.ctrl.modes.fixture == "funnel", timeout=20)
        wait(lambda: "Fixture funnel" in status_text(tab), timeout=20)
        assert not tab.page_errors
    finally:
        for name in ("funnel", "fast_funnel"):
            unregister_fixture(name)


def test_the_constraints_folder_switches_each_constraint_and_shows_a_refusal(browser, tmp_path):
    """A scene with a forbidden sphere on the circle and one declared off around the tool:
    the page's Constraints folder, open, says what a box does and has a box for each, the
    one that is on labelled with the tool's clearance to it; unticking and ticking the
    sphere switches it at the station; ticking the one around the tool is refused (the tool
    is inside it), its box unticks again and the refusal says why."""
    from vfkit.scene import loads_scene

    seed = (Path(__file__).parents[1] / "src/vfkit/scenes/seed_tasks.toml").read_text()
    text = seed + (
        '\n[constraints.ball]\ntype = "forbidden_sphere"\ncenter = [0.556, -0.185, 0.404]\n'
        "radius = 0.01\n"
        '\n[constraints.around]\ntype = "forbidden_sphere"\ncenter = [0.52, -0.2, 0.404]\n'
        "radius = 0.02\non = false\n"
    )
    st = LiveStation("curve", True, loads_scene(text), master=page_master())
    page = st.serve_page(port=_free_port())
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    tab = browser.new_page(viewport={"width": 1280, "height": 800})
    try:
        tab.goto(page.url)
        tab.get_by_role("button", name="Emergency stop").wait_for(timeout=60_000)
        assert st.status()["constraints"]["active"] == ["ball"]
        # open from the start, its first line saying what a box does; beside the box that
        # is on, the tool's clearance to it
        tab.get_by_text("Ticked: a hard limit whatever the fixture").wait_for(timeout=10_000)
        ball = tab.get_by_label(re.compile(r"^ball( · |$)"))
        mm = st.status()["constraints"]["clearance_mm"]["ball"]
        box_label = tab.locator("label", has_text=re.compile(r"^ball · \d+\.\d mm$"))
        box_label.wait_for(timeout=10_000)
        shown = float(box_label.inner_text().split()[2])
        assert abs(shown - mm) < 1.0  # the tool rests: the clearance hardly changes
        # the 3D view's label of the sphere says it too
        view_label = tab.locator("span", has_text=re.compile(r"^ball · \d+\.\d mm$"))
        view_label.wait_for(timeout=10_000)
        ball.uncheck()
        wait(lambda: st.status()["constraints"]["active"] == [], timeout=10)
        tab.locator("label", has_text=re.compile(r"^ball$")).wait_for(timeout=10_000)  # name
        tab.locator("span", has_text="ball (off)").wait_for(timeout=10_000)  # grey, "off"
        ball.check()
        wait(lambda: st.status()["constraints"]["active"] == ["ball"], timeout=10)
        around = tab.get_by_label("around", exact=True)
        around.click()  # refused at once: its box unticks again (check() would see it revert)
        wait(lambda: not around.is_checked(), timeout=10)
        assert st.status()["constraints"]["active"] == ["ball"]
        refusal = tab.locator("p", has_text="Refused — constraint around on").first
        refusal.wait_for(timeout=10_000)
        assert "inside the forbidden sphere" in refusal.inner_text()
    finally:
        tab.close()
        st.stop()
        th.join(timeout=10)
        st.close()
