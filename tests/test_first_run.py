"""A first-time operator given only the README: ``vfkit station`` (what ``make run``
starts), the URL it prints, and the labels on the page a person reads."""

import queue
import re
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from test_page import _free_port, banner, browser, drag_handle, status_text, wait  # noqa: F401
from vfkit.station.live import station_scene
from vfkit.station.recording import read_recording

VFKIT = str(Path(sys.executable).with_name("vfkit"))


def _lines(stream, out: queue.Queue) -> None:
    for line in stream:
        out.put(line)


def _tool_mm(tab) -> np.ndarray:
    """The tool position the readouts show (mm)."""
    m = re.search(r"Tool x (-?[\d.]+) · y (-?[\d.]+) · z (-?[\d.]+) mm", status_text(tab))
    assert m, status_text(tab)
    return np.array([float(v) for v in m.groups()])


def test_a_new_operator_drives_along_the_curve_in_five_actions_and_ctrl_c_is_clean(
    browser,  # noqa: F811
    tmp_path,
):
    rec = tmp_path / "first-run.parquet"
    cmd = [VFKIT, "station", "--port", str(_free_port()), "--igtl-port", "0", "--record", rec]
    proc = subprocess.Popen(
        [str(c) for c in cmd], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=_lines, args=(proc.stdout, lines), daemon=True).start()
    err: list[str] = []
    threading.Thread(target=lambda: err.extend(proc.stderr), daemon=True).start()
    tab = None
    try:
        url = None
        while url is None:  # the URL the station prints, with its token
            m = re.search(r"(http://\S+token=\S+)", lines.get(timeout=180))
            url = m.group(1) if m else None
        tab = browser.new_page(viewport={"width": 1280, "height": 800})
        page_errors: list[str] = []
        tab.on("pageerror", lambda e: page_errors.append(str(e)))
        actions = 1
        tab.goto(url)  # 1: open the URL
        tab.get_by_role("button", name="Emergency stop").wait_for(timeout=90_000)
        wait(lambda: banner(tab).startswith(("NOT ENGAGED", "OBSERVER")), timeout=30)
        if banner(tab).startswith("OBSERVER"):  # 2: take control, if another tab has it
            tab.get_by_role("button", name="Take control").click()
            actions += 1
        assert tab.get_by_text("The fixture curve guides the tool").first.is_visible()  # help
        tab.get_by_role("button", name="Engage", exact=True).click()  # 3: engage
        actions += 1
        wait(lambda: banner(tab).startswith("ENGAGED"), timeout=20, show=lambda: banner(tab))
        start = _tool_mm(tab)
        drag_handle(tab, 120)  # 4: drag the handle along its arrow
        actions += 1
        wait(
            lambda: np.linalg.norm(_tool_mm(tab) - start) > 10.0,
            timeout=20,
            show=lambda: (start, banner(tab), status_text(tab)),
        )
        assert actions <= 5
        assert not page_errors, page_errors
        proc.send_signal(signal.SIGINT)  # Ctrl-C with the browser still connected
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if tab is not None:
            tab.close()
    stderr = "".join(err)
    assert "Traceback" not in stderr, stderr[-3000:]
    # the true tool (MuJoCo's, recorded every tick) went along the curve, held on it
    table, _ = read_recording(rec)
    tip = np.column_stack([table.column(c).to_numpy() for c in ("tip_x", "tip_y", "tip_z")])
    engaged = table.column("engaged").to_numpy()
    assert engaged.any()
    path = tip[np.argmax(engaged) :]
    circle = station_scene().curves["circle"]
    off = np.array([circle.closest_point(p).distance for p in path[::20]])
    travelled = np.linalg.norm(path[-1] - path[0])
    assert travelled > 0.01 and off.max() < 1.5e-3, (travelled, off.max())
