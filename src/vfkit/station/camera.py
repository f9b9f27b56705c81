"""The station's camera: the simulated camera of :mod:`vfkit.vision` running live beside the
page, at a configured rate, looking at the dome phantom.

:class:`StationCamera` runs in the page process (never in the control loop's): on its own
thread it calibrates the camera from rendered chessboard views, then renders a frame every
1/``rate_hz`` s of wall-clock time (the station runs in real time) with the structured-light
grid and a marker where the tool's tip is, re-registers the surface from every frame, and
keeps the newest image, surface and the rate it really achieves (frames per second over the
last 2 s). Clicks on the camera image become points on the tissue through
:meth:`pixel_to_point` (the pixel's ray met with the registered surface).
"""

from __future__ import annotations

import collections
import threading
import time

import numpy as np

from vfkit.vision.scene import VisionConfig


class StationCamera:
    """Live camera frames and registrations (see the module docstring)."""

    def __init__(self, config: VisionConfig | None = None, tip=None) -> None:
        self.config = config or VisionConfig()
        self._tip = tip  # () -> the tool tip (3,) m, or None
        self.image: np.ndarray | None = None
        self.surface = None
        self.camera = None
        self.registration = None
        self.frames = 0
        self.failed = 0
        self.error: str | None = None
        self.overlay: list[tuple[np.ndarray, tuple]] = []  # (points (n, 3) m, rgb) to draw
        self._times: collections.deque = collections.deque(maxlen=200)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)
        self._thread.start()

    @property
    def achieved_hz(self) -> float:
        """Frames per second over the last 2 s (0 before two frames)."""
        with self._lock:
            t = [x for x in self._times if x >= time.monotonic() - 2.0]
        return 0.0 if len(t) < 2 else (len(t) - 1) / max(t[-1] - t[0], 1e-9)

    def status(self) -> dict:
        s = self.surface
        return {
            "target_hz": self.config.rate_hz,
            "achieved_hz": round(self.achieved_hz, 2),
            "frames": self.frames,
            "registrations_failed": self.failed,
            "registered": s is not None,
            "points": 0 if self.registration is None else len(self.registration.points),
            "residual_mm": None if s is None else round(s.residual_mm, 3),
            "error": self.error,
        }

    def _run(self) -> None:
        import os

        from vfkit.vision import VisionError, VisionScene, calibrate, register
        from vfkit.vision.pipeline import render_frame

        try:  # rendering is software here: below the page and, far below, the loop
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 10)
        except (AttributeError, OSError):
            pass
        scene = None
        try:
            scene = VisionScene(self.config)
            cal = calibrate(scene)
        except Exception as e:  # noqa: BLE001 - shown on the page, the station goes on
            self.error = f"camera: {type(e).__name__}: {e}"
            if scene is not None:
                scene.close()
            return
        self.camera = cal.camera
        self._scene = scene
        period = 1.0 / self.config.rate_hz
        nxt = time.monotonic()
        frame = None
        while not self._stop.is_set():
            try:
                extra = []
                tip = self._tip() if self._tip is not None else None
                if tip is not None and np.isfinite(tip).all():
                    extra.append(
                        (np.asarray(tip, float), np.array([0.0, 0.0, 1.0]), (0.15, 0.15, 0.15, 1.0))
                    )
                img, _ = render_frame(scene, True, None, extra=extra)
                try:
                    reg = register(scene, cal.camera, frame=frame, img=img)
                    frame = frame or (reg.surface.origin, reg.surface.E)
                    self.registration, self.surface = reg, reg.surface
                except VisionError:
                    self.failed += 1
                img = self._draw_overlay(img)
                with self._lock:
                    self.image = img
                    self.frames += 1
                    self._times.append(time.monotonic())
            except Exception as e:  # noqa: BLE001 - one bad frame never stops the camera
                self.error = f"camera frame: {type(e).__name__}: {e}"
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                nxt = time.monotonic()  # behind: the next frame as soon as possible
        scene.close()

    def _draw_overlay(self, img: np.ndarray) -> np.ndarray:
        """The contours (active blue, waiting orange) drawn onto the frame."""
        import cv2

        if not self.overlay or self.camera is None:
            return img
        out = np.ascontiguousarray(img.copy())
        for pts, rgb in list(self.overlay):
            if len(pts) < 2:
                continue
            px = self.camera.project(np.asarray(pts, float)).round().astype(np.int32)
            cv2.polylines(
                out, [px.reshape(-1, 1, 2)], True, tuple(int(c) for c in rgb), 1, cv2.LINE_AA
            )
        return out

    def wait_ready(self, timeout: float = 30.0) -> bool:
        """Block until the first registration (True) or the timeout / an error (False)."""
        t0 = time.monotonic()
        while self.surface is None and self.error is None:
            if time.monotonic() - t0 > timeout:
                return False
            time.sleep(0.02)
        return self.surface is not None

    def pixel_to_point(self, u: float, v: float) -> np.ndarray | None:
        """The tissue point (3,) m seen at pixel (u, v), or None (off the tissue, no
        registration yet)."""
        if self.camera is None or self.surface is None or self.registration is None:
            return None
        o, d = self.camera.rays(np.array([[u, v]], dtype=float))
        p = self.surface.intersect_ray(o, d[0])
        if p is None:
            return None
        # only where the tissue was registered: within 10 mm of a triangulated grid point
        near = np.min(np.linalg.norm(self.registration.points - p, axis=1))
        return p if near <= 0.01 else None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
