"""From a master device's poses to the commanded slave twist (seed II.4), with clutch,
scaling, the master-to-robot rotation, a watchdog and force output.

A master reports timestamped handle poses in its own base frame and two buttons (engage,
clutch). Only *motion* counts: while engaged and not clutched, each new pose p_k (after
p_{k−1}) commands the robot-frame velocity

    v = s · R_mr · (p_k − p_{k−1}) / Δt,    ω = R_mr · log(R_k R_{k−1}ᵀ) / Δt,    Δt = t_k − t_{k−1}

for the next Δt seconds of control time (the controller's ticks, however late they run),
then zero until the next pose: the
slave's displacement integrates to exactly s · R_mr · Δp whatever the master's rate (tens of
Hz from a page, 1 kHz from a haptic bridge), and a first-order low-pass (``smoothing`` s,
unit DC gain, so the displacement is kept) turns the steps into a smooth 1 kHz command.
Engaging, clutching and re-engaging only move the anchor — the last pose seen — so the slave
never jumps. Rate devices (keyboard, SpaceMouse, gamepad) integrate their velocity into a
virtual handle pose (:class:`RateMaster`) and go through the same path.

Watchdog: when no valid sample has arrived for ``timeout`` s the link trips: zero twist,
zero force, ``watchdog == "tripped"``. The bound grows with the jitter of the arrivals, as a
network's queues make it (``adapt_to_jitter``): ``timeout`` + 2 × (p99 − median of the
intervals between arrivals over the last 2 s), never beyond ``timeout_max`` (0.25 s); a
steady delay leaves the intervals, and so the bound, as they are. After a trip motion
resumes only after the operator releases and presses engage again (false → true) once
samples flow again. With ``hold_after`` set (below ``timeout``), a shorter silence first
*holds*: from ``hold_after`` s after the last sample the commanded twist is zero at once
(what was left of the last step is dropped, so nothing moves afterwards that the operator
did not move again), and it resumes by itself when samples flow again — the link of a master
whose sender can be late without its operator being gone (the browser page: its process
shares the CPU with the browser).

Samples are screened before use; rejected ones are counted by reason in :attr:`dropped`
and never move the robot: non-finite or non-rigid poses, translations beyond ``workspace``,
timestamps that do not increase, and timestamps outside ``max_skew`` of the station's
arrival clock. Speeds are judged on the sender's timestamps (network jitter bunches
arrivals, not timestamps), and the sender's clock is tied to the arrival clock by an offset
taken from the first sample after an anchor and followed slowly by accepted samples, so no
single message can become the baseline: one outside the skew is dropped and counted, and
only a run of :data:`SKEW_RUN` consistent ones re-bases the clock (which, while engaged,
trips the link). A baseline no later sample ever agreed with (the first sample after an
anchor was the outlier) is replaced by such a run without a trip, counted as ``clock
baseline replaced``: nothing had moved on it. While engaged, a step beyond ``max_step`` or
``max_speed``, or a rotation beyond ``max_rotation_step`` or ``max_angular_speed``, *trips*
the link like the watchdog: zero twist, latched until a fresh engage (:meth:`MasterLink.trip`).

A sample whose ``pose`` is None carries only the buttons (an OpenIGTLink
``MasterButtons``): it can engage, disengage or clutch, and never moves the slave.

:class:`MasterLink` is pure logic with an injectable clock; samples may be pushed from any
thread (a lock-free deque), and are processed in the control loop's thread by :meth:`twist`.
"""

from __future__ import annotations

import collections
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydantic import Field, field_validator, model_validator

from vfkit._config import ConfigModel

#: Appendix B's R_rob2omni is an argument of apply_VF whose value the seed does not print;
#: vfkit's default takes the Omega's base frame as facing the robot across the table
#: (x towards the operator): master x, y = robot −x, −y, z shared (a rotation of π about z).
R_OMEGA_TO_ROBOT = ((-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0))


class MasterConfig(ConfigModel):
    """Settings of a master link (SI units)."""

    scale: float = Field(1.0, gt=0.0, le=10.0)  # slave displacement per master displacement
    R_master_to_robot: tuple[
        tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]
    ] = R_OMEGA_TO_ROBOT
    timeout: float = Field(0.05, gt=0.0, le=10.0)  # s without a valid sample: watchdog trips
    # the bound grows with the arrivals' measured jitter (never with a steady delay, which
    # leaves the intervals as they are): timeout + JITTER_FACTOR × (p99 − median of the
    # intervals between arrivals over the last JITTER_WINDOW s), never beyond timeout_max
    # (or the timeout itself, where that is longer)
    adapt_to_jitter: bool = True
    timeout_max: float = Field(0.25, gt=0.0, le=10.0)  # s, the hard maximum of the bound
    # s without a valid sample from which the twist holds at zero, not latched (None: no hold
    # stage, the watchdog alone); below timeout
    hold_after: float | None = Field(None, gt=0.0, le=10.0)
    smoothing: float = Field(0.01, ge=0.0, le=1.0)  # s, first-order low-pass of the command
    workspace: float = Field(2.0, gt=0.0, le=100.0)  # m, largest |translation| accepted
    max_speed: float = Field(3.0, gt=0.0, le=100.0)  # m/s, fastest handle motion accepted
    force_max: float = Field(8.0, ge=0.0, le=100.0)  # N, force output saturation
    max_segment: float = Field(0.1, gt=0.0, le=1.0)  # s, longest gap one step is spread over
    max_step: float = Field(0.05, gt=0.0, le=1.0)  # m, largest engaged step between samples
    max_angular_speed: float = Field(15.0, gt=0.0, le=1000.0)  # rad/s, fastest handle turn
    max_rotation_step: float = Field(0.5, gt=0.0, le=math.pi)  # rad, largest engaged turn
    max_skew: float = Field(0.25, gt=0.0, le=10.0)  # s, sender clock vs arrival clock
    # fastest command the link asks for (m/s, rad/s): below the controller's saturation
    # (ControllerConfig max_linear_speed 0.25 m/s, max_angular_speed 1 rad/s), so a burst
    # of samples is commanded whole, over longer, instead of clipped
    command_speed: float = Field(0.2, gt=0.0, le=10.0)
    command_angular_speed: float = Field(0.8, gt=0.0, le=100.0)

    @field_validator("R_master_to_robot")
    @classmethod
    def _rotation(cls, R):
        Ra = np.asarray(R, dtype=float)
        if not (np.allclose(Ra @ Ra.T, np.eye(3), atol=1e-6) and np.linalg.det(Ra) > 0):
            raise ValueError("must be a rotation matrix (orthonormal, det +1)")
        return R

    @model_validator(mode="after")
    def _hold_before_trip(self):
        if self.hold_after is not None and self.hold_after >= self.timeout:
            raise ValueError(
                f"hold_after ({self.hold_after} s) must be below timeout ({self.timeout} s): "
                "the link holds first, then trips"
            )
        return self


#: Consistent out-of-skew samples in a row that re-base the sender's clock.
SKEW_RUN = 5
#: The adaptive watchdog: the arrivals' jitter is measured over the last this many s ...
JITTER_WINDOW = 2.0
#: ... (at least this many intervals), re-estimated this often (s), and the bound is the
#: timeout plus this many times it (p99 − median of the intervals).
JITTER_MIN_INTERVALS, JITTER_EVERY, JITTER_FACTOR = 20, 0.25, 2.0
#: The low-pass's tail after the last step (m/s, rad/s per component) below which the
#: command is exactly zero: an exponential never reaches it, and a fixture's K_a or a
#: controller downstream must not turn what is left into motion.
TAIL_END = 1e-6
#: Screening reasons that trip an engaged link instead of only dropping the sample.
TRIP_REASONS = ("pose jump too fast", "rotation jump too fast")


@dataclass(frozen=True)
class MasterSample:
    """One report of a master: time ``t`` (s, the device's clock), handle ``pose`` (4, 4) in
    the master's base frame (m) or None (buttons only), and the buttons."""

    t: float
    pose: np.ndarray | None
    engage: bool
    clutch: bool = False


def _log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) rad of a rotation matrix (3, 3)."""
    c = max(-1.0, min(1.0, 0.5 * (float(np.trace(R)) - 1.0)))
    th = math.acos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-9:
        return 0.5 * w
    if math.pi - th < 1e-6:  # near π: from the symmetric part
        B = 0.5 * (R + np.eye(3))
        axis = np.sqrt(np.maximum(np.diag(B), 0.0))
        k = int(np.argmax(axis))
        axis = B[k] / max(axis[k], 1e-12)
        return th * axis / np.linalg.norm(axis)
    return th / (2.0 * math.sin(th)) * w


class MasterLink:
    """One master device → commanded twists (6,) [v; w] in the robot base frame."""

    def __init__(
        self, config: MasterConfig | None = None, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.cfg = c = config or MasterConfig()
        self.clock = clock
        self.R = np.asarray(c.R_master_to_robot, dtype=float)
        self._inbox: collections.deque = collections.deque(maxlen=10_000)
        self.dropped: dict[str, int] = {}
        self.accepted = 0
        self._last: MasterSample | None = None  # last valid sample (the anchor)
        self._last_arrival = -math.inf
        self._engage_in = False  # the engage button as last reported
        self._clutch_in = False
        self._armed = False  # engaged and allowed to move (False while tripped)
        self._tripped = False
        self._held = False  # after release(): still until the operator re-engages
        self._silent_hold = False  # holding: no sample for hold_after s (not latched)
        self.holds = 0  # silences that held an engaged link (hold_after), so far
        self.trip_reason: str | None = None  # why the link last tripped
        self._pending = np.zeros(6)  # displacement [m; rad] not yet commanded
        self._left = 0.0  # s of control time to spread it over
        self._out = np.zeros(6)
        self._t_prev: float | None = None
        self._offset: float | None = None  # arrival − sender time (s), the clock baseline
        self._skew_run: list[float] = []  # offsets of consecutive out-of-skew samples
        self._agreed = 0  # samples that agreed with the baseline since it was taken
        self.latency: collections.deque = collections.deque(maxlen=100_000)  # s
        #: s, the watchdog's bound now: the timeout, grown with the measured jitter
        self.bound = c.timeout
        self.jitter = 0.0  # s, the arrivals' p99 − median interval over JITTER_WINDOW
        self._arrivals: collections.deque = collections.deque(maxlen=4096)
        self._jitter_at = -math.inf
        #: m, the tool displacement the master has commanded since its engage (robot frame,
        #: scaled): where the operator asks the tool to be, whatever the fixture and the
        #: link's delay let it do (the page's ghost)
        self.commanded = np.zeros(3)
        self.engages = 0  # engage edges (false → true) seen so far, accepted or not

    # ------------------------------------------------------------------ input side
    def push(self, sample: MasterSample, arrival: float | None = None) -> None:
        """Queue a sample (any thread); ``arrival`` is its receipt time on :attr:`clock`."""
        self._inbox.append((sample, self.clock() if arrival is None else arrival))

    def drop(self, reason: str) -> None:
        """Count a message rejected before it became a sample (malformed, unknown name)."""
        self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def _screen_clock(self, s: MasterSample, arrival: float) -> str | None:
        """The sender's time against the arrival clock (see the module docstring)."""
        o = arrival - s.t
        if self._offset is None:
            self._offset, self._agreed = o, 0
            return None
        if abs(o - self._offset) <= self.cfg.max_skew:
            self._skew_run.clear()
            self._agreed += 1
            self._offset += 0.01 * (o - self._offset)  # follows a slow drift only
            return None
        run = self._skew_run
        if run and abs(o - run[-1]) > self.cfg.max_skew:
            run.clear()  # not consistent with the run: a new one starts
        run.append(o)
        if len(run) >= SKEW_RUN:  # the baseline was the outlier: re-base, never silently
            confirmed = self._agreed > 0
            self._offset, self._agreed = o, len(run) - 1
            run.clear()
            self._last = None  # the next pose anchors anew
            if not confirmed:  # it was one sample (the first after an anchor): no trip
                self.drop("clock baseline replaced")
            elif self._armed:
                self.trip("sender clock re-based")
            return "timestamp skew"
        return "timestamp skew"

    def _screen(self, s: MasterSample, arrival: float) -> str | None:
        if not math.isfinite(s.t):
            return "non-finite pose or time"
        if not isinstance(s.engage, bool) or not isinstance(s.clutch, bool):
            return "buttons not booleans"
        if s.pose is None:  # buttons only
            return None
        P = np.asarray(s.pose, dtype=float)
        if P.shape != (4, 4):
            return "pose not 4x4"
        if not np.isfinite(P).all():
            return "non-finite pose or time"
        R = P[:3, :3]
        if not (np.allclose(R @ R.T, np.eye(3), atol=1e-3) and np.linalg.det(R) > 0):
            return "pose not rigid"
        if not np.allclose(P[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
            return "pose not rigid"
        if float(np.linalg.norm(P[:3, 3])) > self.cfg.workspace:
            return "pose out of range"
        why = self._screen_clock(s, arrival)
        if why is not None:
            return why
        if self._last is not None:
            dt = s.t - self._last.t
            if not dt > 0.0:
                return "timestamp not increasing"
            c = self.cfg
            step = float(np.linalg.norm(P[:3, 3] - self._last.pose[:3, 3]))
            moving = s.engage and not s.clutch and self._armed
            if moving and (step > c.max_step or step > c.max_speed * dt):
                return "pose jump too fast"
            if moving:
                turn = float(np.linalg.norm(_log_so3(P[:3, :3] @ self._last.pose[:3, :3].T)))
                if turn > c.max_rotation_step or turn > c.max_angular_speed * dt:
                    return "rotation jump too fast"
        return None

    def trip(self, reason: str) -> None:
        """Trip the link as the watchdog does (loop thread): zero twist at once, latched
        until a fresh engage (false → true); ``reason`` is counted in :attr:`dropped`."""
        self.drop(reason)
        self.trip_reason = reason
        self._tripped = True
        self._armed = False
        self._pending[:] = 0.0
        self._out[:] = 0.0
        self._left = 0.0

    def _measure_jitter(self, arrival: float) -> None:
        """The watchdog's bound from the arrivals' jitter (MasterConfig.adapt_to_jitter):
        re-estimated every JITTER_EVERY s over the last JITTER_WINDOW s of arrivals."""
        c = self.cfg
        if not c.adapt_to_jitter:
            return
        a = self._arrivals
        a.append(arrival)
        while a and a[0] < arrival - JITTER_WINDOW:
            a.popleft()
        if arrival - self._jitter_at < JITTER_EVERY:
            return
        self._jitter_at = arrival
        if len(a) <= JITTER_MIN_INTERVALS:
            return
        d = np.diff(np.fromiter(a, dtype=float, count=len(a)))
        p50, p99 = np.percentile(d, (50.0, 99.0))
        self.jitter = max(float(p99 - p50), 0.0)
        self.bound = min(c.timeout + JITTER_FACTOR * self.jitter, max(c.timeout_max, c.timeout))

    def _apply(self, s: MasterSample, arrival: float, now: float) -> None:
        why = self._screen(s, arrival)
        if why is not None:
            if why in TRIP_REASONS:
                self.trip(why)
            else:
                self.drop(why)
            return
        self.accepted += 1
        self._last_arrival = arrival
        self._measure_jitter(arrival)
        rising = s.engage and not self._engage_in
        if rising:  # a fresh engage: what is commanded counts from here
            self.commanded = np.zeros(3)
            self.engages += 1
        if (self._tripped or self._held) and rising:  # flowing again, and re-engaged
            self._tripped = self._held = False
        self._armed = s.engage and not self._tripped and not self._held
        if s.pose is None:  # buttons only: the anchor stays, nothing moves
            if not self._armed or s.clutch:
                self._pending[:] = 0.0
                self._left = 0.0
            self._engage_in, self._clutch_in = s.engage, s.clutch
            return
        prev, P = self._last, np.asarray(s.pose, dtype=float)
        moving = self._armed and not s.clutch and prev is not None and not rising
        moving = moving and self._engage_in and not self._clutch_in  # both ends held
        if moving:
            dt = s.t - prev.t
            span = min(dt, self.cfg.max_segment)
            dp = P[:3, 3] - prev.pose[:3, 3]
            dR = P[:3, :3] @ prev.pose[:3, :3].T
            # what the previous step has not yet covered is carried into this one, so
            # samples that arrive together (network jitter) lose no displacement
            # added to what the previous step has not yet covered and spread after it (half
            # its remaining time, so the lag does not build up), so samples that arrive
            # together (network jitter, a starved reader) lose no displacement, and never
            # faster than command_speed, below the controller's saturation
            step = self.cfg.scale * (self.R @ dp)
            self._pending[:3] += step
            self.commanded += step
            self._pending[3:] += self.R @ _log_so3(dR)
            backlog = 0.5 * min(max(self._left, 0.0), self.cfg.max_segment)  # halves each step
            c = self.cfg
            slowest = max(
                float(np.linalg.norm(self._pending[:3])) / c.command_speed,
                float(np.linalg.norm(self._pending[3:])) / c.command_angular_speed,
            )
            self._left = max(span + backlog, slowest)  # never a speed the controller clips
            self.latency.append(now - arrival)
        self._engage_in, self._clutch_in = s.engage, s.clutch
        self._last = MasterSample(s.t, P.copy(), s.engage, s.clutch)

    def release(self) -> None:
        """Forget the anchor (call from the thread that calls :meth:`twist`): the next
        sample anchors anew and motion resumes only after engage goes false → true. A change
        of master device therefore never moves the slave."""
        self._inbox.clear()
        self._last = None
        self._offset = None
        self._skew_run.clear()
        self._armed = False
        self._held = True
        self._engage_in, self._clutch_in = True, False  # only a false → true edge re-engages
        self._pending[:] = 0.0
        self._out[:] = 0.0  # hold at once, as after a watchdog trip
        self._left = 0.0

    def reanchor(self) -> None:
        """A new owner's fresh engage follows (loop thread): forget the anchor, the clock
        baseline and the buttons of the previous one, so the new owner's first engaged
        sample is its false → true edge. Holds and trips stay until that edge."""
        self._inbox.clear()
        self._last = None
        self._offset = None
        self._skew_run.clear()
        self._armed = False
        self._engage_in, self._clutch_in = False, False
        self._pending[:] = 0.0
        self._left = 0.0

    # ----------------------------------------------------------------- output side
    @property
    def watchdog(self) -> str:
        """ "ok" or "tripped" (latched until the operator re-engages)."""
        return "tripped" if self._tripped else "ok"

    @property
    def holding(self) -> bool:
        """True while engaged and no sample has arrived for ``hold_after`` s (the twist is
        zero), not yet the watchdog's ``timeout``."""
        return self._silent_hold and self.engaged

    @property
    def engaged(self) -> bool:
        """True while the operator's motion drives the slave (engaged, not clutched, ok)."""
        return self._armed and not self._clutch_in and not self._tripped

    @property
    def clutched(self) -> bool:
        """True while engaged with the clutch held: the slave holds, the master moves free."""
        return self._armed and self._clutch_in and not self._tripped

    def twist(self, now: float | None = None, step: float | None = None) -> np.ndarray:
        """The commanded twist (6,) for this control tick (call once per tick). ``step`` is
        the control time (s) the twist will be integrated over, the controller's period;
        None takes the time since the last call on :attr:`clock`. Each step's displacement
        is commanded whole over control time, however late the ticks run."""
        now = self.clock() if now is None else now
        while self._inbox:
            s, arrival = self._inbox.popleft()
            self._apply(s, arrival, now)
        silent = now - self._last_arrival
        if silent > self.bound and not self._tripped:
            if self._last is not None:
                self._tripped = True
                self.trip_reason = "watchdog timeout"
                self.drop("watchdog timeout")
            self._armed = False
        hold = self.cfg.hold_after is not None and bool(silent > self.cfg.hold_after)
        if hold and not self._silent_hold:
            if self.engaged:
                self.holds += 1
            self._pending[:] = 0.0  # what the last step had left is dropped: after a hold
            self._left = 0.0  # nothing moves that the operator did not move again
        self._silent_hold = bool(hold)
        wall = 0.0 if self._t_prev is None else max(0.0, now - self._t_prev)
        self._t_prev = now
        dt = wall if step is None else step
        raw = _ZERO6
        if hold and not self._tripped:
            self._out[:] = 0.0  # holds at once
            return self._out.copy()
        if self.engaged and self._left > 0.0 and dt > 0.0:
            k = min(1.0, dt / self._left)
            raw = self._pending * (k / dt)
            self._pending *= 1.0 - k
            self._left -= dt
        if self._tripped or not self.engaged:
            self._pending[:] = 0.0
            self._left = 0.0
        tau = self.cfg.smoothing
        if self._tripped:
            self._out[:] = 0.0  # hold at once: no filtered tail after a trip
        elif tau == 0.0:
            self._out[:] = raw
        else:
            a = 1.0 - math.exp(-dt / tau) if dt > 0 else 0.0
            self._out += a * (raw - self._out)
            if not raw.any() and np.abs(self._out).max() < TAIL_END:
                self._out[:] = 0.0  # the filter's tail ends: still means exactly still
        return self._out.copy()

    def force(self, f_master: np.ndarray) -> np.ndarray:
        """Force (3,) N for the master: the fixture's feedback (already in the master's frame)
        saturated at ``force_max``; zero unless engaged and the watchdog is ok."""
        f = np.asarray(f_master, dtype=float)
        if not (self.engaged and f.shape == (3,) and np.isfinite(f).all()):
            return np.zeros(3)
        n = float(np.linalg.norm(f))
        return f if n <= self.cfg.force_max else f * (self.cfg.force_max / n)


_ZERO6 = np.zeros(6)


class RateMaster:
    """A rate device (keys, SpaceMouse axes, a gamepad stick) as a master: its velocity
    command (6,) [m/s; rad/s] in the master's frame is integrated into a virtual handle pose
    and pushed to ``link`` as samples, so clutch, watchdog and scaling apply unchanged."""

    def __init__(self, link: MasterLink) -> None:
        self.link = link
        self.pose = np.eye(4)
        self.t: float | None = None

    def update(self, t: float, velocity: object, engage: bool, clutch: bool = False) -> None:
        """Integrate ``velocity`` (6,) from the previous update to time t (s) and push."""
        v = np.asarray(velocity, dtype=float)
        if v.shape != (6,) or not np.isfinite(v).all():
            self.link.drop("rate command not 6 finite numbers")
            return
        if self.t is not None:
            dt = t - self.t
            if not dt > 0:
                self.link.drop("timestamp not increasing")
                return
            self.pose[:3, 3] += v[:3] * dt
            w = v[3:] * dt
            th = float(np.linalg.norm(w))
            if th > 0:
                k = w / th
                K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
                dR = np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * (K @ K)
                self.pose[:3, :3] = dR @ self.pose[:3, :3]
        self.t = t
        if float(np.linalg.norm(self.pose[:3, 3])) > 0.5 * self.link.cfg.workspace:
            # keep the virtual handle in range: a clutched re-centring moves no slave
            self.link.push(MasterSample(t, self.pose.copy(), engage, True))
            self.pose[:3, 3] = 0.0
            t = self.t = t + 1e-6
            self.link.push(MasterSample(t, self.pose.copy(), engage, True))
            return
        self.link.push(MasterSample(t, self.pose.copy(), engage, clutch))
