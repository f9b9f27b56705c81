"""The drive panel's logic without a browser: the banner for each station state, the
readouts, the refusal line's source (the station's last outcome), and the live plots."""

import numpy as np
import pytest

from vfkit.station.live import LiveStation
from vfkit.station.page import RERANGE, Plots, _banner, _help_text, _readouts


def _status(**over) -> dict:
    s = {
        "fault": None,
        "clutched": False,
        "engaged": False,
        "mode": "task",
        "motors_ready": True,
        "master": "page",
        "watchdog": "ok",
        "disengaged_by": None,
        "fixture": "curve",
        "fixture_state": "active",
        "force": [0.0, 0.0, 3.0],
        "hand_force": [4.0, 0.0, 3.0],
        "loop": {"missed": 2, "period_max_us_1s": 1300.0, "period_p99_us": 1010.0},
        "recording": None,
        "dropped": 0,
    }
    s.update(over)
    return s


JUMP = "pose jump too fast"  # a screened jump trips the link like its watchdog


@pytest.mark.parametrize(
    ("over", "engage", "head", "kind"),
    [
        ({}, False, "NOT ENGAGED", "idle"),
        ({}, True, "ENGAGING", "engaging"),
        ({"engaged": True}, True, "ENGAGED —", "engaged"),
        ({"engaged": True, "mode": "joint"}, True, "ENGAGED, but in joint", "engaged"),
        ({"clutched": True}, True, "CLUTCHED", "clutched"),
        ({"watchdog": "tripped", "disengaged_by": "watchdog"}, False, "WATCHDOG", "tripped"),
        (
            {"watchdog": "tripped", "disengaged_by": "watchdog", "trip_reason": JUMP},
            False,
            "HANDLE JUMPED",
            "tripped",
        ),
        ({"fault": "emergency stop requested"}, False, "E-STOP", "fault"),
        ({"fault": "joint 2 tracking error"}, False, "FAULT", "fault"),
        ({"mode": "joint", "motors_ready": False}, False, "JOINT SPACE", "motors"),
        ({"mode": "joint"}, False, "JOINT SPACE", "task"),
        ({"master": "igtl"}, False, "MASTER is igtl", "master"),
    ],
)
def test_the_banner_names_the_state_and_its_recovery(over, engage, head, kind):
    label, colour, k = _banner(_status(**over), engage)
    assert label.startswith(head) and k == kind
    assert len(label) <= 40  # fits the panel's width on one line
    assert colour in ("gray", "green", "yellow", "orange", "red")


def test_a_trip_while_nobody_was_engaged_is_not_shouted():
    # the link's watchdog latches after any silence; only one that ended an engagement is
    # the operator's business
    assert _banner(_status(watchdog="tripped", disengaged_by="mode"), False)[2] == "idle"


def test_the_readouts_say_what_each_number_is_in_mm_and_n():
    text = _readouts(_status(), np.array([0.52, -0.2, 0.404]), 0.00031, 0.0042, 0.0151)
    text = text.replace("**", "")  # as the page shows it
    assert "Tool x 520.0 · y -200.0 · z 404.0 mm" in text
    assert "Handle 15.1 mm from the tool" in text
    assert "law active" in text and "plane 0.31 mm · curve 4.20 mm" in text
    assert "fed back to the master 3.00 N · simulated hand 5.00 N" in text
    assert "p99 1.01 ms" in text and "2 missed deadlines" in text
    assert "False" not in text and "True" not in text  # no Python booleans shown
    near = _readouts(_status(fixture=None), np.zeros(3), None, None, 0.001).replace("**", "")
    assert "Handle at the tool" in near and "Fixture off" in near
    first = _readouts(_status(fault="x"), np.zeros(3), None, None).split("  \n")[0]
    assert "FAULT:" in first and "the fixture is switched off by it" in first
    assert "constraints stay on" not in first  # none is on
    on = _status(fault="emergency stop requested", constraints={"active": ["ball"]})
    first = _readouts(on, np.zeros(3), None, None).split("  \n")[0]
    assert "the constraints stay on (ball)" in first  # an e-stop leaves them as they were
    assert "Network" not in text  # no OpenIGTLink link served
    em = {"round_trip": 0.12, "jitter": 0.02, "loss": 0.01, "trace": None, "stalls": 3}
    net = _status(network={"rtt_ms": 123.4, "emulated": em}, watchdog_bound_ms=71.0)
    line = _readouts(net, np.zeros(3), None, None).replace("**", "")
    assert "Network round trip 123 ms · emulated: 120 ms ± 10, loss 1.0 %, 3 stalls" in line
    assert "watchdog 71 ms" in line and "Passivity" not in line
    ps = {"observed_j": 3e-4, "dissipated_j": 2.8e-3, "dissipated_total_j": 5e-3}
    line = _readouts(_status(passivity=ps), np.zeros(3), None, None).replace("**", "")
    assert "Passivity on · observed 0.300 mJ" in line and "5.000 mJ in all" in line
    ghost = _readouts(_status(ghost=[0.52, -0.2, 0.4]), np.array([0.52, -0.2, 0.404]), None, None)
    ghost = ghost.replace("**", "")
    assert "Commanded pose (the blue ghost" in ghost and "4.0 mm away" in ghost


def test_the_help_names_the_active_fixture():
    assert "**curve**" in _help_text(_status())
    assert "No fixture is on" in _help_text(_status(fixture=None))


def test_the_refusal_line_follows_the_last_operator_command():
    st = LiveStation("plane", vf=False)
    try:
        st.execute({"cmd": "ack"})
        ok = st.status()["outcome"]
        st.execute({"cmd": "record_start", "path": "/nonexistent/folder/x.txt"})
        bad = st.status()["outcome"]
        assert bad["seq"] == ok["seq"] + 1 and not bad["ok"] and bad["reason"]
        st.execute({"cmd": "hand", "position": None})  # the page's own: clears nothing
        st.execute({"cmd": "scale", "value": 1.0})
        assert st.status()["outcome"] == bad
        st.execute({"cmd": "joint_space"})  # the next success clears it
        assert st.status()["outcome"]["ok"] and st.status()["outcome"]["seq"] == bad["seq"] + 1
    finally:
        st.close()


def test_the_plots_follow_the_window_without_redrawing_every_frame():
    p = Plots()
    t = np.linspace(0.0, 20.0, 400)
    per = np.full(t.size, 1000.0)
    per[10] = 8e6  # a start-up stall, 19.5 s before the end: outside the 10 s window
    img = p.render(t, 0.001 * np.ones(t.size), 0.0015 * np.ones(t.size), t, per)
    assert img.ndim == 3 and img.std() > 5
    assert p._top[p.ax_t] == 2.0 and p._top[p.ax_d] == 2.0  # ms and mm
    bg = p._background
    p.render(t + 0.05, 0.0011 * np.ones(t.size), 0.0016 * np.ones(t.size), t + 0.05, per)
    assert p._background is bg  # no step crossed: the kept background is reused
    p.render(t + 0.1, 0.004 * np.ones(t.size), 0.001 * np.ones(t.size), t + 0.1, per)
    assert p._top[p.ax_d] == 2.0 and p._background is bg  # not yet: ranged 0.1 s ago
    late = t + RERANGE + 0.1
    p.render(late, 0.004 * np.ones(t.size), 0.001 * np.ones(t.size), late, per)
    assert p._top[p.ax_d] == 5.0 and p._background is not bg  # grown, RERANGE s later


def test_the_page_process_raises_its_priority_exactly_where_the_os_allows():
    import os
    import threading

    from vfkit.station.pageproc import PAGE_NICE, raise_priority

    out = {}

    def probe():  # what the OS allows, asked directly, in a thread of its own
        tid = threading.get_native_id()
        try:
            os.setpriority(os.PRIO_PROCESS, tid, PAGE_NICE)
            out["allowed"] = True
        except OSError:
            out["allowed"] = False

    def page():
        out["raised"] = raise_priority()
        out["nice"] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    for fn in (probe, page):
        th = threading.Thread(target=fn)
        th.start()
        th.join()
    assert out["raised"] == out["allowed"]
    assert (out["nice"] <= PAGE_NICE) == out["allowed"]


def test_a_connection_handler_failing_as_the_page_closes_leaves_no_traceback():
    """viser's handler raising as its socket ends (its executor already shut down), and the
    page's on_closed failing (its channel closed): both kept, neither escapes to websockets,
    which would print a traceback on Ctrl-C."""
    import asyncio

    from vfkit.station.webguard import PageGuard

    guard = PageGuard("t" * 22)

    class Conn:
        async def recv(self):
            return b""

        async def ping(self):
            return asyncio.get_running_loop().create_future()  # never answered

    async def viser_handler(_conn):
        raise RuntimeError("cannot schedule new futures after shutdown")

    def on_closed(_conn):
        raise TypeError("'NoneType' object is not subscriptable")

    guard.on_closed = on_closed
    served = []  # what websockets' serve() would run for each connection: the guard's handler
    guard._wrap(lambda handler, *a, **kw: served.append(handler))(viser_handler)
    asyncio.run(served[0](Conn()))  # raises nothing
    errors = [e.split(":")[0] for e in guard.handler_errors]
    assert errors == ["RuntimeError", "on_closed TypeError"]


def test_the_recording_folder_says_what_is_being_written_and_what_was():
    from vfkit.station.page import _recordings_text

    assert _recordings_text({"recording": None, "recordings": []}) == "No recordings yet."
    now = _recordings_text(
        {"recording": "/data/out/b.parquet", "recording_s": 12.34, "recordings": ["/a.parquet"]}
    )
    assert "**● Recording** 12.3 s to `/data/out/b.parquet`" in now
    assert "Recorded: `/a.parquet`" in now


def test_a_refusal_is_also_shown_in_the_folder_of_the_control_pressed():
    from vfkit.station.page import _refusal_folder

    assert _refusal_folder("gain plane.k_tau") == "gain plane"
    assert _refusal_folder("accept contour") == "contour"
    assert _refusal_folder("contour") == "contour"  # the station's checks of a drawing
    assert _refusal_folder("record") == _refusal_folder("stop recording") == "record"
    assert _refusal_folder("load scene") == "scene"
    assert _refusal_folder("task space") is None  # the drive panel: at the top only


def _raised(fn):
    try:
        fn()
    except Exception as e:  # noqa: BLE001 - the exception itself is what is tested
        return e
    raise AssertionError("nothing was raised")


def test_viser_event_race_is_counted_apart_and_other_errors_are_kept_with_their_line():
    import asyncio

    from vfkit.station.page_view import describe_error, library_race

    class Waiter:  # a waiter whose wake-up drops another: what the event loop's thread does
        def __init__(self, waiters):
            self.waiters = waiters

        def done(self):
            return False

        def set_result(self, _):
            self.waiters.append(object())

    event = asyncio.Event()
    event._waiters.append(Waiter(event._waiters))  # Event.set walks this deque
    race = _raised(event.set)
    assert isinstance(race, RuntimeError) and library_race(race)

    def ours():
        raise RuntimeError("deque mutated during iteration")  # the same words, our own code

    own = _raised(ours)
    assert not library_race(own) and not library_race(_raised(lambda: 1 / 0))
    text = describe_error(own)
    assert text.startswith("RuntimeError: deque mutated") and "test_page_panel.py:" in text
