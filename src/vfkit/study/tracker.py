"""The study's measurement: an optical tracker with the interface of
``scikit-surgerynditracker``'s ``NDITracker``.

:meth:`SimulatedVicra.get_frame` returns what ``NDITracker.get_frame()`` returns — a tuple of
port handles, timestamps, frame numbers, 4×4 tracking matrices and tracking qualities, one
entry per tool — so the simulated NDI Polaris Vicra and a real one (an ``NDITracker``
configured for a Polaris with the tool's ROM file, :func:`ndi_tracker`) are interchangeable.
Tracking matrices are in the tracker's frame with translations in **mm** (as NDI reports
them); :func:`tool_position` turns one into the tool position in the robot frame (m) through
the tracker-to-robot registration.

The simulated Vicra: 20 Hz frames, position noise 0.25 mm RMS (3D), NDI's figures for the
Polaris Vicra (the seed quotes 0.2 mm); a frame is timestamped with the simulated time. Given
the tool's marker geometry (``markers_mm``), each marker is measured with that noise and the
tool's pose is the least-squares fit of the geometry to them, as NDI's systems compute it
(the Vicra user guide's "error value for each tool transformation"), so that its
orientation is noisy too; without it the tool's origin is measured directly.
"""

from __future__ import annotations

import math

import numpy as np

#: The Polaris Vicra's frame rate (Hz) and 3D position accuracy (m RMS), NDI's figures.
VICRA_RATE_HZ = 20.0
VICRA_RMS_M = 0.25e-3


class SimulatedVicra:
    """A simulated NDI Polaris Vicra tracking one tool marker.

    ``source()`` returns the marker's true pose in the robot frame (4×4, metres);
    ``T_tracker_robot`` (4×4) is the robot base in the tracker's frame (identity: the
    tracker registered to the robot). ``clock()`` gives the time (s) stamped on frames.
    ``rms`` is the frame-to-frame noise; ``systematic(p)`` (3,) m, if given, the tracker's
    fixed error at the true position p (3,) m in its frame."""

    def __init__(
        self,
        source,
        clock,
        T_tracker_robot: np.ndarray | None = None,
        rms: float = VICRA_RMS_M,
        seed: int = 0,
        port_handle: int = 1,
        markers_mm: np.ndarray | None = None,
        systematic=None,
    ) -> None:
        if not (math.isfinite(rms) and rms >= 0.0):
            raise ValueError(f"tracker noise must be a finite RMS >= 0 m, got {rms!r}")
        self.source, self.clock = source, clock
        self.T = np.eye(4) if T_tracker_robot is None else np.asarray(T_tracker_robot, float)
        self.sigma = rms / math.sqrt(3.0)  # per axis
        self.rng = np.random.default_rng(seed)
        self.port_handle = port_handle
        self.frame = 0
        self.systematic = systematic  # the fixed error (m) at a true position (m), or None
        self.markers = None if markers_mm is None else np.asarray(markers_mm, dtype=float)
        if self.markers is not None and (self.markers.ndim != 2 or len(self.markers) < 3):
            raise ValueError(f"a tool needs at least 3 markers (n, 3) mm, got {self.markers.shape}")

    def get_frame(self) -> tuple[list, list, list, list, list]:
        """(port_handles, timestamps s, frame_numbers, tracking 4×4 in mm, quality)."""
        T = self.T @ np.asarray(self.source(), dtype=float)
        T = T.copy()
        if self.systematic is not None:  # the volume's fixed error where the tool is
            T[:3, 3] = T[:3, 3] + self.systematic(T[:3, 3])
        if self.markers is None:
            T[:3, 3] = (T[:3, 3] + self.sigma * self.rng.standard_normal(3)) * 1e3
            q = self.sigma * math.sqrt(3.0) * 1e3  # the nominal RMS (mm), as NDI reports it
        else:  # each marker seen with the noise, the tool's pose fitted to them
            from vfkit.study.registration import paired_point_fit

            g = self.markers
            seen = g @ T[:3, :3].T + T[:3, 3] * 1e3
            seen = seen + self.sigma * 1e3 * self.rng.standard_normal(seen.shape)
            T = paired_point_fit(g, seen)
            fit = g @ T[:3, :3].T + T[:3, 3]
            q = float(np.sqrt(np.mean(np.sum((fit - seen) ** 2, axis=1))))
        self.frame += 1
        return [self.port_handle], [float(self.clock())], [self.frame], [T], [q]


def tool_position(
    tracking: np.ndarray,
    T_tracker_robot: np.ndarray | None = None,
    tip_mm: np.ndarray | None = None,
) -> np.ndarray:
    """The tool position (3,) m in the robot frame from one tracking matrix (4×4, mm, the
    tracker's frame): the marker's origin, or the point ``tip_mm`` (3,) mm of the marker's
    frame (the tool tip's offset from the marker, a pivot calibration's result); NaN (3,)
    when the tool was not seen (NDI reports NaN)."""
    M = np.asarray(tracking, dtype=float)
    if M.shape != (4, 4) or not np.isfinite(M).all():
        return np.full(3, np.nan)
    p = M[:3, 3] if tip_mm is None else M[:3, :3] @ np.asarray(tip_mm, float) + M[:3, 3]
    p = p * 1e-3
    if T_tracker_robot is None:
        return p
    Ti = np.linalg.inv(np.asarray(T_tracker_robot, dtype=float))
    return Ti[:3, :3] @ p + Ti[:3, 3]


def ndi_tracker(rom_file: str, port: str | None = None, tracker_type: str = "polaris"):
    """A real Polaris (Vicra) through scikit-surgerynditracker, tracking the tool of
    ``rom_file``; ``port``: its serial port (None: found by the library). Its
    ``get_frame()`` answers as :meth:`SimulatedVicra.get_frame` does. ``tracker_type``
    "dummy" is the library's device-free stand-in (a tool never seen: NaN matrices)."""
    try:
        from sksurgerynditracker.nditracker import NDITracker
    except ImportError:
        raise RuntimeError(
            "a real NDI tracker needs scikit-surgerynditracker: pip install "
            "scikit-surgerynditracker (or make, which installs the ndi extra)"
        ) from None
    settings = {"tracker type": tracker_type, "romfiles": [rom_file]}
    if port is not None:
        settings["serial port"] = port
    tracker = NDITracker(settings)
    if tracker_type != "dummy":
        tracker.start_tracking()
    return tracker
