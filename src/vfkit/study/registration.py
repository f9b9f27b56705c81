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
    field: tuple[float, ...] | None = None,
    plant=None,
) -> Registration:
    """One lab registration about the task's ``centre`` (3,) m. The robot puts its tool,
    pointing down, on each fiducial as its own model computes it (``deltas``: the model's
    DH error, :mod:`vfkit.study.chain`; None: an exact model), within ``robot_rms``; the
    tracker sees the marker there (``marker``: its offset from the tip in the tool frame, m;
    None: the tip) within ``tracker_rms`` plus the tracker's fixed error ``field``
    (:func:`vfkit.study.chain.field_error`; both random errors × ``scale``: 0 measures
    exactly, the field stays: it is the tracker's);
    ``plant``: the plant config (None: the default); the fit maps the model's fiducials onto
    the tracker's. FRE is the fit's RMS residual, TRE
    its error at the centre against where the marker truly is when the model puts the tip
    there."""
    from vfkit.study.chain import field_error, marker_position, where_truly

    F = fiducials(centre)

    def seen(points: np.ndarray) -> np.ndarray:  # where the marker truly is: the true tool
        P, R = where_truly(points, deltas, plant, rotations=True)
        return np.array([marker_position(p, Ri, marker) for p, Ri in zip(P, R, strict=True)])

    e = rng.standard_normal((2, *F.shape)) / np.sqrt(3.0)  # unit 3-D RMS per point
    M = seen(F) + scale * (robot_rms * e[0] + tracker_rms * e[1])  # the tracker's readings
    if field is not None:  # and its fixed error where the marker was
        M = M + field_error(field, seen(F) + scale * robot_rms * e[0])
    T = paired_point_fit(F, M)  # tracker ← robot (model)
    fit = F @ T[:3, :3].T + T[:3, 3]
    fre = float(np.sqrt(np.mean(np.sum((fit - M) ** 2, axis=1)))) * 1e3
    c = np.asarray(centre, dtype=float)
    tre = float(np.linalg.norm(T[:3, :3] @ c + T[:3, 3] - seen(c[None])[0])) * 1e3
    return Registration(T, fre, tre)


def pivot_calibration(R: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The tool tip in the marker's frame from poses of a tool pivoting about its tip:
    marker rotations ``R`` (n, 3, 3) and positions ``p`` (n, 3) (any one unit, e.g. mm).
    Solves R_i t + p_i = c in least squares for the tip t (marker frame) and the pivot c
    (tracker frame); returns (t (3,), c (3,), RMS residual, the 3-D standard error of t from
    the fit's covariance). Refuses fewer than 10 poses or a pivot through less than 10
    degrees (the tip along the unturned axis is not seen)."""
    R, p = np.asarray(R, dtype=float), np.asarray(p, dtype=float)
    if R.ndim != 3 or R.shape[1:] != (3, 3) or p.shape != (len(R), 3):
        raise ValueError(f"need rotations (n, 3, 3) and positions (n, 3), got {R.shape}, {p.shape}")
    if len(R) < 10:
        raise ValueError(f"a pivot calibration needs at least 10 poses, got {len(R)}")
    # how far the tool turned: the largest angle from the first pose (any pose order)
    cos = (np.einsum("ij,nij->n", R[0], R) - 1.0) / 2.0
    turn = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).max())
    if turn < 10.0:
        raise ValueError(
            f"the tool turned through {turn:.1f} degrees only: pivot it about its tip through "
            "at least 10 degrees (20-30 in every direction is better)"
        )
    A = np.concatenate([R, -np.broadcast_to(np.eye(3), R.shape)], axis=2).reshape(-1, 6)
    sv = np.linalg.svd(A, compute_uv=False)
    if sv[-1] < 1e-3 * sv[0]:  # turns about one axis only leave the tip free along it
        raise ValueError(
            "the tool turned about one axis only (a spin about the stylus, or a swing in "
            "one plane): pivot it about its tip in every direction"
        )
    x, *_ = np.linalg.lstsq(A, -p.reshape(-1), rcond=None)
    res = A @ x + p.reshape(-1)
    var = float(res @ res) / max(1, len(res) - 6)  # per coordinate
    se = float(np.sqrt(var * np.trace(np.linalg.inv(A.T @ A)[:3, :3])))
    return x[:3], x[3:], float(np.sqrt(np.mean(np.sum(res.reshape(-1, 3) ** 2, axis=1)))), se


def fit_errors(A: np.ndarray, B: np.ndarray, T: np.ndarray, target: np.ndarray) -> dict:
    """A paired-point fit's errors: FRE (RMS residual of ``T`` mapping fiducials ``A``
    (n, 3) onto ``B`` (n, 3)), the fiducial localisation error it implies (FLE² = FRE² n /
    (n − 2)) and the expected TRE at ``target`` (3,) (Fitzpatrick, West & Maurer 1998:
    TRE² = FLE²/n · (1 + Σ_k d_k² / (3 f_k²)), d_k and f_k the target's and the
    fiducials' RMS distances from the k-th principal axis of the fiducials), all in the
    units of the points."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    n = len(A)
    fit = A @ T[:3, :3].T + T[:3, 3]
    fre = float(np.sqrt(np.mean(np.sum((fit - B) ** 2, axis=1))))
    fle2 = fre * fre * n / (n - 2) if n > 2 else float("nan")
    c = A.mean(axis=0)
    _, _, Vt = np.linalg.svd(A - c)
    r = np.asarray(target, dtype=float) - c
    ratio = 0.0
    for k in range(3):
        ax = Vt[k]
        d2 = float(r @ r - (r @ ax) ** 2)  # the target's squared distance from axis k
        f2 = float(np.mean(np.sum((A - c) ** 2, axis=1) - ((A - c) @ ax) ** 2))
        ratio += d2 / f2 if f2 > 0 else np.inf
    tre = float(np.sqrt(fle2 / n * (1.0 + ratio / 3.0)))
    return {"fre": fre, "fle": float(np.sqrt(fle2)), "tre_expected": tre}
