"""The tracker-to-robot registration as a lab does it, simulated: fiducials touched with the
robot's tool, seen by the tracker, a paired-point fit (Arun, Huang & Blostein 1987; Horn
1987), with the robot's and the tracker's errors.

The seed measured every trial with an NDI Vicra and never says how its tracker's frame was
registered to the robot's; some paired-point registration it must have been. Here the robot
touches :data:`FIDUCIAL_COUNT` fiducials on the corners of a cube of :data:`FIDUCIAL_SPAN`
about the task (a lab's choice) as its own kinematic model computes them, the tool is
where the robot truly put it (:mod:`vfkit.study.chain`: the model's error) within the PUMA
560's repeatability (:data:`ROBOT_RMS`), the tracker sees the tool's marker there within
the Vicra's accuracy (:data:`TRACKER_RMS`), and the rigid transform that best maps the
robot's fiducials onto the tracker's readings is the registration. It absorbs the marker's
offset (the tool down, as in the tasks) and the rigid part of the model's error; its error
moves every tracked point a little: the tracked deviations of a trial include it, as the
seed's did. Drawn once per participant's session.

Sources: NDI, *Polaris Vicra* specification: 0.25 mm RMS volumetric accuracy (the figure the
simulated tracker's noise already uses); Unimation, *PUMA 560* specification: repeatability
±0.1 mm, taken here as 0.1 mm RMS in 3-D.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The tracker's accuracy: RMS 3-D error of a measured point (m), NDI Polaris Vicra.
TRACKER_RMS = 0.25e-3
#: The robot's repeatability: RMS 3-D error of a commanded tool position (m), PUMA 560.
ROBOT_RMS = 0.1e-3
#: Fiducials touched for a registration: the corners of a cube of this edge (m) about the task.
FIDUCIAL_COUNT, FIDUCIAL_SPAN = 8, 0.2


@dataclass(frozen=True)
class Registration:
    """A simulated registration: ``T_tracker_robot`` (4, 4) m, the estimate the lab uses, its
    fiducial registration error ``fre_mm`` (RMS over the
    fiducials) and target registration error ``tre_mm`` at the task's centre."""

    T_tracker_robot: np.ndarray
    fre_mm: float
    tre_mm: float

    def as_list(self) -> list[float]:
        """The transform's 16 numbers, row by row (a trial file's metadata)."""
        return [float(x) for x in self.T_tracker_robot.ravel()]


def fiducials(centre: np.ndarray) -> np.ndarray:
    """The fiducials (8, 3) m: the corners of a cube of :data:`FIDUCIAL_SPAN` about centre."""
    h = FIDUCIAL_SPAN / 2.0
    corners = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)])
    return np.asarray(centre, dtype=float) + corners


def paired_point_fit(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The rigid transform T (4, 4) minimising Σ |R a_i + t − b_i|² for points A, B (n, 3)
    (Arun et al. 1987: SVD of the cross-covariance, a reflection excluded)."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    if A.shape != B.shape or A.ndim != 2 or A.shape[1] != 3 or A.shape[0] < 3:
        raise ValueError(f"need two (n, 3) point sets with n ≥ 3, got {A.shape} and {B.shape}")
    ca, cb = A.mean(axis=0), B.mean(axis=0)
    U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, cb - R @ ca
    return T


def register(
    rng: np.random.Generator,
    centre: np.ndarray,
    scale: float = 1.0,
    tracker_rms: float = TRACKER_RMS,
    robot_rms: float = ROBOT_RMS,
    deltas: np.ndarray | None = None,
    marker: tuple[float, float, float] | None = None,
) -> Registration:
    """One lab registration about the task's ``centre`` (3,) m. The robot puts its tool,
    pointing down, on each fiducial as its own model computes it (``deltas``: the model's
    DH error, :mod:`vfkit.study.chain`; None: an exact model), within ``robot_rms``; the
    tracker sees the marker there (``marker``: its offset from the tip in the tool frame, m;
    None: the tip) within ``tracker_rms`` (both errors × ``scale``: 0 measures exactly);
    the fit maps the model's fiducials onto the tracker's. FRE is the fit's RMS residual, TRE
    its error at the centre against where the marker truly is when the model puts the tip
    there."""
    from vfkit.study.chain import marker_position, tool_down, where_truly

    F = fiducials(centre)
    R0 = tool_down()

    def seen(points: np.ndarray) -> np.ndarray:  # where the marker truly is
        P = where_truly(points, deltas)
        return np.array([marker_position(p, R0, marker) for p in P])

    e = rng.standard_normal((2, *F.shape)) / np.sqrt(3.0)  # unit 3-D RMS per point
    M = seen(F) + scale * (robot_rms * e[0] + tracker_rms * e[1])  # the tracker's readings
    T = paired_point_fit(F, M)  # tracker ← robot (model)
    fit = F @ T[:3, :3].T + T[:3, 3]
    fre = float(np.sqrt(np.mean(np.sum((fit - M) ** 2, axis=1)))) * 1e3
    c = np.asarray(centre, dtype=float)
    tre = float(np.linalg.norm(T[:3, :3] @ c + T[:3, 3] - seen(c[None])[0])) * 1e3
    return Registration(T, fre, tre)
