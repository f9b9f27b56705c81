"""Drawing a contour on the page: clicks in the 3D view add points where they hit the
tissue (the plane ``table`` or the registered dome) or, through it, the camera image;
*Finish drawing* closes and densifies the polygon and proposes it to the station, which
checks it as any trace (``vfkit specify``) before the operator accepts it. The view faces
the camera image while drawing and goes back after. :class:`PageDrawing` is one of the parts
:class:`~vfkit.station.page.StationPage` is assembled from.
"""

from __future__ import annotations

import numpy as np

from vfkit.station.page_view import (
    CAMERA_PANEL,
    DRAW_POINTS_MAX,
    DRAW_REACH,
    _panel_pixel,
    _set,
)


class PageDrawing:
    """Drawing a contour in the 3D view (see the module docstring)."""

    def _draw_centre(self) -> np.ndarray:
        """The point (3,) m a drawn point's reach is measured from: the tasks' plane's
        origin, as the station measures a proposed contour's (``CONTOUR_REACH``)."""
        return np.asarray(self.st.scene.task_plane.origin, dtype=float)

    def _within_reach(self, p: np.ndarray) -> bool:
        """Whether a drawn point (3,) m is finite and within :data:`DRAW_REACH` of the task's
        centre (a click near the plane's horizon lands kilometres out)."""
        p = np.asarray(p, dtype=float)
        return bool(np.isfinite(p).all() and np.linalg.norm(p - self._draw_centre()) <= DRAW_REACH)

    def _click_point(self, o: np.ndarray, d: np.ndarray) -> np.ndarray | None:
        """Where a click ray (origin o, direction d, world) lands on the tissue: through the
        camera image if it hits the image panel, else on the registered surface (tissue
        "dome") or the plane ``table``."""
        cam = self.camera
        if cam is not None and self._camera_node is not None:
            R, pos = self._camera_pose
            px = _panel_pixel(o, d, R, pos, cam.config.width, cam.config.height)
            if px is not None:
                return cam.pixel_to_point(*px)
        if cam is not None and cam.surface is not None:
            return cam.surface.intersect_ray(o, d)
        plane = self.st.scene.task_plane
        den = float(d @ plane.normal)
        if abs(den) < 1e-9:
            return None
        t = float((plane.origin - o) @ plane.normal) / den
        return o + t * d if t > 0 else None

    # ------------------------------------------------------------ drawing a contour
    def _start_drawing(self) -> None:
        """Clicks in the 3D view now add points where they hit the tissue (the plane
        ``table``, or the registered dome) or, through it, the camera image."""
        sc = self.server.scene
        self._clicked: list[np.ndarray] = []
        try:
            sc.remove_pointer_callback()
        except Exception:  # noqa: BLE001 - none registered yet
            pass
        where = "the tissue or the camera image" if self.camera is not None else "the plane"
        self._face_panel()

        @sc.on_pointer_event("click")
        def _(e) -> None:
            if not self.is_controller(e.client_id):
                return  # an observer's click draws nothing
            o, d = np.asarray(e.ray_origin, float), np.asarray(e.ray_direction, float)
            p = self._click_point(o, d / np.linalg.norm(d))
            if p is None:
                self._say_drawing(f"Drawing: that click missed {where}.")
                return
            if not self._within_reach(p):
                self._say_drawing(
                    f"Drawing: that click landed {np.linalg.norm(p - self._draw_centre()):.1f} m "
                    f"from the task, beyond the {DRAW_REACH:g} m the arm reaches: not kept."
                )
                return
            if len(self._clicked) >= DRAW_POINTS_MAX:
                self._say_drawing(f"Drawing: {DRAW_POINTS_MAX} points at most; *Finish drawing*.")
                return
            self._clicked.append(p)
            pts = np.array(self._clicked)
            self._drawn = self.server.scene.add_point_cloud(
                "/drawing", pts, colors=(230, 60, 200), point_size=0.006
            )
            n = len(pts)
            self._say_drawing(f"Drawing: {n} point{'s' * (n != 1)}; *Finish drawing* closes it.")

        # sent after the pointer request on the same socket: once the page shows it, clicks draw
        self._say_drawing(f"Drawing: click on {where}; *Finish drawing* closes it.")

    def _controller_camera(self):
        with self._lock:
            state = self._clients.get(self._controller) if self._controller is not None else None
        return None if state is None else state["client"].camera

    def _face_panel(self) -> None:
        """While drawing, the controller's view faces the camera image, which fills half of
        the view's height left of the side panel (a screen pixel is then about one image
        pixel, not the three or four of the default view); :meth:`_finish_drawing` puts the
        view back."""
        cam = self._controller_camera()
        if cam is None or self._camera_node is None:
            return
        try:
            if self._view_before_drawing is None:
                self._view_before_drawing = tuple(
                    np.array(v, dtype=float) for v in (cam.position, cam.look_at, cam.up_direction)
                )
            R, pos = self._camera_pose
            h = CAMERA_PANEL[1]
            dist = 2.0 * (h / 2) / np.tan(cam.fov / 2)  # the image fills half the height
            centre = pos + 0.03 * R[:, 0]  # the image sits left of centre, clear of the panel
            cam.up_direction = tuple(R[:, 1])
            cam.position = tuple(centre + dist * R[:, 2])
            cam.look_at = tuple(centre)
        except AssertionError:  # the browser has not reported its camera yet
            self._view_before_drawing = None

    def _restore_view(self) -> None:
        view = self._view_before_drawing
        cam = self._controller_camera()
        self._view_before_drawing = None
        if view is None or cam is None:
            return
        position, look_at, up = view
        cam.up_direction = tuple(up)
        cam.position = tuple(position)
        cam.look_at = tuple(look_at)

    def _say_drawing(self, text: str) -> None:
        """The contour folder's line, on the controlling client's page."""
        with self._lock:
            state = self._clients.get(self._controller) if self._controller is not None else None
        if state is not None and "contour" in state:
            _set(state["contour"], "content", text)

    def _finish_drawing(self) -> None:
        """Close the clicked polygon, densify it every 0.5 mm and propose it: the station
        checks it as any trace (vfkit.specify) before the operator accepts it."""
        try:
            self.server.scene.remove_pointer_callback()
        except Exception:  # noqa: BLE001 - not drawing
            pass
        self._restore_view()
        pts = getattr(self, "_clicked", [])
        if len(pts) < 3:
            self.errors.append("a drawing needs at least 3 clicked points")
            self._say_drawing("A drawing needs at least 3 clicked points: *Draw* again.")
            return
        P = np.vstack([pts, pts[:2]])  # closed, with a little overlap, as a hand would draw
        dense = []
        for a, b in zip(P[:-1], P[1:], strict=True):
            k = max(1, int(np.linalg.norm(b - a) / 5e-4))
            dense.extend(a + (b - a) * u for u in np.linspace(0.0, 1.0, k, endpoint=False))
        dense = np.array(dense)[:: max(1, len(dense) // 900)]  # one command: <= ~1000 points
        self.st.send(
            "contour_propose",
            label="drawn contour",
            points=[[round(float(v), 6) for v in p] for p in dense],
            source="the page",
        )
        self._clicked = []

    def _show_contour(self, s: dict) -> None:
        c = s.get("contour") or {}
        if c.get("version") == getattr(self, "_contour_seen", None):
            return
        self._contour_seen = c.get("version")
        pend = c.get("pending")
        old = getattr(self, "_pending_node", None)
        if old is not None:
            old.remove()
            self._pending_node = None
        if pend:
            self._pending_node = self.server.scene.add_spline_catmull_rom(
                "/contour_pending",
                np.array(pend["points"]),
                closed=True,
                line_width=4.0,
                color=(240, 140, 0),
            )
            text = (
                f"**New contour** from {pend['source']}: {pend['length_mm']:.0f} mm long, plane "
                f"residual {pend['residual_mm']:.2f} mm (orange; the active one is blue). "
                "*Accept* makes it the tasks' plane and curve (the fixture must be off)."
            )
        else:
            text = "No new contour."
        drawn = getattr(self, "_drawn", None)
        if drawn is not None:
            drawn.remove()
            self._drawn = None
        for state in list(self._clients.values()):
            if "contour" in state:
                _set(state["contour"], "content", text)
