"""The vision pipeline in simulation (the seed's Figure V.1): a MuJoCo camera looking at
the phantom, calibrated with OpenCV; a structured-light grid registering the tissue's
surface; the surgeon's laser dot segmented, tracked and back-projected into a trace, made a
contour on the surface; and re-registration of moving tissue at the camera's rate.

This is an adapter layer (rendering, OpenCV), kept out of the numpy-only core.
"""

from vfkit.vision.camera import CameraModel, mujoco_camera
from vfkit.vision.pipeline import (
    Calibration,
    PointerTracker,
    Registration,
    VisionError,
    VisionTrace,
    calibrate,
    contour_error,
    register,
    segment,
    trace_pointer,
)
from vfkit.vision.scene import VisionConfig, VisionScene

__all__ = [
    "Calibration",
    "CameraModel",
    "PointerTracker",
    "Registration",
    "VisionConfig",
    "VisionError",
    "VisionScene",
    "VisionTrace",
    "calibrate",
    "contour_error",
    "mujoco_camera",
    "register",
    "segment",
    "trace_pointer",
]
