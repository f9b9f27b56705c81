"""OpenIGTLink in its own process, so network work never holds the control loop's
interpreter lock.

The network process runs the :class:`~vfkit.teleop.igtl.IGTLServer` and the streamer; the
loop process polls a shared-memory ring of master records once per tick (a few µs, no lock,
no thread) and writes a snapshot (tool joint values, master force, status text) that the
network process streams. Both use the system-wide monotonic clock, so a record's arrival
time means the same in both. Records and the snapshot are plain float64/uint8 arrays in
:mod:`multiprocessing.shared_memory`; the snapshot is guarded by a sequence counter (odd
while it is being written).
"""

from __future__ import annotations

import json
import subprocess
import time
from multiprocessing import shared_memory

import numpy as np

#: Record kinds in the ring: the owner's pose, a change of its buttons (no pose), its
#: disconnect.
POSE, BUTTONS, OWNER_GONE, ENERGY = 1.0, 2.0, 5.0, 6.0
_REC = 24  # float64 per record: kind, arrival, t_dev, engage, clutch, pose (16), spare
_CAP = 4096  # records in the ring
#: Reasons the network process can drop a message for (counted in shared memory).
NET_DROPS = (
    "bad CRC",
    "bad header",
    "unsupported message type",
    "malformed body",
    "malformed JSON",
    "bad MasterButtons",
    "bad StationCommand",
    "bad MasterEnergy",
    "unknown device name",
    "connection closed",
    "ring overflow",
    "foreign",
    "refused: connection limit",
    "refused: address not allowed",
    "closed: displaced (no valid message yet)",
    "closed: header timeout",
    "closed: idle",
    "closed: slow reader",
    "other",
)
_STATUS_BYTES = 16384
# snapshot layout (float64): seq, t_snap, q (6), force (3), status length, connected,
# stream frames dropped for newer ones, connections accepted in all, the last round trip
# measured by echo (s; NaN before one), echoes received, retransmission stalls emulated, the
# slave port's energy into the link (J, for the bridge's passivity controller)
_SNAP = 19
#: The station pings its OpenIGTLink clients this often (s) for the round trip: a
#: ``StationPing`` STRING {"n": random nonce, "t": send time}; a client answers
#: ``StationPong`` with the same JSON (vfkit's IGTLClient and master-sim do). Only the owner's
#: answer counts while the master has one, and an answer to an unknown nonce is ignored.
PING_EVERY = 0.5
_CMD_SLOTS, _CMD_BYTES = 64, 65536  # the command ring: JSON texts (a contour fits), one per slot


class Channel:
    """The shared arrays between the loop process and the network process."""

    def __init__(self, name: str | None = None) -> None:
        size = 8 * (_CAP * _REC + 2 + len(NET_DROPS) + _SNAP + 1 + _CMD_SLOTS)
        size += _STATUS_BYTES + _CMD_SLOTS * _CMD_BYTES
        create = name is None
        self.shm = shared_memory.SharedMemory(name=name, create=create, size=size)
        if not create:  # the creating process owns (and unlinks) the segment
            from multiprocessing import resource_tracker

            resource_tracker.unregister(self.shm._name, "shared_memory")
        buf = self.shm.buf
        off = 0

        def take(n: int) -> np.ndarray:
            nonlocal off
            a = np.ndarray((n,), dtype=np.float64, buffer=buf, offset=off)
            off += 8 * n
            return a

        self.ring = take(_CAP * _REC).reshape(_CAP, _REC)
        self.head = take(2)  # [records written, spare]
        self.drops = take(len(NET_DROPS))
        self.snap = take(_SNAP)
        self.cmd_head = take(1)  # commands written
        self.cmd_len = take(_CMD_SLOTS)
        self.status = np.ndarray((_STATUS_BYTES,), dtype=np.uint8, buffer=buf, offset=off)
        off += _STATUS_BYTES
        self.cmd = np.ndarray((_CMD_SLOTS, _CMD_BYTES), dtype=np.uint8, buffer=buf, offset=off)
        if create:
            for a in (self.ring, self.head, self.drops, self.snap, self.cmd_head, self.cmd_len):
                a[:] = 0.0
        self.tail = 0  # the consumer's position (loop process only)
        self.cmd_tail = 0

    @property
    def name(self) -> str:
        return self.shm.name

    # ---------------------------------------------------------------- producer side
    def put(
        self,
        kind: float,
        arrival: float,
        t_dev: float = 0.0,
        engage: bool = False,
        clutch: bool = False,
        pose: np.ndarray | None = None,
    ) -> None:
        """Append one record (network process; callers serialise with a lock)."""
        k = int(self.head[0])
        r = self.ring[k % _CAP]
        r[0], r[1], r[2], r[3], r[4] = kind, arrival, t_dev, float(engage), float(clutch)
        if pose is not None:
            r[5:21] = np.asarray(pose, dtype=np.float64).ravel()
        self.head[0] = k + 1  # published after the record (x86 stores keep their order)

    def put_command(self, payload: dict) -> None:
        """Append one command, a JSON-able mapping of at most 64 KiB once encoded (producer
        process; callers serialise with a lock). ValueError if it is larger."""
        b = json.dumps(payload).encode()
        if len(b) > _CMD_BYTES:
            raise ValueError(f"a command is at most {_CMD_BYTES} bytes of JSON, got {len(b)}")
        k = int(self.cmd_head[0])
        self.cmd[k % _CMD_SLOTS, : len(b)] = np.frombuffer(b, dtype=np.uint8)
        self.cmd_len[k % _CMD_SLOTS] = len(b)
        self.cmd_head[0] = k + 1

    def drop(self, reason: str) -> None:
        i = NET_DROPS.index(reason) if reason in NET_DROPS else len(NET_DROPS) - 1
        if reason.startswith("connection closed"):
            i = NET_DROPS.index("connection closed")
        elif reason.startswith("unsupported message type"):
            i = NET_DROPS.index("unsupported message type")
        self.drops[i] += 1

    # ---------------------------------------------------------------- consumer side
    def records(self):
        """New records since the last call (loop process), oldest first."""
        head = int(self.head[0])
        if head - self.tail > _CAP:  # the loop fell behind: the oldest are gone
            self.drops[NET_DROPS.index("ring overflow")] += head - self.tail - _CAP
            self.tail = head - _CAP
        while self.tail < head:
            yield self.ring[self.tail % _CAP].copy()
            self.tail += 1

    def commands(self):
        """New commands since the last call (consumer process), oldest first, as parsed
        JSON; one that does not parse is counted as "malformed JSON" and skipped."""
        head = int(self.cmd_head[0])
        if head - self.cmd_tail > _CMD_SLOTS:
            self.drops[NET_DROPS.index("ring overflow")] += head - self.cmd_tail - _CMD_SLOTS
            self.cmd_tail = head - _CMD_SLOTS
        while self.cmd_tail < head:
            k = self.cmd_tail % _CMD_SLOTS
            raw = bytes(self.cmd[k, : int(self.cmd_len[k])])
            self.cmd_tail += 1
            try:
                yield json.loads(raw)
            except ValueError:
                self.drops[NET_DROPS.index("malformed JSON")] += 1

    def write_snapshot(
        self, t: float, q: np.ndarray, force: np.ndarray, energy_in: float = 0.0
    ) -> None:
        s = self.snap
        s[0] += 1  # odd: writing
        s[1] = t
        s[2:8] = q
        s[8:11] = force
        s[18] = energy_in
        s[0] += 1

    def write_status(self, status: dict) -> None:
        b = fit_status(status, _STATUS_BYTES)
        s = self.snap
        s[0] += 1
        self.status[: len(b)] = np.frombuffer(b, dtype=np.uint8)
        s[11] = len(b)
        s[0] += 1

    def read_snapshot(self) -> tuple[float, np.ndarray, np.ndarray, str, float] | None:
        for _ in range(100):
            seq = self.snap[0]
            if int(seq) % 2:
                continue
            t, q, f = self.snap[1], self.snap[2:8].copy(), self.snap[8:11].copy()
            e = float(self.snap[18])
            n = int(self.snap[11])
            text = bytes(self.status[:n]).decode(errors="replace")
            if self.snap[0] == seq:
                return t, q, f, text, e
        return None

    def close(self, unlink: bool = False) -> None:
        self.ring = self.head = self.drops = self.snap = self.status = None  # type: ignore
        self.cmd = self.cmd_head = self.cmd_len = None  # type: ignore
        self.shm.close()
        if unlink:
            self.shm.unlink()


#: Strings longer than this (characters) are cut when a status does not fit its slot.
STATUS_STRING_MAX = 300


def _cut_strings(x, n: int):
    if isinstance(x, str):
        return x if len(x) <= n else x[:n] + "…"
    if isinstance(x, dict):
        return {k: _cut_strings(v, n) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_cut_strings(v, n) for v in x]
    return x


def fit_status(status: dict, limit: int) -> bytes:
    """``status`` as JSON of at most ``limit`` bytes, always valid: whole when it fits;
    else with every string cut to :data:`STATUS_STRING_MAX` characters; else without its
    largest entries, whose names are listed under ``"cut"`` (a refusal that repeats a
    9,000-character name must not freeze the page's status or break a client's JSON)."""
    b = json.dumps(status).encode()
    if len(b) <= limit:
        return b
    s = _cut_strings(status, STATUS_STRING_MAX)
    cut: list[str] = []
    while True:
        b = json.dumps({**s, "cut": cut} if cut else s).encode()
        if len(b) <= limit or not s:
            return b if len(b) <= limit else b"{}"
        big = max(s, key=lambda k: len(json.dumps(s[k])))
        s = {k: v for k, v in s.items() if k != big}
        cut.append(big)


def _serve(name: str, host: str, port: int, rate: float, plant_config: dict, options: dict) -> None:
    """The network process: OpenIGTLink server, records into the ring, stream out. Talks to
    its parent over stdin/stdout: one line "ready PORT" (or "error MESSAGE"), then it runs
    until stdin says "stop" or closes, and answers with a line of JSON force latencies.
    ``options``: the :class:`~vfkit.teleop.igtl.IGTLServer` limits, ``allow`` as strings."""
    import select
    import signal
    import sys
    import threading

    from vfkit.sim import PlantConfig
    from vfkit.sim.rig import station_arm
    from vfkit.teleop.igtl import (
        IGTLServer,
        parse_allow,
        string_message,
        text_message,
        transform_message,
    )

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops us
    ch = Channel(name)
    ch.snap[15:18] = (np.nan, 0.0, 0.0)
    lock = threading.Lock()
    opts = dict(options)
    netem = opts.pop("netem", None)
    emu = None
    if netem is not None:
        from vfkit.teleop.netem import Emulation

        emu = Emulation(netem)
    pings: dict[int, float] = {}  # nonce -> send time, the last few
    protocol = _protocol(ch)

    def handle(msg, arrival, conn):
        with lock:  # one reader thread per connection; one writer into the ring
            if msg.device_name == "StationPong" and msg.message_type == "STRING":
                if protocol.owner is None or conn == protocol.owner:  # the owner's link
                    _pong(msg, arrival, pings, ch)
                return
            protocol.handle(msg, arrival, conn)

    def gone(conn, arrival):
        with lock:
            protocol.disconnect(conn, arrival)

    def on_message(msg, arrival, conn):
        if emu is None:
            handle(msg, arrival, conn)
        else:  # let through after the emulated delay, in order (the dispatcher thread)
            emu.inbound(arrival, lambda t, m, c: handle(m, t, c), msg, conn)

    def on_disconnect(conn):
        if emu is None:
            gone(conn, time.monotonic())
        else:  # after what it sent before it went
            emu.inbound(time.monotonic(), lambda t, c: gone(c, t), conn)

    def on_drop(reason):
        with lock:
            ch.drop(reason)

    if opts.get("allow") is not None:
        opts["allow"] = parse_allow(opts["allow"])
    try:
        server = IGTLServer(on_message, on_drop, host, port, on_disconnect=on_disconnect, **opts)
    except (OSError, ValueError) as e:
        print(f"error {e}", flush=True)
        return
    print(f"ready {server.port}", flush=True)
    arm = station_arm(plant=PlantConfig.model_validate(plant_config))
    period = 1.0 / rate
    nxt = time.perf_counter()
    latency: list[float] = []
    last = -1.0
    next_ping = time.monotonic()
    send = server.send if emu is None else emu.outbound(server.send)
    try:
        while True:
            if select.select([sys.stdin], [], [], 0)[0]:
                line = sys.stdin.readline()
                if not line or line.strip() == "stop":
                    break
            snap = ch.read_snapshot()
            ch.snap[12] = server.connected
            ch.snap[13] = server.stream_dropped
            ch.snap[14] = server.connections
            if snap is not None and snap[3]:
                t, q, f, status, e_in = snap
                force = {"force": [float(x) for x in f], "energy_in": e_in}
                data = (
                    transform_message("ToolToBase", arm.fk(q))
                    + string_message("MasterForce", force)
                    + text_message("StationStatus", status)
                )
                now = time.monotonic()
                if now >= next_ping:  # the round trip by echo (PING_EVERY)
                    next_ping = now + PING_EVERY
                    data += _ping(pings, now, lock)
                send(data)
                if t != last:
                    latency.append(time.perf_counter() - t)
                    last = t
            if emu is not None:
                emu.flush()
                ch.snap[17] = emu.stalls
            nxt += period
            time.sleep(max(0.0, nxt - time.perf_counter()))
    finally:
        if emu is not None:
            emu.close()
        server.close()
        try:
            print(json.dumps(latency[-100_000:]), flush=True)
        except BrokenPipeError:  # the parent is gone already
            pass
        ch.close()


def _protocol(ch: Channel):
    """The master protocol of the network process: poses, buttons, the owner's going and
    its energy into the ring; commands and drawn contours into the command ring."""
    from vfkit.teleop.igtl import MasterProtocol

    def on_command(command: dict, arrival: float) -> None:  # through the loop's mode machine
        ch.put_command(command)

    def on_contour(points_m: np.ndarray) -> None:  # a drawn contour: proposed, not applied
        try:
            pts = [[round(float(v), 7) for v in p] for p in np.asarray(points_m).reshape(-1, 3)]
            ch.put_command({"cmd": "contour_propose", "points": pts, "source": "OpenIGTLink"})
        except ValueError:  # too many points for one command, or not numbers
            ch.drop("malformed body")

    return MasterProtocol(
        lambda t, T, e, c, arrival: ch.put(POSE, arrival, t, e, c, T),
        on_command,
        ch.drop,
        on_contour,
        on_buttons=lambda e, c, arrival: ch.put(BUTTONS, arrival, arrival, e, c),
        on_owner_gone=lambda arrival: ch.put(OWNER_GONE, arrival),
        on_energy=lambda e_in, arrival: ch.put(ENERGY, arrival, e_in),
    )


def _ping(pings: dict, now: float, lock) -> bytes:
    """A ``StationPing`` sent at ``now`` with a random nonce (none can be answered before it
    is seen), remembered (the last 8) for its pong."""
    import secrets

    from vfkit.teleop.igtl import string_message

    nonce = secrets.randbits(52)  # an integer JSON carries exactly
    with lock:
        pings[nonce] = now
        while len(pings) > 8:
            del pings[next(iter(pings))]  # the oldest (dicts keep their order)
    return string_message("StationPing", {"n": nonce, "t": now})


def _pong(msg, arrival: float, pings: dict, ch: Channel) -> None:
    """A client's answer to a ``StationPing``: the round trip, kept if its nonce is one the
    station sent (anything else is ignored)."""
    try:
        d = json.loads(msg.string)
        sent = pings.pop(int(d["n"]))
    except (ValueError, KeyError, TypeError):
        return
    rtt = arrival - sent
    if 0.0 <= rtt < 60.0:
        ch.snap[15] = rtt
        ch.snap[16] += 1


class NetProcess:
    """Start and stop the network process for a station (loop-process side).

    The process is ``python -m vfkit.teleop.netproc`` (a plain subprocess, so a user's
    script needs no ``if __name__ == "__main__"`` guard)."""

    def __init__(
        self, host: str, port: int, rate: float, plant_config: dict, **server_options
    ) -> None:
        import sys

        if not (np.isfinite(rate) and 1.0 <= rate <= 1000.0):
            raise ValueError(f"stream rate must be in [1, 1000] Hz, got {rate!r}")
        if server_options.get("allow") is not None:
            from vfkit.teleop.igtl import parse_allow

            parse_allow(server_options["allow"])  # a bad entry fails here, with its name
            server_options["allow"] = [str(a) for a in server_options["allow"]]
        self.netem = server_options.get("netem")  # the emulated network, or None
        if self.netem is not None:
            from vfkit.teleop.netem import checked_netem

            self.netem = checked_netem(self.netem)
            server_options["netem"] = self.netem
        self.channel = Channel()
        args = [sys.executable, "-m", "vfkit.teleop.netproc", self.channel.name, host, str(port)]
        args += [repr(float(rate)), json.dumps(plant_config), json.dumps(server_options)]
        self.proc = subprocess.Popen(
            args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1
        )
        try:
            line = self.proc.stdout.readline().strip()
        except BaseException:  # interrupted while starting: leave nothing behind
            self.proc.kill()
            self.proc.wait(10)
            self.channel.close(unlink=True)
            raise
        if not line.startswith("ready "):
            self.proc.kill()
            self.proc.wait(10)
            self.channel.close(unlink=True)
            why = line.removeprefix("error ") or "it exited without a word"
            raise OSError(98, f"the OpenIGTLink process did not start: {why}")
        self.host, self.port = host, int(line.split()[1])
        self.force_latency: list[float] = []
        self._closed = False
        self._drops = np.zeros(len(NET_DROPS))

    @property
    def connected(self) -> int:
        """Connected OpenIGTLink clients (0 once closed)."""
        return 0 if self._closed else int(self.channel.snap[12])

    @property
    def stream_dropped(self) -> int:
        """Stream frames dropped for newer ones (a client slower than the stream)."""
        return self._stats[0] if self._closed else int(self.channel.snap[13])

    @property
    def accepted(self) -> int:
        """Connections accepted in all."""
        return self._stats[1] if self._closed else int(self.channel.snap[14])

    @property
    def round_trip(self) -> float | None:
        """The last round trip (s) measured by echo (``StationPing``/``StationPong``), None
        before a client has answered one."""
        v = float("nan") if self._closed else float(self.channel.snap[15])
        return None if not np.isfinite(v) else v

    def network(self) -> dict:
        """The link for the status: the round trip by echo (ms), the echoes, and the emulated
        network (None: not emulated) with its retransmission stalls."""
        rtt = self.round_trip
        live = not self._closed
        return {
            "rtt_ms": None if rtt is None else round(1e3 * rtt, 1),
            "echoes": int(self.channel.snap[16]) if live else 0,
            "emulated": None
            if self.netem is None
            else {**self.netem, "stalls": int(self.channel.snap[17]) if live else 0},
        }

    @property
    def drops(self) -> np.ndarray:
        """Network-side drop counts, in the order of :data:`NET_DROPS`."""
        return self._drops if self._closed else self.channel.drops

    def close(self) -> None:
        """Stop the process; its force latencies and drop counts are kept."""
        if self._closed:
            return
        try:
            self.proc.stdin.write("stop\n")
            self.proc.stdin.flush()
            out, _ = self.proc.communicate(timeout=10)
            lines = [ln for ln in out.splitlines() if ln.startswith("[")]
            if lines:
                self.force_latency = json.loads(lines[-1])
        except (OSError, ValueError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait(5)
        self._drops = self.channel.drops.copy()
        self._stats = (int(self.channel.snap[13]), int(self.channel.snap[14]))
        self._closed = True
        self.channel.close(unlink=True)


if __name__ == "__main__":
    import sys as _sys

    _name, _host, _port, _rate, _plant, _opts = _sys.argv[1:7]
    _serve(_name, _host, int(_port), float(_rate), json.loads(_plant), json.loads(_opts))
