"""Fixed-rate loop runner: plant + controller + a pluggable commanded-twist source.

Runs either as fast as possible in simulated time or paced to the wall clock (sleep most of
the period, then spin to the deadline). Every tick's start time and compute time are
recorded; a tick that starts later than one period after its deadline counts as missed and
is reported, never absorbed; a tick that starts k whole periods late has missed k periods.
What misses do is the deadline policy: ``"count"`` (the simulation default) only counts
them (they never block anything); ``"hold"`` (for real hardware) latches a controller
fault once ``deadline_misses`` consecutive periods are missed (one long stall or several
late ticks in a row): the slave holds until the fault is acknowledged, which the
controller refuses while the misses go on.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from vfkit.control.controller import Controller
from vfkit.fixtures.constraints import ForbiddenRegion, least_clearance
from vfkit.sim.plant import PumaPlant

#: A commanded-twist source: (time s, controller) -> twist (6,) [v; w] or None.
TwistSource = Callable[[float, Controller], np.ndarray | None]


@dataclass
class LoopStats:
    """Timing of one run (µs unless stated)."""

    ticks: int
    sim_seconds: float
    wall_seconds: float
    tick_us: np.ndarray  # control + plant compute time per tick
    control_us: np.ndarray  # controller tick alone
    period_us: np.ndarray  # start-to-start intervals (paced runs)
    missed: int  # ticks that started more than one period after their deadline
    late: int  # ticks that started more than 10 % of a period after their deadline
    paced: bool
    deadline_policy: str = "count"
    deadline_faults: int = 0  # faults the "hold" policy latched
    longest_miss_streak: int = 0  # most consecutive periods missed (a long stall counts each)
    missed_periods: int = 0  # whole periods lost to late ticks
    recording: str | None = None  # the run's recording (LoopRunner's record=), if any

    @property
    def realtime_factor(self) -> float:
        return self.sim_seconds / self.wall_seconds if self.wall_seconds > 0 else np.inf

    def summary(self) -> dict[str, float]:
        def pct(a, q):
            return float(np.percentile(a, q)) if a.size else float("nan")

        out = {
            "ticks": self.ticks,
            "realtime_factor": self.realtime_factor,
            "tick_us_p50": pct(self.tick_us, 50),
            "tick_us_p99": pct(self.tick_us, 99),
            "control_us_p50": pct(self.control_us, 50),
            "control_us_p99": pct(self.control_us, 99),
            "missed_deadlines": self.missed,
            "late_ticks": self.late,
            "deadline_policy": self.deadline_policy,
            "deadline_faults": self.deadline_faults,
            "longest_miss_streak": self.longest_miss_streak,
            "missed_periods": self.missed_periods,
        }
        if self.paced:
            nominal = 1e6 * self.sim_seconds / max(self.ticks, 1)
            jitter = np.abs(self.period_us - nominal)
            out.update(
                period_us_p50=pct(self.period_us, 50),
                period_us_p99=pct(self.period_us, 99),
                period_us_max=float(self.period_us.max()) if self.period_us.size else 0.0,
                jitter_us_p99=pct(jitter, 99),
            )
        return out


@dataclass
class Event:
    """A callable run once at simulated time ``t`` (s), e.g. a mode request."""

    t: float
    action: Callable[[], object]
    done: bool = field(default=False)


def _record(rec, t: float, plant: PumaPlant, ctrl: Controller, engaged: bool) -> None:
    """One tick into a recording: ``t`` s since the run started, the true state (and, with
    forbidden regions declared, the true tip's clearance: the smallest signed distance to an
    active one, m; NaN while none is active)."""
    m, d = ctrl.modes, plant.data
    extra = ()
    if rec.extra:
        layer = ctrl.constraints
        c = least_clearance([layer.constraints[n] for n in layer.active], plant.tip_view)
        extra = (c if np.isfinite(c) else np.nan,)
    rec.add(
        t,
        d.qpos[:6],
        d.qvel[:6],
        plant.tip_view,
        ctrl.commanded_twist,
        ctrl.desired_twist,
        ctrl.force_feedback,
        ctrl.fixture_diag,
        "fault" if m.fault is not None else m.mode.value,
        m.fixture,
        engaged,
        extra,
    )


class LoopRunner:
    """Ticks ``plant`` and ``controller`` at ``rate`` Hz; ``on_tick`` sees every tick.

    ``record``: a .parquet file that each :meth:`run` writes whole, one row per tick
    (docs/recording.md: the true joints and tool tip, the twists, force and fixture
    diagnostics; ``t`` from the run's start; ``engaged`` where the source gave a twist), with
    ``record_metadata`` beside the plant's and controller's settings in its metadata.
    """

    def __init__(
        self,
        plant: PumaPlant,
        controller: Controller,
        source: TwistSource | None = None,
        rate: float = 1000.0,
        paced: bool = False,
        on_tick: Callable[[float, PumaPlant, Controller], None] | None = None,
        deadline: Literal["count", "hold"] = "count",
        deadline_misses: int = 10,
        stop_on_fault: bool = False,
        record: str | Path | None = None,
        record_metadata: dict | None = None,
    ) -> None:
        if record is not None:
            from vfkit.station.recording import check_record_path

            check_record_path(record)
        self.record, self.record_metadata = record, dict(record_metadata or {})
        if not (np.isfinite(rate) and rate > 0):
            raise ValueError(f"loop rate must be a finite positive number of Hz, got {rate!r}")
        if abs(1.0 / rate - plant.config.timestep) > 1e-12:
            raise ValueError(
                f"loop rate {rate} Hz does not match the plant timestep {plant.config.timestep} s"
            )
        if abs(controller.cfg.dt - plant.config.timestep) > 1e-12:
            raise ValueError(
                f"controller.dt = {controller.cfg.dt} s must equal the plant timestep "
                f"(plant.timestep = {plant.config.timestep} s)"
            )
        if deadline not in ("count", "hold"):
            raise ValueError(f"deadline policy must be 'count' or 'hold', got {deadline!r}")
        if not (isinstance(deadline_misses, int) and deadline_misses >= 1):
            raise ValueError(f"deadline_misses must be an integer >= 1, got {deadline_misses!r}")
        self.deadline = deadline
        self.deadline_misses = deadline_misses
        self.stop_on_fault = stop_on_fault
        self.plant = plant
        self.controller = controller
        self.source = source
        self.period = 1.0 / rate
        self.paced = paced
        self.on_tick = on_tick
        self.events: list[Event] = []

    def at(self, t: float, action: Callable[[], object]) -> None:
        """Schedule ``action`` at simulated time t (s)."""
        self.events.append(Event(t, action))
        self.events.sort(key=lambda e: e.t)

    def run(self, seconds: float) -> LoopStats:
        if not (np.isfinite(seconds) and 0.0 <= seconds <= 1e7):
            raise ValueError(f"seconds must be finite and in [0, 1e7], got {seconds!r}")
        n = int(round(seconds / self.period))
        plant, ctrl, src = self.plant, self.controller, self.source
        gc_was = gc.isenabled()
        if self.paced:
            gc.disable()  # no cyclic-GC pauses inside a paced run (the tick allocates little)
        rec = self._recorder() if self.record is not None else None
        try:
            stats = self._loop(n, plant, ctrl, src, rec)
        finally:
            path = rec.close() if rec is not None else None
            ctrl.deadline_streak = 0  # no loop running: nothing is missing its deadline
            if gc_was:
                gc.enable()
        stats.recording = None if path is None else str(path)
        return stats

    def _recorder(self):
        """A recorder for one run, its metadata the settings and the caller's."""
        from vfkit.station.recording import Recorder

        src = self.source
        meta = dict(
            plant=self.plant.config.model_dump(mode="json"),
            controller=self.controller.cfg.model_dump(mode="json"),
            paced=self.paced,
            operator=getattr(src, "__qualname__", type(src).__name__) if src else None,
        )
        meta.update(self.record_metadata)
        regions = any(
            isinstance(c, ForbiddenRegion) for c in self.controller.constraints.constraints.values()
        )
        return Recorder(self.record, meta, extra=(("clearance", "m"),) if regions else ())

    def _loop(self, n: int, plant: PumaPlant, ctrl: Controller, src, rec) -> LoopStats:
        tick_ns = np.empty(n, dtype=np.int64)
        ctrl_ns = np.empty(n, dtype=np.int64)
        starts = np.empty(n, dtype=np.int64)
        period_ns = int(round(self.period * 1e9))
        missed = 0
        late = 0
        streak = 0
        longest = 0
        faults = 0
        lost_total = 0
        tripped = False
        hold = self.deadline == "hold"
        late_ns = period_ns // 10
        brakes = plant.brakes.copy()
        seen = -1  # apply the controller's brake state on the first tick
        events = [e for e in self.events if not e.done]
        clock = time.perf_counter_ns
        paced, on_tick, stop_on_fault = self.paced, self.on_tick, self.stop_on_fault
        t_wall0 = clock()
        deadline = t_wall0
        t_run0 = plant.t
        for i in range(n):
            if paced:
                deadline += period_ns
                now = clock()
                if now > deadline + period_ns:
                    missed += 1
                    late += 1
                    lost = (now - deadline) // period_ns  # whole periods this tick skipped
                    lost_total += lost
                    streak += lost
                    longest = max(longest, streak)
                    deadline = now  # re-anchor: count the miss, do not try to catch up
                    if hold and streak >= self.deadline_misses and not tripped:
                        tripped = True
                        faults += int(ctrl.modes.fault is None)  # a new fault, not a repeat
                        ctrl.raise_fault(
                            f"deadline: {streak} consecutive missed deadlines", cause="deadline"
                        )
                else:
                    streak = 0
                    tripped = False
                    if now > deadline + late_ns:
                        late += 1
                    else:
                        rest = deadline - now
                        if rest > 300_000:
                            time.sleep((rest - 250_000) * 1e-9)
                        while clock() < deadline:
                            pass
            ctrl.deadline_streak = streak if hold else 0
            t0 = clock()
            starts[i] = t0
            t = plant.t
            while events and events[0].t <= t + 1e-12:
                ev = events.pop(0)
                ev.done = True
                try:
                    ev.action()
                except Exception as e:  # a failing request must not stop the loop
                    ctrl.note_rejection(
                        f"event raised {type(e).__name__}: {e}", f"event raised {type(e).__name__}"
                    )
            s = plant.read()
            twist = None
            if src is not None:
                try:
                    twist = src(t, ctrl)
                except Exception as e:  # a failing device must not stop the loop: hold
                    ctrl.note_rejection(
                        f"twist source raised {type(e).__name__}: {e}",
                        f"twist source raised {type(e).__name__}",
                    )
            t1 = clock()
            tau = ctrl.tick(s, twist)
            t2 = clock()
            if ctrl.brakes_changed != seen:
                seen = ctrl.brakes_changed
                brakes[:] = ctrl.brakes
                plant.set_brakes(brakes)
            plant.step(tau)
            t3 = clock()
            tick_ns[i] = (t3 - t2) + (t2 - t1) + (t1 - t0)
            ctrl_ns[i] = t2 - t1
            if on_tick is not None:
                on_tick(t, plant, ctrl)
            if rec is not None:
                _record(rec, t - t_run0, plant, ctrl, twist is not None)
            if stop_on_fault and ctrl.modes.fault is not None:
                n = i + 1
                tick_ns, ctrl_ns, starts = tick_ns[:n], ctrl_ns[:n], starts[:n]
                break
        wall = (clock() - t_wall0) * 1e-9
        periods = np.diff(starts) / 1e3 if paced and n > 1 else np.empty(0)
        return LoopStats(
            n,
            n * self.period,
            wall,
            tick_ns / 1e3,
            ctrl_ns / 1e3,
            periods,
            missed,
            late,
            self.paced,
            self.deadline,
            faults,
            longest,
            lost_total,
        )
