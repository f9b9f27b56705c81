"""The robot controller interface (seed Figure III.4): what a controller reads each tick."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Sensors:
    """What the controller may read, one tick (all SI; encoder angles are incremental)."""

    t: float  # s
    encoders: np.ndarray  # (6,) rad, quantised, relative to the pose at power-on
    potentiometers: np.ndarray  # (6,) rad, absolute, noisy
    ft: np.ndarray  # (6,) [f; m] in the sensor frame (N, N m), tool weight included
