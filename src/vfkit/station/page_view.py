"""The page's view pieces: its constants, the arm drawn from its URDF (:class:`RobotView`),
the live plots (:class:`Plots`), the trace's colours, and small helpers the page's parts
share (quaternions, the camera image panel's pose and pixel map, a widget setter that
ignores a client gone). Nothing here holds the page's state (:mod:`vfkit.station.page`).
"""

from __future__ import annotations

import io
import os
import threading
import traceback

import numpy as np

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


#: The camera image's panel in the 3D view (width, height, m).
CAMERA_PANEL = (0.24, 0.18)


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


def library_race(e: BaseException) -> bool:
    """Whether ``e`` is viser's known thread race rather than a failed refresh: viser's
    message buffer stores each message and then sets an ``asyncio.Event`` from the calling
    thread; ``Event.set`` walks the event's waiters while the server's event loop may add or
    drop one, and then raises ``RuntimeError: deque mutated during iteration`` from
    ``asyncio/locks.py``. The message is already buffered when it raises, so the browser
    gets it with the next one (the view sends many a second); the page counts these
    apart from its errors."""
    if not (isinstance(e, RuntimeError) and "deque mutated during iteration" in str(e)):
        return False
    frames = traceback.extract_tb(e.__traceback__)
    return bool(frames) and frames[-1].filename.endswith(os.path.join("asyncio", "locks.py"))


def describe_error(e: BaseException) -> str:
    """``Type: message (file:line)``, the line where ``e`` was raised, for a kept error."""
    frames = traceback.extract_tb(e.__traceback__)
    at = f" ({os.path.basename(frames[-1].filename)}:{frames[-1].lineno})" if frames else ""
    return f"{type(e).__name__}: {e}{at}"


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


def _no_share(verbose: bool = True) -> None:
    """The page is never shared through viser's public relay."""
    return None


#: Characters that viser's markdown (MDX, compiled in the browser) reads as code, markup tags
#: or links (``[x](javascript:…)`` runs on a click): escaped in every text the station shows,
#: so that a name or reason quoting what a client sent (a fixture name, a scene path, an
#: OpenIGTLink command) renders as text and is never run as JavaScript in the tabs.
_MDX_SPECIAL = str.maketrans({c: "\\" + c for c in "\\{}<>[]"})


def markdown_safe(text: str) -> str:
    """``text`` for a markdown handle: backslashes, braces, angle and square brackets escaped
    (markdown emphasis and tables stay); see :data:`_MDX_SPECIAL`."""
    return str(text).translate(_MDX_SPECIAL)


def _set(handle, attr: str, value) -> None:
    """Assign a GUI handle's property only when it changes (each assignment is a message);
    a markdown handle's ``content`` is made safe (:func:`markdown_safe`)."""
    if attr == "content":
        value = markdown_safe(value)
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


#: Colour of a forbidden region in the 3D view, and its opacity.
FORBIDDEN_RGB, FORBIDDEN_OPACITY = (200, 60, 60), 0.35


def constraint_geometry(constraints: dict) -> dict:
    """What the page draws of a scene's constraints, as plain lists (it crosses to the page
    process): name → {"kind": "sphere" | "mesh" | "halfspace" | "rcm", and its geometry}."""
    from vfkit.fixtures.constraints import (
        ForbiddenHalfspace,
        ForbiddenMesh,
        ForbiddenSphere,
        RemoteCentreOfMotion,
    )

    out = {}
    for name, c in constraints.items():
        if isinstance(c, ForbiddenSphere):
            out[name] = {"kind": "sphere", "center": c.center.tolist(), "radius": c.radius}
        elif isinstance(c, ForbiddenMesh):
            out[name] = {"kind": "mesh", "vertices": c.vertices.tolist(), "faces": c.faces.tolist()}
        elif isinstance(c, ForbiddenHalfspace):
            out[name] = {
                "kind": "halfspace",
                "point": c.point.tolist(),
                "normal": c.normal.tolist(),
            }
        elif isinstance(c, RemoteCentreOfMotion):
            out[name] = {"kind": "rcm", "port": c.port.tolist(), "tol": c.tol}
    return out


#: The commanded pose's ghost: a translucent blue ball of this radius (m) and colour.
GHOST_RADIUS, GHOST_RGB = 0.006, (90, 140, 255)


def _ghost_ball() -> tuple[np.ndarray, np.ndarray]:
    """The ghost's ball about its node's origin (vertices (V, 3) m, faces)."""
    return _icosphere(GHOST_RADIUS, np.zeros(3))


#: A switched-off constraint in the view: grey and faint, its label saying so.
OFF_RGB, OFF_OPACITY = (150, 150, 150), 0.12
#: A remote centre of motion's port: amber, at least this radius (m), to be seen beside the
#: shaft that passes through it.
PORT_RGB, PORT_RADIUS = (240, 180, 0), 6e-3


def draw_constraints(scene_api, geometry: dict) -> tuple[list, dict]:
    """The constraints of :func:`constraint_geometry` in the 3D view, translucent red: a
    forbidden sphere as a ball, a mesh as itself, a half-space as a 30 cm square on its
    plane; a remote centre of motion as an amber ball (the tolerance's radius, at least
    PORT_RADIUS) at the port; each named in a label above it. Returns the handles (removed
    when the scene changes) and, by name, the shape, label, colour and opacity with what
    they show, for :func:`show_constraints_on`."""
    out, by_name = [], {}
    for name, g in geometry.items():
        path, kind = f"/constraints/{name}", g.get("kind")
        opacity, rgb = FORBIDDEN_OPACITY, FORBIDDEN_RGB
        if kind == "sphere":
            V, F = _icosphere(float(g["radius"]), np.asarray(g["center"], dtype=float))
        elif kind == "mesh":
            V, F = np.asarray(g["vertices"], dtype=float), np.asarray(g["faces"], dtype=np.int64)
        elif kind == "halfspace":
            V, F = _square(np.asarray(g["point"], dtype=float), np.asarray(g["normal"], float))
            opacity = 0.15  # a plane across the view: faint
        elif kind == "rcm":
            r = max(float(g["tol"]), PORT_RADIUS)
            V, F = _icosphere(r, np.asarray(g["port"], dtype=float))
            opacity, rgb = 0.7, PORT_RGB
        else:
            continue
        shape = scene_api.add_mesh_simple(path, V, F, color=rgb, opacity=opacity, side="double")
        top = V[np.argmax(V[:, 2])]  # its name above it, as the readout names it
        # (the shape's vertices are in the world frame, its node at the origin: the label,
        # its child, is placed in the world frame too)
        label = scene_api.add_label(f"{path}/name", name, position=tuple(top + [0, 0, 0.004]))
        out += [shape, label]
        by_name[name] = {"shape": shape, "label": label, "rgb": rgb, "opacity": opacity,
                         "on": True, "text": name}  # fmt: skip
    return out, by_name


def show_constraints_on(nodes: dict, active, status: dict | None = None) -> None:
    """Colour each drawn constraint of ``nodes`` (draw_constraints') as on (its own colour)
    or off (grey, faint, "off" in its label), as ``active`` (names) says; with the
    constraints' ``status``, an active one's label gives the tool's clearance to it too."""
    from vfkit.station.page_text import clearance_text

    for name, n in nodes.items():
        on = name in active
        if n["on"] != on:  # a message only when it changes
            n["shape"].color = n["rgb"] if on else OFF_RGB
            n["shape"].opacity = n["opacity"] if on else OFF_OPACITY
            n["on"] = on
        shown = clearance_text(name, status) if on and status else None
        text = (f"{name} · {shown}" if shown else name) if on else f"{name} (off)"
        if n["text"] != text:
            n["label"].text = n["text"] = text


def _square(p: np.ndarray, n: np.ndarray, half: float = 0.15):
    """A square of half-width ``half`` (m) about ``p`` on the plane of normal ``n``."""
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    corners = ((-1, -1), (1, -1), (1, 1), (-1, 1))
    V = np.array([p + half * (a * u + b * v) for a, b in corners])
    return V, np.array([[0, 1, 2], [0, 2, 3]])


def _icosphere(radius: float, center: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and faces of a ball (an icosphere of two subdivisions)."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    return np.asarray(m.vertices) + center, np.asarray(m.faces)


def _quiet_shutdown(server) -> None:
    """viser's message producer can end in StopAsyncIteration when its buffer closes between
    its check and its wait (a race at shutdown, harmless: the connection is going), which
    asyncio prints as "Task exception was never retrieved" with a traceback. Keep that one
    quiet on the server's loop; every other error is reported as before."""
    loop = getattr(getattr(server, "_websock_server", None), "_background_event_loop", None)
    if loop is None:
        return

    def handler(lp, context) -> None:
        if isinstance(context.get("exception"), StopAsyncIteration):
            return
        lp.default_exception_handler(context)

    loop.call_soon_threadsafe(loop.set_exception_handler, handler)
