"""Fixed-rate loop runner: plant + controller + a pluggable commanded-twist source.

Runs either as fast as possible in simulated time or paced to the wall clock (sleep most of
the period, then spin to the deadline). Every tick's start time and compute time are
recorded; a tick that starts later than one period after its deadline counts as missed and
is reported, never absorbed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from vfkit.control.controller import Controller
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


class LoopRunner:
    """Ticks ``plant`` and ``controller`` at ``rate`` Hz; ``on_tick`` sees every tick."""

    def __init__(
        self,
        plant: PumaPlant,
        controller: Controller,
        source: TwistSource | None = None,
        rate: float = 1000.0,
        paced: bool = False,
        on_tick: Callable[[float, PumaPlant, Controller], None] | None = None,
    ) -> None:
        if abs(1.0 / rate - plant.config.timestep) > 1e-12:
            raise ValueError(
                f"loop rate {rate} Hz does not match the plant timestep {plant.config.timestep} s"
            )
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
        n = int(round(seconds / self.period))
        plant, ctrl, src = self.plant, self.controller, self.source
        tick_ns = np.empty(n, dtype=np.int64)
        ctrl_ns = np.empty(n, dtype=np.int64)
        starts = np.empty(n, dtype=np.int64)
        period_ns = int(round(self.period * 1e9))
        missed = 0
        late = 0
        late_ns = period_ns // 10
        brakes = plant.brakes.copy()
        seen = -1  # apply the controller's brake state on the first tick
        events = [e for e in self.events if not e.done]
        clock = time.perf_counter_ns
        t_wall0 = clock()
        deadline = t_wall0
        for i in range(n):
            if self.paced:
                deadline += period_ns
                now = clock()
                if now > deadline + period_ns:
                    missed += 1
                    late += 1
                    deadline = now  # re-anchor: count the miss, do not try to catch up
                elif now > deadline + late_ns:
                    late += 1
                else:
                    rest = deadline - now
                    if rest > 300_000:
                        time.sleep((rest - 250_000) * 1e-9)
                    while clock() < deadline:
                        pass
            t0 = clock()
            starts[i] = t0
            t = plant.t
            while events and events[0].t <= t + 1e-12:
                ev = events.pop(0)
                ev.done = True
                ev.action()
            s = plant.read()
            twist = src(t, ctrl) if src is not None else None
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
            if self.on_tick is not None:
                self.on_tick(t, plant, ctrl)
        wall = (clock() - t_wall0) * 1e-9
        periods = np.diff(starts) / 1e3 if self.paced and n > 1 else np.empty(0)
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
        )
