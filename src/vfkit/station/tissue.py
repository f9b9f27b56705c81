"""The live station's contours and tissue: a contour drawn on the page or loaded from
``vfkit specify``, checked off the loop and swapped in on the operator's accept; the
registered tissue surface the page's camera reports (``--tissue dome``), which the surface
laws follow; and the camera's status.

:class:`StationTissue` is one of the parts :class:`~vfkit.station.live.LiveStation` is
assembled from (its state is set by ``LiveStation.__init__``). Building a scene on a contour
runs in a thread of its own; the swap into the controller goes through the mode machine on
the loop thread (:meth:`~vfkit.station.commands.StationCommands.request`).
"""

from __future__ import annotations

import math
import threading

import numpy as np

#: A proposed contour's points must lie within this (m) of the task's centre (the PUMA 560
#: reaches about 0.9 m): points kilometres apart would make a contour of millions of samples.
CONTOUR_REACH = 1.0
#: What the station's tissue is: the seed's plane, or a dome seen by the simulated camera.
TISSUES = ("plane", "dome")


class StationTissue:
    """The station's contour and tissue commands (see the module docstring)."""

    def _cmd_contour_propose(self, c):
        pts = c.get("points")
        if not isinstance(pts, list) or len(pts) > 20_000:
            raise ValueError("'points' must be a list of at most 20,000 [x, y, z] (m)")
        source = str(c.get("source") or "the page")[:40]
        try:
            P = np.asarray(pts, dtype=float)
        except (TypeError, ValueError):
            raise ValueError("'points' must be a list of [x, y, z] (m)") from None
        if P.ndim != 2 or P.shape[1:] != (3,) or not np.isfinite(P).all():
            raise ValueError("'points' must be a list of [x, y, z] finite numbers (m)")
        far = float(np.max(np.linalg.norm(P - self.scene.task_plane.origin, axis=1), initial=0.0))
        if far > CONTOUR_REACH:
            raise ValueError(
                f"a drawn point lies {far:.2f} m from the task, beyond the {CONTOUR_REACH:g} m "
                "the arm reaches"
            )
        threading.Thread(  # the checks of vfkit specify, off the loop thread
            target=self._propose, args=(pts, source), name="contour", daemon=True
        ).start()

    def _cmd_contour_load(self, c):
        path = c.get("path")
        if not isinstance(path, str) or not path:
            raise ValueError(f"'path' must be a contour.json file, got {path!r}")

        def load() -> None:
            from vfkit.specify import load_contour

            try:
                self._stage(load_contour(path), f"file {path}")
            except ValueError as e:
                self.refuse("contour", str(e))

        threading.Thread(target=load, name="contour", daemon=True).start()

    def _propose(self, pts: list, source: str) -> None:
        from vfkit.specify import TraceError, trace_to_contour

        try:
            if self.surface is not None:  # drawn on the curved tissue: a contour on it
                from vfkit.specify.surface import trace_to_surface_contour

                contour, _ = trace_to_surface_contour(np.asarray(pts, dtype=float), self.surface)
            else:
                contour = trace_to_contour(np.asarray(pts, dtype=float))
        except (TraceError, ValueError, TypeError) as e:
            self.refuse("contour", f"from {source} refused: {e}")
            return
        self._stage(contour, source)

    def _stage(self, contour, source: str) -> None:
        """A checked contour waits for the operator's accept (the page shows it: at most
        150 of its points, prepared here, off the loop)."""
        step = max(1, -(-len(contour.points) // 150))  # ceil: at most 150 points
        self._pending_view = {
            "points": [[round(float(v), 5) for v in p] for p in contour.points[::step]],
            "source": source,
            "residual_mm": round(contour.residual_mm, 4),
            "length_mm": round(1e3 * contour.curve.length, 2),
            "origin": [float(v) for v in contour.origin],
            "normal": [float(v) for v in contour.normal],
            "surface": contour.surface,
        }
        self.pending_contour = (contour, source)
        self.contour_version += 1

    def _cmd_contour_reject(self, c):
        from vfkit.control.modes import Decision

        if self.pending_contour is None:
            return Decision(False, "no contour is waiting")
        self.pending_contour = None
        self.contour_version += 1
        return None

    def _cmd_contour_accept(self, c):
        from vfkit.control.modes import Decision

        if self.pending_contour is None:
            return Decision(False, "no contour is waiting")
        if self.ctrl.modes.fixture is not None:
            return Decision(
                False,
                f"switch the fixture {self.ctrl.modes.fixture!r} off before the contour changes",
            )
        contour, _ = self.pending_contour
        self._apply_contour(contour, self._pending_view)
        return None

    def _apply_contour(self, contour, view: dict, on_tissue: bool = False) -> None:
        """Build the tasks' scene on ``contour`` off the loop, then swap it in on the loop
        thread through the mode machine: refused if a fixture went on meanwhile, unless
        ``on_tissue`` (the first registration of the dome: the active task's fixture is
        switched off, the laws swapped for their surface versions, and it is switched on
        again, all within one request between two ticks)."""

        def build() -> None:
            from vfkit.specify import scene_with_contour

            try:
                scene = scene_with_contour(contour, self.scene)
                self._prepare(scene)
                for fx in scene.fixtures.values():
                    self.ctrl.warm_up(fx)
            except Exception as e:  # noqa: BLE001 - refused with the reason, never silent
                self.refuse("contour", f"{type(e).__name__}: {e}")
                if on_tissue:
                    self._surface_pending = False  # the next registration tries again
                return

            def swap():
                active = self.ctrl.modes.fixture
                if on_tissue and active is not None:
                    self.ctrl.fixture_off()
                d = self.ctrl.set_fixtures(scene.fixtures)  # refused if a fixture is on
                if on_tissue and active is not None and active in scene.fixtures:
                    back = self.ctrl.fixture_on(active)
                    if not back.ok:
                        self.refuse("fixture", f"{active!r} not restored: {back.reason}")
                if on_tissue:
                    self._surface_pending = False
                if d.ok:
                    self.scene, self.scene_path = scene, None
                    self._active_contour_view = view  # for the page's drawing
                    if on_tissue:
                        self._surface_scene = True
                    self._follow_surface()  # registrations that came during the build
                    self._gains = self._read_gains()
                    if self.pending_contour is not None and self.pending_contour[0] is contour:
                        self.pending_contour = None
                    self.contour_version += 1
                    self.scene_version += 1  # last: whoever waits on it sees the whole swap
                return d

            self.request("contour accept", swap)

        threading.Thread(target=build, name="contour-accept", daemon=True).start()

    def _follow_surface(self) -> None:
        """The newest registration to every surface law in the same frame (others, from a
        contour of another frame, keep theirs)."""
        s = self.surface
        if s is None:
            return
        for fx in self.scene.fixtures.values():
            f = getattr(fx, "surface", None)
            if (
                hasattr(fx, "set_surface")
                and f is not None
                and np.allclose(f.origin, s.origin)
                and np.allclose(f.E, s.E)
            ):
                fx.set_surface(s)

    #: The registered tissue's forbidden margin (m): the tool stays this far above it.
    TISSUE_MARGIN = 2e-3

    def _tissue_constraint(self, surf) -> None:
        """The registered tissue as the constraint ``tissue`` (a ForbiddenSurface: the tool
        no closer than 2 mm to it), declared at the first registration and following every
        one after. It starts off (the tasks trace on the tissue itself): the ``constraint``
        command switches it on, refused while the tool is below the surface."""
        from vfkit.fixtures.constraints import ForbiddenSurface

        layer = self.ctrl.constraints
        c = layer.constraints.get("tissue")
        if isinstance(c, ForbiddenSurface):
            c.set_surface(surf)
        elif c is None:  # (a scene's own constraint named "tissue" is left alone)
            layer.add("tissue", ForbiddenSurface(surf, self.TISSUE_MARGIN))

    def _cmd_surface(self, c):
        from vfkit.control.modes import Decision
        from vfkit.specify.surface import QuadricSurface

        if self.tissue != "dome":
            return Decision(False, "this station's tissue is a plane (vfkit station --tissue dome)")
        surf = QuadricSurface.from_json(
            c.get("surface") if isinstance(c.get("surface"), dict) else {}
        )
        if self.surface is not None and not (
            np.allclose(surf.origin, self.surface.origin) and np.allclose(surf.E, self.surface.E)
        ):
            raise ValueError("a re-registration must keep the first registration's frame")
        self.surface = surf
        self._follow_surface()  # the surface laws follow the tissue
        self._tissue_constraint(surf)
        if not self._surface_scene and not self._surface_pending:  # the tasks onto it
            self._surface_pending = True
            self._apply_surface_scene(surf)
        return None

    def _apply_surface_scene(self, surf) -> None:
        """The tasks on the registered tissue: the plane law on its tangent planes and a
        25 mm circle about the start point, lifted onto it, as the curve and contour."""
        from vfkit.specify import Contour

        top = np.asarray(self.scene.planes["table"].origin, dtype=float)
        th = np.linspace(0.0, 2 * math.pi, 400, endpoint=False)
        uv = surf.uv(top) + 0.025 * np.column_stack([np.cos(th), np.sin(th)])
        pts = surf.point(uv)
        contour = Contour(pts, surf.origin.copy(), surf.E[:, 2].copy(), 0.0, surface=surf.to_json())
        view = {
            "points": [[round(float(v), 5) for v in p] for p in pts[::3]],
            "source": "the registered tissue",
            "residual_mm": round(surf.residual_mm, 4),
            "length_mm": round(1e3 * contour.curve.length, 2),
            "origin": [float(v) for v in contour.origin],
            "normal": [float(v) for v in contour.normal],
            "surface": contour.surface,
        }
        self._apply_contour(contour, view, on_tissue=True)

    def _cmd_camera_report(self, c):
        rep = {}
        for k in ("target_hz", "achieved_hz", "residual_mm"):
            v = c.get(k)
            if k == "residual_mm" and v is None:
                rep[k] = None
                continue
            if not (isinstance(v, int | float) and not isinstance(v, bool)):
                raise ValueError(f"camera_report {k} must be a number, got {v!r}")
            if not (math.isfinite(v) and 0 <= v <= 1e6):
                raise ValueError(f"camera_report {k} must be finite, in [0, 1e6], got {v!r}")
            rep[k] = float(v)
        for k in ("frames", "registrations_failed", "points"):
            v = c.get(k, 0)
            if not (isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**53):
                raise ValueError(f"camera_report {k} must be a count, got {v!r}")
            rep[k] = v
        rep["registered"] = bool(c.get("registered") is True)
        err = c.get("error")
        rep["error"] = None if err is None else str(err)[:200]
        self.camera_status = rep
        return None
