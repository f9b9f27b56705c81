"""Who may talk to the station page: a guard on viser's websocket server.

viser (0.2.23) serves its page and websocket from ``websockets.asyncio.server.serve`` with a
request hook for its static files only; it checks no Origin, Host or credential, and its
connection handler catches only ``ConnectionClosed``, so a client whose frame fails to decode
stays behind as a ghost that no disconnect callback ever removes. :class:`PageGuard` wraps
that server while viser starts it (:meth:`PageGuard.installed`), so that

- every HTTP request and websocket handshake is checked before viser sees it: the ``Host``
  header must name an allowed host (the bound one, ``localhost``, ``127.0.0.1``, ``[::1]``
  and those given, against DNS rebinding), a request that carries an ``Origin`` must come
  from the page's own origin (``http://`` + its ``Host``: cross-site websocket hijacking
  gets HTTP 403 and no data), and, unless the page runs without a token, it must carry the
  token or the session cookie the token was exchanged for: ``/?token=…`` answers with a
  redirect to ``/`` that sets an HttpOnly, SameSite=Strict cookie; anything else without
  one gets HTTP 401 and a page that says where the URL with the token is printed;
- each websocket is pinged every :data:`PING_PERIOD` s and its last pong kept
  (:meth:`PageGuard.pong_age`): the page's watchdog is the controlling client's own
  liveness, not a browser timer that background tabs throttle;
- a frame that does not decode as a viser message closes that connection (counted), so
  viser runs its disconnect callbacks and no ghost client is left; so does a connection
  that sends more than :data:`MESSAGE_RATE` messages a second (beyond a burst of
  :data:`MESSAGE_BURST`), which would otherwise slow the page for every tab;
- every HTTP answer carries a content security policy (:func:`security_headers`): the page
  loads and connects to nothing but the station (viser's bundled page asks Google's tag
  manager for a script; the browser refuses it) and no other site may frame it.

Tokens are 192-bit (``secrets.token_urlsafe(24)``), compared in constant time, never logged.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import functools
import http
import secrets
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from urllib.parse import parse_qs, unquote, urlsplit

#: Seconds between pings of each websocket, and the longest a pong may take.
#: (The page stops the controller's handle after 1 s without a pong; the socket itself is
#: closed only after PONG_TIMEOUT, so a page process that is briefly slow keeps its tabs.)
PING_PERIOD, PONG_TIMEOUT = 0.1, 5.0
#: Messages a page connection may send: a sustained rate (1/s) and a burst. A tab dragging
#: the handle and moving the view sends about 120/s (240/s on a 120 Hz display); the page
#: process handles some 700/s on a 2-core machine, so a connection beyond this rate is
#: closed (counted in ``flooded``): no token holder can wedge the page for the others.
MESSAGE_RATE, MESSAGE_BURST = 300.0, 600.0


class MessageBucket:
    """A token bucket: :meth:`take` is False once more than ``burst`` messages beyond the
    sustained ``rate`` (1/s) have come."""

    def __init__(self, rate: float = MESSAGE_RATE, burst: float = MESSAGE_BURST) -> None:
        self.rate, self.burst = float(rate), float(burst)
        self.tokens, self.last = self.burst, None

    def take(self, now: float) -> bool:
        """One message at ``now`` (s, monotonic): whether it is within the rate."""
        if self.last is not None:
            self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now
        self.tokens -= 1.0
        return self.tokens >= 0.0


#: Session cookies kept (the oldest are forgotten beyond this: that tab logs in anew).
MAX_SESSIONS = 256
COOKIE = "vfkit_session"
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")


def new_token() -> str:
    """A fresh page token: 24 random bytes (192 bits), URL-safe text."""
    return secrets.token_urlsafe(24)


def _host_name(host_header: str) -> str:
    """The host of a Host header, without its port, lower case ("[::1]:80" → "::1")."""
    h = host_header.strip().lower()
    if h.startswith("["):
        end = h.find("]")
        rest = h[end + 1 :] if end >= 0 else ""
        if end < 0 or not (rest == "" or (rest[0] == ":" and rest[1:].isdigit())):
            return h  # "[::1].evil.example": no host of ours
        return h[1:end]
    return h.rsplit(":", 1)[0] if h.count(":") == 1 else h


class PageGuard:
    """The checks of the module docstring for one page server.

    ``token``: the page's token, or None for no token (loopback only: the caller checks).
    ``hosts``: the host names the page may be reached by, besides the loopback names.
    """

    def __init__(self, token: str | None, hosts: tuple[str, ...] | list[str] = ()) -> None:
        self.token = token
        self.hosts = {h.lower() for h in (*LOOPBACK_HOSTS, *hosts) if h}
        self._sessions: dict[str, None] = {}  # in the order they were made
        self._lock = threading.Lock()
        self.refused: dict[str, int] = {"host": 0, "origin": 0, "token": 0, "repeated": 0}
        self.undecodable = 0  # connections closed for a frame that did not decode
        self.flooded = 0  # connections closed for sending too many messages
        self._pongs: dict[int, float] = {}  # id(connection) → monotonic time of its last pong
        self._by_client: dict[int, object] = {}  # viser's client id → connection
        self._next_client = 0
        self.on_closed: Callable[[object], None] | None = None
        # connection handlers that raised as their socket ended (kept, the last 100)
        self.handler_errors: collections.deque = collections.deque(maxlen=100)

    # -------------------------------------------------------------- credentials
    def _valid_token(self, text: str | None) -> bool:
        return (
            self.token is not None
            and isinstance(text, str)
            and secrets.compare_digest(text.encode(), self.token.encode())
        )

    def _valid_session(self, cookie_header: str | None) -> bool:
        if not cookie_header:
            return False
        for part in cookie_header.split(";"):
            name, _, value = part.strip().partition("=")
            if name == COOKIE:
                with self._lock:
                    sessions = list(self._sessions)
                if any(secrets.compare_digest(value.encode(), s.encode()) for s in sessions):
                    return True
        return False

    def _new_session(self) -> str:
        s = secrets.token_urlsafe(24)
        with self._lock:
            self._sessions[s] = None
            while len(self._sessions) > MAX_SESSIONS:
                del self._sessions[next(iter(self._sessions))]
        return s

    # ------------------------------------------------------------------ requests
    def check(self, request) -> tuple[int, str, dict[str, str], bytes] | None:
        """None when ``request`` (websockets' Request: path, headers) may go on to viser,
        else the (status, reason, headers, body) to answer instead."""
        headers = request.headers
        for name in _SINGLE_HEADERS:  # two Hosts (or Origins): which one would be checked?
            if len(headers.get_all(name)) > 1:
                self.refused["repeated"] += 1
                return _plain(http.HTTPStatus.BAD_REQUEST, f"the {name} header is repeated")
        host = headers.get("Host", "")
        if _host_name(host) not in self.hosts:
            self.refused["host"] += 1
            return _plain(http.HTTPStatus.FORBIDDEN, "this host name is not the station's")
        origin = headers.get("Origin")
        if origin is not None and origin != f"http://{host}":
            self.refused["origin"] += 1
            return _plain(http.HTTPStatus.FORBIDDEN, "requests from other sites are refused")
        if self.token is None:
            return None
        url = urlsplit(request.path)
        query = parse_qs(url.query).get("token", [None])[0]
        if self._valid_session(headers.get("Cookie")):
            return None
        if self._valid_token(query):
            if headers.get("Upgrade", "").lower() == "websocket":
                return None  # a script's websocket with the token in its URL
            # the session cookie in exchange, and the token leaves the address bar
            cookie = f"{COOKIE}={self._new_session()}; HttpOnly; SameSite=Strict; Path=/"
            return (
                http.HTTPStatus.FOUND,
                "Found",
                {"Location": url.path or "/", "Set-Cookie": cookie, "Cache-Control": "no-store"},
                b"",
            )
        self.refused["token"] += 1
        return _html(
            http.HTTPStatus.UNAUTHORIZED,
            "<h1>vfkit station</h1><p>This page needs the station's token. Open the address "
            "that <code>vfkit station</code> printed when it started "
            "(<code>http://…/?token=…</code>).</p>",
        )

    # ------------------------------------------------------------ liveness
    def pong_age(self, connection) -> float:
        """Seconds since ``connection`` last answered a ping (inf if unknown or closed)."""
        t = self._pongs.get(id(connection))
        return float("inf") if t is None else time.monotonic() - t

    def connection_of(self, client_id: int):
        """The websocket connection of viser's client ``client_id``, or None once closed.

        viser numbers its connections 0, 1, 2, ... in the order its handler starts them,
        under a lock held across no await; the guard's handler is its only caller and
        counts them the same way, just before handing each over."""
        return self._by_client.get(client_id)

    async def _pinger(self, connection) -> None:
        import websockets.exceptions

        try:
            while True:
                waiter = await connection.ping()
                await asyncio.wait_for(waiter, PONG_TIMEOUT)
                self._pongs[id(connection)] = time.monotonic()
                await asyncio.sleep(PING_PERIOD)
        except TimeoutError:
            await connection.close(1011, "no pong")  # silent: viser's handler ends
        except (websockets.exceptions.ConnectionClosed, asyncio.CancelledError):
            pass

    def _checked_recv(self, connection) -> Callable:
        from viser import _messages
        from websockets.exceptions import ConnectionClosedError

        recv = connection.recv
        bucket = MessageBucket()

        async def checked(*args, **kwargs):
            raw = await recv(*args, **kwargs)
            if not bucket.take(time.monotonic()):
                self.flooded += 1
                await connection.close(1008, "too many messages")
                raise ConnectionClosedError(None, None) from None
            try:
                if not isinstance(raw, bytes):
                    raise TypeError("a text frame")
                _messages.Message.deserialize(raw)
            except Exception:  # noqa: BLE001 - whatever does not decode drops the client
                self.undecodable += 1
                await connection.close(1003, "undecodable message")
                raise ConnectionClosedError(None, None) from None
            return raw

        return checked

    # ------------------------------------------------------------ the server
    def _wrap(self, serve):
        guard = self

        def guarded_serve(handler, *args, process_request=None, **kwargs):
            from websockets.datastructures import Headers
            from websockets.http11 import Response

            def request_hook(connection, request):
                answer = guard.check(request)  # first: it refuses a repeated Host
                host = request.headers.get_all("Host")
                extra = security_headers(host[0] if len(host) == 1 else "")
                if answer is not None:
                    status, reason, headers, body = answer
                    return Response(int(status), reason, Headers({**headers, **extra}), body)
                if request.headers.get("Upgrade", "").lower() != "websocket":
                    if not _served_file(request.path):  # viser's file server would climb out
                        status, reason, headers, body = _plain(
                            http.HTTPStatus.NOT_FOUND, "no such file"
                        )
                        return Response(status, reason, Headers({**headers, **extra}), body)
                got = None if process_request is None else process_request(connection, request)
                if isinstance(got, Response):
                    for k, v in extra.items():
                        got.headers[k] = v
                return got

            async def guarded_handler(connection):
                key = id(connection)
                guard._pongs[key] = time.monotonic()
                connection.recv = guard._checked_recv(connection)
                pinger = asyncio.ensure_future(guard._pinger(connection))
                cid = guard._next_client  # viser's number for it (see connection_of)
                guard._next_client += 1
                guard._by_client[cid] = connection
                try:
                    await handler(connection)
                except Exception as e:  # noqa: BLE001 - a handler failing as its socket ends
                    # (viser's callbacks after its shutdown): kept, never a traceback
                    guard.handler_errors.append(f"{type(e).__name__}: {e}")
                finally:
                    pinger.cancel()
                    guard._pongs.pop(key, None)
                    guard._by_client.pop(cid, None)
                    if guard.on_closed is not None:
                        try:
                            guard.on_closed(connection)
                        except Exception as e:  # noqa: BLE001 - the page closing meanwhile
                            guard.handler_errors.append(f"on_closed {type(e).__name__}: {e}")

            kwargs["ping_interval"] = None  # the guard's own pings, PING_PERIOD apart
            return serve(guarded_handler, *args, process_request=request_hook, **kwargs)

        return guarded_serve

    @contextlib.contextmanager
    def installed(self) -> Iterator[None]:
        """While viser starts its server in this block, the server is the guarded one."""
        import websockets.asyncio.server as ws_server

        original = ws_server.serve
        ws_server.serve = self._wrap(original)
        try:
            yield
        finally:
            ws_server.serve = original


def security_headers(host: str) -> dict[str, str]:
    """Headers for every HTTP answer of the page served at ``host`` (its ``Host`` header):
    scripts, styles, images, fonts and connections from the station only (viser's page
    needs inline scripts and styles, runtime-compiled markdown, WebAssembly and blob:
    workers and images), the websocket to ``host`` only, no framing by another site, no
    referrer."""
    csp = "; ".join(
        (
            "default-src 'self'",
            "script-src 'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval' blob:",
            "style-src 'self' 'unsafe-inline'",
            "img-src 'self' data: blob:",
            "font-src 'self' data:",
            f"connect-src 'self' ws://{host} blob: data:",
            "worker-src 'self' blob:",
            "frame-ancestors 'none'",
            "base-uri 'none'",
            "form-action 'none'",
        )
    )
    return {
        "Content-Security-Policy": csp,
        "X-Frame-Options": "DENY",
        "X-Content-Type-Options": "nosniff",
        "Referrer-Policy": "no-referrer",
    }


@functools.lru_cache(maxsize=1)
def _client_root() -> Path:
    import viser

    return (Path(viser.__file__).parent / "client" / "build").resolve()


def _served_file(path: str) -> bool:
    """Whether the request ``path`` names a file inside viser's page folder (``/`` is its
    index): viser 0.2.23's static-file server joins the path to its folder unchecked, so
    ``/../..`` would serve any file the station's user can read, and a folder raises."""
    rel = unquote(urlsplit(path).path).lstrip("/")
    if rel in ("", "."):
        return True
    if "\x00" in rel or "\\" in rel:
        return False
    root = _client_root()
    try:
        target = (root / rel).resolve()
        return target.is_relative_to(root) and target.is_file()
    except (OSError, ValueError):  # a name too long for the file system, ...
        return False


#: Headers the guard decides on: a request that repeats one is refused (400).
_SINGLE_HEADERS = ("Host", "Origin", "Cookie", "Upgrade")


def _plain(status: http.HTTPStatus, text: str) -> tuple[int, str, dict[str, str], bytes]:
    return (
        int(status),
        status.phrase,
        {"Content-Type": "text/plain; charset=utf-8"},
        (text + "\n").encode(),
    )


def _html(status: http.HTTPStatus, body: str) -> tuple[int, str, dict[str, str], bytes]:
    page = f"<!doctype html><meta charset='utf-8'><title>vfkit station</title>{body}"
    return int(status), status.phrase, {"Content-Type": "text/html; charset=utf-8"}, page.encode()
