"""The live station's emulated network (``vfkit station --net-delay MS --net-jitter MS
--net-loss P --net-trace FILE.csv``), run in the network process on the OpenIGTLink link,
both directions: what arrives is let through to the protocol after its delay, in order, by a
dispatcher thread; what is sent waits in a queue until its time. Each direction is a
:class:`~vfkit.teleop.delay.WallDelay`, half the round trip each way (docs/teleop.md)."""

from __future__ import annotations

import time

import numpy as np


def checked_netem(netem: dict) -> dict:
    """An emulated network's settings, checked: round trip and jitter in [0, 10] s, loss in
    [0, 0.5), a trace of (time s, round trip s) rows with increasing times."""
    import math

    out = {}
    for k in ("round_trip", "jitter"):
        v = float(netem.get(k, 0.0))
        if not (math.isfinite(v) and 0.0 <= v <= 10.0):
            raise ValueError(f"the emulated network's {k} must be in [0, 10] s, got {v!r}")
        out[k] = v
    loss = float(netem.get("loss", 0.0))
    if not (math.isfinite(loss) and 0.0 <= loss < 0.5):
        raise ValueError(f"the emulated network's loss must be in [0, 0.5), got {loss!r}")
    out["loss"] = loss
    tr = netem.get("trace")
    if tr is not None:
        from vfkit.teleop.delay import _checked_trace

        tr = _checked_trace(tr).tolist()
    out["trace"] = tr
    out["seed"] = int(netem.get("seed", 0))
    return out


class Emulation:
    """The emulated network of ``vfkit station --net-delay/--net-jitter/--net-loss/
    --net-trace`` in the network process, both directions: what arrives is let through to
    the protocol after its delay, in order, by a dispatcher thread; what is sent waits in a
    queue until its time (:class:`~vfkit.teleop.delay.WallDelay`, half the round trip each
    way). ``netem``: {"round_trip": s, "jitter": s, "loss": p, "trace": [[t s, round trip
    s], ...] or None, "seed": int}."""

    def __init__(self, netem: dict) -> None:
        import collections
        import threading

        from vfkit.teleop.delay import WallDelay

        half = 0.5 * float(netem.get("round_trip", 0.0))
        jit, loss = 0.5 * float(netem.get("jitter", 0.0)), float(netem.get("loss", 0.0))
        tr = netem.get("trace")
        trace = None if tr is None else np.asarray(tr, dtype=float) * [1.0, 0.5]
        seed = int(netem.get("seed", 0))
        self._in = WallDelay(half, jit, loss, trace, seed)
        self._out = WallDelay(half, jit, loss, trace, seed + 1)
        self._inq: collections.deque = collections.deque()
        self._outq: collections.deque = collections.deque()
        self._cv = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._dispatch, name="netem", daemon=True)
        self._thread.start()

    @property
    def stalls(self) -> int:
        """Retransmission stalls emulated, both directions."""
        return self._in.stalls + self._out.stalls

    def inbound(self, arrival: float, fn, *args) -> None:
        """``fn(release, *args)`` once the emulated delay of a message arriving at ``arrival``
        has passed (the message's arrival is then its release)."""
        with self._cv:
            self._inq.append((self._in.release_at(arrival), fn, args))
            self._cv.notify()

    def _dispatch(self) -> None:
        while True:
            with self._cv:
                while not self._inq and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                due = self._inq[0][0]
                wait = due - time.monotonic()
                if wait > 0.0:
                    self._cv.wait(wait)  # a newer message is later still: the head stays
                    continue
                release, fn, args = self._inq.popleft()
            try:
                fn(release, *args)
            except Exception:  # noqa: BLE001 - one message never stops the network process
                pass

    def outbound(self, send):
        """A ``send(data)`` that queues ``data`` until its emulated delay has passed."""

        def queued(data: bytes) -> None:
            self._outq.append((self._out.release_at(time.monotonic()), data, send))
            self.flush()

        return queued

    def flush(self) -> None:
        """Send what is due."""
        now = time.monotonic()
        q = self._outq
        while q and q[0][0] <= now:
            _, data, send = q.popleft()
            send(data)

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(2.0)
