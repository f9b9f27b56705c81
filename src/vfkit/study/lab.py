"""``vfkit register``: a lab's tracker-to-robot registration, with a real NDI tracker or a
simulated lab.

Two steps, as a lab does them before a live study (``vfkit study --live --tracker ndi``):

1. **Pivot calibration.** The tracked stylus is pivoted about its tip in a divot; the tip's
   offset in the marker's frame is the least-squares solution of R_i t + p_i = c over the
   frames (:func:`vfkit.study.registration.pivot_calibration`).
2. **Paired-point registration.** The stylus tip touches each fiducial, whose position in the
   robot's frame is known (a phantom's divots touched by the robot, or the default: the
   corners of a 20 cm cube about the seed tasks' centre); the tracker's tip positions are
   fitted to them (:func:`vfkit.study.registration.paired_point_fit`), with the fit's FRE and
   its expected TRE at the task (Fitzpatrick, West & Maurer 1998).

:func:`register_lab` runs both with any tracker answering ``get_frame()`` as
scikit-surgerynditracker's ``NDITracker`` does, calling ``wait(step, k)`` before each
collection (the command line prompts the person; the simulated lab moves its hand).
:class:`SimulatedLab` is a lab in silico: a four-marker passive tool whose pose the simulated
Vicra fits from its markers' noisy positions (as NDI's systems do), a hand that pivots it and
touches the fiducials, and a tracker placed where it is not known.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vfkit.study.registration import fit_errors, paired_point_fit, pivot_calibration

#: A four-marker passive tool of NDI's kind: its markers in its own frame (mm), and its
#: stylus tip there (mm). Chosen (a tool of about 135 mm with a 130 mm stylus), not a
#: particular NDI part.
TOOL_MARKERS_MM = np.array(
    [[0.0, 0.0, 0.0], [0.0, 50.0, 0.0], [25.0, 100.0, 0.0], [-25.0, 135.0, 0.0]]
)
TOOL_TIP_MM = np.array([0.0, -130.0, 0.0])
#: How far from the fiducial a person's stylus tip rests in a divot (m RMS, 3-D): chosen.
HAND_RMS = 0.1e-3


@dataclass
class LabRegistration:
    """A finished registration: ``T_tracker_robot`` (4, 4; the robot base in the tracker's
    frame, m), ``tip_mm`` (3,; the tip in the marker's frame), the pivot's RMS residual, the
    fit's FRE, FLE and expected TRE at ``target`` (mm), and the points used."""

    T_tracker_robot: np.ndarray
    tip_mm: np.ndarray
    pivot_rms_mm: float
    tip_se_mm: float
    fre_mm: float
    fle_mm: float
    tre_expected_mm: float
    target_m: np.ndarray
    fiducials_robot_m: np.ndarray
    fiducials_tracker_m: np.ndarray
    frames_missed: int

    def as_json(self) -> dict:
        """The registration file's content: what ``vfkit study --live --registration``
        reads (``T_tracker_robot``, ``tip_mm``) and the errors with the points."""
        return {
            "T_tracker_robot": self.T_tracker_robot.tolist(),
            "tip_mm": self.tip_mm.tolist(),
            "pivot_rms_mm": self.pivot_rms_mm,
            "tip_se_mm": self.tip_se_mm,
            "fre_mm": self.fre_mm,
            "fle_mm": self.fle_mm,
            "tre_expected_mm": self.tre_expected_mm,
            "target_m": self.target_m.tolist(),
            "fiducials_robot_m": self.fiducials_robot_m.tolist(),
            "fiducials_tracker_m": self.fiducials_tracker_m.tolist(),
            "frames_missed": self.frames_missed,
        }


def collect(tracker, frames: int, what: str) -> tuple[np.ndarray, np.ndarray, int]:
    """``frames`` frames of the first tool: its rotations (m, 3, 3) and positions (m, 3) mm
    where it was seen, and how many frames missed it. Refuses when it was seen in fewer
    than half of them."""
    Rs, ps, missed = [], [], 0
    for _ in range(frames):
        _, _, _, tracking, _ = tracker.get_frame()
        M = np.asarray(tracking[0], dtype=float)
        if M.shape != (4, 4) or not np.isfinite(M).all():
            missed += 1
            continue
        Rs.append(M[:3, :3])
        ps.append(M[:3, 3])
    if len(ps) < max(1, frames / 2):
        raise RuntimeError(
            f"the tool was not seen in {missed} of {frames} frames while {what}: keep its "
            "markers facing the tracker, inside its measurement volume"
        )
    return np.array(Rs), np.array(ps), missed


def register_lab(
    tracker,
    fiducials_m: np.ndarray,
    wait: Callable[[str, int | None], None],
    target_m: np.ndarray | None = None,
    pivot_frames: int = 200,
    point_frames: int = 20,
) -> LabRegistration:
    """Pivot calibration, then the paired-point fit of the tip's tracker positions at
    ``fiducials_m`` (n ≥ 3, 3; robot frame, m). ``wait("pivot", None)`` and
    ``wait("fiducial", k)`` come before each collection; ``target_m`` (default: the
    fiducials' centroid) is where the expected TRE is given."""
    F = np.asarray(fiducials_m, dtype=float)
    if F.ndim != 2 or F.shape[1] != 3 or len(F) < 3 or not np.isfinite(F).all():
        raise ValueError(f"need at least 3 finite fiducials (n, 3) m, got shape {F.shape}")
    if np.linalg.matrix_rank(F - F.mean(axis=0), tol=1e-3) < 2:
        raise ValueError("the fiducials lie on a line: a registration needs them spread out")
    wait("pivot", None)
    R, p, missed = collect(tracker, pivot_frames, "pivoting")
    tip, _, rms, tip_se = pivot_calibration(R, p)
    M = np.empty_like(F)
    for k in range(len(F)):
        wait("fiducial", k)
        R, p, m = collect(tracker, point_frames, f"touching fiducial {k + 1}")
        missed += m
        M[k] = np.mean(np.einsum("nij,j->ni", R, tip) + p, axis=0) * 1e-3
    T = paired_point_fit(F, M)
    target = F.mean(axis=0) if target_m is None else np.asarray(target_m, dtype=float)
    err = fit_errors(F, M, T, target)
    # the tip's calibration error moves every touched point alike (the tool held as at the
    # fiducials): no residual shows it, so it adds to the expected TRE
    tre = math.hypot(err["tre_expected"] * 1e3, tip_se)
    return LabRegistration(
        T,
        tip,
        rms,
        tip_se,
        err["fre"] * 1e3,
        err["fle"] * 1e3,
        tre,
        target,
        F,
        M,
        missed,
    )


def _rot(v: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(v).as_matrix()


class SimulatedLab:
    """A lab in silico for :func:`register_lab`: the tool (:data:`TOOL_MARKERS_MM`,
    :data:`TOOL_TIP_MM`) in a hand, seen by a simulated Vicra at ``T_tracker_robot`` (4, 4,
    m; default: 1.5 m in front of the robot, facing it, as a lab would stand it). While
    pivoting, the hand turns the tool about its tip in a divot at the fiducials' centroid,
    up to about 25 degrees; at a fiducial its tip rests within :data:`HAND_RMS`. Its
    :attr:`tracker` answers ``get_frame()``; :meth:`wait` is the ``wait`` to pass."""

    def __init__(self, fiducials_m: np.ndarray, seed: int = 0, T_tracker_robot=None) -> None:
        from vfkit.study.tracker import SimulatedVicra

        self.rng = np.random.default_rng(seed)
        self.F = np.asarray(fiducials_m, dtype=float)
        if T_tracker_robot is None:
            T_tracker_robot = np.eye(4)
            T_tracker_robot[:3, :3] = _rot(np.array([0.0, 0.0, math.pi])) @ _rot(
                np.array([0.3, 0.0, 0.0])
            )
            T_tracker_robot[:3, 3] = [0.2, 0.1, -1.5]
        self.T_true = np.asarray(T_tracker_robot, dtype=float)
        self.tip_true = TOOL_TIP_MM.copy()
        self._base = _rot(np.array([math.pi / 2, 0.0, 0.0]))  # the stylus pointing down
        self._mode: tuple[str, int | None] = ("pivot", None)
        self._turn = np.zeros(3)
        self._rest = np.zeros(3)
        self.tracker = SimulatedVicra(
            self.pose,
            lambda: 0.0,
            T_tracker_robot=self.T_true,
            seed=seed + 1,
            markers_mm=TOOL_MARKERS_MM,
        )

    def wait(self, step: str, k: int | None) -> None:
        """Move the hand to the next step: pivot in the divot, or rest on fiducial ``k``."""
        self._mode = (step, k)
        self._turn = np.zeros(3)
        self._rest = self.rng.standard_normal(3) * HAND_RMS / math.sqrt(3.0)

    def pose(self) -> np.ndarray:
        """The tool's marker frame in the robot frame (4, 4, m), this frame's hand."""
        step, k = self._mode
        if step == "pivot":  # a slow wander of the tilt, about 25 degrees at most
            self._turn = 0.97 * self._turn + self.rng.standard_normal(3) * 0.06
            self._turn[2] *= 0.5
            R = _rot(np.clip(self._turn, -0.45, 0.45)) @ self._base
            tip = self.F.mean(axis=0)
        else:
            R = self._base
            tip = self.F[k] + self._rest
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = tip - R @ (self.tip_true * 1e-3)
        return T


def write_registration(path: str | Path, reg: LabRegistration, extra: dict | None = None) -> None:
    """Write the registration file whole (``.partial``, then renamed)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(json.dumps({**reg.as_json(), **(extra or {})}, indent=1, allow_nan=False))
    os.replace(tmp, path)
