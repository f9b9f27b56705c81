"""Frames per second of the station page in headless chromium, per WebGL back end and
viewport, and how long a Playwright click takes there (it waits for the page to settle).

    .venv/bin/python examples/page_fps.py

Starts a station with its page, opens the page in Debian's chromium once per back end and
viewport, counts requestAnimationFrame callbacks over 5 s and times one click on a folder.
"""

import socket
import threading
import time

from playwright.sync_api import sync_playwright

from vfkit.station.chromium import CHROMIUM_ARGS, chromium_path
from vfkit.station.live import LiveStation

BACK_ENDS = {
    "ANGLE on Mesa llvmpipe (vfkit's)": list(CHROMIUM_ARGS),
    "SwiftShader": ["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"],
}
COUNT_FRAMES = """() => new Promise(done => {
  let n = 0; const t0 = performance.now();
  function frame() {
    n++;
    if (performance.now() - t0 < 5000) requestAnimationFrame(frame);
    else done(n / ((performance.now() - t0) / 1000));
  }
  requestAnimationFrame(frame);
})"""


def main() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    st = LiveStation("plane", vf=True)
    page = st.serve_page(port=port)
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    try:
        with sync_playwright() as p:
            for name, args in BACK_ENDS.items():
                for w, h in ((1280, 800), (960, 600)):
                    b = p.chromium.launch(executable_path=chromium_path(), args=args)
                    tab = b.new_page(viewport={"width": w, "height": h})
                    t0 = time.monotonic()
                    tab.goto(page.url)
                    tab.get_by_role("button", name="Emergency stop").wait_for(timeout=60_000)
                    load = time.monotonic() - t0
                    time.sleep(2.0)
                    fps = tab.evaluate(COUNT_FRAMES)
                    t0 = time.monotonic()
                    tab.get_by_text("Virtual fixture").first.click()
                    click = time.monotonic() - t0
                    print(
                        f"{name}, {w}x{h}: page {load:.1f} s, {fps:.1f} frames/s, "
                        f"click {click:.2f} s",
                        flush=True,
                    )
                    b.close()
    finally:
        st.stop()
        th.join(timeout=10)
        st.close()


if __name__ == "__main__":
    main()
