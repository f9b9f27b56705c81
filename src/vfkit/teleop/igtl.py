"""OpenIGTLink for the station: a loopback server that takes a master's poses and buttons and
streams the slave's pose, the force feedback and the station's status (docs/teleop.md).

Messages are packed and unpacked with ``pyigtl``'s message classes (the wire format of 3D
Slicer, PLUS and ROS-IGTL-Bridge); the socket server is vfkit's own, because pyigtl's keeps
only the newest message per device (so nothing could be counted or ordered), polls its socket
every 10 ms, and installs process-wide signal handlers. This one reads every message in its
own thread, checks the body's CRC-64 and size, stamps each message's arrival, and never lets a
client's bytes reach the control loop except as validated samples.

OpenIGTLink has no authentication or encryption: the server binds to 127.0.0.1 unless a
host is given, and then accepts only the addresses it is told to (:func:`parse_allow`). No
client can freeze it (:class:`IGTLServer`: bounded per-client queues, a connection limit,
timeouts) and only one connection at a time owns the master (:class:`MasterProtocol`).
"""

from __future__ import annotations

import collections
import ipaddress
import json
import math
import select
import socket
import struct
import threading
import time
from collections.abc import Callable

import numpy as np
import pyigtl
from pyigtl.messages import CRC64, MessageBase

from vfkit.teleop.master import MasterLink, MasterSample

DEFAULT_PORT = 18944
#: Largest message body accepted (bytes); a larger one closes the connection.
MAX_BODY = 1 << 20
_HEADER = struct.Struct(">H12s20sIIQQ")
HEADER_SIZE = MessageBase.IGTL_HEADER_SIZE


class ProtocolError(Exception):
    """Bytes that are not an OpenIGTLink message vfkit can use."""


def read_message(
    sock: socket.socket, idle_deadline: float | None = None, message_timeout: float | None = None
) -> tuple[MessageBase | None, str | None]:
    """One message from ``sock``: (message, None), or (None, reason) for a message that was
    read whole but is unusable. Raises ProtocolError when the stream itself is broken,
    ConnectionError when the peer closed, and :class:`ReadTimeout` when the message's first
    byte has not come by ``idle_deadline`` (``time.monotonic`` s) or the whole message not
    within ``message_timeout`` s of its first byte (None: wait for ever)."""
    first = _recv_exact(sock, 1, idle_deadline)
    deadline = None if message_timeout is None else time.monotonic() + message_timeout
    header = first + _recv_exact(sock, HEADER_SIZE - 1, deadline)
    version, mtype, name, sec, frac, size, crc = _HEADER.unpack(header)
    if size > MAX_BODY:
        raise ProtocolError(f"message body of {size} bytes (at most {MAX_BODY})")
    body = _recv_exact(sock, size, deadline)
    if CRC64(body) != crc:
        return None, "bad CRC"
    try:
        fields = MessageBase.parse_header(header)
    except (UnicodeDecodeError, struct.error):
        return None, "bad header"
    msg = MessageBase.create_message(fields["message_type"])
    if msg is None or fields["message_type"] not in ("TRANSFORM", "STRING", "POINT", "POLYDATA"):
        return None, f"unsupported message type {fields['message_type']!r}"
    try:
        msg.unpack(fields, body)
    except Exception:  # any malformed body: counted, never raised into the station
        return None, "malformed body"
    return msg, None


class ReadTimeout(Exception):
    """A peer too slow to send a message: ``idle`` when none had begun (no first byte),
    else it stalled inside one (byte at a time, half open)."""

    def __init__(self, idle: bool) -> None:
        super().__init__("no message in time" if idle else "message not completed in time")
        self.idle = idle


class SendTimeout(Exception):
    """A peer that did not take a frame within the send timeout (it does not read)."""


def _wait(sock: socket.socket, events: int, timeout: float) -> bool:
    poller = select.poll()
    poller.register(sock, events)
    return bool(poller.poll(max(0.0, timeout) * 1e3))


def _recv_exact(sock: socket.socket, n: int, deadline: float | None = None) -> bytes:
    """n bytes from ``sock`` (blocking or not) by ``deadline`` (time.monotonic, None: no
    limit), else :class:`ReadTimeout` (idle when none of the n had come)."""
    buf = bytearray()
    while len(buf) < n:
        left = 1.0 if deadline is None else deadline - time.monotonic()
        if left <= 0:
            raise ReadTimeout(idle=not buf and n == 1)
        if not _wait(sock, select.POLLIN, min(left, 1.0)):
            continue
        try:
            chunk = sock.recv(n - len(buf))
        except (BlockingIOError, InterruptedError):
            continue
        if not chunk:
            raise ConnectionError("peer closed")
        buf += chunk
    return bytes(buf)


def _send_exact(sock: socket.socket, data: bytes, deadline: float) -> None:
    """All of ``data`` to a non-blocking ``sock`` by ``deadline``, else SendTimeout."""
    view = memoryview(data)
    while view:
        left = deadline - time.monotonic()
        if left <= 0 or not _wait(sock, select.POLLOUT, left):
            raise SendTimeout("the peer did not read")
        try:
            view = view[sock.send(view) :]
        except (BlockingIOError, InterruptedError):
            continue


def transform_message(name: str, T_m: np.ndarray, timestamp: float | None = None) -> bytes:
    """A packed TRANSFORM of the pose T (4, 4) with the translation in metres → mm."""
    M = np.array(T_m, dtype=float)
    M[:3, 3] *= 1e3
    return pyigtl.TransformMessage(M, device_name=name, timestamp=timestamp).pack()


def text_message(name: str, text: str) -> bytes:
    """A packed STRING holding ``text``."""
    return pyigtl.StringMessage(text, device_name=name).pack()


def string_message(name: str, payload: dict) -> bytes:
    """A packed STRING holding ``payload`` as JSON."""
    return text_message(name, json.dumps(payload))


#: The server's limits (docs/teleop.md): connections at once, seconds to the first complete
#: message and for each message once begun, seconds a connection may stay silent after
#: that, seconds a client may take to accept one frame, and frames queued per client.
MAX_CLIENTS, HEADER_TIMEOUT, IDLE_TIMEOUT, SEND_TIMEOUT, QUEUE_FRAMES = 8, 2.0, 30.0, 1.0, 4
#: Kernel send buffer per client (bytes): about 0.1 s of the 250 Hz stream.
SEND_BUFFER = 65536


class _Client:
    """One connection: its socket, when it last sent a valid message, its send queue."""

    def __init__(self, cid: int, sock: socket.socket, addr: str, queue_frames: int) -> None:
        self.id, self.sock, self.addr = cid, sock, addr
        self.connected_at = time.monotonic()
        self.last_valid: float | None = None  # proven once it sent one complete valid message
        self.queue: collections.deque = collections.deque(maxlen=queue_frames)
        self.cond = threading.Condition()
        self.closed = False


def parse_allow(entries: list[str] | tuple[str, ...]) -> list:
    """``--igtl-allow`` entries (``ADDR`` or ``ADDR/PREFIX``) as networks; ValueError names
    the bad one."""
    nets = []
    for e in entries:
        try:
            nets.append(ipaddress.ip_network(str(e).strip(), strict=False))
        except ValueError:
            raise ValueError(
                f"--igtl-allow {e!r} is not an address or network (e.g. 10.0.0.5 or 10.0.0.0/24)"
            ) from None
    return nets


class IGTLServer:
    """A TCP server speaking OpenIGTLink that no client can freeze.

    ``on_message(message, arrival, client)`` is called in the client's reader thread for
    every usable message, ``on_drop(reason)`` for every unusable one and every refused or
    closed connection, ``on_disconnect(client)`` when a connection ends (``client`` is the
    connection's number). Each client has its own reader and writer threads and a bounded
    send queue that keeps the newest ``queue_frames`` frames (older stream frames are dropped,
    counted in :attr:`stream_dropped`); a client that does not take a frame within
    ``send_timeout`` s is disconnected. At most ``max_clients`` connections: a newcomer
    beyond them displaces the oldest connection that has not yet sent a complete valid
    message, or is refused when every one has: then only its first messages are read, and
    passed on if one is the emergency stop (so that no number of connections can keep an
    e-stop out). A connection is closed when its first
    complete valid message has not come ``header_timeout`` s after it connected, when a
    message once begun is not complete within ``header_timeout`` s (byte at a time, half
    open), and when it has been silent for ``idle_timeout`` s. With ``allow`` (networks, see
    :func:`parse_allow`), connections from other addresses than those and loopback are
    refused.
    """

    def __init__(
        self,
        on_message: Callable[[MessageBase, float, int], None],
        on_drop: Callable[[str], None],
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        clock: Callable[[], float] = time.monotonic,
        on_disconnect: Callable[[int], None] | None = None,
        max_clients: int = MAX_CLIENTS,
        allow: list | None = None,
        header_timeout: float = HEADER_TIMEOUT,
        idle_timeout: float = IDLE_TIMEOUT,
        send_timeout: float = SEND_TIMEOUT,
        queue_frames: int = QUEUE_FRAMES,
    ) -> None:
        if not (isinstance(max_clients, int) and 1 <= max_clients <= 1024):
            raise ValueError(f"max_clients must be an integer in [1, 1024], got {max_clients!r}")
        for name, v in (
            ("header_timeout", header_timeout),
            ("idle_timeout", idle_timeout),
            ("send_timeout", send_timeout),
        ):
            if not (isinstance(v, int | float) and 0.0 < v <= 3600.0):
                raise ValueError(f"{name} must be in (0, 3600] s, got {v!r}")
        self.on_message, self.on_drop, self.clock = on_message, on_drop, clock
        self.on_disconnect = on_disconnect
        self.max_clients, self.allow = max_clients, allow
        self.header_timeout, self.idle_timeout = float(header_timeout), float(idle_timeout)
        self.send_timeout, self.queue_frames = float(send_timeout), int(queue_frames)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._sock.bind((host, port))
        except OSError as e:
            self._sock.close()
            raise OSError(e.errno, f"cannot listen on {host}:{port}: {e.strerror}") from None
        self._sock.listen(64)
        self.host, self.port = self._sock.getsockname()[:2]
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._next_id = 0
        self.connections = 0  # accepted in all
        self.refused = 0  # refused (limit or address)
        self.stream_dropped = 0  # stream frames dropped for a newer one
        self.estop_only = 0  # e-stops taken from connections beyond the limit
        self._estop_waiting: collections.deque = collections.deque()  # over-limit sockets
        threading.Thread(target=self._accept, name="igtl-accept", daemon=True).start()

    def _allowed(self, addr: str) -> bool:
        if self.allow is None:
            return True
        try:
            ip = ipaddress.ip_address(addr)
        except ValueError:
            return False
        return ip.is_loopback or any(ip in net for net in self.allow)

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, peer = self._sock.accept()
            except OSError:
                return
            if not self._allowed(peer[0]):
                self.refused += 1
                self.on_drop("refused: address not allowed")
                _close(conn)
                continue
            displaced, full = None, False
            with self._lock:
                if len(self._clients) >= self.max_clients:
                    unproven = [c for c in self._clients if c.last_valid is None]
                    full = not unproven
                    if full:
                        self.refused += 1
                    else:
                        displaced = min(unproven, key=lambda c: c.connected_at)
                        self._clients.remove(displaced)
                if not full:
                    self._next_id += 1
                    c = _Client(self._next_id, conn, peer[0], self.queue_frames)
                    self._clients.append(c)
                    self.connections += 1
            if full:  # outside the lock: the e-stop reader takes it too
                self.on_drop("refused: connection limit")
                self._estop_only(conn)
                continue
            if displaced is not None:
                self.on_drop("closed: displaced (no valid message yet)")
                self._end(displaced)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            # a bounded kernel buffer: a client that stops reading is found out within
            # the send timeout, and the stream it gets stays fresh
            conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
            conn.setblocking(False)
            threading.Thread(target=self._read, args=(c,), name="igtl-read", daemon=True).start()
            threading.Thread(target=self._write, args=(c,), name="igtl-write", daemon=True).start()

    def _estop_only(self, conn: socket.socket) -> None:
        """A connection beyond the limit may still stop the arm: its messages in its first
        :data:`ESTOP_ONLY_WAIT` s are read (Hellos skipped, at most 4) and a ``StationCommand``
        {"estop": true} among them is handed on (as connection 0, which owns nothing); then
        it is closed. At most :data:`ESTOP_ONLY_MAX` such connections wait at once; a newer
        one displaces the oldest, so silent sockets cannot hold the way shut."""
        with self._lock:
            if len(self._estop_waiting) >= ESTOP_ONLY_MAX:
                _close(self._estop_waiting.popleft())  # its reader ends at once
            self._estop_waiting.append(conn)

        def wait_for_estop() -> None:
            try:
                conn.setblocking(False)
                deadline = time.monotonic() + ESTOP_ONLY_WAIT
                for _ in range(4):
                    msg, _ = read_message(conn, deadline, ESTOP_ONLY_WAIT)
                    if msg is None or msg.device_name == "Hello":
                        continue
                    if is_estop(msg):
                        self.estop_only += 1
                        self.on_message(msg, self.clock(), 0)
                    break
            except (ReadTimeout, ProtocolError, ConnectionError, OSError, ValueError):
                pass
            except Exception as e:  # a handler bug must not kill this thread's caller
                self.on_drop(f"handler raised {type(e).__name__}")
            finally:
                _close(conn)
                with self._lock:
                    if conn in self._estop_waiting:
                        self._estop_waiting.remove(conn)

        threading.Thread(target=wait_for_estop, name="igtl-estop-only", daemon=True).start()

    def _read(self, c: _Client) -> None:
        try:
            while not self._stop.is_set() and not c.closed:
                if c.last_valid is None:
                    idle_deadline = c.connected_at + self.header_timeout
                else:
                    idle_deadline = c.last_valid + self.idle_timeout
                msg, why = read_message(c.sock, idle_deadline, self.header_timeout)
                arrival = self.clock()
                if msg is None:
                    self.on_drop(why or "unusable message")
                    continue
                c.last_valid = time.monotonic()
                try:
                    self.on_message(msg, arrival, c.id)
                except Exception as e:  # a handler bug must not kill the reader
                    self.on_drop(f"handler raised {type(e).__name__}")
        except ReadTimeout as e:
            if not c.closed:
                idle = e.idle and c.last_valid is not None
                self.on_drop("closed: idle" if idle else "closed: header timeout")
        except ProtocolError as e:
            if not c.closed:
                self.on_drop(f"connection closed: {e}")
        except (ConnectionError, OSError, ValueError):
            pass
        finally:
            self._forget(c)

    def _write(self, c: _Client) -> None:
        try:
            while True:
                with c.cond:
                    while not c.queue and not c.closed:
                        c.cond.wait(0.5)
                    if c.closed:
                        return
                    data = c.queue.popleft()
                _send_exact(c.sock, data, time.monotonic() + self.send_timeout)
        except SendTimeout:
            if not c.closed:
                self.on_drop("closed: slow reader")
        except (OSError, ValueError):
            pass
        finally:
            self._forget(c)

    def _forget(self, c: _Client) -> None:
        with self._lock:
            known = c in self._clients
            if known:
                self._clients.remove(c)
        if known:
            self._end(c)

    def _end(self, c: _Client) -> None:
        with c.cond:
            if c.closed:
                return
            c.closed = True
            c.cond.notify_all()
        _close(c.sock)
        if self.on_disconnect is not None:
            try:
                self.on_disconnect(c.id)
            except Exception as e:  # noqa: BLE001 - a handler bug must not kill the server
                self.on_drop(f"handler raised {type(e).__name__}")

    @property
    def connected(self) -> int:
        """Number of connected clients."""
        with self._lock:
            return len(self._clients)

    def send(self, data: bytes) -> int:
        """Queue packed messages (one stream frame) for every client, never blocking: a full
        queue drops its oldest frame. Returns how many clients it was queued for."""
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            with c.cond:
                if len(c.queue) == c.queue.maxlen:
                    self.stream_dropped += 1
                c.queue.append(data)
                c.cond.notify()
        return len(clients)

    def close(self) -> None:
        """Stop accepting, close every connection."""
        self._stop.set()
        _close(self._sock)
        with self._lock:
            clients, self._clients = self._clients, []
        for c in clients:
            with c.cond:
                c.closed = True
                c.cond.notify_all()
            _close(c.sock)


def _close(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    try:
        sock.close()
    except OSError:
        pass


#: How long a connection beyond the limit may take to send its e-stop (s), and how many
#: such connections wait at once.
ESTOP_ONLY_WAIT = 2.0
ESTOP_ONLY_MAX = 8


def is_estop(msg: MessageBase) -> bool:
    """Whether ``msg`` is ``StationCommand`` {"estop": true}."""
    if msg.device_name != "StationCommand" or msg.message_type != "STRING":
        return False
    d = _json_object(msg.string)
    return d is not None and d == {"estop": True}


#: ``StationCommand`` payloads and the station commands they become (docs/teleop.md).
def station_command(d: dict) -> dict | None:
    """The station command (:meth:`LiveStation.execute`'s mapping) of a ``StationCommand``
    payload, or None when it is none of: {"estop": true}, {"ack": true},
    {"motors": true|false}, {"space": "task"|"joint"}, {"fixture": NAME|"off"}."""
    if len(d) != 1:
        return None
    ((key, v),) = d.items()
    label = {"label": f"OpenIGTLink {key}"}
    if key == "estop" and v is True:
        return {"cmd": "estop", **label}
    if key == "ack" and v is True:
        return {"cmd": "ack", **label}
    if key == "motors" and isinstance(v, bool):
        return {"cmd": "motors_on" if v else "motors_off", **label}
    if key == "space" and v in ("task", "joint"):
        return {"cmd": f"{v}_space", **label}
    if key == "fixture" and isinstance(v, str) and 0 < len(v) <= 100:
        return {"cmd": "fixture", "name": None if v == "off" else v, **label}
    return None


class MasterProtocol:
    """The master side of the protocol (docs/teleop.md), shared by every server: turns
    messages into poses, commands and contours, counts what it cannot use, and keeps one
    owner of the master.

    The connection whose ``MasterButtons`` engage (false → true) while nobody owns the
    master becomes its owner, until it disengages or disconnects (:meth:`disconnect`).
    ``MasterPose`` and ``MasterButtons`` from every other connection are ignored and
    counted as ``foreign``; so are its ``StationCommand`` s, except {"estop": true}, which
    any connection may send (with no owner, any connection may send any command).

    ``on_pose(t, T_m, engage, clutch, arrival)`` gets the owner's ``MasterPose`` (translation
    mm → m); ``on_buttons(engage, clutch, arrival)`` each change of the owner's buttons,
    the engage that makes an owner and the disengage that ends one included;
    ``on_command(command, arrival)`` a valid ``StationCommand`` as a station command
    (:func:`station_command`); ``on_owner_gone(arrival)`` the owner's disconnect;
    ``on_contour(points_m)`` a ``Contour`` POINT/POLYDATA when given; ``on_energy(e_in,
    arrival)`` the owner's ``MasterEnergy`` {"e_in": J} (the energy its master port has put
    into the link, for the station's passivity layer) when given; ``on_drop(reason)``
    everything else. Not thread-safe: servers with several readers serialise the calls.
    """

    def __init__(
        self,
        on_pose: Callable[[float, np.ndarray, bool, bool, float], None],
        on_command: Callable[[dict, float], None],
        on_drop: Callable[[str], None],
        on_contour: Callable[[np.ndarray], None] | None = None,
        on_buttons: Callable[[bool, bool, float], None] | None = None,
        on_owner_gone: Callable[[float], None] | None = None,
        on_energy: Callable[[float, float], None] | None = None,
    ) -> None:
        self.on_pose, self.on_command, self.on_drop = on_pose, on_command, on_drop
        self.on_contour, self.on_buttons, self.on_owner_gone = on_contour, on_buttons, on_owner_gone
        self.on_energy = on_energy
        self.owner: int | None = None
        self._buttons: dict[int, tuple[bool, bool]] = {}  # per connection: (engage, clutch)

    @property
    def engage(self) -> bool:
        """The owner's engage button (False with no owner)."""
        return self.owner is not None and self._buttons.get(self.owner, (False, False))[0]

    def handle(self, msg: MessageBase, arrival: float, conn: int = 0) -> None:
        """One message from connection ``conn``, stamped with its ``arrival`` time."""
        name, kind = msg.device_name, msg.message_type
        foreign = self.owner is not None and conn != self.owner
        if name == "MasterPose" and kind == "TRANSFORM":
            if foreign:
                self.on_drop("foreign")
                return
            if conn != self.owner:
                return  # nobody owns the master: a pose alone does not take it
            T = np.array(msg.matrix, dtype=float)
            T[:3, 3] *= 1e-3  # mm → m
            t = float(msg.timestamp) if msg.timestamp else arrival
            e, c = self._buttons[conn]
            self.on_pose(t, T, e, c, arrival)
        elif name in ("MasterButtons", "StationCommand") and kind == "STRING":
            d = _json_object(msg.string)
            if d is None:
                self.on_drop("malformed JSON")
            elif name == "MasterButtons":
                self._handle_buttons(d, arrival, conn, foreign)
            else:
                cmd = station_command(d)
                if cmd is None:
                    self.on_drop("bad StationCommand")
                elif foreign and cmd["cmd"] != "estop":
                    self.on_drop("foreign")
                else:
                    self.on_command(cmd, arrival)
        elif name == "Contour" and kind in ("POINT", "POLYDATA") and self.on_contour:
            pts = np.asarray(getattr(msg, "positions", getattr(msg, "points", [])), dtype=float)
            self.on_contour(pts * 1e-3)
        elif name == "MasterEnergy" and kind == "STRING" and self.on_energy is not None:
            # the owner's master port's energy into the link (J), for the passivity layer
            d = _json_object(msg.string)
            e = None if d is None else d.get("e_in")
            ok = isinstance(e, int | float) and not isinstance(e, bool) and set(d) == {"e_in"}
            if not ok or not (math.isfinite(e) and 0.0 <= e <= 1e6):
                self.on_drop("bad MasterEnergy")
            elif conn != self.owner:
                self.on_drop("foreign")  # only the owner's energy counts
            else:
                self.on_energy(float(e), arrival)
        elif name == "Hello":
            pass  # a listener's keep-alive
        else:
            self.on_drop("unknown device name")

    def _handle_buttons(self, d: dict, arrival: float, conn: int, foreign: bool) -> None:
        old_e, old_c = self._buttons.get(conn, (False, False))
        e, c = d.get("engage", old_e), d.get("clutch", old_c)
        if set(d) - {"engage", "clutch"} or not (isinstance(e, bool) and isinstance(c, bool)):
            self.on_drop("bad MasterButtons")
            return
        if foreign:
            self.on_drop("foreign")
            return
        self._buttons[conn] = (e, c)
        if self.owner is None:
            if e and not old_e:  # a fresh engage: this connection owns the master
                self.owner = conn
                if self.on_buttons:
                    self.on_buttons(e, c, arrival)
            return
        if (e, c) != (old_e, old_c) and self.on_buttons:
            self.on_buttons(e, c, arrival)
        if not e:
            self.owner = None  # disengaged: the master is free again

    def disconnect(self, conn: int, arrival: float) -> None:
        """Connection ``conn`` has gone: an owner's departure is reported."""
        self._buttons.pop(conn, None)
        if conn == self.owner:
            self.owner = None
            if self.on_owner_gone:
                self.on_owner_gone(arrival)


class IGTLMaster:
    """The station's OpenIGTLink master served from threads of the caller's process:
    :class:`MasterProtocol` into a :class:`MasterLink` (the owner's poses and buttons; its
    disconnect trips the link), ``on_command(command)`` (``StationCommand`` as a station
    command, :func:`station_command`) and ``on_contour(points_m)`` when given."""

    def __init__(
        self,
        link: MasterLink,
        on_command: Callable[[dict], None],
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        on_contour: Callable[[np.ndarray], None] | None = None,
        **server_options,
    ) -> None:
        self.link = link
        self.protocol = MasterProtocol(
            lambda t, T, e, c, arrival: link.push(MasterSample(t, T, e, c), arrival),
            lambda payload, _arrival: on_command(payload),
            link.drop,
            on_contour,
            on_buttons=lambda e, c, arrival: link.push(MasterSample(arrival, None, e, c), arrival),
            on_owner_gone=lambda _arrival: link.release(),
        )
        self._lock = threading.Lock()
        self.server = IGTLServer(
            self._on_message,
            link.drop,
            host,
            port,
            clock=link.clock,
            on_disconnect=self._on_disconnect,
            **server_options,
        )

    def _on_message(self, msg: MessageBase, arrival: float, conn: int) -> None:
        with self._lock:  # one reader thread per connection
            self.protocol.handle(msg, arrival, conn)

    def _on_disconnect(self, conn: int) -> None:
        with self._lock:
            self.protocol.disconnect(conn, self.link.clock())

    def close(self) -> None:
        self.server.close()


def _json_object(text: str) -> dict | None:
    if len(text) > 4096:
        return None
    try:
        d = json.loads(text)
    except (ValueError, RecursionError):
        return None
    return d if isinstance(d, dict) else None


class IGTLClient:
    """A minimal blocking OpenIGTLink client (for bridges, ``vfkit master-sim`` and tests):
    ``send`` packed messages; a reader thread keeps the newest message of every device and
    calls ``on_message`` for each. It says ``Hello`` on connecting and every ``keepalive``
    s (None: never), as the station wants of a client that may listen for long."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        timeout: float = 5.0,
        on_message: Callable[[MessageBase], None] | None = None,
        keepalive: float | None = 5.0,
    ) -> None:
        self.sock = socket.create_connection((host, port), timeout=timeout)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(None)
        self.latest: dict[str, MessageBase] = {}
        self.received = 0
        self.on_message = on_message
        self._closed = False
        self._send_lock = threading.Lock()
        threading.Thread(target=self._read, name="igtl-client", daemon=True).start()
        if keepalive:  # the station closes connections that never speak (docs/teleop.md)
            self.send(text_message("Hello", "vfkit"))
            threading.Thread(
                target=self._keepalive, args=(keepalive,), name="igtl-hello", daemon=True
            ).start()

    def _keepalive(self, period: float) -> None:
        while not self._closed:
            time.sleep(period)
            try:
                if not self._closed:
                    self.send(text_message("Hello", "vfkit"))
            except OSError:
                return

    def _read(self) -> None:
        try:
            while not self._closed:
                msg, _ = read_message(self.sock)
                if msg is not None and msg.device_name == "StationPing":
                    self._echo(msg)  # the station's round trip (it measures; we answer)
                if msg is not None:
                    self.latest[msg.device_name] = msg
                    self.received += 1
                    if self.on_message is not None:
                        self.on_message(msg)
        except (ProtocolError, ConnectionError, OSError, ValueError):
            pass  # closed (a closed socket has no descriptor to wait on)

    def _echo(self, msg: MessageBase) -> None:
        """Answer a ``StationPing`` with a ``StationPong`` of the same JSON at once."""
        try:
            self.send(string_message("StationPong", json.loads(msg.string)))
        except (ValueError, AttributeError, OSError):
            pass

    def send(self, data: bytes) -> None:
        with self._send_lock:  # whole messages, whichever thread sends
            self.sock.sendall(data)

    def pose(self, T_m: np.ndarray, timestamp: float | None = None) -> None:
        """Send ``MasterPose`` (metres in, mm on the wire)."""
        self.send(transform_message("MasterPose", T_m, timestamp))

    def buttons(self, engage: bool, clutch: bool = False) -> None:
        self.send(string_message("MasterButtons", {"engage": engage, "clutch": clutch}))

    def command(self, payload: dict) -> None:
        self.send(string_message("StationCommand", payload))

    def status(self) -> dict | None:
        """The newest ``StationStatus`` as a dict, or None."""
        m = self.latest.get("StationStatus")
        return None if m is None else json.loads(m.string)

    def force(self) -> np.ndarray | None:
        m = self.latest.get("MasterForce")
        return None if m is None else np.array(json.loads(m.string)["force"], dtype=float)

    def energy_in(self) -> float:
        """The station's slave port energy into the link (J) with the newest ``MasterForce``
        (its passivity layer's, 0 when it has none)."""
        m = self.latest.get("MasterForce")
        try:
            e = float(json.loads(m.string).get("energy_in", 0.0)) if m is not None else 0.0
        except (ValueError, AttributeError, TypeError):
            return 0.0
        return e if math.isfinite(e) and e >= 0.0 else 0.0

    def energy(self, e_in: float) -> None:
        """Send ``MasterEnergy``: the master port's energy into the link (J) so far."""
        self.send(string_message("MasterEnergy", {"e_in": float(e_in)}))

    def tool(self) -> np.ndarray | None:
        """The newest ``ToolToBase`` (4, 4) in metres."""
        m = self.latest.get("ToolToBase")
        if m is None:
            return None
        T = np.array(m.matrix, dtype=float)
        T[:3, 3] *= 1e-3
        return T

    def close(self) -> None:
        self._closed = True
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()
