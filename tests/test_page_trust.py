"""Who may talk to the station page: Origin, Host and token before any byte, one controlling
tab, observers with only the emergency stop, no ghost clients, and no motion without a
fresh engage — through real websocket clients and chromium, bounds on the true tool."""

import http.client
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import websockets.exceptions
from websockets.sync.client import connect

from test_page import _free_port, browser, drag_handle, status_text, wait  # noqa: F401
from vfkit.station.config import page_master
from vfkit.station.live import LiveStation

STILL = 0.0005  # m: the most the tool may move where the owner commanded nothing


@pytest.fixture(scope="module")
def guarded(browser):  # noqa: F811
    st = LiveStation("plane", vf=True, master=page_master())
    page = st.serve_page(port=_free_port())
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    yield st, page
    st.stop()
    th.join(timeout=10)
    st.close()


def get(page, path="/", headers=None):
    c = http.client.HTTPConnection("127.0.0.1", page.port, timeout=10)
    c.request("GET", path, headers=headers or {})
    r = c.getresponse()
    body = r.read()
    c.close()
    return r, body


def ws(page, path="/", **kw):
    return connect(f"ws://127.0.0.1:{page.port}{path}", open_timeout=10, **kw)


def camera_message() -> bytes:
    import msgspec
    from viser import _messages

    m = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(1.0, 1.0, 1.0),
        fov=1.0,
        near=0.01,
        far=100.0,
        aspect=1.5,
        look_at=(0.0, 0.0, 0.0),
        up_direction=(0.0, 0.0, 1.0),
    )
    return msgspec.msgpack.encode(m.as_serializable_dict())


def refused_status(page, path="/", **kw):
    with pytest.raises(websockets.exceptions.InvalidStatus) as e:
        ws(page, path, **kw).close()
    return e.value.response.status_code, e.value.response.body


def test_a_url_printed_with_a_token_of_128_bits_or_more(guarded):
    _, page = guarded
    assert page.token and len(page.token) >= 22  # 24 random bytes, URL-safe
    assert page.url == f"http://127.0.0.1:{page.port}/?token={page.token}"


def test_without_the_token_no_scene_data_is_sent(guarded):
    _, page = guarded
    status, body = refused_status(page)
    assert status == 401 and b"scene" not in body.lower()
    assert refused_status(page, "/?token=wrong")[0] == 401
    r, body = get(page)
    assert r.status == 401 and b"token" in body  # says where the URL is printed
    r, _ = get(page, "/assets/does-not-matter.js")
    assert r.status == 401


def test_the_token_is_exchanged_for_an_httponly_session_cookie(guarded):
    _, page = guarded
    r, _ = get(page, f"/?token={page.token}")
    assert r.status == 302 and r.getheader("Location") == "/"  # the token leaves the URL
    cookie = r.getheader("Set-Cookie")
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
    session = cookie.split(";")[0]
    r, body = get(page, "/", {"Cookie": session})
    assert r.status == 200 and b"<html" in body.lower()
    with ws(page, additional_headers={"Cookie": session}) as c:
        assert c.recv(timeout=10)  # the scene flows to an authenticated client


def test_every_answer_forbids_other_sites_scripts_connections_and_framing(guarded):
    _, page = guarded
    r, _ = get(page, f"/?token={page.token}")
    session = r.getheader("Set-Cookie").split(";")[0]
    host = f"127.0.0.1:{page.port}"
    for path, headers, status in (
        ("/", {"Cookie": session}, 200),  # viser's own page
        ("/", {}, 401),  # the guard's answer
    ):
        r, _ = get(page, path, headers)
        assert r.status == status
        csp = dict(
            d.strip().split(" ", 1) for d in r.getheader("Content-Security-Policy").split(";")
        )
        assert csp["default-src"] == "'self'" and csp["frame-ancestors"] == "'none'"
        assert csp["connect-src"].split() == ["'self'", f"ws://{host}", "blob:", "data:"]
        assert not any("http" in v for v in csp.values())  # no other site, for anything
        assert r.getheader("X-Frame-Options") == "DENY"


def test_a_session_gets_the_page_s_files_and_nothing_outside_them(guarded):
    import viser

    _, page = guarded
    r, _ = get(page, f"/?token={page.token}")
    session = {"Cookie": r.getheader("Set-Cookie").split(";")[0]}
    asset = next((Path(viser.__file__).parent / "client" / "build" / "assets").glob("*.css"))
    assert get(page, f"/assets/{asset.name}", session)[0].status == 200
    for path in (
        "/../../../../../../etc/passwd",
        "/assets/../../../../../../../etc/passwd",
        "/%2e%2e/%2e%2e/%2e%2e/%2e%2e/%2e%2e/%2e%2e/etc/passwd",
        "/..%2f..%2f..%2f..%2f..%2f..%2fetc/passwd",
        "/assets",  # a folder: viser would raise
        "/proc/self/cmdline",
    ):
        r, body = get(page, path, session)
        assert r.status == 404 and b"root:" not in body, path


@pytest.mark.parametrize("with_token", [True, False])
def test_a_foreign_origin_gets_403_and_no_data(guarded, with_token):
    _, page = guarded
    path = f"/?token={page.token}" if with_token else "/"
    status, body = refused_status(page, path, origin="http://evil.example")
    assert status == 403 and b"other sites" in body
    r, _ = get(page, f"/?token={page.token}", {"Origin": "http://evil.example"})
    assert r.status == 403
    # another port of the same host is another origin too
    other = f"http://127.0.0.1:{page.port + 1}"
    assert refused_status(page, path, origin=other)[0] == 403


def test_a_host_name_that_is_not_the_stations_is_refused(guarded):
    _, page = guarded
    r, _ = get(page, f"/?token={page.token}", {"Host": f"rebind.example:{page.port}"})
    assert r.status == 403  # DNS rebinding: a name that resolves to 127.0.0.1 elsewhere
    r, _ = get(page, f"/?token={page.token}", {"Host": f"localhost:{page.port}"})
    assert r.status == 302


def test_a_repeated_host_header_is_refused_plainly(guarded):
    """Found by the attack review: two Host headers made the guard raise (HTTP 500 and a
    traceback in the station's log); which one would have been checked?"""
    import socket

    _, page = guarded
    own = f"127.0.0.1:{page.port}"
    for second in (f"evil.example:{page.port}", own):
        with socket.create_connection(("127.0.0.1", page.port), timeout=10) as s:
            s.sendall(
                f"GET /?token={page.token} HTTP/1.1\r\nHost: {own}\r\nHost: {second}\r\n"
                "Connection: close\r\n\r\n".encode()
            )
            answer = b""
            while b"repeated" not in answer and (chunk := s.recv(4096)):  # until the body
                answer += chunk
        assert answer.startswith(b"HTTP/1.1 400"), answer[:80]
        assert b"the Host header is repeated" in answer
    r, _ = get(page, f"/?token={page.token}", {"Host": own})
    assert r.status == 302  # and the page goes on answering


def test_an_undecodable_frame_drops_that_client_and_leaves_no_ghost(guarded):
    st, page = guarded
    wait(lambda: st.page_controller is None, timeout=10)
    c = ws(page, f"/?token={page.token}")
    c.recv(timeout=10)
    c.send(camera_message())  # viser counts a client in from its first camera message
    wait(lambda: st.page_controller is not None, timeout=10)  # the first client controls
    c.send(b"\xc1 not msgpack")
    with pytest.raises(websockets.exceptions.ConnectionClosed):
        for _ in range(10_000):
            c.recv(timeout=10)
    wait(lambda: st.page_controller is None, timeout=10)  # forgotten, not a ghost


def test_a_flooding_client_is_dropped_and_odd_requests_get_plain_answers(guarded):
    """Found by the attack review: 18,000 messages a second from one token holder slowed
    the page for every tab; a 256-character path answered 500; ``[::1].evil.example``
    passed the host check."""
    st, page = guarded
    wait(lambda: st.page_controller is None, timeout=10)
    c = ws(page, f"/?token={page.token}")
    c.recv(timeout=10)
    frame = camera_message()
    with pytest.raises(websockets.exceptions.ConnectionClosed) as e:
        for _ in range(20_000):  # far beyond the burst, faster than any tab
            c.send(frame)
        for _ in range(10_000):
            c.recv(timeout=60)  # closed once the page has read past the burst
    assert e.value.rcvd is not None and e.value.rcvd.code == 1008
    wait(lambda: st.page_controller is None, timeout=10)
    r, _ = get(page, f"/?token={page.token}")
    session = {"Cookie": r.getheader("Set-Cookie").split(";")[0]}
    assert get(page, "/" + "a" * 300, session)[0].status == 404
    r, _ = get(page, f"/?token={page.token}", {"Host": f"[::1].evil.example:{page.port}"})
    assert r.status == 403


def test_the_message_bucket_allows_a_tab_and_stops_a_flood():
    from vfkit.station.webguard import MESSAGE_BURST, MESSAGE_RATE, MessageBucket

    tab = MessageBucket()
    assert all(tab.take(i / 240.0) for i in range(240 * 60))  # a minute at 240/s
    flood = MessageBucket()
    taken = [flood.take(i / 20_000.0) for i in range(2_000)]  # 20,000/s
    first_refused = taken.index(False)
    assert MESSAGE_BURST < first_refused < MESSAGE_BURST * 1.1
    assert MESSAGE_RATE > 240.0


def still(st, act) -> float:
    """The true tool's displacement (m) over ``act()`` and half a second after it."""
    held = st.plant.tip().copy()
    act()
    time.sleep(0.5)
    moved = float(np.linalg.norm(st.plant.tip() - held))
    assert np.isfinite(moved)
    return moved


def test_two_tabs_one_controller_and_no_motion_without_a_fresh_engage(
    guarded,
    browser,  # noqa: F811
):
    """The page rows of docs/safety.md in one sitting of two tabs (a tab costs ~20 s of
    software WebGL): an observer's arrival changes nothing and it has only the e-stop;
    taking control disengages; e-stop → ack → motors → task space then a 15 mm drag moves
    nothing; a misbehaving authenticated client is dropped; the controller's tab closing
    leaves nothing engaged, and the next controller's 20 mm drag without Engage moves
    nothing."""
    st, page = guarded
    wait(lambda: st.page_controller is None, timeout=10)
    first = browser.new_page(viewport={"width": 960, "height": 600})
    second = browser.new_page(viewport={"width": 960, "height": 600})
    lurker = None
    try:
        first.goto(page.url)
        first.get_by_role("button", name="Engage", exact=True).wait_for(timeout=60_000)
        first.get_by_role("button", name="Engage", exact=True).click()
        wait(lambda: st.engaged, timeout=10)
        controller, transitions = st.page_controller, st.disengagements
        second.goto(page.url)
        second.get_by_role("button", name="Take control").wait_for(timeout=60_000)
        assert second.get_by_role("button", name="Emergency stop").is_visible()
        # observers cannot change the mode
        assert second.get_by_role("button", name="Task space", exact=True).count() == 0
        # an observer's arrival changes nothing: same controller, no transition (a loaded
        # machine may still trip the watchdog while the new tab loads the scene)
        assert st.page_controller == controller and st.disengagements == transitions
        second.get_by_role("button", name="Take control").click()
        wait(lambda: st.page_controller != controller, timeout=10)
        assert not st.engaged  # taking control disengages
        first.get_by_role("button", name="Take control").wait_for(timeout=30_000)
        second.get_by_role("button", name="Engage", exact=True).click()
        wait(lambda: st.engaged, timeout=10)
        first.get_by_role("button", name="Emergency stop").click()  # an observer can stop
        wait(lambda: st.ctrl.modes.fault is not None)
        assert not st.engaged and not st.status()["engaged"]  # cleared at once
        wait(lambda: "FAULT" in status_text(second))
        second.get_by_role("button", name="Acknowledge", exact=True).click()
        wait(lambda: st.ctrl.modes.fault is None)
        second.get_by_role("button", name="Motors on", exact=True).click()
        time.sleep(0.8)  # the soft start
        second.get_by_role("button", name="Task space", exact=True).click()
        wait(lambda: st.ctrl.modes.mode.value == "task", timeout=10)
        second.get_by_label("Show trace").uncheck()
        assert still(st, lambda: drag_handle(second, 66)) < STILL  # ~15 mm, no fresh engage
        assert not st.engaged
        lurker = ws(page, f"/?token={page.token}")  # an authenticated client that misbehaves
        lurker.recv(timeout=10)
        lurker.send(b"\xc1 not msgpack")
        second.get_by_role("button", name="Engage", exact=True).click()
        wait(lambda: st.engaged, timeout=10)
        second.close()  # the operator's tab closes
        wait(lambda: not st.engaged and st.page_controller is None, timeout=10)
        first.get_by_role("button", name="Take control").click()
        first.get_by_role("button", name="Engage", exact=True).wait_for(timeout=30_000)
        first.get_by_label("Show trace").uncheck()
        assert still(st, lambda: drag_handle(first, 90)) < STILL  # ~20 mm, Engage not pressed
        assert not st.engaged
    finally:
        first.close()
        if not second.is_closed():
            second.close()
        if lurker is not None:
            lurker.close()


class RawTab:
    """A tab without a browser: the page's websocket with a session cookie, keeping the
    uuid of every GUI element it is sent by label, and sending what a browser's page would
    (a button press, a box's value, the handle gizmo's pose) — or what a forged one could."""

    def __init__(self, page) -> None:
        import msgspec

        self._decode = msgspec.msgpack.decode
        self._encode = msgspec.msgpack.encode
        r, _ = get(page, f"/?token={page.token}")
        cookie = r.getheader("Set-Cookie").split(";")[0]
        self.c = ws(page, additional_headers={"Cookie": cookie}, max_size=None)
        self.uuids: dict[str, str] = {}
        threading.Thread(target=self._read, daemon=True).start()
        self.c.send(camera_message())  # viser counts a client in from its first camera

    def _read(self) -> None:
        try:
            while True:
                self._note(self._decode(self.c.recv()))
        except Exception:  # noqa: BLE001 - the socket closed: the reader ends
            return

    def _note(self, x) -> None:
        if isinstance(x, bytes | bytearray):
            x = self._decode(x)
        if isinstance(x, list):
            for y in x:
                self._note(y)
            return
        if not isinstance(x, dict):
            return
        for y in x.get("messages", ()):
            self._note(y)
        props = x.get("props")
        if isinstance(props, dict) and "label" in props and "uuid" in x:
            self.uuids[props["label"]] = x["uuid"]  # the newest element of that label

    def set(self, label: str, value) -> None:
        msg = {"type": "GuiUpdateMessage", "uuid": self.uuids[label], "updates": {"value": value}}
        self.c.send(self._encode(msg))

    def gizmo(self, position, wxyz) -> None:
        msg = {
            "type": "TransformControlsUpdateMessage",
            "name": "/handle",
            "wxyz": [float(v) for v in wxyz],
            "position": [float(v) for v in position],
        }
        self.c.send(self._encode(msg))

    def close(self) -> None:
        self.c.close()


def press_until(tab: RawTab, label: str, done, timeout: float = 20.0) -> None:
    """Press ``label`` until ``done()`` (a press in the first instants after a panel is
    built is not yet wired, as a person's would not be: pressed again after a second)."""
    t_end = time.monotonic() + timeout
    while not done():
        assert time.monotonic() < t_end, f"{label!r} pressed for {timeout:g} s to no effect"
        tab.set(label, True)
        t_next = time.monotonic() + 1.0
        while time.monotonic() < t_next and not done():
            time.sleep(0.02)


def test_a_forged_handle_rotation_turns_nothing_and_a_new_controller_starts_unclutched(
    guarded,
):
    """Found by the attack review: handle messages carrying a rotation (the page offers
    translation only) turned the tool 46°; a Clutch held by the last controller stayed on
    for the next. Measured on the plant's joints."""
    import pinocchio as pin

    from vfkit.station.page import OBSERVER_BANNER, _quat_wxyz

    st, page = guarded
    wait(lambda: st.page_controller is None, timeout=10)
    a = RawTab(page)
    b = None
    try:
        wait(lambda: "Engage" in a.uuids, timeout=30)  # the first tab controls
        arm = st.ctrl.arm
        R0 = arm.fk(st.plant.data.qpos[:6].copy())[:3, :3]
        tip = st.plant.tip().copy()
        press_until(a, "Engage", lambda: st.engaged)
        for k in range(1, 31):  # a second of a drag 5 mm along x, turning to 0.8 rad about z
            c, s = np.cos(0.8 * k / 30), np.sin(0.8 * k / 30)
            turned = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R0
            a.gizmo(tip + [0.005 * k / 30, 0.0, 0.0], _quat_wxyz(turned))
            time.sleep(1 / 30)  # the pace of a browser's handle messages
        # once the tool has followed the drag, every message of it has reached the arm
        wait(lambda: st.plant.tip()[0] - tip[0] > 0.004, timeout=10)
        R1 = arm.fk(st.plant.data.qpos[:6].copy())[:3, :3]
        assert np.degrees(np.linalg.norm(pin.log3(R0.T @ R1))) < 1.0
        a.set("Clutch", True)
        wait(lambda: st.status().get("clutched"), timeout=10)
        first = st.page_controller
        b = RawTab(page)
        wait(lambda: OBSERVER_BANNER in b.uuids, timeout=30)  # an observer
        press_until(b, OBSERVER_BANNER, lambda: st.page_controller not in (None, first))
        wait(lambda: "Engage" in b.uuids, timeout=30)  # its controller's panel
        press_until(b, "Engage", lambda: st.engaged)  # engaged means not clutched
        assert not st.status().get("clutched")
    finally:
        for t in (a, b):
            if t is not None:
                t.close()
        wait(lambda: st.page_controller is None, timeout=10)
