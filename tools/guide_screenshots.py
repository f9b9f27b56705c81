"""Screenshots of the station page for the operator's guide (docs/guide/station.md).

``make docs`` runs it before building the site: a station on the plane task with its
fixture on, its page in Debian's headless chromium (1280 x 800), driven as an operator
would, each view written as a PNG into the folder given (``docs/guide/img``):

- ``station-first-view.png``: the page as it opens;
- ``station-engaged.png``: engaged, the handle dragged along x, the fixture holding the plane;
- ``station-fault.png``: after the emergency stop, the banner naming the recovery;
- ``station-recovered.png``: acknowledged, motors on, task space again;
- ``station-drawing.png``: a contour clicked on the plane, waiting to be accepted.

Run it by hand with ``.venv/bin/python tools/guide_screenshots.py docs/guide/img``.
"""

from __future__ import annotations

import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(pred, timeout: float = 30.0, what: str = "the page") -> None:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise TimeoutError(f"{what} did not get there in {timeout:.0f} s")
        time.sleep(0.05)


def _settle(tab, seconds: float = 2.0) -> None:
    """Let software WebGL draw a few frames of the new state before the shot."""
    tab.wait_for_timeout(int(1000 * seconds))


def main(out: Path) -> None:
    from playwright.sync_api import sync_playwright

    from vfkit.station.chromium import CHROMIUM_ARGS, chromium_path, handle_arrow, screenshot
    from vfkit.station.config import page_master
    from vfkit.station.live import LiveStation

    exe = chromium_path()
    if exe is None:
        raise SystemExit("the guide's screenshots need Debian's chromium (tools/test-deps.sh)")
    out.mkdir(parents=True, exist_ok=True)
    st = LiveStation("plane", vf=True, master=page_master())
    page = st.serve_page(port=_free_port())
    loop = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    loop.start()
    shots = []

    def shot(tab, name: str, top: bool = True) -> None:
        if top:  # the drive panel's banner in view (a click lower down scrolls the panel)
            box = tab.get_by_role("button", name="Emergency stop").bounding_box()
            tab.mouse.move(box["x"] + 0.5 * box["width"], box["y"])
            tab.mouse.wheel(0, -3000)
        _settle(tab)
        path = out / f"station-{name}.png"
        tab.screenshot(path=str(path))
        shots.append(path)
        print(f"wrote {path}", file=sys.stderr)

    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=exe, args=list(CHROMIUM_ARGS))
            tab = browser.new_page(viewport={"width": 1280, "height": 800})
            tab.goto(page.url)
            tab.get_by_role("button", name="Emergency stop").wait_for(timeout=120_000)
            _wait(lambda: "NOT ENGAGED" in tab.inner_text("body"))
            shot(tab, "first-view")
            # engaged, the handle dragged along x: the plane fixture holds the tool on it
            # (again if a loaded machine tripped the watchdog during the drag)
            edge = int(tab.get_by_role("button", name="Emergency stop").bounding_box()["x"]) - 10
            for _ in range(3):
                start = st.plant.tip().copy()
                tab.get_by_role("button", name="Engage", exact=True).click()
                _wait(lambda: st.engaged, what="the station's engagement")
                _settle(tab, 1.0)
                grab, d = handle_arrow(screenshot(tab), edge)
                tab.mouse.move(*grab)
                tab.mouse.down()
                for k in range(1, 41):
                    tab.mouse.move(*(grab + 3 * k * d))
                    tab.wait_for_timeout(40)
                tab.mouse.up()
                _settle(tab, 2.0)
                if st.engaged and np.linalg.norm(st.plant.tip() - start) > 0.02:
                    break
                print("the drag was cut short (a watchdog trip?): again", file=sys.stderr)
                if st.engaged:
                    tab.get_by_role("button", name="Disengage").click()
                    _wait(lambda: not st.engaged, what="the disengage")
                _settle(tab, 1.0)
            shot(tab, "engaged")
            # a fault and its recovery
            tab.get_by_role("button", name="Emergency stop").click()
            _wait(lambda: st.ctrl.modes.fault is not None, what="the e-stop")
            shot(tab, "fault")
            tab.get_by_role("button", name="Acknowledge", exact=True).click()
            _wait(lambda: st.ctrl.modes.fault is None, what="the acknowledge")
            tab.get_by_role("button", name="Motors on", exact=True).click()
            _wait(lambda: st.status()["motors_ready"], what="the motors")
            tab.get_by_role("button", name="Task space", exact=True).click()
            _wait(lambda: st.ctrl.modes.mode.value == "task", what="task space")
            shot(tab, "recovered")
            # a contour drawn on the plane
            tab.get_by_text("Contour (draw the region)").click()
            tab.get_by_role("button", name="Draw on the plane").click()
            tab.get_by_text("Drawing: click on").wait_for(timeout=30_000)
            box = tab.locator("canvas").first.bounding_box()
            cx, cy = box["x"] + 0.50 * box["width"], box["y"] + 0.55 * box["height"]
            for k in range(10):
                a = 2 * np.pi * k / 10
                tab.mouse.click(cx + 120 * np.cos(a), cy + 55 * np.sin(a))
                tab.get_by_text(f"Drawing: {k + 1} point").wait_for(timeout=30_000)
            tab.get_by_role("button", name="Finish drawing").click()
            tab.locator("p", has_text="New contour").first.wait_for(timeout=30_000)
            shot(tab, "drawing", top=False)
            errors = page.errors()
            if errors:
                raise SystemExit(f"the page reported errors: {errors}")
            browser.close()
    finally:
        st.stop()
        loop.join(timeout=10)
        st.close()
    print(f"{len(shots)} screenshots in {out}", file=sys.stderr)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: guide_screenshots.py OUTPUT_FOLDER")
    main(Path(sys.argv[1]))
