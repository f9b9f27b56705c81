"""Page soak: continuous driving of the station's page in headless chromium, counting the
watchdog's trips (``vfkit soak --page``).

A station (the curve task, fixtures on, the browser handle as master with ``vfkit
station``'s settings, :func:`~vfkit.station.config.page_master`) serves its page in its own
process; Debian's chromium (software WebGL, Mesa's llvmpipe) opens it, engages and drags the
handle's x arrow back and forth without pause at a hand's pace in real time, letting go and
grabbing it again every :data:`GRAB_SECONDS`. Every trip of the master link is counted on
the station itself with its reason (the watchdog's ``watchdog timeout``, a screened jump)
and the page's heartbeat gap before it, then recovered the way an operator would: one press
of the banner. The report says where trips could come from: the page process's heartbeat
passes (gaps between them: the interpreter or the CPU starved), the controlling tab's pong
ages (not answered within the page's liveness bound: the handle withheld) and the handle's
arrivals at the station. ``load`` extra busy processes load the machine more.

Nothing here runs in ``make test`` (it takes minutes by design); the numbers are in
docs/benchmarks.md.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

#: Seconds the handle is held down in one grab before it is let go and grabbed again.
GRAB_SECONDS = 20.0
#: The drag: along the x arrow, this far (px) either side of where it was grabbed, this
#: period (s), in real time (a hand does not wait for a slow screen): about 50 mm/s at its
#: fastest at the default view.
SWING_PX, SWING_PERIOD = 40.0, 4.0

#: The banner of a tripped link (pressing it engages afresh).
TRIPPED = re.compile("^(WATCHDOG TRIPPED|HANDLE JUMPED|TRIPPED)")
_COUNT_FRAMES = """() => { if (window.__vfFrames === undefined) { window.__vfFrames = 0;
  const f = () => { window.__vfFrames++; requestAnimationFrame(f); }; requestAnimationFrame(f); }
  return window.__vfFrames; }"""


class _Hogs:
    """``n`` busy processes (the machine under more load), ended on close."""

    def __init__(self, n: int) -> None:
        code = "while True: pass"
        self.procs = [subprocess.Popen([sys.executable, "-c", code]) for _ in range(n)]

    def close(self) -> None:
        for p in self.procs:
            p.kill()
            p.wait(10)


def page_soak(
    minutes: float = 10.0,
    *,
    load: int = 0,
    viewport: tuple[int, int] = (1280, 800),
    progress: Callable[[str], None] | None = print,
    every: float = 30.0,
    timeout: float | None = None,
) -> dict:
    """Drive the page for ``minutes`` (see the module docstring); returns the report.
    ``load``: extra busy processes; ``progress``: called with a line every ``every`` s;
    ``timeout``: the page master's watchdog (s; default ``vfkit station``'s,
    :data:`~vfkit.station.config.PAGE_TIMEOUT`).
    Interrupted (Ctrl-C), it returns the report so far with ``interrupted: true``."""
    if not (np.isfinite(minutes) and 0.1 <= minutes <= 24 * 60):
        raise ValueError(f"a page soak lasts 0.1 to 1440 minutes, got {minutes!r}")
    if not (isinstance(load, int) and 0 <= load <= 64):
        raise ValueError(f"load is 0 to 64 extra busy processes, got {load!r}")
    from vfkit.station.chromium import CHROMIUM_ARGS, chromium_path

    chromium = chromium_path()
    if chromium is None:
        raise RuntimeError(
            "the page soak needs Debian's chromium: sudo apt-get install chromium "
            "(tools/test-deps.sh installs it with Mesa's EGL)"
        )
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as e:
        raise RuntimeError("the page soak needs Playwright: pip install -e '.[test]'") from e
    from vfkit.station.config import PAGE_HOLD, PAGE_TIMEOUT, page_master
    from vfkit.station.live import LiveStation
    from vfkit.station.page import gap_summary

    timeout = PAGE_TIMEOUT if timeout is None else timeout

    say = progress or (lambda _m: None)
    st = LiveStation("curve", True, master=page_master(timeout), master_source="page")
    page = st.serve_page(port=0)
    # as vfkit station runs it: the loop in the FIFO real-time class where the OS allows
    loop = threading.Thread(
        target=st.run, kwargs={"seconds": None, "realtime": "auto"}, daemon=True
    )
    loop.start()
    hogs = _Hogs(load)
    rep: dict = {
        "minutes": float(minutes),
        "load": load,
        "viewport": list(viewport),
        "page_timeout_s": timeout,
        "page_hold_s": PAGE_HOLD if PAGE_HOLD < timeout else None,
        "trips": [],
        "interrupted": False,
    }
    t_start = time.monotonic()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=list(CHROMIUM_ARGS))
            tab = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
            errors: list[str] = []
            tab.on("pageerror", lambda e: errors.append(str(e)))
            tab.goto(page.url)
            tab.get_by_role("button", name="Emergency stop").wait_for(timeout=120_000)
            try:
                _soak_drive(st, tab, minutes, rep, say, every)
            except Exception as e:  # noqa: BLE001 - the report so far, with what stopped it
                rep["error"] = f"{type(e).__name__}: {e}".splitlines()[0]
            rep["frames_per_s"] = rep.pop("_frames", None)
            rep["page_errors"] = errors[:20]
            browser.close()
    except KeyboardInterrupt:
        rep["interrupted"] = True
    finally:
        hogs.close()
        rep["wall_s"] = time.monotonic() - t_start
        try:
            rep["page_heartbeat"] = page.stats()
        except Exception as e:  # noqa: BLE001 - a page process gone: said in the report
            rep["page_heartbeat"] = {"error": f"{type(e).__name__}: {e}"}
        rep["station_page_gaps_s"] = gap_summary(list(st.page_gaps))
        rep["watchdog_timeouts"] = st.link.dropped.get("watchdog timeout", 0)
        rep["holds"] = st.link.holds
        rep["dropped"] = dict(st.link.dropped)
        rep["loop_realtime"] = bool(getattr(st, "realtime", False))
        rep["loop"] = {
            "period_p99_us": float(np.percentile(np.asarray(st.periods_us), 99))
            if st.periods_us
            else None,
            "missed": st.missed,
        }
        st.stop()
        loop.join(timeout=10)
        st.close()
    drove = rep.get("driven_s", 0.0)
    rep["trips_per_10_min"] = len(rep["trips"]) / (drove / 600.0) if drove > 0 else None
    return rep


def _banner(tab) -> str:
    """The drive panel's banner (the first button whose label is in capitals)."""
    for b in tab.get_by_role("button").all_inner_texts():
        if re.match(r"^[A-Z][A-Z ]{4,}", b.strip()):
            return b.strip()
    return ""


def _wait(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


def _grab(tab, right: int):
    """Where the handle's x arrow is now (px) and its direction on screen, or None."""
    from vfkit.station.chromium import handle_arrow, screenshot

    try:
        return handle_arrow(screenshot(tab), right)
    except AssertionError:
        return None


def _soak_drive(st, tab, minutes: float, rep: dict, say, every: float) -> None:
    box = tab.get_by_role("button", name="Emergency stop").bounding_box()
    right = int(box["x"]) - 10 if box else tab.viewport_size["width"] - 420
    tab.get_by_label("Show trace").uncheck()  # its colours would look like arrows
    tab.get_by_role("button", name="Engage", exact=True).click()
    if not _wait(lambda: st.engaged, 20):
        raise RuntimeError(f"the station did not engage: banner {_banner(tab)!r}")
    tab.evaluate(_COUNT_FRAMES)
    f0, tf0 = tab.evaluate(_COUNT_FRAMES), time.monotonic()
    end = time.monotonic() + 60.0 * minutes
    dropped = dict(st.link.dropped)
    driven = 0.0
    travelled = 0.0
    tip_prev = st.plant.tip().copy()
    next_say = time.monotonic() + every
    while time.monotonic() < end:
        g = _grab(tab, right)
        if g is None:  # the handle out of view: aim the view at the task again
            tab.get_by_role("button", name="Frame task").click()
            time.sleep(1.0)
            g = _grab(tab, right)
            if g is None:
                raise RuntimeError("the handle's arrows are not in view")
        grab, d = g
        tab.mouse.move(*(grab - 2 * d))
        tab.mouse.move(*grab)
        tab.mouse.down()
        t0 = time.monotonic()
        tripped = False
        while time.monotonic() - t0 < GRAB_SECONDS and time.monotonic() < end:
            phase = 2 * np.pi * (time.monotonic() - t0) / SWING_PERIOD
            tab.mouse.move(*(grab + SWING_PX * np.sin(phase) * d))
            tip = st.plant.tip().copy()  # the simulator's true tool tip
            travelled += float(np.linalg.norm(tip - tip_prev))
            tip_prev = tip
            if st.link.watchdog == "tripped":  # the watchdog, or a screened jump
                tripped = True
                now = dict(st.link.dropped)
                why = {k: v - dropped.get(k, 0) for k, v in now.items() if v > dropped.get(k, 0)}
                dropped = now
                gaps = list(st.page_gaps)[-30:]
                rep["trips"].append(
                    {
                        "t_s": time.monotonic() - (end - 60.0 * minutes),
                        "why": why,
                        "largest_recent_gap_s": float(max(gaps)) if gaps else None,
                    }
                )
                break
            if time.monotonic() > next_say:
                next_say += every
                fps = (tab.evaluate(_COUNT_FRAMES) - f0) / (time.monotonic() - tf0)
                say(
                    f"… {(time.monotonic() - (end - 60 * minutes)) / 60:.1f} of {minutes:g} min: "
                    f"{len(rep['trips'])} trips, {travelled * 1e3:.0f} mm driven, "
                    f"{fps:.1f} frames/s"
                )
        driven += time.monotonic() - t0
        rep["driven_s"], rep["travelled_mm"] = driven, travelled * 1e3
        tab.mouse.up()
        if tripped:  # the operator's recovery: one press of the banner
            shown = _wait(lambda: TRIPPED.match(_banner(tab)), 10)
            rep["trips"][-1]["banner"] = _banner(tab)
            rep["trips"][-1]["status"] = {
                k: st.status().get(k) for k in ("disengaged_by", "trip_reason", "owner")
            }
            if shown:
                tab.get_by_role("button", name=TRIPPED).click()
            else:  # the banner did not say so: the operator presses Engage instead
                tab.get_by_role("button", name="Engage", exact=True).click()
            rep["trips"][-1]["recovered_by_banner"] = bool(shown)
            rep["trips"][-1]["recovered"] = _wait(lambda: st.engaged, 20)
        elif not st.engaged:  # disengaged otherwise (it should not be): engage again
            rep.setdefault("other_disengagements", []).append(str(st.disengaged_by))
            tab.get_by_role("button", name="Engage", exact=True).click()
            _wait(lambda: st.engaged, 20)
    rep["_frames"] = (tab.evaluate(_COUNT_FRAMES) - f0) / (time.monotonic() - tf0)


def write_report(rep: dict, path: str | Path) -> None:
    """The report as JSON at ``path`` (its folder made)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rep, indent=2) + "\n")
