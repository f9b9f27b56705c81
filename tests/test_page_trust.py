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
