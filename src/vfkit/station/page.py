"""The station's browser page (viser): 3D view, control panel, live plots, the browser
handle master and the simulated hand.

It runs in the page process (:mod:`vfkit.station.pageproc`) against a
:class:`~vfkit.station.pageproc.RemoteStation`: every control sends a command that the loop
carries out through the controller's mode machine (:meth:`LiveStation.execute`); a refused
command shows its reason on the page. Served offline from the installed ``viser`` package,
on 127.0.0.1 by default, behind :class:`~vfkit.station.webguard.PageGuard`: every request
and websocket is checked for its Host, Origin and token (the URL printed at start-up carries
it) before any byte of the scene is sent.

- **One controller**: the first tab to connect controls the station; every other tab is an
  observer that sees the station and has only the emergency stop, until it takes control
  (which disengages). Every command, the handle and the simulated hand are the controller's
  alone. The page's watchdog is the controller's own liveness: its websocket answers a ping
  every 0.1 s, and when its pong is older than :data:`CONTROLLER_LIVENESS` (1 s) the handle's
  heartbeat stops, so the station's watchdog trips whatever other tabs do.
- **The drive panel** at the top: a state banner (OBSERVER, NOT ENGAGED, ENGAGED, CLUTCHED,
  WATCHDOG TRIPPED / HANDLE JUMPED, FAULT / E-STOP, JOINT SPACE; pressing it does the
  recovery it names,
  :func:`_banner`), help, *Engage* (one fresh engage: release, then press; it reads
  *Disengage* while the station is engaged), the emergency stop, *Acknowledge*, *Clutch*,
  *Scale*, and the readouts in mm and N (:func:`_readouts`). Every control that the station
  can change on its own (fixture, master, admittance) shows the station's value; the last
  refusal is shown with its age until the next success.
- **The handle starts at the tool**: while not engaged it snaps back to the tool once let
  go; while engaged a grey line shows its offset from the tool.

- **Browser handle** (the master): a draggable gizmo at the tool. Its pose (robot frame,
  metres) is sent at ``heartbeat`` Hz (30 by default, the watchdog's ≥ 20 Hz) while a browser
  is connected, still or not, so a closed tab trips the watchdog after its timeout. The link
  spreads each step over its interval and low-passes it into a smooth 1 kHz command
  (:mod:`vfkit.teleop.master`).
- **Simulated hand** (hybrid admittance): a green gizmo above the tool. While admittance is
  on, dragging it pulls the tool tip with a spring (:data:`~vfkit.station.live.HAND_STIFFNESS`),
  the force the tool's force sensor measures and the admittance law turns into motion,
  filtered by the active fixture. "Release hand" lets go.
- **3D view**: the robot drawn from its URDF export (:func:`vfkit.robot.export.to_urdf`, read
  with ``yourdfpy``), the scene's planes and curves, the force vector, the tool's trace
  coloured by its deviation from the active fixture's geometry (green 0 → red ≥ 5 mm).
- **Plots** (2 Hz): deviation from the plane and the curve over the last 10 s; the loop's
  longest period per second and the missed deadlines.

:class:`StationPage` holds the page's state, its 3D view and the camera; it is assembled
from parts, one concern each: :mod:`~vfkit.station.page_clients` (the controlling tab, the
observers, the heartbeat and the fresh engage), :mod:`~vfkit.station.page_panel` (the
panel's folders and their refresh), :mod:`~vfkit.station.page_drawing` (drawing a contour).
:mod:`~vfkit.station.page_text` has the banner's and readouts' words and
:mod:`~vfkit.station.page_view` the constants, the robot view and the plots.
"""

from __future__ import annotations

import collections
import sys
import threading
import time

import numpy as np

from vfkit.station.page_clients import PageClients
from vfkit.station.page_drawing import PageDrawing
from vfkit.station.page_panel import PagePanel
from vfkit.station.page_text import (
    _banner,
    _help_text,
    _readouts,
    _recordings_text,
    _refusal_folder,
)
from vfkit.station.page_view import (
    CAMERA_PANEL,
    CONTROLLER_LIVENESS,
    DRAG_QUIET,
    DRAW_POINTS_MAX,
    DRAW_REACH,
    GHOST_RGB,
    HAND_OFFSET,
    OBSERVER_BANNER,
    OFFSET_SHOWN,
    RERANGE,
    TOOL_COLOURS,
    TRACE_PERIOD,
    TRACE_SAMPLES,
    VIEW_DIRECTION,
    VIEW_DISTANCE,
    Plots,
    RobotView,
    _ghost_ball,
    _moved,
    _nice,
    _no_share,
    _panel_pose,
    _plane_axes,
    _quat_wxyz,
    _quiet_shutdown,
    _set,
    describe_error,
    deviation_colours,
    draw_constraints,
    gap_summary,
    library_race,
    show_constraints_on,
)

#: What this module gives callers: the page, and its parts' names where they have always
#: been found (the constants, the view pieces, the banner and readouts' text).
__all__ = [
    "CAMERA_PANEL",
    "CONTROLLER_LIVENESS",
    "DRAW_POINTS_MAX",
    "DRAW_REACH",
    "HAND_OFFSET",
    "OBSERVER_BANNER",
    "RERANGE",
    "Plots",
    "RobotView",
    "StationPage",
    "_banner",
    "_help_text",
    "_quat_wxyz",
    "_readouts",
    "_recordings_text",
    "_refusal_folder",
    "deviation_colours",
    "gap_summary",
]


class StationPage(PageClients, PagePanel, PageDrawing):
    """A viser page on ``host:port`` for ``station`` (a RemoteStation)."""

    def __init__(
        self,
        station,
        host: str = "127.0.0.1",
        port: int = 8080,
        heartbeat: float = 30.0,
        view_rate: float = 20.0,
        plot_rate: float = 2.0,
        token: str | None = "new",
        allow_hosts: tuple[str, ...] = (),
    ) -> None:
        import viser

        from vfkit.station.webguard import PageGuard, new_token

        self.st = station
        # the heartbeat thread gets the interpreter back within 1 ms of asking (the view and
        # the websocket threads would otherwise keep it for the default 5 ms slices)
        sys.setswitchinterval(1e-3)
        self.token = new_token() if token == "new" else token
        self.guard = PageGuard(self.token, (host, *allow_hosts))
        self.guard.on_closed = self._on_connection_closed
        if port == 0:  # any free port (viser itself needs a number)
            import socket

            with socket.socket() as sock:
                sock.bind((host, 0))
                port = sock.getsockname()[1]
        with self.guard.installed():
            self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.port = self.server.get_port()
        # a wider panel for the drive panel's labels
        self.server.gui.configure_theme(control_width="large")
        # viser's share button would open a public tunnel through its relay: not a decision
        # for any tab to make (hiding the button crashes viser's client, so it does nothing)
        self.server.request_share_url = _no_share
        self.host = host
        self._stop = threading.Event()
        self._handle_pose: np.ndarray | None = None
        self._hand: np.ndarray | None = None  # the hand gizmo's position (m) while pulled
        self._engage = False
        self._engage_at = 0.0
        self._engage_seen = False
        self._clutch = False
        self._handle_moved_at = 0.0  # monotonic time of the controller's last handle move
        self._clients: dict[int, dict] = {}
        self._controller: int | None = None  # the controlling client's id
        self.controller_changes = 0
        self.errors: collections.deque = collections.deque(maxlen=100)  # view refresh errors
        # the heartbeat's record (:meth:`stats`): gaps between its passes and pong ages (s)
        self.beat_gaps: collections.deque = collections.deque(maxlen=200_000)
        self.pong_ages: collections.deque = collections.deque(maxlen=200_000)
        self.beats_withheld = 0
        self.library_races = 0  # viser's Event.set race, apart from the errors (library_race)
        self._lock = threading.Lock()
        self._trace = collections.deque(maxlen=TRACE_SAMPLES)  # (t, tip (3,), dev, d_pl, d_cv)
        self._loop = collections.deque(maxlen=int(10 * view_rate))  # (t, period max µs)
        self._t0 = time.monotonic()
        self._scene_version = station.status()["scene"]["version"]
        self._plots = Plots()
        self._plot_period = 1.0 / plot_rate
        self._tip_pos: np.ndarray | None = None
        self._q_drawn: np.ndarray | None = None  # the joint values the arm was last drawn at
        self._trace_sent: np.ndarray | None = None  # the tip when the trace was last sent
        self._trace_at = 0.0  # when the trace was last sent (monotonic s)
        self._readouts_at, self._readouts_text = 0.0, "…"
        self.camera = None  # the simulated camera over the dome (tissue "dome")
        self._camera_node = None
        self._view_before_drawing = None  # the controller's view while it draws on the image
        self._tissue_node = None
        self._draw_static()
        self.robot = RobotView(self.server.scene, station.arm)
        q0, _ = station.snapshot()
        self.robot.add_stylus(self.server.scene, q0, station.arm.fk(q0)[:3, 3])
        if getattr(station, "tissue", "plane") == "dome":
            from vfkit.station.camera import StationCamera
            from vfkit.vision.scene import VisionConfig

            top = tuple(float(x) for x in station.scene.planes["table"].origin)
            self.camera = StationCamera(  # the dome's top where the tasks start
                VisionConfig(rate_hz=station.camera_rate, top=top), tip=lambda: self._tip_pos
            )
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._threads = [
            threading.Thread(target=self._heartbeat, args=(heartbeat,), daemon=True),
            threading.Thread(target=self._view, args=(view_rate,), daemon=True),
        ]
        if self.camera is not None:
            self._threads.append(threading.Thread(target=self._camera_loop, daemon=True))
        for th in self._threads:
            th.start()

    # ------------------------------------------------------------------ the camera
    def _camera_loop(self, rate: float = 5.0) -> None:
        """Show the camera's frames (5 Hz to the browser), send its registration to the
        station when it changes and its status every second."""
        cam = self.camera
        sent = None
        next_report = 0.0
        while not self._stop.is_set():
            try:
                surf = cam.surface
                if surf is not None and (sent is None or _moved(sent, surf) > 2e-4):
                    self.st.send("surface", surface=surf.to_json())
                    if sent is None:
                        self._draw_tissue(surf)
                    sent = surf
                if time.monotonic() >= next_report:
                    self.st.send("camera_report", **cam.status())
                    next_report = time.monotonic() + 1.0
                img = cam.image
                if img is not None:
                    self._show_camera_image(img, cam.status())
            except Exception as e:  # noqa: BLE001 - kept, never raised
                self._keep_error(e, "camera view: ")
            self._stop.wait(1.0 / rate)

    def _show_camera_image(self, img: np.ndarray, status: dict) -> None:
        sc = self.server.scene
        if self._camera_node is None:
            top = np.asarray(self.st.scene.planes["table"].origin, dtype=float)
            self._camera_pose = _panel_pose(top)
            R, pos = self._camera_pose
            # viser draws an image's first row at the panel's -y: send it bottom row first,
            # so that it stands upright with its top row up (_panel_pixel maps clicks back)
            self._camera_node = sc.add_image(
                "/camera_view",
                img[::-1],
                render_width=CAMERA_PANEL[0],
                render_height=CAMERA_PANEL[1],
                format="jpeg",
                jpeg_quality=80,
                wxyz=tuple(_quat_wxyz(R)),
                position=tuple(pos),
            )
        else:
            self._camera_node.image = img[::-1]
        small = img[::2, ::2]
        text = (
            f"camera {status['target_hz']:g} Hz set, **{status['achieved_hz']:.1f} Hz** "
            f"achieved; {status['points']} grid points, residual "
            f"{status['residual_mm'] if status['residual_mm'] is not None else '-'} mm"
        )
        if status.get("error"):
            text += f" · {status['error']}"
        for state in list(self._clients.values()):
            if "camera_img" in state:
                state["camera_img"].image = small
                _set(state["camera_text"], "content", text)

    def _draw_tissue(self, surf) -> None:
        """The registered tissue as a mesh over the registered patch."""
        reg = self.camera.registration
        uv = surf.uv(reg.points)
        r = float(np.max(np.linalg.norm(uv - uv.mean(axis=0), axis=1)))
        n = 24
        a, b = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
        keep = a**2 + b**2 <= 1.0
        grid = uv.mean(axis=0) + r * np.column_stack([a.ravel(), b.ravel()])
        V = surf.point(grid) - 5e-4 * surf.normal(grid)  # just under: the trace shows above
        faces = []
        for i in range(n - 1):
            for j in range(n - 1):
                k = i * n + j
                if keep.ravel()[[k, k + 1, k + n, k + n + 1]].all():
                    faces += [[k, k + 1, k + n], [k + 1, k + n + 1, k + n]]
        self._tissue_node = self.server.scene.add_mesh_simple(
            "/tissue", V, np.array(faces), color=(220, 160, 150), opacity=0.85
        )

    # ------------------------------------------------------------------ the 3D scene
    def _draw_static(self) -> None:
        sc = self.server.scene
        self._draw_geometry()
        self._tip_colour = TOOL_COLOURS["idle"]
        self._tip = sc.add_icosphere("/tip", radius=0.005, color=self._tip_colour)
        # the commanded pose beside the tool: where the remote master asks it to be
        V, F = _ghost_ball()
        self._ghost = sc.add_mesh_simple("/ghost", V, F, color=GHOST_RGB, opacity=0.45)
        self._ghost.visible = False
        self._ghost_line = sc.add_line_segments(
            "/ghost_line", np.zeros((1, 2, 3)), colors=GHOST_RGB, line_width=2.0
        )
        self._ghost_line.visible = False
        self._ghost_shown: tuple | None = None
        self._offset_line = sc.add_line_segments(
            "/handle_offset", np.zeros((1, 2, 3)), colors=(120, 120, 120), line_width=2.0
        )
        self._force = sc.add_line_segments(
            "/force", np.zeros((1, 2, 3)), colors=(230, 120, 0), line_width=4.0
        )
        self._spring = sc.add_line_segments(
            "/hand_spring", np.zeros((1, 2, 3)), colors=(40, 170, 60), line_width=3.0
        )
        self._trace_lines = sc.add_line_segments(
            "/trace", np.zeros((1, 2, 3)), colors=(40, 200, 40), line_width=6.0
        )

    def _draw_geometry(self) -> None:
        sc = self.server.scene
        scene = self.st.scene
        self._geometry_nodes = []
        for name, plane in scene.planes.items():
            if getattr(self.st, "tissue", "plane") == "dome":  # its mesh is drawn, not a plane
                break
            h = sc.add_grid(
                f"/planes/{name}",
                width=0.3,
                height=0.3,
                cell_size=0.01,
                section_size=0.05,
                position=tuple(plane.origin),
                wxyz=tuple(_quat_wxyz(np.column_stack([*_plane_axes(plane), plane.normal]))),
            )
            self._geometry_nodes.append(h)
        lifted = getattr(self.st, "contour_points", None)
        for name, curve in scene.curves.items():
            h = sc.add_spline_catmull_rom(
                f"/curves/{name}",
                lifted if name == "circle" and lifted is not None else curve.points,
                closed=curve.closed,
                line_width=3.0,
                color=(30, 90, 200),
            )
            self._geometry_nodes.append(h)
        handles, self._constraint_nodes = draw_constraints(
            sc, getattr(self.st, "constraint_geometry", {})
        )
        self._geometry_nodes += handles
        self._constraints_shown = None  # coloured on or off by the next view update

    def _redraw_scene(self, path: str | None, contour: dict | None = None) -> None:
        """A new scene went live (a file, or an accepted contour): draw its geometry, rebuild
        every panel."""
        if contour is not None:
            self.st.set_contour(contour)
        else:
            self.st.load_scene(path)
        for h in self._geometry_nodes:
            h.remove()
        self._draw_geometry()
        for _cid, state in list(self._clients.items()):
            if "readouts" in state:
                observer = state.get("observer", False)
                self._reset_client(state)
                (self._build_observer if observer else self._build_panel)(state["client"])

    def _geometry(self, fixture: str | None):
        """(plane, curve, type) the deviations are measured against: the active fixture's,
        or the scene's first plane and curve when no fixture is on."""
        sc = self.st.scene
        g = self.st.fixture_geometry.get(fixture or "", {})
        plane = sc.planes.get(g.get("plane")) or next(iter(sc.planes.values()), None)
        curve = sc.curves.get(g.get("curve")) or next(iter(sc.curves.values()), None)
        return plane, curve, g.get("type")

    def _deviations(self, p: np.ndarray, fixture: str | None) -> tuple[float, float, float]:
        """(colour deviation, plane deviation, curve deviation) of tip p, metres. The colour
        deviation is from what the active fixture constrains: its plane, its curve, the
        outside of its contour, its point or its line."""
        plane, curve, kind = self._geometry(fixture)
        d_pl = abs(float(plane.signed_distance(p))) if plane is not None else 0.0
        if self.camera is not None and self.camera.surface is not None:
            d_pl = abs(self.camera.surface.closest_point(p)[2])  # the curved tissue
        d_cv = float(curve.closest_point(p).distance) if curve is not None else 0.0
        g = self.st.fixture_geometry.get(fixture or "", {})
        if kind == "point":
            return float(np.linalg.norm(p - np.asarray(g["target"]))), d_pl, d_cv
        if kind == "line":
            u = np.asarray(g["direction"], dtype=float)
            r = p - np.asarray(g["point"], dtype=float)
            u = u / np.linalg.norm(u)
            return float(np.linalg.norm(r - (r @ u) * u)), d_pl, d_cv
        if kind == "plane" or kind is None:
            return d_pl, d_pl, d_cv
        if kind in ("within", "within_unilateral") and curve is not None and plane is not None:
            try:
                inside = curve.signed_distance_in_plane(p, plane)
            except ValueError:
                inside = -d_cv
            outside = max(0.0, -inside)
            return max(outside, d_pl), d_pl, outside
        return max(d_cv, d_pl), d_pl, d_cv

    def _keep_error(self, e: BaseException, where: str = "") -> None:
        """Keep a refresh's exception (never raised: the page goes on), or count it when it
        is viser's known thread race (:func:`library_race`)."""
        if library_race(e):
            self.library_races += 1
        else:
            self.errors.append(where + describe_error(e))

    def _view(self, rate: float) -> None:
        period = 1.0 / rate
        next_plot = time.monotonic()
        while not self._stop.is_set():
            try:
                self._view_once(time.monotonic() >= next_plot)
            except Exception as e:  # a closing server, a client gone: kept, never raised
                self._keep_error(e)
            if time.monotonic() >= next_plot:
                next_plot = time.monotonic() + self._plot_period
            time.sleep(period)

    def _view_once(self, plot: bool) -> None:
        st = self.st
        q, f = st.snapshot()
        s = st.status()
        sc = s["scene"]
        if sc["version"] != self._scene_version and (sc["path"] or sc.get("contour")):
            self._scene_version = sc["version"]
            self._redraw_scene(sc["path"], sc.get("contour"))
        cons = s.get("constraints") or {}
        active = frozenset(cons.get("active", ()))
        if active != self._constraints_shown or plot:  # on in their colour with their
            show_constraints_on(self._constraint_nodes, active, cons)  # clearance, off grey
            self._constraints_shown = active
        T = st.arm.fk(q)
        tip = T[:3, 3]
        self._tip_pos = tip.copy()
        g = s.get("ghost")
        shown = None if g is None else tuple(round(x, 4) for x in (*g, *tip))
        if shown != self._ghost_shown:  # a message only when it moves (0.1 mm) or goes
            if g is not None:  # the ball where the master asks, a line from the tool to it
                self._ghost.position = tuple(g)
                self._ghost_line.points = np.array([[tip, np.asarray(g, dtype=float)]])
            self._ghost.visible = self._ghost_line.visible = g is not None
            self._ghost_shown = shown
        if self.camera is not None:
            self.camera.overlay = self._camera_overlay(s)
        if self._q_drawn is None or np.abs(q - self._q_drawn).max() > 1e-5:
            self.robot.update(q)  # a still arm is not redrawn (each link pose is a message)
            self._tip.position = tuple(tip)
            self._q_drawn = q.copy()
        fr = st.R @ np.asarray(f)  # master frame → robot frame for display
        self._force.points = np.array([[tip, tip + 0.01 * fr]])
        now = time.monotonic() - self._t0
        dev, d_pl, d_cv = self._deviations(tip, s["fixture"])
        self._trace.append((now, tip.copy(), dev, d_pl, d_cv))
        self._loop.append((now, s["loop"]["period_max_us_1s"]))
        last, due = self._trace_sent, time.monotonic() - self._trace_at >= TRACE_PERIOD
        moved = last is None or np.linalg.norm(tip - last) > 1e-4
        if len(self._trace) >= 2 and due and moved:  # a still tool's trace is not sent again
            self._trace_sent, self._trace_at = tip.copy(), time.monotonic()
            pts = np.array([x[1] for x in self._trace])
            d = np.array([x[2] for x in self._trace])
            self._trace_lines.points = np.stack([pts[:-1], pts[1:]], axis=1)
            c = deviation_colours(d[1:])
            self._trace_lines.colors = np.stack([c, c], axis=1)
        with self._lock:
            hand = self._hand
        if s["admittance"] and hand is not None:
            self._spring.points = np.array([[tip, hand]])
        else:
            self._spring.points = np.array([[tip, tip]])
            for state in list(self._clients.values()):
                g = state.get("hand")
                if g is not None:  # the hand rests above the tool until pulled
                    g.position = tuple(tip + HAND_OFFSET)
        for state in list(self._clients.values()):
            g = state.get("hand")
            if g is not None and g.visible != bool(s["admittance"]):
                g.visible = bool(s["admittance"])
        self._follow_tool(s, tip)
        self._refresh_panels(s, q, tip, d_pl, d_cv)
        self._show_contour(s)
        if plot and len(self._trace) >= 2:
            img = self._plot_image(s)
            for state in list(self._clients.values()):
                if "plot" in state:
                    state["plot"].image = img

    def _follow_tool(self, s: dict, tip: np.ndarray) -> None:
        """The handle starts at the tool: while not engaged and not being dragged, the
        controller's handle snaps back to the tool; while engaged, a grey line shows the
        offset between them (a clutch, a fixture holding the tool). The tool's sphere is
        coloured by the station's state."""
        with self._lock:
            state = self._clients.get(self._controller) if self._controller is not None else None
            engage = self._engage
            quiet = time.monotonic() - self._handle_moved_at > DRAG_QUIET
            pose = None if self._handle_pose is None else self._handle_pose[:3, 3].copy()
        g = None if state is None else state.get("handle_gizmo")
        if g is not None and not engage and not s["engaged"] and quiet and pose is not None:
            if np.linalg.norm(pose - tip) > 5e-4:
                g.position = tuple(float(v) for v in tip)
                with self._lock:
                    if self._handle_pose is not None and not self._engage:
                        self._handle_pose = self._handle_pose.copy()
                        self._handle_pose[:3, 3] = tip
                pose = tip
        apart = pose is not None and np.linalg.norm(pose - tip) > OFFSET_SHOWN
        seg = np.array([[tip, pose]]) if apart else np.array([[tip, tip]])
        self._offset_line.points = seg
        kind = _banner(s, engage)[2]
        colour = TOOL_COLOURS.get(kind, TOOL_COLOURS["idle"])
        if colour != self._tip_colour:
            self._tip.color = colour
            self._tip_colour = colour

    def _camera_overlay(self, s: dict) -> list:
        out = []
        act = self.st.contour_points if hasattr(self.st, "contour_points") else None
        if act is not None:
            out.append((act, (30, 90, 200)))
        pend = (s.get("contour") or {}).get("pending")
        if pend:
            out.append((np.array(pend["points"]), (240, 140, 0)))
        return out

    def _plot_image(self, s: dict) -> np.ndarray:
        tr = list(self._trace)
        lp = list(self._loop)
        return self._plots.render(
            [x[0] for x in tr],
            [x[3] for x in tr],
            [x[4] for x in tr],
            [x[0] for x in lp],
            [x[1] for x in lp],
            s["loop"]["missed"],
        )

    def stats(self) -> dict:
        """The heartbeat's own record: gaps between its passes (s; a pass that comes late
        was starved of the interpreter or the CPU), the controlling tab's pong ages (s) at
        each pass, and how many passes withheld the handle because that tab's websocket had
        not answered within :data:`CONTROLLER_LIVENESS`."""

        return {
            "beat_gaps_s": gap_summary(list(self.beat_gaps)),
            "pong_age_s": gap_summary(list(self.pong_ages)),
            "beats_withheld": self.beats_withheld,
            "library_races": self.library_races,
            "nice": _nice(),
            "handler_errors": list(self.guard.handler_errors)[-5:],
        }

    def _frame_task(self, client) -> None:
        """Aim ``client``'s view at the task: the scene's first curve (else its first plane,
        else the tool) from the operator's side, close enough that the task fills the
        middle of the view, the arm above it in context."""
        centre = self._task_centre()
        try:  # position first: setting it drags look_at along
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.position = tuple(centre + VIEW_DISTANCE * VIEW_DIRECTION)
            client.camera.look_at = tuple(centre)
        except Exception:  # noqa: BLE001 - a client gone already: nothing to aim
            pass

    def _task_centre(self) -> np.ndarray:
        sc = self.st.scene
        for curve in sc.curves.values():
            return np.asarray(curve.points, dtype=float).mean(axis=0)
        for plane in sc.planes.values():
            return np.asarray(plane.origin, dtype=float)
        q, _ = self.st.snapshot()
        return self.st.arm.fk(q)[:3, 3]

    def close(self) -> None:
        self._stop.set()
        if self.camera is not None:
            self.camera.close()
        _quiet_shutdown(self.server)
        self.server.stop()
