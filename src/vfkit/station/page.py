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
"""

from __future__ import annotations

import collections
import io
import sys
import threading
import time

import numpy as np

#: Trace length (samples at the view rate) and the deviation that colours it red (m).
TRACE_SAMPLES, TRACE_RED = 600, 0.005
#: Oldest pong (s) of the controlling tab's websocket for which its handle is still sent.
CONTROLLER_LIVENESS = 1.0
HAND_OFFSET = np.array([0.0, 0.0, 0.06])  # the hand gizmo's rest, above the tool (m)
#: The default view: from the operator's side (unit direction from the task), at this
#: distance (m) from the task's centre.
VIEW_DIRECTION = np.array([0.5, -0.4, 0.3]) / np.linalg.norm([0.5, -0.4, 0.3])
VIEW_DISTANCE = 0.45
#: A drawn point farther than this (m) from the task's centre is not kept (the PUMA 560
#: reaches about 0.9 m; a click near the plane's horizon lands kilometres out, and the
#: contour of such points would cost the page process memory in proportion to its length).
DRAW_REACH = 1.0
#: The most points one drawing keeps.
DRAW_POINTS_MAX = 2000
#: An engage the station has not reported after this long (s) is let go on the page.
ENGAGE_TIMEOUT = 2.0
#: How long (s) after the handle's last move the page takes the drag to be over: a handle
#: not engaged then snaps back to the tool.
DRAG_QUIET = 0.4
#: Seconds between updates of the readouts and of the trace: the view's other parts follow
#: at the view rate, these are the page's largest messages and nobody reads them faster.
READOUT_PERIOD, TRACE_PERIOD = 0.2, 0.1
#: The plots change a y-range at most once per this many seconds of their time.
RERANGE = 5.0
#: A handle farther than this (m) from the tool is drawn apart (the offset line) and said so.
OFFSET_SHOWN = 2e-3
#: Tool-sphere colours by the station's state.
TOOL_COLOURS = {
    "fault": (220, 30, 30),
    "engaged": (30, 170, 60),
    "clutched": (240, 170, 0),
    "tripped": (240, 120, 0),
    "idle": (60, 60, 60),
}
OBSERVER_BANNER = "OBSERVER — press to take control"


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    import pinocchio as pin

    q = pin.Quaternion(R)
    return np.array([q.w, q.x, q.y, q.z])


def deviation_colours(d: np.ndarray, red: float = TRACE_RED) -> np.ndarray:
    """RGB (n, 3) uint8 for deviations d (n,) m: green at 0, yellow at red/2, red at ≥ red."""
    x = np.clip(np.asarray(d, dtype=float) / red, 0.0, 1.0)
    r = np.clip(2.0 * x, 0.0, 1.0)
    g = np.clip(2.0 * (1.0 - x), 0.0, 1.0)
    return (np.column_stack([r, g, np.zeros_like(x)]) * 220).astype(np.uint8)


class RobotView:
    """The arm drawn from its URDF export: one scene frame per link, moved by the URDF's
    own forward kinematics (yourdfpy), meshes added once."""

    def __init__(self, scene, arm, root: str = "/robot") -> None:
        import yourdfpy

        from vfkit.robot.export import to_urdf

        self.urdf = yourdfpy.URDF.load(io.StringIO(to_urdf(arm)))
        self.root = root
        g = self.urdf.scene.graph
        self.frames: dict[str, object] = {}
        for node in g.nodes_geometry:
            link = g.transforms.parents[node]
            if link not in self.frames:
                self.frames[link] = scene.add_frame(f"{root}/{link}", show_axes=False)
            mesh = self.urdf.scene.geometry[node].copy()
            mesh.apply_transform(self.urdf.get_transform(node, link))
            scene.add_mesh_simple(
                f"{root}/{link}/{node}",
                np.asarray(mesh.vertices, dtype=np.float32),
                np.asarray(mesh.faces, dtype=np.uint32),
                color=(150, 155, 165),
            )

    def add_stylus(self, scene, q: np.ndarray, tip: np.ndarray, radius: float = 0.003) -> None:
        """Draw the tool's stylus: a rod from the last link's origin to the tool tip ``tip``
        (3,) m, the tool model's tip at joint values ``q`` (6,) rad, fixed to the last link."""
        import trimesh

        last = list(self.frames)[-1]
        T = self.poses(q)[last]
        end = np.linalg.solve(T, np.append(np.asarray(tip, dtype=float), 1.0))[:3]
        if np.linalg.norm(end) < 1e-3:
            return  # the tip is at the flange: no stylus to draw
        rod = trimesh.creation.cylinder(radius=radius, segment=np.array([np.zeros(3), end]))
        scene.add_mesh_simple(
            f"{self.root}/{last}/stylus",
            np.asarray(rod.vertices, dtype=np.float32),
            np.asarray(rod.faces, dtype=np.uint32),
            color=(70, 70, 80),
        )

    def poses(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """Each drawn link's 4×4 pose in the base frame at joint values q (6,) rad."""
        self.urdf.update_cfg(np.asarray(q, dtype=float))
        return {link: self.urdf.get_transform(link) for link in self.frames}

    def update(self, q: np.ndarray) -> None:
        for link, T in self.poses(q).items():
            fr = self.frames[link]
            fr.position = tuple(T[:3, 3])
            fr.wxyz = tuple(_quat_wxyz(T[:3, :3]))


class Plots:
    """The page's live plots, drawn with matplotlib (Agg) into an image.

    Cheap enough to share the page process with the handle's heartbeat: the axes, ticks and
    labels are drawn once and kept (time runs from −10 s to now on a fixed axis; a y-range
    follows the window's largest value in 1-2-5 steps, at most once per :data:`RERANGE` s
    of the plots' time, a line above it leaving at the top meanwhile), each frame restores
    that background and draws the three lines over it. A full redraw holds the page
    process's interpreter for 100 ms and more under load: redrawn whenever a noisy loop
    period stepped its range, it took half the interpreter's time and starved the heartbeat
    (``vfkit soak --page``)."""

    def __init__(self, seconds: float = 10.0) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.fig = Figure(figsize=(4.0, 3.4), dpi=80)
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax_d, self.ax_t = self.fig.subplots(2, 1)
        self.seconds = seconds
        kw = {"animated": True}
        (self.l_plane,) = self.ax_d.plot([], [], label="plane", color="tab:blue", **kw)
        (self.l_curve,) = self.ax_d.plot([], [], label="curve", color="tab:orange", **kw)
        self.ax_d.set_ylabel("deviation (mm)")
        self.ax_d.legend(loc="upper left", fontsize=7)
        (self.l_period,) = self.ax_t.plot([], [], color="tab:purple", **kw)
        self.ax_t.axhline(1.1, color="grey", lw=0.8, ls="--")
        self.ax_t.set_ylabel("longest period (ms)")
        self.ax_t.set_xlabel("time (s, 0 = now)")
        for ax in (self.ax_d, self.ax_t):
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
            ax.set_xlim(-seconds, 0.0)
        self._top = {self.ax_d: 0.0, self.ax_t: 0.0}
        self._floor = {self.ax_d: 1.0, self.ax_t: 2.0}  # the least y-range (mm, ms)
        self._set_top(self.ax_d, 0.0)
        self._set_top(self.ax_t, 0.0)
        self.fig.tight_layout()
        self._background = None
        self._ranged_at = -np.inf  # the plots' time (s) of the last change of a y-range

    def _set_top(self, ax, need: float) -> bool:
        """Set ``ax``'s y-range to the smallest 1-2-5 step ≥ ``need`` (the largest value in
        the window) — at once when it grows, only once ``need`` is below 40 % of it when it
        shrinks, so a value near a step does not redraw every frame; True if that changed
        it (the kept background is then redrawn)."""
        e = 10.0 ** np.floor(np.log10(max(need, 1e-3)))
        top = next(m * e for m in (1.0, 2.0, 5.0, 10.0) if m * e >= max(need, 1e-3))
        top = max(top, self._floor[ax])
        now = self._top[ax]
        if top == now or (now > top and need > 0.4 * now):  # shrinks only with a margin
            return False
        self._top[ax] = top
        ax.set_ylim(0.0, top)
        return True

    def render(self, t, d_plane, d_curve, t_loop, period, missed: int = 0) -> np.ndarray:
        """RGB image (h, w, 3) uint8 of the plots; times in s, deviations in m, periods in
        µs (``missed`` is shown by the readouts, not here)."""
        t = np.asarray(t, dtype=float)
        end = float(t[-1]) if t.size else 0.0
        dp, dc = 1e3 * np.asarray(d_plane, dtype=float), 1e3 * np.asarray(d_curve, dtype=float)
        tl, pm = np.asarray(t_loop, dtype=float), 1e-3 * np.asarray(period, dtype=float)
        keep, keep_l = t >= end - self.seconds, tl >= end - self.seconds
        dev = np.concatenate([dp[keep], dc[keep]])
        grew = False
        if end - self._ranged_at >= RERANGE:
            grew = self._set_top(self.ax_d, float(np.nanmax(dev)) if dev.size else 0.0)
            need = float(np.nanmax(pm[keep_l])) if keep_l.any() else 0.0
            grew |= self._set_top(self.ax_t, need)
            if grew:
                self._ranged_at = end
        if grew or self._background is None:
            for line in (self.l_plane, self.l_curve, self.l_period):
                line.set_data([], [])
            self.canvas.draw()
            self._background = self.canvas.copy_from_bbox(self.fig.bbox)
        self.canvas.restore_region(self._background)
        self.l_plane.set_data(t[keep] - end, dp[keep])
        self.l_curve.set_data(t[keep] - end, dc[keep])
        self.l_period.set_data(tl[keep_l] - end, pm[keep_l])
        self.ax_d.draw_artist(self.l_plane)
        self.ax_d.draw_artist(self.l_curve)
        self.ax_t.draw_artist(self.l_period)
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()


def gap_summary(xs) -> dict:
    """Count, p50, p99 and max of durations ``xs`` (s; non-finite ones left out), and how
    many exceed the page master's hold (0.25 s) and its watchdog (1 s)."""
    a = np.asarray(xs, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"n": 0}
    return {
        "n": int(a.size),
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "over_0.25": int((a > 0.25).sum()),
        "over_1": int((a > 1.0).sum()),
    }


def _nice() -> int | None:
    """This thread's nice value (the page process's, raised at its start where allowed)."""
    import os

    try:
        return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    except (AttributeError, OSError):
        return None


class StationPage:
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
                self.errors.append(f"camera view: {type(e).__name__}: {e}")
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
                state["camera_text"].content = text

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

    def _task_centre(self) -> np.ndarray:
        return np.asarray(self.st.scene.task_plane.origin, dtype=float)

    def _within_reach(self, p: np.ndarray) -> bool:
        """Whether a drawn point (3,) m is finite and within :data:`DRAW_REACH` of the task's
        centre (a click near the plane's horizon lands kilometres out)."""
        p = np.asarray(p, dtype=float)
        return bool(np.isfinite(p).all() and np.linalg.norm(p - self._task_centre()) <= DRAW_REACH)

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

    # ------------------------------------------------------------------ the 3D scene
    def _draw_static(self) -> None:
        sc = self.server.scene
        self._draw_geometry()
        self._tip_colour = TOOL_COLOURS["idle"]
        self._tip = sc.add_icosphere("/tip", radius=0.005, color=self._tip_colour)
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

    def _view(self, rate: float) -> None:
        period = 1.0 / rate
        next_plot = time.monotonic()
        while not self._stop.is_set():
            try:
                self._view_once(time.monotonic() >= next_plot)
            except Exception as e:  # a closing server, a client gone: kept, never raised
                self.errors.append(f"{type(e).__name__}: {e}")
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
        T = st.arm.fk(q)
        tip = T[:3, 3]
        self._tip_pos = tip.copy()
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

    # ------------------------------------------------------------------- the master
    def _controller_pong_age(self) -> float:
        """Seconds since the controlling tab's websocket last answered a ping (inf without
        one; caller holds the lock)."""
        state = self._clients.get(self._controller) if self._controller is not None else None
        conn = None if state is None else state.get("conn")
        return float("inf") if conn is None else self.guard.pong_age(conn)

    def _controller_live(self) -> bool:
        """Whether the controlling tab's websocket answered a ping recently (caller holds
        the lock)."""
        return self._controller_pong_age() < CONTROLLER_LIVENESS

    def stats(self) -> dict:
        """The heartbeat's own record: gaps between its passes (s; a pass that comes late
        was starved of the interpreter or the CPU), the controlling tab's pong ages (s) at
        each pass, and how many passes withheld the handle because that tab's websocket had
        not answered within :data:`CONTROLLER_LIVENESS`."""

        return {
            "beat_gaps_s": gap_summary(list(self.beat_gaps)),
            "pong_age_s": gap_summary(list(self.pong_ages)),
            "beats_withheld": self.beats_withheld,
            "nice": _nice(),
            "handler_errors": list(self.guard.handler_errors)[-5:],
        }

    def _heartbeat(self, rate: float) -> None:
        period = 1.0 / rate
        last = None
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                pose = None if self._handle_pose is None else self._handle_pose.copy()
                hand = None if self._hand is None else self._hand.copy()
                live = self._controller_live()
                age = self._controller_pong_age()
            if last is not None:
                self.beat_gaps.append(now - last)
            last = now
            if self._controller is not None:
                self.pong_ages.append(age)
                if not live:
                    self.beats_withheld += 1
            try:
                mine = self.st.status()["master"] in ("page", "any")
                if pose is not None and live and mine:
                    self.st.push_pose(pose, self._engage, self._clutch)
                if hand is not None and live and self.st.status()["admittance"]:
                    self.st.send("hand", position=[float(x) for x in hand - HAND_OFFSET])
            except Exception as e:  # noqa: BLE001 - a full ring, a closing channel: kept
                self.errors.append(f"{type(e).__name__}: {e}")
            time.sleep(period)

    # -------------------------------------------------------------------- the panel
    def _on_connect(self, client) -> None:
        conn = self.guard.connection_of(client.client_id)  # its handshake passed the guard
        if conn is None:
            return  # gone already
        with self._lock:
            self._clients[client.client_id] = {"client": client, "conn": conn}
            control = self._controller is None
            if control:
                self._controller = client.client_id
        if control:
            self._announce_controller()
            self._build_panel(client)
        else:
            self._build_observer(client)

    def _announce_controller(self) -> None:
        """Tell the station who controls the page: a change is a transition (disengage)."""
        self.controller_changes += 1
        if not self._stop.is_set():  # a page closing has no station to tell any more
            self.st.send("controller", client=self._controller)

    def is_controller(self, client_id: int) -> bool:
        with self._lock:
            return client_id == self._controller

    def _only_controller(self, client_id: int, fn):
        """A callback that runs ``fn(event)`` only for the controlling client."""

        def callback(e) -> None:
            if self.is_controller(client_id):
                fn(e)

        return callback

    def _build_observer(self, client) -> None:
        """An observer's panel: the banner (press it to take control), the readouts and the
        emergency stop."""
        gui = client.gui
        state = self._clients.get(client.client_id)
        if state is None:
            return
        banner = gui.add_button(OBSERVER_BANNER, color="blue")
        gui.add_markdown(
            "Another tab controls the station: you see it and can stop it. *Take control* "
            "disengages the other tab."
        )
        estop = gui.add_button("Emergency stop", color="red")
        readouts = gui.add_markdown("…")
        refused = gui.add_markdown("")
        state.update(banner=banner, readouts=readouts, refused=refused, observer=True)
        estop.on_click(lambda _e: self.st.send("estop", label="emergency stop (observer)"))
        banner.on_click(lambda _e: self.take_control(client.client_id))

    def take_control(self, client_id: int) -> None:
        """Client ``client_id`` becomes the controller; the previous one an observer. The
        station disengages (a change of controlling client)."""
        with self._lock:
            new = self._clients.get(client_id)
            if new is None or client_id == self._controller:
                return
            old = self._clients.get(self._controller) if self._controller is not None else None
            self._controller = client_id
            self._engage = False
            self._clutch = False  # the new controller's box starts unticked: so does this
            self._handle_pose = None
            self._hand = None
            self._view_before_drawing = None  # the old controller's view is not the new one's
        self._announce_controller()
        if old is not None:
            self._reset_client(old)
            self._build_observer(old["client"])
        self._reset_client(new)
        self._build_panel(new["client"])

    def _reset_client(self, state: dict) -> None:
        for key in ("handle_gizmo", "hand"):
            g = state.pop(key, None)
            if g is not None:
                try:
                    g.remove()
                except Exception:  # noqa: BLE001 - a client gone already
                    pass
        keep = {"client": state["client"], "conn": state.get("conn")}
        state.clear()
        state.update(keep)
        try:
            keep["client"].gui.reset()
        except Exception:  # noqa: BLE001 - a client gone already
            pass

    def _forget_client(self, client_id: int) -> None:
        with self._lock:
            gone = self._clients.pop(client_id, None)
            was = client_id == self._controller
            if was:
                self._controller = None  # the heartbeat stops: the station's watchdog trips
                self._engage = False
                self._clutch = False
                self._handle_pose = None
                self._hand = None
                self._view_before_drawing = None
        if gone is not None and was:
            self._announce_controller()

    def _on_disconnect(self, client) -> None:
        self._forget_client(client.client_id)

    def _on_connection_closed(self, connection) -> None:
        """The guard's word that a websocket ended, however it ended (viser's own
        disconnect callback is not called for every end)."""
        with self._lock:
            ids = [cid for cid, st in self._clients.items() if st.get("conn") is connection]
        for cid in ids:
            self._forget_client(cid)

    def _engage_fresh(self) -> None:
        """One fresh engage: a released sample, then pressed (the station needs the edge)."""
        with self._lock:
            pose = None if self._handle_pose is None else self._handle_pose.copy()
            self._engage = False
        if pose is not None:
            self.st.push_pose(pose, False, self._clutch)
        with self._lock:
            self._engage = True
            self._engage_at = time.monotonic()
            self._engage_seen = False  # set once the station reports the engagement

    def _disengage(self) -> None:
        with self._lock:
            self._engage = False

    def _follow_engagement(self, s: dict) -> None:
        """Keep the page's engage intent true to the station: once the station has reported
        the engagement, a station-side end of it (a watchdog trip, a fault, any transition)
        lets go here too, so the button, the banner and the handle say what is so, and one
        press engages afresh. An engage the station never took lets go after
        :data:`ENGAGE_TIMEOUT`."""
        with self._lock:
            if not self._engage:
                return
            on = bool(s["engaged"] or s.get("clutched"))
            if on:
                self._engage_seen = True
            elif self._engage_seen or time.monotonic() - self._engage_at > ENGAGE_TIMEOUT:
                self._engage = False

    def _banner_action(self, st) -> None:
        """What the controller's banner does when pressed: the recovery it names."""
        s = self.st.status()
        kind = _banner(s, self._engage)[2]
        if kind == "fault":
            st.send("ack", label="acknowledge")
        elif kind == "motors":
            st.send("motors_on", label="motors on")
        elif kind == "task":
            st.send("task_space", label="task space")
        elif kind in ("idle", "tripped"):
            self._engage_fresh()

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

    def _build_panel(self, client) -> None:
        cid = client.client_id
        st, gui = _ControllerOnly(self, cid), client.gui
        state = self._clients.get(cid)
        if state is None:
            return
        s = st.status()
        # the drive panel: what a first run needs, at the top
        banner = gui.add_button("…", color="gray")
        help_md = gui.add_markdown(_help_text(s))
        engage = gui.add_button("Engage", color="green")
        estop = gui.add_button("Emergency stop", color="red")
        ack = gui.add_button("Acknowledge")
        clutch = gui.add_checkbox(
            "Clutch", False, hint="held: the tool stays while you move the handle back"
        )
        scale = gui.add_number(
            "Scale",
            initial_value=1.0,
            min=0.05,
            max=10.0,
            step=0.05,
            hint="tool motion per handle motion",
        )
        readouts = gui.add_markdown("…")
        refused = gui.add_markdown("")
        state.update(
            banner=banner,
            help=help_md,
            engage_button=engage,
            readouts=readouts,
            refused=refused,
            refused_seen=s["refused_total"],
            outcome_seen=s["outcome"]["seq"],
            refusal_at=None,
        )
        if s.get("study") is not None:  # vfkit study --live: the next trial's prompt
            with gui.add_folder("Study"):
                state["study"] = gui.add_markdown("…")
                start_trial = gui.add_button("Start trial", color="green")
                abort_trial = gui.add_button("Abort trial")
            start_trial.on_click(lambda _e: st.send("trial_start", label="start trial"))
            abort_trial.on_click(lambda _e: st.send("trial_abort", label="abort trial"))
        with gui.add_folder("Task select"):
            task = gui.add_button("Task space")
            joint = gui.add_button("Joint space")
            motors = gui.add_button("Motors on")
            motors_off = gui.add_button("Motors off")
        with gui.add_folder("Virtual fixture"):
            names = ["off", *s["gains"]]
            fx = gui.add_dropdown("Fixture", names, initial_value=s["fixture"] or "off")
            apply_fx = gui.add_button("Apply fixture")
        state.update(fixture_dropdown=fx, fixture_shown=s["fixture"] or "off")
        with gui.add_folder("View"):
            frame = gui.add_button("Frame task", hint="aim the view at the task and the tool")
            show_trace = gui.add_checkbox("Show trace", True)
            clear_trace = gui.add_button("Clear trace")
        with gui.add_folder("Plots"):
            state["plot"] = gui.add_image(np.full((272, 320, 3), 255, np.uint8), format="png")
        with gui.add_folder("Joint space", expand_by_default=False):
            q_now, _ = st.snapshot()
            targets = [
                gui.add_number(
                    f"q{i + 1} (deg)",
                    initial_value=round(float(np.degrees(q_now[i])), 2),
                    min=float(np.degrees(st.q_min[i])),
                    max=float(np.degrees(st.q_max[i])),
                    step=0.1,
                )
                for i in range(6)
            ]
            go = gui.add_button("Go (quintic)")
        # a target the operator has not edited follows the arm, so "Go" never moves a joint
        # nobody asked to move; an edited one holds until the move is requested
        edited = [False] * 6
        shown = [float(b.value) for b in targets]  # what the page last wrote into each box
        state.update(targets=targets, edited=edited, targets_shown=shown)
        for i, b in enumerate(targets):

            def mark(_e, i=i, b=b) -> None:
                if float(b.value) != shown[i]:  # the operator's edit, not the page's refresh
                    edited[i] = True

            b.on_update(mark)
        with gui.add_folder("Motors and gravity", expand_by_default=False):
            motor_boxes = [gui.add_checkbox(f"Motor {i + 1}", True) for i in range(6)]
            apply_motors = gui.add_button("Apply motor enables")
            gravity = gui.add_checkbox("Gravity compensation", False)
        with gui.add_folder("Hybrid admittance (simulated hand)", expand_by_default=False):
            admittance = gui.add_checkbox("Hybrid admittance", bool(s["admittance"]))
            state.update(admittance_box=admittance, admittance_shown=bool(s["admittance"]))
            release = gui.add_button("Release hand")
            gui.add_markdown("Drag the green gizmo above the tool to push the arm.")
        near: dict = {}  # folder → its own refusal line (the last refusal of what it holds)
        state["near"] = near
        gain_inputs = []
        for fx_name, gains in s["gains"].items():
            with gui.add_folder(f"Gains: {fx_name}", expand_by_default=False):
                for g, value in gains.items():
                    if value is None:
                        continue  # an unbounded activation distance: edited in the scene
                    box = gui.add_number(g, initial_value=float(value), step=1e-4)
                    gain_inputs.append((fx_name, g, box))
                    box.on_update(self._only_controller(cid, self._gain_callback(fx_name, g, box)))
                near[f"gain {fx_name}"] = gui.add_markdown("")
        state["gains"] = gain_inputs
        with gui.add_folder("Scene", expand_by_default=False):
            scene_path = gui.add_text("Scene file (.toml)", initial_value="")
            load = gui.add_button("Load scene")
            near["scene"] = gui.add_markdown("")
        if self.camera is not None:
            with gui.add_folder("Camera", expand_by_default=True):
                state["camera_text"] = gui.add_markdown("camera: calibrating…")
                state["camera_img"] = gui.add_image(
                    np.full((240, 320, 3), 90, dtype=np.uint8), format="jpeg"
                )
        with gui.add_folder("Contour (draw the region)", expand_by_default=False):
            state["contour"] = gui.add_markdown("No new contour.")
            near["contour"] = gui.add_markdown("")
            draw = gui.add_button(
                "Draw on the tissue" if self.camera is not None else "Draw on the plane"
            )
            finish = gui.add_button("Finish drawing")
            contour_path = gui.add_text("Contour file (.json)", initial_value="")
            load_contour = gui.add_button("Load contour")
            accept = gui.add_button("Accept new contour", color="green")
            reject = gui.add_button("Reject new contour")
        draw.on_click(self._only_controller(cid, lambda _e: self._start_drawing()))
        finish.on_click(self._only_controller(cid, lambda _e: self._finish_drawing()))
        load_contour.on_click(
            lambda _e: st.send("contour_load", label="load contour", path=contour_path.value)
        )
        accept.on_click(lambda _e: st.send("contour_accept", label="accept contour"))
        reject.on_click(lambda _e: st.send("contour_reject", label="reject contour"))
        with gui.add_folder("Master", expand_by_default=False):
            source = gui.add_dropdown(
                "Master device",
                ("page", "igtl", "device", "any"),
                initial_value=s["master"],
                hint="page: the browser handle; igtl: OpenIGTLink; device: the station's "
                "keyboard, gamepad or SpaceMouse; any: whichever sends",
            )
            apply_source = gui.add_button("Use this master")
        state.update(source_dropdown=source, source_shown=s["master"])
        with gui.add_folder("Trial recording", expand_by_default=False):
            rec_path = gui.add_text(
                "File (.parquet)",
                initial_value="out/trial-{time}.parquet",
                hint="{time} becomes the time Record is pressed; the folder is created",
            )
            rec = gui.add_button("Record")
            rec_stop = gui.add_button("Stop recording")
            state["recordings"] = gui.add_markdown("No recordings yet.")
            state["record_button"] = rec
            near["record"] = gui.add_markdown("")

        @show_trace.on_update
        def _(_e) -> None:
            self._trace_lines.visible = bool(show_trace.value)

        @clear_trace.on_click
        def _(_e) -> None:
            self._trace.clear()
            self._trace_sent = None
            self._trace_lines.points = np.zeros((1, 2, 3))

        def send(cmd: str, label: str | None = None, **args):
            return lambda _e: st.send(cmd, **({"label": label} if label else {}), **args)

        estop.on_click(send("estop", "emergency stop"))
        ack.on_click(send("ack", "acknowledge"))
        task.on_click(send("task_space", "task space"))
        joint.on_click(send("joint_space", "joint space"))
        motors.on_click(send("motors_on", "motors on"))
        motors_off.on_click(send("motors_off", "motors off"))
        apply_source.on_click(lambda _e: st.send("master", source=source.value))
        release.on_click(self._only_controller(cid, lambda _e: self._release_hand()))
        rec_stop.on_click(send("record_stop", "stop recording"))
        rec.on_click(lambda _e: st.send("record_start", label="record", path=rec_path.value))
        load.on_click(lambda _e: st.send("load_scene", label="load scene", path=scene_path.value))
        scale.on_update(lambda _e: st.send("scale", value=float(scale.value)))

        @go.on_click
        def _(_e) -> None:
            wanted = {
                str(i): float(np.radians(float(b.value)))
                for i, b in enumerate(targets)
                if edited[i]
            }
            edited[:] = [False] * 6
            if wanted:
                st.send("move_joints", label="joint move", targets=wanted)

        @apply_motors.on_click
        def _(_e) -> None:
            st.send("motor_enables", on=[bool(b.value) for b in motor_boxes])

        gravity.on_update(lambda _e: st.send("gravity", on=bool(gravity.value)))

        @admittance.on_update
        def _(e) -> None:
            if e.client_id is None:
                return  # the page showing the station's value, not the operator's click
            st.send("admittance", on=bool(admittance.value))
            if not admittance.value:
                self._release_hand()

        @apply_fx.on_click
        def _(_e) -> None:
            name = None if fx.value == "off" else fx.value
            st.send("fixture", label=f"fixture {fx.value}", name=name)

        @engage.on_click
        def _(_e) -> None:
            if not self.is_controller(cid):
                return
            if engage.label == "Disengage":
                self._disengage()
            else:
                self._engage_fresh()

        banner.on_click(self._only_controller(cid, lambda _e: self._banner_action(st)))
        frame.on_click(lambda _e: self._frame_task(client))

        @clutch.on_update
        def _(_e) -> None:
            if self.is_controller(cid):
                self._clutch = bool(clutch.value)

        q, _ = st.snapshot()
        T = st.arm.fk(q)
        self._frame_task(client)
        handle = client.scene.add_transform_controls(
            "/handle",
            scale=0.12,
            position=tuple(T[:3, 3]),
            wxyz=tuple(_quat_wxyz(T[:3, :3])),
            disable_rotations=True,  # translation only: the tool's orientation is held
        )
        hand = client.scene.add_transform_controls(
            "/hand",
            scale=0.06,
            line_width=1.5,
            position=tuple(T[:3, 3] + HAND_OFFSET),
            disable_rotations=True,
            visible=bool(s["admittance"]),  # shown while hybrid admittance is on
        )
        state["hand"] = hand
        state["handle_gizmo"] = handle
        with self._lock:
            self._handle_pose = T.copy()
        R0 = T[:3, :3].copy()  # the handle's orientation: the page offers no rotation

        @handle.on_update
        def _(_e) -> None:
            P = np.eye(4)
            P[:3, :3] = R0  # a rotation in a handle message was not made on this page
            P[:3, 3] = handle.position
            with self._lock:
                if cid == self._controller:
                    self._handle_pose = P
                    self._handle_moved_at = time.monotonic()

        @hand.on_update
        def _(_e) -> None:
            if self.is_controller(cid) and st.status()["admittance"]:
                with self._lock:
                    self._hand = np.array(hand.position, dtype=float)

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
                    f"Drawing: that click landed {np.linalg.norm(p - self._task_centre()):.1f} m "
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
            state["contour"].content = text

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
                state["contour"].content = text

    def _release_hand(self) -> None:
        with self._lock:
            self._hand = None
        self.st.send("hand", position=None)

    def _gain_callback(self, fx_name: str, gain: str, box):
        """A gain edit, validated by the fixture in the loop; a refused value is reported
        with its reason and the box shows the law's value again."""

        def on_update(_e) -> None:
            value = float(box.value)
            if value == self.st.status()["gains"].get(fx_name, {}).get(gain):
                return
            self.st.send(
                "gain", label=f"gain {fx_name}.{gain}", fixture=fx_name, gain=gain, value=value
            )

        return on_update

    def _refresh_panels(self, s: dict, q: np.ndarray, tip: np.ndarray, d_pl, d_cv) -> None:
        """Every panel shows the station's state of this status update: the banner, the
        engage button, the dropdowns and boxes the station changes, the readouts, the last
        refusal (with its age, cleared by the next success)."""
        self._follow_engagement(s)
        with self._lock:
            engage = self._engage
            dragging = time.monotonic() - self._handle_moved_at < DRAG_QUIET
        label, colour, kind = _banner(s, engage, dragging)
        engaged = engage and (s["engaged"] or s.get("clutched"))
        with self._lock:
            pose = None if self._handle_pose is None else self._handle_pose[:3, 3].copy()
        offset = None if pose is None else float(np.linalg.norm(pose - tip))
        now = time.monotonic()
        if now - self._readouts_at >= READOUT_PERIOD:  # a person reads a few times a second
            self._readouts_at = now
            self._readouts_text = _readouts(s, tip, d_pl, d_cv, offset)
        text = self._readouts_text
        q_deg = np.round(np.degrees(q), 2)
        for state in list(self._clients.values()):
            if "readouts" not in state:
                continue
            _set(state["readouts"], "content", text)
            if not state.get("observer"):
                _set(state["banner"], "label", label)
                _set(state["banner"], "color", colour)
                _set(state["engage_button"], "label", "Disengage" if engaged else "Engage")
                _set(state["engage_button"], "color", "gray" if engaged else "green")
                _set(state["help"], "content", _help_text(s))
                self._follow_controls(state, s)
            self._show_outcome(state, s, now)
            if "recordings" in state:
                _set(state["recordings"], "content", _recordings_text(s))
                now_rec = s.get("recording")
                label = f"● Recording — {s.get('recording_s', 0.0):.0f} s" if now_rec else "Record"
                _set(state["record_button"], "label", label)
                _set(state["record_button"], "color", "red" if now_rec else None)
            if "study" in state and s.get("study") is not None:
                _set(state["study"], "content", _study_text(s["study"]))
            for i, b in enumerate(state.get("targets", ())):
                if not state["edited"][i] and float(b.value) != float(q_deg[i]):
                    state["targets_shown"][i] = float(q_deg[i])
                    b.value = float(q_deg[i])
            refused_now = s["refused_total"] != state.get("refused_seen") and s["refused"]
            refused_gains = {r[0] for r in s["refused"]} if refused_now else set()
            shown = state.setdefault("gains_shown", {})
            for fx_name, g, box in state.get("gains", ()):
                live = s["gains"].get(fx_name, {}).get(g)
                # the box follows the law's value when that changes, and shows it again after
                # a refused edit; an edit on its way to the loop is left alone
                if live is not None and (
                    live != shown.get((fx_name, g)) or f"gain {fx_name}.{g}" in refused_gains
                ):
                    shown[(fx_name, g)] = live
                    if box.value != live:
                        box.value = live
            if refused_now:
                state["refused_seen"] = s["refused_total"]

    @staticmethod
    def _follow_controls(state: dict, s: dict) -> None:
        """The controls the station changes on its own (an e-stop switches the fixture and
        admittance off, a command over OpenIGTLink changes the master) show its value
        whenever that changes; between changes they keep what the operator picked."""
        for key, value in (
            ("fixture", s["fixture"] or "off"),
            ("source", s["master"]),
            ("admittance", bool(s["admittance"])),
        ):
            box = state.get(f"{key}_dropdown") or state.get(f"{key}_box")
            if box is None or state.get(f"{key}_shown") == value:
                continue
            state[f"{key}_shown"] = value
            if box.value != value:
                box.value = value

    @staticmethod
    def _show_outcome(state: dict, s: dict, now: float) -> None:
        """The refusal line: the last refusal with its age, until the next success."""
        out = s.get("outcome") or {}
        if out.get("seq") != state.get("outcome_seen"):
            state["outcome_seen"] = out.get("seq")
            state["refusal"] = None if out.get("ok", True) else (out["name"], out["reason"], now)
        r = state.get("refusal")
        if r is None:
            _set(state["refused"], "content", "")
            for line in state.get("near", {}).values():
                _set(line, "content", "")
            return
        age = int(now - r[2])
        when = "just now" if age < 2 else f"{age} s ago"
        text = f"**Refused — {r[0]}** ({when}): {r[1]}"
        _set(state["refused"], "content", text)
        here = _refusal_folder(r[0])
        for key, line in state.get("near", {}).items():  # and beside the control pressed
            _set(line, "content", text if key == here else "")

    def close(self) -> None:
        self._stop.set()
        if self.camera is not None:
            self.camera.close()
        self.server.stop()


class _ControllerOnly:
    """The station as one client's panel sees it: commands go through only while that
    client controls the page (an observer's stale panel can command nothing)."""

    def __init__(self, page: StationPage, client_id: int) -> None:
        self._page, self._cid = page, client_id

    def send(self, cmd: str, **args) -> None:
        if self._page.is_controller(self._cid):
            self._page.st.send(cmd, **args)

    def __getattr__(self, name: str):
        return getattr(self._page.st, name)


def _banner(s: dict, engage: bool, dragging: bool = False) -> tuple[str, str, str]:
    """The controller's banner for status ``s``: (label, colour, kind); ``kind`` names the
    state and what pressing the banner does (:meth:`StationPage._banner_action`). Labels
    are short enough for the panel's width; the readouts say more."""
    fault = s["fault"]
    if fault:
        head = "E-STOP" if "emergency stop" in fault else "FAULT"
        return f"{head} — press to acknowledge", "red", "fault"
    if s.get("clutched"):
        return "CLUTCHED — release Clutch to drive", "yellow", "clutched"
    if s["engaged"]:
        if s["mode"] != "task":
            return f"ENGAGED, but in {s['mode']} space", "yellow", "engaged"
        return "ENGAGED — drag the handle", "green", "engaged"
    if s["mode"] != "task":
        if not s.get("motors_ready", True):
            return f"{s['mode'].upper()} SPACE — press for Motors on", "gray", "motors"
        return f"{s['mode'].upper()} SPACE — press for Task space", "gray", "task"
    if s["master"] not in ("page", "any"):
        return f"MASTER is {s['master']} — see Master", "gray", "master"
    if s["watchdog"] == "tripped" and s.get("disengaged_by") == "watchdog":
        why = s.get("trip_reason") or "watchdog timeout"
        if "jump" in why:  # a screened jump: the handle moved further than one step may
            return "HANDLE JUMPED — press to re-engage", "orange", "tripped"
        if why != "watchdog timeout":
            return "TRIPPED — press to re-engage", "orange", "tripped"
        return "WATCHDOG TRIPPED — press to re-engage", "orange", "tripped"
    if engage:
        return "ENGAGING…", "gray", "engaging"
    if dragging:
        return "NOT ENGAGED: the tool stays", "orange", "idle"
    return "NOT ENGAGED — press to engage", "gray", "idle"


def _refusal_folder(name: str) -> str | None:
    """The panel folder whose own refusal line also shows a refusal of request ``name``
    (the page's label for it): ``contour``, ``record``, ``scene`` or ``gain FIXTURE``; None
    for the drive panel's controls (their refusal shows at the top only)."""
    if name.startswith("gain "):
        return name.split(".", 1)[0]  # "gain plane.k_tau" → "gain plane"
    if "contour" in name:
        return "contour"
    if name.startswith("record") or name == "stop recording":
        return "record"
    if name == "load scene":
        return "scene"
    return None


def _recordings_text(s: dict) -> str:
    """The recording folder's list (markdown): the file being written, with its length so
    far, then the last finished ones; absolute paths."""
    out = []
    if s.get("recording"):
        out.append(f"**● Recording** {s.get('recording_s', 0.0):.1f} s to `{s['recording']}`")
    if s.get("recordings"):
        out.append("Recorded: " + ", ".join(f"`{r}`" for r in s["recordings"][-5:]))
    return "  \n".join(out) or "No recordings yet."


def _help_text(s: dict) -> str:
    """The drive panel's three lines of help (markdown) for status ``s``."""
    fixture = s["fixture"]
    held = (
        f"The fixture **{fixture}** guides the tool along its geometry: the trace turns "
        "from green to red as the tool leaves it (red ≥ 5 mm)."
        if fixture
        else "No fixture is on: choose one under *Virtual fixture* and *Apply fixture*."
    )
    return (
        "1. Press **Engage**, then drag the handle's arrows at the tool: the tool follows "
        "the handle's motion.  \n"
        f"2. {held}  \n"
        "3. Hold *Clutch* to move the handle back while the tool stays. *Emergency stop* "
        "halts the arm; the banner then names the recovery."
    )


def _readouts(
    s: dict,
    tip: np.ndarray,
    d_plane: float | None,
    d_curve: float | None,
    offset: float | None = None,
) -> str:
    """The live readouts (markdown): tool position, the handle's offset from it, the
    fixture's state and deviations, forces, the loop's timing, the mode. Lengths m in, mm
    shown."""
    x, y, z = 1e3 * np.asarray(tip, dtype=float)
    fx = s["fixture"]
    state = s.get("fixture_state", "off")
    if not fx:
        law = "**Fixture** off"
    elif state == "active":
        law = f"**Fixture** {fx}: law **active** (the tool is inside its activation distance)"
    elif state == "passing":
        law = f"**Fixture** {fx}: outside its activation distance, the command passes through"
    else:
        law = f"**Fixture** {fx}: holding (its input was not finite)"
    dev = []
    if d_plane is not None:
        dev.append(f"plane {1e3 * d_plane:.2f} mm")
    if d_curve is not None:
        dev.append(f"curve {1e3 * d_curve:.2f} mm")
    f_m = float(np.linalg.norm(s["force"]))
    f_h = float(np.linalg.norm(s.get("hand_force", (0.0, 0.0, 0.0))))
    loop = s["loop"]
    mode = s["mode"] + (", motors ready" if s.get("motors_ready") else ", motors not ready")
    lines = [f"**FAULT:** {s['fault']}"] if s["fault"] else []
    lines += [
        f"**Tool** x {x:.1f} · y {y:.1f} · z {z:.1f} mm (robot base frame)",
        "**Handle** "
        + (
            "-"
            if offset is None
            else "at the tool"
            if offset < OFFSET_SHOWN
            else f"{1e3 * offset:.1f} mm from the tool (the grey line)"
        ),
        law,
        "**Deviation** " + (" · ".join(dev) if dev else "-"),
        f"**Force** fed back to the master {f_m:.2f} N · simulated hand {f_h:.2f} N",
        f"**Loop** tick period p99 {1e-3 * loop.get('period_p99_us', 0.0):.2f} ms, longest "
        f"{1e-3 * loop['period_max_us_1s']:.2f} ms in the last second (nominal "
        f"{1e-3 * loop.get('nominal_us', 1000.0):.2f}) · {loop['missed']} missed deadlines "
        "(ticks that started a whole period late)",
        f"**Mode** {mode} · **master** {s['master']}"
        + (f" · **recording** `{s['recording']}`" if s["recording"] else "")
        + (f" · {s['dropped']} master samples dropped" if s["dropped"] else ""),
    ]
    return "  \n".join(lines)


def _study_text(y: dict) -> str:
    """The live study's prompt for the page (markdown)."""
    head = f"**Study** {y['done']}/{y['total']} trials written"
    if y.get("last_mm") is not None:
        head += f" · last trial {y['last_mm']:.2f} mm"
    if y["state"] == "done":
        return head + "\n\n**Every trial is done.** The results and report are written."
    line = y.get("prompt", "")
    if y["state"] == "running":
        return head + f"\n\n**Recording:** {line} — {y['left_s']:.1f} s left"
    if y["state"] == "writing":
        return head + "\n\nWriting the trial…"
    return head + f"\n\n**Next:** {line}. Press *Start trial* when ready."


#: The camera image's panel in the 3D view (width, height, m).
CAMERA_PANEL = (0.24, 0.18)


def _panel_pose(top: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The camera panel's orientation R (columns: right, up, towards the viewer) and
    centre: beside the tissue, facing the page's initial viewpoint."""
    n = VIEW_DIRECTION
    x = np.cross([0.0, 0.0, 1.0], n)
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    return np.column_stack([x, y, n]), top + 0.19 * x + 0.08 * y + 0.05 * n


def _panel_pixel(o, d, R, pos, width: int, height: int) -> tuple[float, float] | None:
    """The image pixel (u, v) a ray (o, d) hits on the camera panel, or None. The image
    lies in the panel's (right, up) plane, its top row up."""
    n = R[:, 2]
    den = float(d @ n)
    if abs(den) < 1e-9:
        return None
    t = float((pos - o) @ n) / den
    if t <= 0:
        return None
    r = o + t * d - pos
    x, y = float(r @ R[:, 0]), float(r @ R[:, 1])
    w, h = CAMERA_PANEL
    if abs(x) > w / 2 or abs(y) > h / 2:
        return None
    return (x / w + 0.5) * width - 0.5, (0.5 - y / h) * height - 0.5


def _no_share(verbose: bool = True) -> None:
    """The page is never shared through viser's public relay."""
    return None


def _set(handle, attr: str, value) -> None:
    """Assign a GUI handle's property only when it changes (each assignment is a message)."""
    if getattr(handle, attr) != value:
        setattr(handle, attr, value)


def _moved(a, b) -> float:
    """The largest height difference (m) of two surfaces in one frame over its patch."""
    g = np.linspace(-0.03, 0.03, 7)
    uv = np.array([[u, v] for u in g for v in g]) + a.uv(a.origin)
    return float(np.max(np.abs(a.height(uv) - b.height(uv))))


def _plane_axes(plane) -> tuple[np.ndarray, np.ndarray]:
    x = plane.basis[:, 0] / np.linalg.norm(plane.basis[:, 0])
    y = np.cross(plane.normal, x)
    return x, y
