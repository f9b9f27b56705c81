"""A simulated person telemanipulating the station: the study's operator model.

The model (sources and figures in ``docs/study.md``):

- **Intent.** The operator traces the task's path (:meth:`ScriptedOperator.reference`'s
  shapes: round the curve, along and just past the rim of the contour, in and out over the
  plane) at a mean ``speed``. With ``motion = "tracing"`` (the default) the tracing is
  continuous: the speed follows the two-thirds power law along the path, V ∝ κ^(-1/3)
  (Lacquaniti, Terzuolo & Viviani 1983), modulated by overlapping submovements, minimum-jerk
  velocity pulses about ``submovement_hz`` apart (intermittent corrections near 2 Hz: Miall,
  Weir & Stein 1993) of random size; the hand never stops. With ``motion = "segments"``
  it moves in minimum-jerk segments of ``segment`` metres each, stopping between them
  (Flash & Hogan 1985): s(τ) = s₀ + L (10τ³ − 15τ⁴ + 6τ⁵) within a segment.
- **Perception.** What the operator takes for the path is off by a slow error: a depth
  (plane-normal) error with a constant bias and an Ornstein–Uhlenbeck drift (``depth_sd``,
  ``depth_tau``), and an in-plane error across the path (``lateral_sd``, ``lateral_tau``).
  Without a fixture these errors are what the seed's without-VF columns measure; they are
  calibrated on those columns (:mod:`vfkit.study.calibrate`). The within task may have its
  own lateral spread (``within_lateral_sd``): staying inside a drawn boundary is not
  following a line, and the seed's users did the two very differently (user 3: 34 mm off the
  curve, 4 mm outside the contour).
- **Visual feedback.** The operator sees the tool ``delay`` seconds late and corrects
  towards the intended point with ``gain`` (1/s), on top of the intent's feed-forward
  velocity (eq. II.32's commanded twist is what the master sends).
- **Tremor.** Physiological tremor, 8–12 Hz band-limited, ``tremor_rms`` metres RMS per axis,
  added to the hand's motion; drawn per user between Riviere, Rader & Khosla's (1997) 49 µm
  (holding) and 133 µm (actuating), 3-D RMS.
- **Hand rotation.** The master's orientation is passed through to the tool (the seed's
  ``twist(4:6)``, Appendix B): the hand's orientation wanders about its start by an
  Ornstein–Uhlenbeck rotation vector per axis from zero (``tilt_sd`` rad RMS once a few
  ``tilt_tau`` s have passed), commanded as
  its rate. The tool turns about its tip, so the tip is untouched; a tracked marker off the
  tip (:mod:`vfkit.study.chain`) moves with the turn.
- **Force feedback.** The hand holding the master yields to the master force like a spring of
  ``arm_stiffness`` (N/m): its velocity gains (dF/dt)/K_arm, low-passed. This parameter acts
  only when a fixture gives force feedback; it is taken from the literature and frozen, never
  calibrated.

Everything random is drawn up front from one seed, so a trial is deterministic; the tick
(:func:`_operator_tick`) is a compiled kernel of a few dozen floating-point operations.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import Field
from scipy import signal
from scipy.ndimage import gaussian_filter1d

from vfkit._config import ConfigModel
from vfkit._jit import jit
from vfkit.geometry import Curve, Plane
from vfkit.station.operator import ScriptedOperator

TASKS = ("plane", "curve", "within")


class OperatorParams(ConfigModel):
    """One operator's parameters (SI units). Defaults: a mid-population operator."""

    speed: float = Field(0.02, gt=0.0, le=0.2)  # m/s, mean tracing speed along the path
    # "tracing": continuous, the two-thirds power law with submovements; "segments": stops
    motion: Literal["tracing", "segments"] = "tracing"
    submovement_hz: float = Field(2.0, gt=0.2, le=10.0)  # Hz, submovements' mean rate
    submovement_cv: float = Field(0.2, ge=0.0, le=1.0)  # their sizes' coefficient of variation
    segment: float = Field(0.03, gt=0.0, le=1.0)  # m, length of one minimum-jerk segment
    delay: float = Field(0.15, ge=0.0, le=0.5)  # s, visual feedback delay
    gain: float = Field(3.0, gt=0.0, le=20.0)  # 1/s, visual correction gain
    tremor_rms: float = Field(52e-6, ge=0.0, le=2e-3)  # m RMS per axis, 8-12 Hz
    tremor_low: float = Field(8.0, gt=0.0, le=50.0)  # Hz, tremor band
    tremor_high: float = Field(12.0, gt=0.0, le=50.0)
    depth_bias: float = Field(0.0, ge=-0.05, le=0.05)  # m, constant depth misjudgement
    depth_sd: float = Field(3e-3, ge=0.0, le=0.05)  # m, drift of the depth error (OU sd)
    depth_tau: float = Field(3.0, gt=0.0, le=60.0)  # s, its correlation time
    lateral_sd: float = Field(2e-3, ge=0.0, le=0.05)  # m, in-plane error across the path
    lateral_tau: float = Field(2.0, gt=0.0, le=60.0)  # s
    within_lateral_sd: float | None = Field(None, ge=0.0, le=0.05)  # m; None: lateral_sd
    overshoot: float = Field(0.03, ge=-0.5, le=0.5)  # within: reach past the rim / radius
    # rad RMS per axis: the hand's orientation about its start (unsourced: docs/study.md)
    tilt_sd: float = Field(0.0175, ge=0.0, le=0.3)
    tilt_tau: float = Field(2.0, gt=0.0, le=60.0)  # s, its correlation time
    arm_stiffness: float = Field(300.0, gt=0.0, le=1e4)  # N/m, the hand's yield (frozen)
    force_filter: float = Field(0.02, gt=0.0, le=1.0)  # s, low-pass of the yield


def draw_skill(rng: np.random.Generator) -> dict[str, float]:
    """One person's skill parameters, drawn from the population (frozen, never fitted): the
    tracing speed (log-normal about 2 cm/s, 25 %), the visual delay (uniform 100–200 ms), the
    correction gain (log-normal about 3 /s, 20 %), the tremor (log-uniform 49–133 µm 3-D RMS,
    Riviere et al. 1997; per axis / √3) and a depth bias (normal, 0.5 mm)."""
    return {
        "speed": float(0.02 * np.exp(rng.normal(0.0, 0.25))),
        "delay": float(rng.uniform(0.10, 0.20)),
        "gain": float(3.0 * np.exp(rng.normal(0.0, 0.2))),
        "tremor_rms": float(np.exp(rng.uniform(np.log(49e-6), np.log(133e-6))) / math.sqrt(3)),
        "depth_bias": float(rng.normal(0.0, 0.5e-3)),
    }


def _ou(
    rng: np.random.Generator, n: int, dt: float, sd: float, tau: float, start: float | None = None
) -> np.ndarray:
    """An Ornstein–Uhlenbeck path (n,) with stationary standard deviation ``sd``, starting
    in the stationary distribution (``start`` None) or at ``start``."""
    if sd == 0.0:
        return np.zeros(n)
    a = math.exp(-dt / tau)
    w = rng.standard_normal(n) * sd * math.sqrt(1.0 - a * a)
    w[0] = rng.standard_normal() * sd  # start in the stationary distribution
    if start is not None:
        w[0] = start
    return signal.lfilter([1.0], [1.0, -a], w)


def _tremor(rng: np.random.Generator, n: int, dt: float, p: OperatorParams) -> np.ndarray:
    """Band-limited tremor positions (n, 3), ``tremor_rms`` per axis."""
    if p.tremor_rms == 0.0 or n < 16:
        return np.zeros((n, 3))
    nyq = 0.5 / dt
    lo, hi = sorted((p.tremor_low, p.tremor_high))
    sos = signal.butter(2, [lo / nyq, min(hi / nyq, 0.99)], btype="band", output="sos")
    x = signal.sosfilt(sos, rng.standard_normal((n + 2000, 3)), axis=0)[2000:]
    return x * (p.tremor_rms / np.maximum(x.std(axis=0), 1e-12))


def power_law(shape: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """The two-thirds power law's pace along a path sampled every ``h`` m of its parameter:
    the arc length (n,) m and the relative speed (n,) V ∝ κ^(-1/3) (Lacquaniti et al. 1983),
    κ from the path smoothed over about 2 mm (a polyline's corners are not a hand's
    curvature) and floored at 2 /m (a straight stretch is not traced infinitely fast),
    scaled so that the whole path takes as long as it would at speed 1."""
    step = np.linalg.norm(np.diff(shape, axis=0), axis=1)
    sigma = np.concatenate([[0.0], np.cumsum(step)])
    smooth = gaussian_filter1d(shape, 2e-3 / h, axis=0, mode="nearest")
    d1 = np.gradient(smooth, sigma, axis=0)
    d2 = np.gradient(d1, sigma, axis=0)
    kappa = np.maximum(np.linalg.norm(np.cross(d1, d2), axis=1), 2.0)  # 1/m
    law = kappa ** (-1.0 / 3.0)
    return sigma, law * float((1.0 / law[:-1]) @ step) / max(sigma[-1], 1e-12)


def submovements(t: np.ndarray, rate: float, cv: float, rng: np.random.Generator) -> np.ndarray:
    """The pace's modulation (n,) with mean 1: overlapping minimum-jerk velocity pulses,
    each lasting one and a half mean intervals, started at intervals of 1/``rate`` s
    (jittered ±25 %), their sizes log-normal with coefficient of variation ``cv`` (Miall et
    al. 1993's intermittency; the pulse shape is Flash & Hogan's)."""
    t = np.asarray(t, dtype=float)
    T = 1.0 / rate
    starts = [-2.0 * T]
    while starts[-1] < t[-1] + T:
        starts.append(starts[-1] + T * rng.uniform(0.75, 1.25))
    sd = math.sqrt(math.log(1.0 + cv * cv))
    sizes = rng.lognormal(-0.5 * sd * sd, sd, len(starts))
    m = np.zeros_like(t)
    for t0, a in zip(starts, sizes, strict=True):
        tau = (t - t0) / (1.5 * T)
        inside = (tau > 0.0) & (tau < 1.0)
        m[inside] += a * 30.0 * tau[inside] ** 2 * (1.0 - tau[inside]) ** 2
    return m / max(float(m.mean()), 1e-12)


def min_jerk_arc(t: np.ndarray, speed: float, segment: float) -> tuple[np.ndarray, np.ndarray]:
    """Arc length (n,) m and its rate (n,) m/s of a path traced in minimum-jerk segments of
    ``segment`` m, each lasting segment/speed s (Flash & Hogan 1985)."""
    T = segment / speed
    k, tau = np.divmod(np.asarray(t, dtype=float), T)
    tau = tau / T
    s = segment * (k + tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau))
    ds = segment / T * (30.0 * tau**2 * (1.0 - tau) ** 2)
    return s, ds


class OperatorModel:
    """One simulated operator doing one trial of ``task``: :meth:`twist` each tick.

    ``params``: the operator; ``seed``: this trial's random draws; ``seconds``: trial length;
    ``dt``: the control period (s). ``surface`` (a :class:`vfkit.specify.surface.QuadricSurface`
    whose frame plane is ``plane``, the ``curve`` drawn in it) puts the task on curved tissue:
    the intended path is lifted onto the surface over the same (u, v) and the depth error is
    along the surface normal there."""

    def __init__(
        self,
        task: str,
        plane: Plane,
        curve: Curve,
        params: OperatorParams,
        seconds: float,
        seed: int = 0,
        dt: float = 1e-3,
        surface: object | None = None,
    ) -> None:
        if task not in TASKS:
            raise ValueError(f"task must be one of {', '.join(TASKS)}, got {task!r}")
        self.task, self.params, self.dt = task, params, dt
        self._shape = ScriptedOperator(task, plane, curve, speed=1.0, dt=dt)
        n = int(round(seconds / dt)) + 2
        self.n = n
        rng = np.random.default_rng(seed)
        t = np.arange(n) * dt
        if params.motion == "segments":
            s, _ = min_jerk_arc(t, params.speed, params.segment)
            ref = self._path(s, t)
        else:  # the path's shape at the nominal pace, traced at the power law's pace
            s, ref = self._traced(t, rng)
        normal = np.broadcast_to(plane.normal, ref.shape)
        if surface is not None:  # on curved tissue: the path over the same (u, v)
            uv = surface.uv(ref)
            ref, normal = surface.point(uv), surface.normal(uv)
        # the errors of perception: depth along the plane normal, lateral across the path
        depth = params.depth_bias + _ou(rng, n, dt, params.depth_sd, params.depth_tau)
        sd = params.lateral_sd
        if task == "within" and params.within_lateral_sd is not None:
            sd = params.within_lateral_sd  # a boundary to stay inside, not a line to follow
        lat = _ou(rng, n, dt, sd, params.lateral_tau)
        across = self._across(s)
        target = ref + depth[:, None] * normal + lat[:, None] * across
        vff = np.gradient(target, dt, axis=0)
        trem = _tremor(rng, n, dt, params)
        # the turn from the start (where the registration had the tool): an OU from 0
        tilt = np.stack([_ou(rng, n, dt, params.tilt_sd, params.tilt_tau, 0.0) for _ in "xyz"], 1)
        self.wff = np.ascontiguousarray(np.gradient(tilt, dt, axis=0))  # rad/s, the turn
        self.target = np.ascontiguousarray(target + trem)
        self.vff = np.ascontiguousarray(vff + np.gradient(trem, dt, axis=0))
        self.start = ref[0].copy()
        self.ref = ref  # the intended path (n, 3) m, without perception errors or tremor
        d = max(1, int(round(params.delay / dt)))
        self._hist = np.zeros((d + 1, 3))
        self._state = np.zeros(7)  # [k, f_prev (3), yield velocity (3)]
        self._scal = np.array(
            [
                params.gain,
                1.0 / (params.arm_stiffness * dt),
                1.0 - math.exp(-dt / params.force_filter),
            ]
        )
        self._out = np.zeros(6)
        self._seeded = False

    def _traced(self, t: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """The curve's arc length (n,) and the intended points (n, 3) of continuous tracing:
        the path's shape as at the nominal pace (its time-varying parts at u / speed), traced
        at V = K κ^(-1/3) (κ floored at 1/(0.5 m)) times the submovements' modulation, with
        K such that the mean speed is ``speed``."""
        p = self.params
        n, dt = len(t), self.dt
        h = 2e-4  # m, the shape's sampling along u
        u = np.arange(int(2.0 * n * dt * p.speed / h) + 200) * h  # ample: the pace varies
        shape = self._path(u, u / p.speed)
        sigma, law = power_law(shape, h)
        step = np.diff(sigma)
        # dσ/dt = speed · law(σ) · m(t): σ at the law's own time τ(σ) = ∫ dσ / (speed · law),
        # and τ runs at the submovements' pace, dτ/dt = m(t)
        tau = np.concatenate([[0.0], np.cumsum(step / (p.speed * 0.5 * (law[1:] + law[:-1])))])
        mod = submovements(t, p.submovement_hz, p.submovement_cv, rng)
        tau_t = np.concatenate([[0.0], np.cumsum(mod[:-1]) * dt])
        pos = np.interp(tau_t, tau, sigma)
        uu = np.interp(pos, sigma, u)
        return uu, self._path(uu, uu / p.speed)

    def _path(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The intended path points (n, 3) at arc lengths s (and times t, for the plane
        task's in-and-out and the within task's reach past the rim)."""
        op = self._shape
        curve = op.curve
        on = curve.point_at(s if curve.closed else _fold(s, curve.length))
        if self.task == "curve":
            return on
        if self.task == "within":
            out = op.outward_many(s[:: max(1, len(s) // 2000)])
            idx = np.minimum(np.arange(len(s)) // max(1, len(s) // 2000), len(out) - 1)
            reach = op.radius * (
                self.params.overshoot - 0.06 + 0.06 * np.sin(0.7 * t)
            )  # from 12 % of the radius short of the overshoot to the overshoot past the rim
            return on + reach[:, None] * out[idx]
        k = 0.75 + 0.25 * np.cos(0.3 * t)
        return op.center + k[:, None] * (on - op.center)

    def _across(self, s: np.ndarray) -> np.ndarray:
        """Unit in-plane directions across the path (n, 3)."""
        op = self._shape
        curve = op.curve
        step = max(1, len(s) // 2000)
        ss = s[::step] if curve.closed else _fold(s[::step], curve.length)
        m = op.outward_many(ss)
        idx = np.minimum(np.arange(len(s)) // step, len(m) - 1)
        return m[idx]

    def add_motion(self, offset: np.ndarray) -> None:
        """Moving tissue: the operator follows it, so the intended path moves by ``offset``
        (n, 3) m per tick (the tissue's displacement under the path since the start)."""
        off = np.asarray(offset, dtype=float)
        if off.shape != self.target.shape or not np.isfinite(off).all():
            raise ValueError(f"offset must be finite, shape {self.target.shape}")
        self.target += off
        self.vff += np.gradient(off, self.dt, axis=0)
        self.ref = self.ref + off

    def twist(self, tip: np.ndarray, force: np.ndarray) -> np.ndarray:
        """The commanded twist (6,) [v; ω] for this tick, given the true tool tip (3,) m
        (seen ``delay`` late) and the master force in the robot frame (3,) N."""
        if not self._seeded:
            self._hist[:] = tip  # before the first sight the tool is where it starts
            self._seeded = True
        _operator_tick(
            self._state,
            tip,
            force,
            self._hist,
            self.target,
            self.vff,
            self.wff,
            self._scal,
            self._out,
        )
        return self._out


def _fold(s: np.ndarray, length: float) -> np.ndarray:
    """Back and forth along an open curve of ``length``."""
    s = np.mod(s, 2.0 * length)
    return np.where(s <= length, s, 2.0 * length - s)


@jit
def _operator_tick(state, tip, force, hist, target, vff, wff, scal, out):  # pragma: no cover
    """One operator tick: remember the tip, see the delayed one, command the feed-forward
    velocity plus the visual correction plus the hand's yield to the master force, and the
    hand's turn (``wff``, rad/s)."""
    k = int(state[0])
    n = target.shape[0]
    kk = k if k < n else n - 1
    d = hist.shape[0]
    slot = k % d
    seen0 = hist[slot, 0]  # the oldest entry: the tip delay ticks ago
    seen1 = hist[slot, 1]
    seen2 = hist[slot, 2]
    hist[slot, 0] = tip[0]
    hist[slot, 1] = tip[1]
    hist[slot, 2] = tip[2]
    gain, inv_kdt, a = scal[0], scal[1], scal[2]
    for i in range(3):
        df = (force[i] - state[1 + i]) * inv_kdt  # d(F/K)/dt: the hand gives way
        state[1 + i] = force[i]
        state[4 + i] += a * (df - state[4 + i])
    out[0] = vff[kk, 0] + gain * (target[kk, 0] - seen0) + state[4]
    out[1] = vff[kk, 1] + gain * (target[kk, 1] - seen1) + state[5]
    out[2] = vff[kk, 2] + gain * (target[kk, 2] - seen2) + state[6]
    out[3] = wff[kk, 0]
    out[4] = wff[kk, 1]
    out[5] = wff[kk, 2]
    state[0] = k + 1
