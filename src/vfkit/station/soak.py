"""Soak test of the simulated station: random requests and adversarial inputs for many ticks.

:class:`Watch` checks every tick on the simulator's true state (``plant.truth()``) and the
torque sent to it, NaN-aware (a non-finite value is itself a violation):

- ``tip_speed``: tool-tip speed (m/s) from one tick to the next (reported, not bounded);
- ``tip_jump``: the change of the tool's per-tick displacement, |Δp_k − Δp_{k−1}| (m): a
  jump (a step in velocity) shows here, smooth motion keeps it at acceleration · Δt²;
- ``torque_step``: |Δτ_i| / τ_max,i on joints driven by their motor on both ticks (brake
  released, torque gate 1): a joint being disabled hands its load to the brake and one
  being enabled takes it from the brake (its feed-forward acts at once), neither counted;
- ``torque_ratio``: |τ_i| / τ_max,i (the saturation bound, ≤ 1);
- ``disabled_torque``: |τ_i| of joints whose torque gate is 0 (must be exactly 0);
- ``qref_jump``: |Δq_d,i| beyond max(q̇_max,i Δt, |Δq_i|) (rad; the planner never jumps);
- ``limit_overshoot``: how far a true joint is past its limit (rad), with the PD gains in
  and no hand on the tool; ``limit_overshoot_pushed`` while a hand pushes the tool or the
  gains are out (gravity compensation);
- ``joint_speed_ratio``: |q̇_i| / q̇_max,i of the true joints.

:func:`soak` drives the station with random requests (modes, motors, fixtures, moves,
e-stops and acknowledgements), master twists (smooth, towards the elbow and wrist
singularities and joint limits, and adversarial: NaN, ±inf, 1e300, an integer that
overflows a float, wrong shapes, a source that raises), hand pushes, sensor glitches
(non-finite encoder, potentiometer or F/T readings), and reports each figure's worst case.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable

import numpy as np

from vfkit.control import Controller
from vfkit.robot import Sensors
from vfkit.scene import packaged_scene
from vfkit.sim import PumaPlant
from vfkit.station.config import Q_START
from vfkit.station.safety import station

FIGURES = (
    "tip_speed",
    "tip_jump",
    "torque_step",
    "torque_ratio",
    "disabled_torque",
    "qref_jump",
    "limit_overshoot",
    "limit_overshoot_pushed",
    "joint_speed_ratio",
)


class Watch:
    """Per-tick invariants (see the module docstring); keeps the worst case of each."""

    def __init__(
        self, plant: PumaPlant, ctrl: Controller, context: Callable[[], object] | None = None
    ) -> None:
        self.plant, self.ctrl = plant, ctrl
        self.dt = plant.config.timestep
        self.worst = dict.fromkeys(FIGURES, 0.0)
        self.where = dict.fromkeys(FIGURES, 0.0)
        self.context = context  # called when a worst case is recorded (e.g. recent requests)
        self._step: np.ndarray | None = None  # the tool's last per-tick displacement
        self.contexts: dict[str, object] = {}
        self.non_finite = 0
        self.ticks = 0
        self._prev: tuple | None = None

    def _note(self, key: str, value: float, t: float) -> None:
        if not value <= self.worst[key]:  # NaN counts as worse than anything
            self.worst[key] = float(value) if np.isfinite(value) else np.inf
            self.where[key] = t
            if self.context is not None:
                self.contexts[key] = self.context()

    def __call__(self, t: float, plant: PumaPlant, ctrl: Controller) -> None:
        tr = plant.truth()
        tip, q, qd = tr["tip"], tr["q"], tr["qd"]
        tau = ctrl.tau.copy()
        gate = ctrl.torque_gate.copy()
        qref = ctrl.q_d.copy()
        qc = ctrl.q.copy()
        driven = (gate == 1.0) & ~ctrl.brakes
        self.ticks += 1
        if not (np.isfinite(tip).all() and np.isfinite(q).all() and np.isfinite(tau).all()):
            self.non_finite += 1
        arm = ctrl.arm
        self._note("torque_ratio", float(np.max(np.abs(tau) / ctrl.tau_max)), t)
        off = gate == 0.0
        self._note("disabled_torque", float(np.max(np.abs(tau[off]), initial=0.0)), t)
        over = float(np.max(np.maximum(q - arm.q_max, arm.q_min - q)))
        free = ctrl.gain_scale >= 1.0 and not plant.pushing
        key = "limit_overshoot" if free else "limit_overshoot_pushed"
        self._note(key, max(0.0, over), t)
        self._note("joint_speed_ratio", float(np.max(np.abs(qd) / arm.qd_max)), t)
        if self._prev is not None:
            tip0, tau0, gate0, qref0, qc0, driven0 = self._prev
            step = tip - tip0
            self._note("tip_speed", float(np.linalg.norm(step)) / self.dt, t)
            if self._step is not None:
                self._note("tip_jump", float(np.linalg.norm(step - self._step)), t)
            self._step = step
            both = driven & driven0
            step = np.abs(tau - tau0)[both] / ctrl.tau_max[both]
            self._note("torque_step", float(np.max(step, initial=0.0)), t)
            allowed = np.maximum(arm.qd_max * self.dt, np.abs(qc - qc0)) * 1.01 + 1e-9
            self._note("qref_jump", float(np.max(np.abs(qref - qref0) - allowed, initial=0.0)), t)
        self._prev = (tip, tau, gate, qref, qc, driven)

    def report(self) -> dict[str, float]:
        return {**self.worst, "non_finite_ticks": float(self.non_finite), "ticks": self.ticks}


#: |Δp_k − Δp_{k−1}| bound (m): 40 µm per tick² is 40 m/s², several times what the drives
#: and the brakes produce; a jump of the tool (a velocity step of 0.04 m/s or more) exceeds it.
TIP_JUMP_BOUND = 40e-6

#: Default bounds (the safety issue's, where it states one) for :meth:`Watch`'s figures.
BOUNDS = {
    "tip_speed": np.inf,  # m/s, reported only
    "tip_jump": TIP_JUMP_BOUND,
    "torque_step": 0.1,  # τ_max per tick
    "torque_ratio": 1.0,
    "disabled_torque": 0.0,
    "qref_jump": 0.0,
    "limit_overshoot": 1e-3,  # rad
    "limit_overshoot_pushed": 5e-3,  # rad, a hand pushing (up to 20 N) or the gains out
    "joint_speed_ratio": 1.1,
}


def violations(report: dict[str, float], bounds: dict[str, float] | None = None) -> list[str]:
    """The figures of ``report`` beyond their bound (NaN-aware), as readable lines."""
    b = {**BOUNDS, **(bounds or {})}
    out = [f"{k} = {report[k]:.4g} > {v:g}" for k, v in b.items() if not report[k] <= v]
    if report.get("non_finite_ticks", 0):
        out.append(f"{int(report['non_finite_ticks'])} ticks with non-finite state or torque")
    return out


ADVERSARIAL = (
    np.array([np.nan, 0, 0, 0, 0, 0.0]),
    [10**400, 0, 0, 0, 0, 0],  # overflows a float
    np.zeros((3, 2)),  # six numbers, wrong shape
    np.array([0, 0, 0, np.inf, 0, 0.0]),
    np.array([-np.inf, 0, 0, 0, 0, 0.0]),
    np.array([1e300, 0, 0, 0, 0, 0.0]),
    np.array([0, 0, 0, 0, 1e157, 0.0]),
    np.array([0.0, 0.0, 50.0, 0, 0, 0]),  # above the rejection limit
    np.zeros(5),  # wrong shape
    "not a twist",
)


#: The driver's requests that take no argument and draw no random number: the choice (of
#: 0..18) -> (the controller's method, the request's name in the history).
_PLAIN_REQUESTS = {
    2: ("enable_motors", "enable_all"),
    3: ("enable_motors", "enable_all"),
    4: ("task_mode", "task"),
    5: ("task_mode", "task"),
    6: ("joint_mode", "joint"),
    7: ("gravity_on", "gravity_on"),
    8: ("gravity_off", "gravity_off"),
    17: ("initialise", "initialise"),
}


class Driver:
    """Random requests and inputs for a station (used by the soak and the property test)."""

    def __init__(self, plant: PumaPlant, ctrl: Controller, rng: np.random.Generator) -> None:
        self.plant, self.ctrl, self.rng = plant, ctrl, rng
        self.kind = "smooth"
        self.bad: object = None
        self.w = rng.uniform(-0.04, 0.04, size=3)
        self._outward = np.array([0.05, 0.0, 0.0, 0, 0, 0])
        self._spin = np.array([0, 0, 0, 0, 0, 1.0])
        self.history: deque[tuple[float, str]] = deque(maxlen=8)  # (t, request) most recent
        self.glitch = 0  # ticks of corrupted sensor readings still to deliver
        self.glitch_kind = "encoders"
        self._read = plant.read
        plant.read = self.read  # sensor glitches are injected between plant and controller

    def read(self) -> Sensors:
        s = self._read()
        if self.glitch <= 0:
            return s
        self.glitch -= 1
        if self.glitch_kind == "encoders":
            return Sensors(s.t, np.full_like(s.encoders, np.nan), s.potentiometers, s.ft)
        if self.glitch_kind == "potentiometers":
            return Sensors(s.t, s.encoders, np.full_like(s.potentiometers, np.inf), s.ft)
        return Sensors(s.t, s.encoders, s.potentiometers, np.full_like(s.ft, np.nan))

    def recent(self) -> list[tuple[float, str]]:
        return list(self.history)

    def source(self, t: float, c: Controller) -> object:
        k = self.kind
        if k == "smooth":
            v = self.w * np.array([np.sin(3 * t), np.cos(2 * t), np.sin(t)])
            return np.concatenate([v, [0.0, 0.0, 0.2 * np.sin(t)]])
        if k == "outward":
            return self._outward
        if k == "spin":
            return self._spin
        if k == "bad":
            return self.bad
        if k == "raise":
            raise RuntimeError("master device error")
        return None

    def act(self) -> str:
        """One random request or input change; returns its name (also kept in history)."""
        name = self._act()
        self.history.append((round(self.plant.t, 3), name))
        return name

    def _act(self) -> str:
        c, r = self.ctrl, self.rng
        choice = r.integers(0, 19)
        if choice == 0:
            c.enable_motors(r.random(6) < 0.7)
            return "enable_some"
        if choice == 1:
            m = np.zeros(6, dtype=bool)
            m[r.integers(0, 6)] = True
            c.disable_motors(m)
            return "disable_one"
        if choice in _PLAIN_REQUESTS:
            method, name = _PLAIN_REQUESTS[choice]
            getattr(c, method)()
            return name
        if choice == 9:
            c.fixture_on(str(r.choice(["plane", "curve", "within", "nope"])))
            return "fixture"
        if choice == 10:
            c.admittance_on() if r.random() < 0.5 else c.admittance_off()
            return "admittance"
        if choice == 11:
            c.move_joints(Q_START + r.uniform(-0.3, 0.3, size=6))
            return "move"
        if choice == 12:
            q = c.arm.q_max.copy() if r.random() < 0.5 else c.arm.q_min.copy()
            target = np.clip(Q_START + r.uniform(-0.3, 0.3, 6), c.arm.q_min, c.arm.q_max)
            j = r.integers(0, 6)
            target[j] = q[j]
            c.move_joints(target)
            return "move_to_limit"
        if choice == 13:
            f = r.normal(size=3)
            f *= r.uniform(0.0, 20.0) / np.linalg.norm(f)
            self.plant.push(f if r.random() < 0.8 else np.zeros(3))
            return "push"
        if choice == 14:
            self.kind = str(r.choice(["smooth", "outward", "spin", "none"]))
            self._outward = np.concatenate([r.normal(size=3), np.zeros(3)])
            self._outward[:3] *= 0.05 / np.linalg.norm(self._outward[:3])
            self._spin = np.concatenate([np.zeros(3), r.normal(size=3)])
            self._spin[3:] *= r.uniform(0.2, 1.0) / np.linalg.norm(self._spin[3:])
            return f"twist_{self.kind}"
        if choice == 15:
            self.kind = "bad"
            self.bad = ADVERSARIAL[r.integers(0, len(ADVERSARIAL))]
            return "twist_bad"
        if choice == 16:
            if r.random() < 0.1:
                c.estop()
                return "estop"
            c.acknowledge()
            return "acknowledge"
        if r.random() < 0.5:
            self.kind = "raise"
            return "twist_source_raises"
        self.glitch = int(r.integers(1, 4))
        self.glitch_kind = str(r.choice(["encoders", "potentiometers", "ft"]))
        return f"sensor_glitch_{self.glitch_kind}"


def soak(
    ticks: int,
    seed: int = 0,
    chunk: int = 50,
    progress: Callable[[int, dict[str, float]], None] | None = None,
) -> dict:
    """Run ``ticks`` control ticks of random requests (a new one after 1..``chunk`` ticks,
    one time in five after up to 30 × ``chunk``);
    restarts the station from power-on every 60 s of simulated time. Returns the worst
    cases (see :data:`FIGURES`), counts of faults, rejections, exceptions and MuJoCo
    warnings, and the requests made."""
    if not (isinstance(ticks, int) and ticks >= 1):
        raise ValueError(f"ticks must be a positive integer, got {ticks!r}")
    rng = np.random.default_rng(seed)
    fixtures = packaged_scene().fixtures
    total: dict[str, float] = dict.fromkeys(FIGURES, 0.0)
    context: dict[str, dict] = {}
    counts: dict[str, int] = {}
    faults = rejected = exceptions = non_finite = 0
    warnings: dict[str, int] = {}
    done = 0
    stations = -1
    t0 = time.perf_counter()
    while done < ticks:
        stations += 1
        plant, ctrl, runner = station(fixtures=fixtures)
        drv = Driver(plant, ctrl, rng)
        watch = Watch(plant, ctrl, context=drv.recent)
        runner.source, runner.on_tick = drv.source, watch
        if rng.random() < 0.3:  # a potentiometer glitch during initialisation
            drv.glitch, drv.glitch_kind = int(rng.integers(1, 4)), "potentiometers"
            counts["init_glitch"] = counts.get("init_glitch", 0) + 1
        ctrl.initialise()
        runner.run(0.06)
        ctrl.enable_motors()
        segment = min(ticks - done, 60_000)
        k = 0
        while k < segment:
            name = drv.act()
            counts[name] = counts.get(name, 0) + 1
            longest = chunk if rng.random() < 0.8 else 30 * chunk  # now and then a long stretch
            n = int(min(segment - k, rng.integers(1, longest + 1)))
            try:
                runner.run(n * plant.config.timestep)
            except Exception as e:  # the loop must never raise: count it, carry on
                exceptions += 1
                counts[f"exception {type(e).__name__}: {e}"] = 1
            k += n
        done += segment
        rep = watch.report()
        for key in FIGURES:
            if not rep[key] <= total[key]:
                total[key] = rep[key]
                context[key] = {
                    "station": stations,  # the k-th fresh station of the soak (from 0)
                    "t": watch.where[key],  # its simulated time (s)
                    "recent_requests": watch.contexts.get(key, []),
                }
        non_finite += int(rep["non_finite_ticks"])
        faults += len(ctrl.fault_log)
        rejected += ctrl.rejected
        for w, m in plant.warnings().items():
            warnings[w] = warnings.get(w, 0) + m
        if progress is not None:
            progress(done, total)
    return {
        "ticks": done,
        "seed": seed,
        "wall_s": time.perf_counter() - t0,
        "worst": total,
        "worst_context": context,
        "non_finite_ticks": non_finite,
        "faults": faults,
        "rejected": rejected,
        "exceptions": exceptions,
        "mujoco_warnings": warnings,
        "requests": counts,
        "violations": violations({**total, "non_finite_ticks": non_finite}),
    }


__all__ = ["BOUNDS", "FIGURES", "Driver", "Watch", "soak", "violations"]
