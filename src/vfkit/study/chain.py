"""The study's simulated sensing chain: what stands between where the tool is and the
numbers a trial is scored on, each part as a lab would have it.

- **The controller's kinematic model** is not the robot. The fixtures hold the tip the
  controller *computes* from its DH table; the real PUMA 560 differs from any table. The
  model here is the plant's DH table with every link's d, a, α and joint offset perturbed
  (:func:`kinematic_deltas`), scaled so that the model's tip position error over the
  registration's fiducials is :data:`KINEMATIC_RMS` (m RMS) before any registration.
- **The marker is not the tip.** The seed tracked "a passive optical marker mounted to the
  tool" (Chapter IV) and never says where. The marker sits at :data:`MARKER_OFFSET` (tool
  frame, m) from the constrained point; the tracker reports the marker, so a turn of the
  tool (the master's orientation is passed through, :mod:`vfkit.study.operator`) moves the
  tracked point while the fixture holds the tip.
- **The tracker's error** is NDI's 0.25 mm RMS, split between frame-to-frame noise and a
  fixed error over the volume (:func:`tracker_field`: a few smooth sinusoids, one draw per
  study seed: one Vicra). NDI prints only the total; the split is a parameter
  (``tracker_systematic``, the fixed part's share of the mean square; 0 by default: all noise)
  and swept.
- **The registration** (:mod:`vfkit.study.registration`) is a paired-point fit of the
  robot's fiducials, as its own model puts the tool on them, to where the tracker sees the
  marker then. It absorbs the marker's offset at the registration's orientation (tool down)
  and the rigid part of the kinematic error; what it cannot absorb stays in every tracked
  point, as it did in the seed's.

:class:`Session` holds one participant's chain (its registration, the robot's kinematic
error, the marker); :func:`sessions` draws a study's. The robot and the tool are the same for
every participant (one PUMA, one tool: one kinematic error per study seed); the registration
is drawn per participant's session.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

#: The controller's tip position error (m RMS over the fiducials), its DH table against the
#: robot, before registration: the order of published PUMA 560 calibrations' starting
#: errors with a nominal table (a few mm; e.g. Veitschegger & Wu 1988), and well above what
#: they leave after calibration (a few tenths of a mm). The seed used the nominal table
#: (Table III.1) and says nothing of a calibration. docs/study.md gives the band swept.
KINEMATIC_RMS = 2e-3
#: The marker's offset from the tool tip in the tool frame (m): 60 mm up the stylus from the
#: tip (z runs from the flange to the tip) and 40 mm off its axis, where a marker clamped on a
#: 0.10 m stylus would sit. Chosen, not printed by the seed; docs/study.md gives the band.
MARKER_OFFSET = (0.04, 0.0, -0.06)
#: The tracker's fixed error field: this many sinusoids of this wavelength (m) in random
#: directions, about the size of the Vicra's measurement volume (chosen).
FIELD_TERMS, FIELD_WAVELENGTH = 4, 0.5
#: Angles are drawn as lengths over this arm (m): an angle error of δ rad moves the tip
#: about δ × this, so lengths and angles share one scale.
_ARM_REACH = 0.5


@dataclass(frozen=True)
class Session:
    """One participant's sensing chain: ``registration`` (16 numbers, the 4×4 estimate of
    the tracker←robot transform; None: ideal), ``kinematics`` (the controller's DH table
    minus the robot's: (d, a, α, offset) per link, 24 numbers, m and rad; None: exact) and
    ``marker`` (3, tool frame, m; None: the marker on the tip)."""

    registration: tuple[float, ...] | None = None
    kinematics: tuple[float, ...] | None = None
    marker: tuple[float, float, float] | None = None
    tracker_field: tuple[float, ...] | None = None  # :func:`tracker_field`; None: none
    tracker_noise: float | None = None  # m RMS (3-D) per frame; None: the Vicra's whole

    @property
    def ideal(self) -> bool:
        return all(getattr(self, k) is None for k in _PARTS)

    def key(self) -> str:
        """A short hash naming this chain (a trial file's name carries it)."""
        parts = (self.registration, self.kinematics, self.marker)
        if self.tracker_field is not None or self.tracker_noise is not None:
            parts += (self.tracker_field, self.tracker_noise)  # older names stay the same
        return hashlib.sha256(repr(parts).encode()).hexdigest()[:8]

    def as_dict(self) -> dict:
        """The chain's numbers for a trial file's metadata (only the parts that are set)."""
        out: dict = {}
        for k in _PARTS:
            v = getattr(self, k)
            if v is not None:
                out[k] = float(v) if k == "tracker_noise" else [float(x) for x in v]
        return out


_PARTS = ("registration", "kinematics", "marker", "tracker_field", "tracker_noise")


def tracker_field(rng: np.random.Generator, rms: float) -> tuple[float, ...] | None:
    """A tracker's fixed error over its volume: :data:`FIELD_TERMS` sinusoids a_j sin(k_j · p
    + φ_j), |k_j| = 2π / :data:`FIELD_WAVELENGTH` in random directions, random amplitude
    vectors scaled so that the field's mean square over the volume is ``rms``² (m); as
    (a (3), k (3), φ) per term, flat. None for ``rms`` 0."""
    if not (np.isfinite(rms) and rms >= 0.0):
        raise ValueError(f"a tracker field needs a finite RMS >= 0 m, got {rms!r}")
    if rms == 0.0:
        return None
    a = rng.standard_normal((FIELD_TERMS, 3))
    a *= rms / np.sqrt(0.5 * float(np.sum(a * a)))  # each term's mean square is |a|²/2
    k = rng.standard_normal((FIELD_TERMS, 3))
    k *= 2.0 * np.pi / FIELD_WAVELENGTH / np.linalg.norm(k, axis=1, keepdims=True)
    phase = rng.uniform(0.0, 2.0 * np.pi, (FIELD_TERMS, 1))
    return tuple(float(x) for x in np.hstack([a, k, phase]).ravel())


def field_error(field: tuple[float, ...] | None, p: np.ndarray) -> np.ndarray:
    """The fixed tracker error (m) at positions ``p`` (3,) or (n, 3) m of :func:`tracker_field`
    ``field`` (zeros for None)."""
    p = np.asarray(p, dtype=float)
    if field is None:
        return np.zeros_like(p)
    F = np.reshape(field, (-1, 7))
    s = np.sin(p @ F[:, 3:6].T + F[:, 6])  # (..., J)
    return s @ F[:, :3]


def kinematic_deltas(
    rng: np.random.Generator, rms: float, plant=None, centre: np.ndarray | None = None
) -> np.ndarray:
    """The controller's DH table minus the robot's (6, 4): (δd, δa, δα, δθ) per link (m,
    rad), random in direction, scaled so that the model's tip position error over the
    registration's fiducials about ``centre`` (default: the seed tasks') with the tool down
    is ``rms`` m RMS, for the plant config ``plant`` (None: the default)."""
    if not (np.isfinite(rms) and rms >= 0.0):
        raise ValueError(f"kinematic error must be a finite RMS >= 0 m, got {rms!r}")
    unit = rng.standard_normal((6, 4))
    unit[:, 2:] /= _ARM_REACH
    if rms == 0.0:
        return np.zeros((6, 4))
    probe = 1e-4 / np.sqrt(np.mean(unit * unit))
    err = tip_errors(unit * probe, plant, centre)
    return unit * probe * rms / float(np.sqrt(np.mean(np.sum(err * err, axis=1))))


def model_arm(deltas: np.ndarray | None, plant=None):
    """The controller's arm: the station's (:func:`vfkit.sim.rig.station_arm` for the plant
    config ``plant``) with ``deltas`` (6, 4) added to its links' (d, a, α, offset)."""
    from vfkit.sim.rig import station_arm

    arm = station_arm(plant=plant)
    if deltas is None:
        return arm
    from vfkit.robot.model import SerialArm

    D = np.asarray(deltas, dtype=float).reshape(6, 4)
    links = [
        lk.with_(d=lk.d + e[0], a=lk.a + e[1], alpha=lk.alpha + e[2], offset=lk.offset + e[3])
        for lk, e in zip(arm.links, D, strict=True)
    ]
    return SerialArm(
        links,
        name=arm.name + "_model",
        base=arm.base,
        tool=arm.tool,
        gravity=tuple(arm.model.gravity.linear),
    )


def where_truly(points: np.ndarray, deltas: np.ndarray | None, plant=None, rotations: bool = False):
    """Where the tool tip truly is (n, 3) m when the controller's model (``deltas``) puts it
    at ``points`` (n, 3) with the tool down: the model's inverse kinematics, the robot's
    forward kinematics; with ``rotations`` also the tool's true orientations (n, 3, 3)."""
    from vfkit.sim.rig import Q_START, station_arm

    P = np.atleast_2d(np.asarray(points, dtype=float))
    if deltas is None:
        R = np.broadcast_to(tool_down(plant), (len(P), 3, 3)).copy()
        return (P.copy(), R) if rotations else P.copy()
    from vfkit.robot.resolved_rates import RRParams

    truth, model = station_arm(plant=plant), model_arm(deltas, plant)
    T = model.fk(Q_START)
    out = np.empty_like(P)
    R = np.empty((len(P), 3, 3))
    tight = RRParams(eps_p=1e-8, eps_xi=1e-6, v_min=1e-5, w_min=1e-4)  # far below the errors
    for i, p in enumerate(P):
        T[:3, 3] = p
        ik = model.ik(T, Q_START, params=tight)
        if not ik.converged:
            raise ValueError(f"the model cannot reach {p.tolist()} with the tool down")
        true = truth.fk(ik.q)
        out[i], R[i] = true[:3, 3], true[:3, :3]
    return (out, R) if rotations else out


def tip_errors(deltas: np.ndarray, plant=None, centre: np.ndarray | None = None) -> np.ndarray:
    """The model's tip position error (8, 3) m at the registration's fiducials about
    ``centre`` (default: the seed tasks'): where the model's forward kinematics puts the tip
    minus where the robot's does, at the robot's joint values for each fiducial (tool
    down)."""
    from vfkit.sim.rig import Q_START, station_arm
    from vfkit.study.registration import fiducials

    truth, model = station_arm(plant=plant), model_arm(deltas, plant)
    T = truth.fk(Q_START)
    out = []
    for p in fiducials(_task_centre() if centre is None else centre):
        T[:3, 3] = p
        ik = truth.ik(T, Q_START)
        if not ik.converged:
            raise ValueError(f"the robot cannot reach the fiducial {p.tolist()} with the tool down")
        out.append(model.fk(ik.q)[:3, 3] - truth.fk(ik.q)[:3, 3])
    return np.array(out)


def _task_centre() -> np.ndarray:
    from vfkit.scene import packaged_scene

    return np.asarray(packaged_scene().planes["table"].origin, dtype=float)


def marker_position(p_tip: np.ndarray, R_tool: np.ndarray, marker) -> np.ndarray:
    """The marker's position (3,) m: the tip ``p_tip`` (3,) plus ``marker`` (3, tool frame)
    turned by the tool's orientation ``R_tool`` (3, 3); the tip itself for None."""
    p = np.asarray(p_tip, dtype=float)
    return p.copy() if marker is None else p + np.asarray(R_tool, float) @ np.asarray(marker)


def tool_down(plant=None) -> np.ndarray:
    """The tool's orientation (3, 3) at the tasks' start and at the registration (down)."""
    from vfkit.sim.rig import Q_START, station_arm

    return station_arm(plant=plant).fk(Q_START)[:3, :3]
