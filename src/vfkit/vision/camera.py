"""A calibrated pinhole camera in the robot base frame (OpenCV's conventions).

:class:`CameraModel` holds the intrinsics K (3, 3) px and distortion (5,) of
``cv2.calibrateCamera`` and the extrinsics (R, t): x_cam = R x_robot + t (m), the camera
looking along its +z with y down. It projects robot-frame points to pixels and turns pixels
back into rays in the robot frame, the two operations the vision pipeline needs.
:func:`mujoco_camera` is the camera MuJoCo renders with, the truth a calibration is checked
against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics K (3, 3), distortion (5,), extrinsics R (3, 3) and t (3,) robot → camera
    (m), image size (width, height) px, and the calibration's reprojection RMS (px)."""

    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    size: tuple[int, int]
    rms_px: float = 0.0

    @property
    def center(self) -> np.ndarray:
        """The camera's optical centre in the robot frame (3,) m."""
        return -self.R.T @ self.t

    def project(self, P: object) -> np.ndarray:
        """Pixels (n, 2) of robot-frame points P (n, 3) m (with the distortion)."""
        import cv2

        P = np.asarray(P, dtype=float).reshape(-1, 3)
        rvec, _ = cv2.Rodrigues(self.R)
        uv, _ = cv2.projectPoints(P, rvec, self.t, self.K, self.dist)
        return uv.reshape(-1, 2)

    def depth(self, P: object) -> np.ndarray:
        """Depth along the optical axis (n,) m of robot-frame points P (n, 3)."""
        P = np.asarray(P, dtype=float).reshape(-1, 3)
        return P @ self.R[2] + self.t[2]

    def rays(self, uv: object) -> tuple[np.ndarray, np.ndarray]:
        """Rays through pixels uv (n, 2): the origin (3,) and unit directions (n, 3), robot
        frame (the distortion undone)."""
        import cv2

        uv = np.asarray(uv, dtype=float).reshape(-1, 1, 2)
        xy = cv2.undistortPoints(uv, self.K, self.dist).reshape(-1, 2)
        d = np.column_stack([xy, np.ones(len(xy))]) @ self.R  # Rᵀ [x y 1]
        return self.center, d / np.linalg.norm(d, axis=1, keepdims=True)

    def to_json(self) -> dict:
        return {
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "size": list(self.size),
            "rms_px": self.rms_px,
        }

    @classmethod
    def from_json(cls, d: dict) -> CameraModel:
        try:
            K, dist = np.asarray(d["K"], float), np.asarray(d["dist"], float).ravel()
            R, t = np.asarray(d["R"], float), np.asarray(d["t"], float).ravel()
            size = (int(d["size"][0]), int(d["size"][1]))
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise ValueError(f"a camera needs K, dist, R, t, size: {e}") from None
        if K.shape != (3, 3) or R.shape != (3, 3) or t.shape != (3,):
            raise ValueError("a camera's K and R are 3 × 3 and t has 3 values")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
            raise ValueError("a camera's R must be a rotation")
        return cls(K, dist, R, t, size, float(d.get("rms_px", 0.0)))


def mujoco_camera(model, data, name: str, width: int, height: int) -> CameraModel:
    """The pinhole MuJoCo renders camera ``name`` with (fovy, square pixels, the principal
    point at the image centre), in OpenCV's conventions: the calibration's truth."""
    import mujoco

    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if cid < 0:
        raise ValueError(f"the model has no camera {name!r}")
    fovy = math.radians(float(model.cam_fovy[cid]))
    f = 0.5 * height / math.tan(0.5 * fovy)
    # OpenGL's pixel i covers [i, i + 1): its centre is at i + 0.5, OpenCV's at i
    K = np.array([[f, 0.0, 0.5 * width - 0.5], [0.0, f, 0.5 * height - 0.5], [0.0, 0.0, 1.0]])
    Rw = data.cam_xmat[cid].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])  # camera → world
    R = Rw.T
    return CameraModel(K, np.zeros(5), R, -R @ data.cam_xpos[cid], (width, height))
