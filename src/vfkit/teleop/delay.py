"""A network's delay in simulated time: one direction of a link, in lockstep with the loop.

:class:`DelayLine` carries fixed-width samples (a master's velocity, a slave's force, each
with the energy the passivity layer counts) from one side of a simulated link to the other.
Each tick one sample goes in and the newest sample that has arrived comes out (the last one
is held between arrivals, ``initial`` before the first). Its delay is

- a constant ``delay`` s, with ``jitter`` (s, a uniform spread either side, the result
  floored at zero), or a measured ``trace`` of (time s, delay s) rows interpolated in time;
- **in order**, as OpenIGTLink's TCP delivers: a sample never overtakes the one before it
  (arrival_k = max(arrival_{k−1}, k + d_k)), so jitter queues samples behind a late one;
- with ``loss`` (the probability that a sample's segment is lost), **a retransmission
  stall**: TCP resends the segment after its retransmission timeout (``rto``, 200 ms by
  default: Linux's TCP_RTO_MIN), and everything sent after it waits behind it
  (head-of-line blocking); no sample is ever dropped.

Everything random is drawn from ``seed``, so a run is deterministic. Pure NumPy.
"""

from __future__ import annotations

import collections
import math

import numpy as np

#: TCP's minimum retransmission timeout on Linux (s): a lost segment is resent this late.
RTO_S = 0.2


class DelayModel:
    """A direction's delay (see the module docstring): a constant ``delay`` s with
    ``jitter`` (± s, uniform), or a measured ``trace`` of (time s, delay s) rows, and
    ``loss``, a lost segment resent ``rto`` s later; random draws from ``seed``."""

    def __init__(
        self,
        delay: float = 0.0,
        jitter: float = 0.0,
        loss: float = 0.0,
        trace: np.ndarray | None = None,
        seed: int = 0,
        rto: float = RTO_S,
    ) -> None:
        for name, v in (("delay", delay), ("jitter", jitter), ("rto", rto)):
            if not (math.isfinite(v) and 0.0 <= v <= 10.0):
                raise ValueError(f"{name} must be in [0, 10] s, got {v!r}")
        if not (math.isfinite(loss) and 0.0 <= loss < 0.5):
            raise ValueError(f"loss must be a probability in [0, 0.5), got {loss!r}")
        self.delay, self.jitter, self.loss, self.rto = delay, jitter, loss, rto
        self.trace = None if trace is None else _checked_trace(trace)
        self._rng = np.random.default_rng(seed)
        self.stalls = 0  # retransmissions (lost segments resent)

    def delay_at(self, t: float) -> float:
        """The one-way delay (s) a sample sent at time ``t`` s meets, before jitter."""
        if self.trace is None:
            return self.delay
        return float(np.interp(t, self.trace[:, 0], self.trace[:, 1]))

    def draw(self, t: float) -> float:
        """The delay (s) of one message sent at ``t`` s: :meth:`delay_at` spread uniformly by
        ± ``jitter`` (floored at 0), plus ``rto`` where its segment is lost (counted)."""
        d = self.delay_at(t)
        if self.jitter > 0.0:
            d = max(0.0, d + self.jitter * (2.0 * self._rng.random() - 1.0))
        if self.loss > 0.0 and self._rng.random() < self.loss:
            self.stalls += 1
            d += self.rto
        return d


class DelayLine(DelayModel):
    """One direction of a simulated link, in lockstep with the loop (see the module
    docstring). ``width``: floats per sample; ``dt``: the loop's period (s); the delay's
    settings as :class:`DelayModel`'s."""

    def __init__(
        self,
        width: int,
        dt: float,
        delay: float = 0.0,
        jitter: float = 0.0,
        loss: float = 0.0,
        trace: np.ndarray | None = None,
        seed: int = 0,
        initial: np.ndarray | None = None,
        rto: float = RTO_S,
    ) -> None:
        super().__init__(delay, jitter, loss, trace, seed, rto)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        self.width, self.dt = int(width), float(dt)
        self._queue: collections.deque = collections.deque()
        self._last_arrival = -1
        self._k = 0
        self.out = np.zeros(self.width) if initial is None else np.array(initial, dtype=float)
        if self.out.shape != (self.width,):
            raise ValueError(f"initial must have {self.width} values, got {self.out.shape}")
        self.delivered = 0  # samples that have come out
        self.age = 0.0  # s, how old the sample now coming out is
        self._sent = 0  # the tick the sample now coming out was put in

    def step(self, sample: np.ndarray) -> np.ndarray:
        """Put this tick's ``sample`` (width,) in; the newest sample that has arrived comes
        out (a view, valid until the next step)."""
        k = self._k
        arrival = max(self._last_arrival, k + int(round(self.draw(k * self.dt) / self.dt)))
        self._last_arrival = arrival
        self._queue.append((arrival, k, np.array(sample, dtype=float)))
        q = self._queue
        while q and q[0][0] <= k:
            _, self._sent, x = q.popleft()
            self.out[:] = x
            self.delivered += 1
        self.age = (k - self._sent) * self.dt
        self._k = k + 1
        return self.out


class WallDelay(DelayModel):
    """One direction of an emulated link in wall-clock time (the live station's network
    process): :meth:`release_at` gives the time a message that arrives at ``now`` (s,
    the process's monotonic clock) is let through, in order, with :class:`DelayModel`'s
    delay (the trace's times from the first message)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._t0: float | None = None
        self._last = -math.inf

    def release_at(self, now: float) -> float:
        """When the message arriving at ``now`` s is let through (≥ now, ≥ the last one's)."""
        if self._t0 is None:
            self._t0 = now
        self._last = max(self._last, now + self.draw(now - self._t0))
        return self._last


def _checked_trace(trace) -> np.ndarray:
    """A measured delay trace: rows (time s, one-way delay s), times increasing."""
    a = np.asarray(trace, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2 or len(a) < 1:
        raise ValueError(f"a delay trace is rows of (time s, delay s), got shape {a.shape}")
    if not np.isfinite(a).all() or np.any(a[:, 1] < 0.0) or np.any(a[:, 1] > 10.0):
        raise ValueError("a delay trace's delays must be finite, in [0, 10] s")
    if np.any(np.diff(a[:, 0]) <= 0.0):
        raise ValueError("a delay trace's times must increase")
    return a


def load_trace(path: str) -> np.ndarray:
    """A measured round-trip trace from a CSV file of ``time_s, delay_ms`` rows (a header
    line allowed) → rows (time s, round-trip delay s)."""
    import os

    if not os.path.isfile(path):
        raise ValueError(f"a delay trace must be a CSV file of time_s, delay_ms rows: {path!r}")
    rows = []
    with open(path, encoding="utf-8") as f:
        for i, line in enumerate(f):
            parts = [p.strip() for p in line.split(",")]
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            try:
                t, d = float(parts[0]), float(parts[1])
            except (ValueError, IndexError):
                if i == 0:
                    continue  # a header
                raise ValueError(
                    f"{path}, line {i + 1}: expected 'time_s, delay_ms', got {line.strip()!r}"
                ) from None
            rows.append((t, 1e-3 * d))
    return _checked_trace(rows)
