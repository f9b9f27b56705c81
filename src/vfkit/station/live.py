"""The live station: the simulated PUMA 560 paced at 1 kHz, driven by a person at a master.

:class:`LiveStation` builds the station as ``vfkit run`` does (initialise, motors, joint-space
move to the task's start, task space, the task's fixture), then runs the paced loop in the
calling thread while a master feeds a :class:`~vfkit.teleop.MasterLink` from its own thread
(the OpenIGTLink server's readers, a page's handler). Everything that changes the station —
emergency stop, acknowledge, fixture and mode requests — is queued with :meth:`request` and
executed by the loop between ticks, through the controller's mode machine; nothing else
touches the controller. A streamer thread sends the slave's pose, the master force and the
station's status at ``stream_rate`` Hz.

The page (:mod:`vfkit.station.page`) runs in a process of its own
(:meth:`LiveStation.serve_page`): it sends commands (:meth:`LiveStation.execute`'s JSON
mappings) and its handle's poses through shared memory, read once per tick like the
OpenIGTLink records, and reads back the snapshot and the status.

Force feedback is on by default: fixtures without a force stiffness get
:data:`STATION_FORCE_STIFFNESS` (the seed's K_stiffness has no printed value), rotated into
the master's frame (R_master = R_master_to_robotᵀ) and saturated by the link.
"""

from __future__ import annotations

import math
import os
import queue
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

import numpy as np

from vfkit.control import Controller, ControllerConfig, Mode
from vfkit.scene import Scene
from vfkit.sim import PlantConfig, PumaPlant
from vfkit.station.config import Q_START, station_arm
from vfkit.station.loop import LoopRunner
from vfkit.station.operator import ScriptedOperator
from vfkit.station.session import TASKS, start_task_space
from vfkit.teleop.master import MasterConfig, MasterLink

#: A proposed contour's points must lie within this (m) of the task's centre (the PUMA 560
#: reaches about 0.9 m): points kilometres apart would make a contour of millions of samples.
CONTOUR_REACH = 1.0
#: The longest refusal (name or reason, characters) kept and shown: a reason that quotes a
#: 9,000-character fixture name is cut here.
REFUSAL_MAX = 300
#: What the station's tissue is: the seed's plane, or a dome seen by the simulated camera.
TISSUES = ("plane", "dome")

#: Penetration stiffness (N/m) of the station's force feedback when a fixture sets none:
#: 1 mm into a plane is 0.5 N at the master; 16 mm reach the default 8 N saturation.
STATION_FORCE_STIFFNESS = 500.0
#: The page's simulated hand (hybrid admittance): a spring (N/m) from the tool tip to the
#: dragged hand, saturated at HAND_FORCE_MAX (N), let go when the hand is silent for
#: HAND_TIMEOUT (s). 3 cm of pull give 9 N, 3.6 cm/s at the default admittance gain.
HAND_STIFFNESS, HAND_FORCE_MAX, HAND_TIMEOUT = 300.0, 20.0, 0.25


#: Commands refused while a live study's trial runs: they would change its condition.
#: Commands the page and camera send on their own: their success clears no refusal line.
_BACKGROUND_COMMANDS = frozenset(("hand", "camera_report", "surface", "controller", "scale"))


def _fixture_state(diag: np.ndarray) -> str:
    """The active fixture law's state from its diagnostics (status, k, d_plane, d_curve):
    "off", "active" (applied: inside its activation distance), "passing" (outside it: the
    command passes through) or "stopped" (a non-finite input: zero output)."""
    if not np.isfinite(diag[0]):
        return "off"
    return {2: "active", 1: "passing"}.get(int(diag[0]), "stopped")


_LOCKED_DURING_TRIAL = frozenset(
    (
        "fixture",
        "gain",
        "load_scene",
        "admittance",
        "scale",
        "master",
        "motors_off",
        "motor_enables",
        "joint_space",
        "move_joints",
        "gravity",
        "task_space",
        "contour_accept",
    )
)

#: Where master samples may come from: the page's handle, OpenIGTLink, a rate device of the
#: station's host (keyboard, gamepad, SpaceMouse), or any of them (last sample wins).
MASTER_SOURCES = ("page", "igtl", "device", "any")


#: Commands an OpenIGTLink client may send (``StationCommand``, docs/teleop.md).
NET_COMMANDS = frozenset(
    ("estop", "ack", "motors_on", "motors_off", "task_space", "joint_space", "fixture")
)


class _DeviceGate:
    """The link as a rate device sees it: samples pass only while the device is the
    selected master (to the loop, which keeps one owner); otherwise they are counted as
    dropped."""

    def __init__(self, station: LiveStation) -> None:
        self._st = station
        self.cfg = station.link.cfg
        self.clock = station.link.clock

    def push(self, sample, arrival: float | None = None) -> None:
        if self._st.master_source in ("device", "any"):
            a = self.clock() if arrival is None else arrival
            self._st._device_inbox.append((sample, a))
        else:
            self._st.link.drop("not the selected master")

    def drop(self, reason: str) -> None:
        self._st.link.drop(reason)


def station_scene() -> Scene:
    """The station's default scene: the seed's three tasks (``seed_tasks``) and the library's
    other primitives (``station_extras``: one-sided within-curve, point, line)."""
    import tomllib
    from importlib import resources

    from vfkit.scene import build_scene

    d = resources.files("vfkit").joinpath("scenes")
    data = tomllib.loads(d.joinpath("seed_tasks.toml").read_text())
    data["fixtures"].update(
        tomllib.loads(d.joinpath("station_extras.toml").read_text())["fixtures"]
    )
    return build_scene(data, source="seed_tasks.toml + station_extras.toml")


def _flag(c: dict, key: str) -> bool:
    v = c.get(key)
    if not isinstance(v, bool):
        raise ValueError(f"{key!r} must be true or false, got {v!r}")
    return v


def _absolute(path) -> str:
    """``path`` as an absolute path (str), as the page and the terminal show it."""
    return str(Path(path).absolute())


class LiveStation:
    """A station for a person in the loop (see the module docstring)."""

    def __init__(
        self,
        task: str = "curve",
        vf: bool = True,
        scene: Scene | None = None,
        master: MasterConfig | None = None,
        deadline: str = "count",
        deadline_misses: int = 10,
        seed: int = 0,
        force_stiffness: float = STATION_FORCE_STIFFNESS,
        master_source: str = "any",
        tissue: str = "plane",
        camera_rate: float = 15.0,
    ) -> None:
        if task not in TASKS:
            raise ValueError(f"task must be one of {', '.join(TASKS)}, got {task!r}")
        if tissue not in TISSUES:
            raise ValueError(f"tissue must be one of {', '.join(TISSUES)}, got {tissue!r}")
        if not (math.isfinite(camera_rate) and 0.5 <= camera_rate <= 120.0):
            raise ValueError(f"camera rate must be in [0.5, 120] Hz, got {camera_rate!r}")
        self.tissue, self.camera_rate = tissue, float(camera_rate)
        self.surface = None  # the registered tissue surface (tissue "dome"), from the camera
        self.camera_status: dict | None = None  # the page's camera: rates, registration
        self._surface_scene = False  # whether the tasks' fixtures were put on the surface
        self._surface_pending = False  # ... being built now
        self.scene = scene = scene or station_scene()
        pc = (scene.plant or PlantConfig()).model_copy(update={"seed": seed})
        cc = scene.controller or ControllerConfig()
        if "tool_mass" not in cc.model_fields_set:
            cc = cc.model_copy(update={"tool_mass": pc.tool_mass})
        self.link = MasterLink(master)
        self._force_stiffness = force_stiffness
        self._prepare(scene)
        self.plant = PumaPlant(pc, q0=Q_START)
        self.ctrl = Controller(station_arm(plant=pc), cc, fixtures=scene.fixtures)
        op = ScriptedOperator(task, scene.planes["table"], scene.curves["circle"])
        # on the dome the tool starts on the tissue, at its top (the plane's origin)
        start = scene.planes["table"].origin if tissue == "dome" else op.reference(0.0)
        start_task_space(self.plant, self.ctrl, np.asarray(start, dtype=float))
        self.task = task
        if vf:
            d = self.ctrl.fixture_on(task)
            if not d.ok:
                raise RuntimeError(f"fixture {task!r} refused: {d.reason}")
        self.deadline, self.deadline_misses = deadline, deadline_misses
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self.refused: deque = deque(maxlen=100)  # (request name, reason)
        self.realtime = False  # whether the loop runs in the FIFO real-time class
        self.study = None  # a vfkit.study.live.LiveStudy driven from the page
        self.pending_contour = None  # (Contour, source) waiting for the operator's accept
        self.contour_version = 0
        self._active_contour_view = None  # the accepted contour, as the page draws it
        self.tick_hook: Callable | None = None  # called (t, plant, ctrl) after each tick
        if master_source not in MASTER_SOURCES:
            raise ValueError(
                f"master source must be one of {', '.join(MASTER_SOURCES)}, got {master_source!r}"
            )
        self.master_source = master_source
        self.has_device = False  # set by device_link(): a rate device is attached
        # one owner of the master at a time (see _admit): the source that engaged, and each
        # source's engage button as last seen (True: it must let go before it can engage)
        self._owner: str | None = None
        # a rate device's button may be held down before the station starts: it must let go
        # first (the page's and each OpenIGTLink connection's buttons start released)
        self._src_engage: dict[str, bool] = {"device": True}
        self._device_inbox: deque = deque(maxlen=10_000)
        self.page_controller: int | None = None  # the page's controlling client
        self._transition_key: tuple | None = None
        self.disengaged_by: str | None = None  # the last event that cleared engagement
        self.disengagements = 0  # transitions that cleared engagement so far
        self.refused_total = 0  # every refusal so far (the deque keeps the last 100)
        # the last operator command's outcome, for the page's refusal line: (seq, ok, name,
        # reason); background commands (the hand, the camera, the controlling client) are
        # not counted
        self.outcome: tuple[int, bool, str, str] = (0, True, "", "")
        self.scene_version, self.scene_path = 0, None
        self._gains = self._read_gains()
        self._hand: tuple[np.ndarray, float] | None = None  # (position (3,) m, arrival s)
        self.hand_force = np.zeros(3)  # N, what the simulated hand applies now
        self._channels: list = []  # pages' channels: commands and handle poses in
        # s between the page's handle samples as the page process wrote them (its heartbeat:
        # a gap longer than the master's timeout trips the watchdog)
        self.page_gaps: deque = deque(maxlen=100_000)
        self._page_last: float | None = None
        self._last_now = time.perf_counter()
        self._win_max = 0.0
        self._win_maxes: deque = deque(maxlen=50)  # per-status-window max periods, 1 s
        self._p99_us = 0.0  # the 99th percentile of the last run chunk's tick periods (µs)
        self.periods_us: deque = deque(maxlen=600_000)  # the last 10 min of tick periods
        self.missed = 0
        self.ticks = 0
        # the loop's snapshot for other threads: (perf time s, q (6,), force (3,) N, seq)
        self._snap: tuple = (time.perf_counter(), self.plant.data.qpos[:6].copy(), np.zeros(3), 0)
        self._force = np.zeros(3)
        self.force_latency: deque = deque(maxlen=100_000)  # s, fixture force → message out
        self._streamer: threading.Thread | None = None
        self._net = None
        self._pages: list = []
        self._status_countdown = 0
        self._recorder = None
        self._rec_t0: float | None = None
        self.recordings: list = []

    def _prepare(self, scene: Scene) -> None:
        R_rm = self.link.R.T  # robot → master, for the fixtures' force output
        for fx in scene.fixtures.values():
            fx.R_master = R_rm
            if fx.force_stiffness == 0.0:
                fx.force_stiffness = self._force_stiffness

    def _read_gains(self) -> dict:
        return {
            name: {g: (v if math.isfinite(v) else None) for g, v in fx.gains().items()}
            for name, fx in self.scene.fixtures.items()
        }

    # ----------------------------------------------------------- requests (any thread)
    def request(self, name: str, action: Callable[[], object]) -> None:
        """Queue ``action`` (a controller call returning a Decision) for the loop thread."""
        self._requests.put((name, action))

    def refuse(self, name: str, reason: str) -> None:
        """Report a refused request (shown by the page and in the status); a long name or
        reason (one that quotes what was sent) is cut to :data:`REFUSAL_MAX` characters."""
        name, reason = (
            x if len(x) <= REFUSAL_MAX else x[:REFUSAL_MAX] + "…" for x in (name, reason)
        )
        self.refused.append((name, reason))
        self.refused_total += 1
        self.outcome = (self.outcome[0] + 1, False, name, reason)

    #: The commands :meth:`execute` accepts, with their arguments.
    COMMANDS = {
        "estop": "",
        "ack": "",
        "task_space": "",
        "joint_space": "",
        "motors_on": "",
        "motor_enables": "on: 6 booleans",
        "move_joints": "targets: {joint index 0-5: rad}",
        "gravity": "on: bool",
        "admittance": "on: bool",
        "fixture": "name: a scene fixture or null (off)",
        "gain": "fixture, gain, value",
        "record_start": "path: a .parquet file",
        "record_stop": "",
        "load_scene": "path: a scene .toml (geometry and fixtures)",
        "hand": "position: [x, y, z] m or null (the simulated hand lets go)",
        "scale": "value: the master's motion scaling, (0, 10]",
        "master": "source: page, igtl, device or any",
        "contour_propose": "points: [[x, y, z] m, ...] in drawing order; source: who drew it",
        "contour_load": "path: a contour.json (vfkit specify)",
        "contour_accept": "the proposed contour becomes the plane and curve of the tasks",
        "contour_reject": "forget the proposed contour",
        "surface": "surface: the registered tissue (vfkit.specify.surface JSON), from the camera",
        "camera_report": "the camera's status: target_hz, achieved_hz, frames, ...",
        "trial_start": "(vfkit study --live) start the next trial",
        "trial_abort": "(vfkit study --live) discard the running trial",
        "motors_off": "",
        "controller": "client: the page's controlling client (a change disengages)",
    }

    def execute(self, c: object) -> None:
        """Carry out one command (loop thread): a mapping ``{"cmd": name, ...}``, one of
        :data:`COMMANDS`. Whatever arrives, a refusal is reported with its reason (an
        unknown name, a bad argument, the mode machine's answer); nothing is raised."""
        name = c.get("cmd") if isinstance(c, dict) else None
        fn = getattr(self, f"_cmd_{name}", None) if name in self.COMMANDS else None
        if fn is None:
            shown = str(name)[:40] if isinstance(c, dict) else type(c).__name__
            accepted = ", ".join(self.COMMANDS)
            self.refuse(shown, f"unknown command (accepted: {accepted})")
            return
        label = c.get("label") if isinstance(c.get("label"), str) else name.replace("_", " ")
        running = self.study is not None and self.study.state == "running"
        if running and name in _LOCKED_DURING_TRIAL:
            self.refuse(label, "a trial is running: abort it first (its condition is fixed)")
            return
        refused_before = self.refused_total
        try:
            d = fn(c)
        except Exception as e:  # noqa: BLE001 - a bad command must not stop the loop
            self.refuse(
                label, f"{type(e).__name__}: {e}" if not isinstance(e, ValueError) else str(e)
            )
            return
        finally:
            self._transitions()  # a transition it made clears engagement before anything else
        if d is not None and not getattr(d, "ok", True):
            self.refuse(label, d.reason)
        elif name not in _BACKGROUND_COMMANDS and self.refused_total == refused_before:
            self.outcome = (self.outcome[0] + 1, True, label, "")  # done, not refused inside

    def _cmd_estop(self, c):
        return self.ctrl.estop()

    def _cmd_ack(self, c):
        return self.ctrl.acknowledge()

    def _cmd_task_space(self, c):
        return self.ctrl.task_mode()

    def _cmd_joint_space(self, c):
        return self.ctrl.joint_mode()

    def _cmd_motors_on(self, c):
        return self.ctrl.enable_motors()

    def _cmd_trial_start(self, c):
        if self.study is None:
            raise ValueError("no study is running (start one with vfkit study --live)")
        return self.study.start()

    def _cmd_trial_abort(self, c):
        if self.study is None:
            raise ValueError("no study is running (start one with vfkit study --live)")
        return self.study.abort()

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

    def _cmd_motors_off(self, c):
        return self.ctrl.disable_motors()

    def _cmd_controller(self, c):
        n = c.get("client")
        if n is not None and not (isinstance(n, int) and not isinstance(n, bool) and n >= 0):
            raise ValueError(f"'client' must be a client number or null, got {n!r}")
        self.page_controller = n  # a change is a transition: engagement is cleared

    def _cmd_master(self, c):
        src = c.get("source")
        if src not in MASTER_SOURCES:
            raise ValueError(f"master source must be one of {', '.join(MASTER_SOURCES)}")
        if src == "device" and not self.has_device:
            raise ValueError(
                "no rate device is attached (start the station with --master keyboard, "
                "gamepad or spacemouse)"
            )
        if src != self.master_source:
            self.master_source = src
            self.link.release()  # the new master anchors; motion after engage off → on

    def device_link(self) -> _DeviceGate:
        """The link for a rate device of the station's host: its samples count only while
        the device is the selected master."""
        self.has_device = True
        return _DeviceGate(self)

    def _cmd_motor_enables(self, c):
        on = c.get("on")
        if not (isinstance(on, list) and len(on) == 6 and all(isinstance(b, bool) for b in on)):
            raise ValueError(f"'on' must be 6 booleans, got {on!r}")
        on = np.array(on)
        d = self.ctrl.disable_motors(~on) if (~on).any() else None
        if d is not None and not d.ok:
            return d
        return self.ctrl.enable_motors(on) if on.any() else d

    def _cmd_move_joints(self, c):
        targets = c.get("targets")
        if not isinstance(targets, dict) or not targets:
            raise ValueError(f"'targets' must map joint indices 0-5 to radians, got {targets!r}")
        q = self.ctrl.q.copy()  # joints not named keep their value now
        for k, v in targets.items():
            i = int(k) if str(k).isdigit() else -1
            if not 0 <= i < 6:
                raise ValueError(f"joint index must be 0-5, got {k!r}")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"joint {i + 1} target must be a finite number, got {v!r}")
            q[i] = float(v)
        return self.ctrl.move_joints(q)

    def _cmd_gravity(self, c):
        return self.ctrl.gravity_on() if _flag(c, "on") else self.ctrl.gravity_off()

    def _cmd_admittance(self, c):
        return self.ctrl.admittance_on() if _flag(c, "on") else self.ctrl.admittance_off()

    def _cmd_fixture(self, c):
        name = c.get("name")
        if name is None:
            return self.ctrl.fixture_off()
        if not isinstance(name, str):
            raise ValueError(f"'name' must be a fixture name or null, got {name!r}")
        return self.ctrl.fixture_on(name)

    def _cmd_gain(self, c):
        fx, g, v = c.get("fixture"), c.get("gain"), c.get("value")
        if fx not in self.scene.fixtures:
            raise ValueError(f"unknown fixture {fx!r} (have: {', '.join(self.scene.fixtures)})")
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"gain value must be a number, got {v!r}")
        try:
            return self.scene.fixtures[fx].set_gain(g, float(v))
        finally:
            self._gains = self._read_gains()

    def _cmd_record_start(self, c):
        path = c.get("path")
        if not isinstance(path, str) or not path:
            raise ValueError(f"'path' must be a file name, got {path!r}")
        # {time} is the moment Record was pressed (this command), not the page's load
        path = path.replace("{time}", time.strftime("%Y%m%d-%H%M%S"))

        def start() -> None:  # the file is checked and created off the loop thread
            try:
                if Path(path).suffix != ".parquet":
                    raise ValueError(f"a recording is a .parquet file, got {Path(path).name!r}")
                if Path(path).exists():
                    raise ValueError(f"{path} exists already: choose another name")
                Path(path).parent.mkdir(parents=True, exist_ok=True)  # out/ on a fresh clone
                self.record_start(path, {"source": "page"})
            except (ValueError, OSError) as e:
                self.refuse("record", str(e))

        threading.Thread(target=start, name="record-start", daemon=True).start()

    def _cmd_record_stop(self, c):
        self.record_stop()

    def _cmd_load_scene(self, c):
        path = c.get("path")
        if not isinstance(path, str) or not path:
            raise ValueError(f"'path' must be a scene .toml file, got {path!r}")
        threading.Thread(
            target=self._load_scene, args=(path,), name="scene-load", daemon=True
        ).start()

    def _load_scene(self, path: str) -> None:
        """Read, build and warm up a scene off the loop thread; the loop swaps it in."""
        from vfkit.scene import load_scene

        try:
            scene = load_scene(path)
            if scene.plant is not None:
                running = self.plant.config.model_dump(exclude={"seed"})
                if scene.plant.model_dump(exclude={"seed"}) != running:
                    raise ValueError(
                        "its [plant] differs from the running station's: a live load changes "
                        "geometry and fixtures only (start the station with --scene for a "
                        "new plant)"
                    )
            self._prepare(scene)
            for fx in scene.fixtures.values():
                self.ctrl.warm_up(fx)
        except (ValueError, OSError) as e:
            self.refuse("load scene", str(e))
            return

        def swap():
            d = self.ctrl.set_fixtures(scene.fixtures)
            if d.ok:
                self.scene, self.scene_path = scene, path
                self._active_contour_view = None
                self.scene_version += 1
                self._gains = self._read_gains()
            return d

        self.request("load scene", swap)

    def _cmd_scale(self, c):
        v = c.get("value")
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"scale must be a number, got {v!r}")
        try:
            cfg = MasterConfig.model_validate({**self.link.cfg.model_dump(), "scale": v})
        except ValueError:
            raise ValueError(f"scale must be in (0, 10], got {v!r}") from None
        self.link.cfg = cfg

    def _cmd_hand(self, c):
        p = c.get("position")
        if p is None:
            self._hand = None
            return None
        ok = isinstance(p, list) and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in p
        )
        a = np.asarray(p, dtype=float) if ok else None
        if a is None or a.shape != (3,) or not np.isfinite(a).all() or np.abs(a).max() > 5.0:
            raise ValueError(f"'position' must be [x, y, z] m within ±5 m, got {p!r}")
        self._hand = (a, time.perf_counter())
        return None

    def attach(self, channel) -> None:
        """Read a front end's channel (:class:`~vfkit.teleop.netproc.Channel`) every tick:
        its master poses and its commands (:meth:`execute`); the snapshot and status are
        written back to it."""
        self._channels.append(channel)

    def serve_page(self, host: str = "127.0.0.1", port: int = 8080, **kwargs):
        """Serve the browser page from a process of its own (:mod:`vfkit.station.pageproc`).
        Returns the :class:`~vfkit.station.pageproc.PageProcess` (its ``port``, ``token``,
        ``url``); ``kwargs`` go to it (``token``, ``no_token``, ``allow_hosts``, rates)."""
        from vfkit.station.pageproc import PageProcess

        page = PageProcess(self, host, port, **kwargs)
        self.attach(page.channel)
        self._pages.append(page)
        return page

    def estop(self) -> None:
        self.request("estop", self.ctrl.estop)

    def acknowledge(self) -> None:
        self.request("acknowledge", self.ctrl.acknowledge)

    def command(self, payload: dict) -> None:
        """An OpenIGTLink ``StationCommand`` (any thread): a station command from
        :func:`~vfkit.teleop.igtl.station_command`, or its payload ({"estop": true}, ...),
        carried out by the loop like the network process's."""
        from vfkit.teleop.igtl import station_command

        cmd = payload if "cmd" in payload else station_command(payload)
        if cmd is None or cmd.get("cmd") not in NET_COMMANDS:
            self.link.drop("bad StationCommand")
            return
        self.request(str(cmd["cmd"]), lambda: self._net_command(cmd))

    def stop(self) -> None:
        """Ask the loop to end after the current tick."""
        self._stop.set()

    def record_start(self, path: str, metadata: dict | None = None) -> None:
        """Start recording every tick to ``path`` (.parquet, docs/recording.md). The file is
        checked and created now; the loop starts adding rows at its next tick."""
        from vfkit.station.recording import Recorder

        if self._recorder is not None:
            raise ValueError(f"already recording to {self._recorder.path}")
        meta = dict(task=self.task, operator="master", **(metadata or {}))
        meta.setdefault("scene", self.scene.spec.model_dump(mode="json"))
        # the gains as the station runs them (the scene file's, tuned live, and the force
        # feedback's stiffness the station gives a fixture whose file leaves it at 0)
        meta.setdefault("gains", self._read_gains())
        rec = Recorder(path, meta)
        self._rec_t0 = None
        self._recorder = rec

    def record_stop(self):
        """Stop recording; the file is finished and renamed in a thread of its own (the loop
        never waits for the disk). Returns that thread (join it to wait for the file)."""
        rec, self._recorder = self._recorder, None
        if rec is None:
            raise ValueError("not recording")
        self.recordings.append(rec.path)
        th = threading.Thread(target=rec.close, name="recorder-close")
        th.start()
        return th

    def close(self) -> None:
        """Stop, finish any recording, and end the network and page processes (the network
        process's latencies are kept)."""
        self.stop()
        if self._recorder is not None:
            self.record_stop().join()
        if self._net is not None:
            self._net.close()
        for page in self._pages:
            if page.channel in self._channels:
                self._channels.remove(page.channel)
            page.close()

    # -------------------------------------------------------------------- the loop
    def serve_igtl(
        self, host: str = "127.0.0.1", port: int = 18944, rate: float = 250.0, **server_options
    ):
        """Serve OpenIGTLink from a separate process (:mod:`vfkit.teleop.netproc`): master
        records reach the loop through shared memory, the snapshot goes back the same way,
        streamed at ``rate`` Hz. ``server_options``: the
        :class:`~vfkit.teleop.igtl.IGTLServer` limits (``max_clients``, ``allow``,
        ``header_timeout``, ...). Returns the :class:`~vfkit.teleop.netproc.NetProcess`."""
        from vfkit.teleop.netproc import NetProcess

        self._net = NetProcess(host, port, rate, self.plant.config.model_dump(), **server_options)
        return self._net

    def dropped(self) -> dict[str, int]:
        """Rejected master messages by reason: screened samples and network-side drops."""
        out = dict(self.link.dropped)
        if self._net is not None:
            from vfkit.teleop.netproc import NET_DROPS

            for reason, n in zip(NET_DROPS, self._net.drops, strict=True):
                if n:
                    out[reason] = out.get(reason, 0) + int(n)
        return out

    # ------------------------------------------------------- one owner of the master
    def _admit(self, src: str, sample, arrival: float) -> None:
        """A master sample from source ``src`` (loop thread). With nobody owning the
        master, a source's engage edge (false → true) makes it the owner, anchored afresh;
        the owner's samples go to the link, and its disengage frees the master; an engaged
        sample from any other source is ignored and counted as ``foreign``."""
        e = sample.engage if isinstance(sample.engage, bool) else False
        prev = self._src_engage.get(src, False)
        self._src_engage[src] = e
        if self._owner is None:
            if e and not prev:
                why = self._engage_refusal()
                if why is not None:  # a fresh press again, once the station can move
                    self.link.drop("engage refused")
                    self.refuse("engage", why)
                    return
                self._owner = src
                self.link.reanchor()
                self.link.push(sample, arrival)
            return
        if src != self._owner:
            if e:
                self.link.drop("foreign")
            return
        if not e:
            self._owner = None  # let go: the master is free, nothing moves
            self.link.release()
            return
        self.link.push(sample, arrival)

    def _engage_refusal(self) -> str | None:
        """Why an engage cannot be taken now (None: it can): a fault or an emergency stop
        latched, or the planner not in task space (nothing would move, and the change to
        task space would end the engagement anyway)."""
        m = self.ctrl.modes
        if m.fault:
            return f"the station is stopped ({m.fault}): acknowledge first, then engage"
        if m.mode is not Mode.TASK:
            return f"the station is in {m.mode.value} space: press Task space, then engage"
        return None

    def _disengage(self, why: str) -> None:
        """A transition (e-stop, fault, acknowledge, motors, space, admittance, scene,
        master, controlling client): engagement cleared at once; every source must let go
        and engage again (a fresh act) before anything moves."""
        self.link.release()
        self._owner = None
        for src in ("page", "igtl", "device", *self._src_engage):
            self._src_engage[src] = True
        self.disengaged_by = why
        self.disengagements += 1

    def _transitions(self) -> None:
        m = self.ctrl.modes
        key = (
            m.mode,
            m.fault,
            m.admittance,
            m.motors.tobytes(),
            self.scene_version,
            self.master_source,
            self.page_controller,
        )
        old = self._transition_key
        self._transition_key = key
        if old is not None and key != old:
            names = ("mode", "fault", "admittance", "motors", "scene", "master", "controller")
            changed = [n for n, a, b in zip(names, old, key, strict=True) if a != b]
            self._disengage(", ".join(changed))

    def _poll_net(self) -> None:
        from vfkit.teleop.master import MasterSample
        from vfkit.teleop.netproc import BUTTONS, OWNER_GONE, POSE

        for r in self._net.channel.records():
            kind = r[0]
            if kind == OWNER_GONE:  # the owner's connection dropped: a trip, like silence
                self._src_engage["igtl"] = False
                if self._owner == "igtl":
                    self._owner = None
                    self.link.trip("owner disconnected")
                continue
            if self.master_source not in ("igtl", "any"):
                self.link.drop("not the selected master")
                continue
            if kind == POSE:
                pose = r[5:21].reshape(4, 4)
                self._admit("igtl", MasterSample(r[2], pose, bool(r[3]), bool(r[4])), r[1])
            elif kind == BUTTONS:
                self._admit("igtl", MasterSample(r[2], None, bool(r[3]), bool(r[4])), r[1])
        for c in self._net.channel.commands():
            name = c.get("cmd") if isinstance(c, dict) else None
            if name in NET_COMMANDS or name == "contour_propose":
                self._net_command(c)  # through the mode machine, refusals in the status
            else:
                self.link.drop("bad StationCommand")

    def _igtl_refusal(self) -> str | None:
        """Why an OpenIGTLink ``StationCommand`` other than the e-stop is not taken now, or
        None. The protocol already keeps it to the owning connection while an OpenIGTLink
        master owns the station's master; across sources: while the page or a device owns
        it, or while nobody does but a page client controls the station (and OpenIGTLink is
        not its chosen master), the person in charge is not on OpenIGTLink. A headless
        station (no page) takes them from any connection while nobody owns the master."""
        if self._owner not in (None, "igtl"):
            return f"the {self._owner} owns the master: over OpenIGTLink only the e-stop is taken"
        if self._owner is None and self.page_controller is not None:
            if self.master_source != "igtl":
                return "a page controls the station: over OpenIGTLink only the e-stop is taken"
        return None

    def _net_command(self, c: dict) -> None:
        """An OpenIGTLink station command (loop thread): the e-stop always, others as
        :meth:`_igtl_refusal` allows (a refusal is counted as ``foreign`` and reported)."""
        name = c.get("cmd")
        why = None if name == "estop" else self._igtl_refusal()
        if why is not None:
            self.link.drop("foreign")
            self.refuse(str(c.get("label") or name), why)
            return
        self.execute(c)

    def _poll_pages(self) -> None:
        from vfkit.teleop.master import MasterSample
        from vfkit.teleop.netproc import POSE

        for ch in self._channels:
            for r in ch.records():
                if r[0] == POSE:
                    if self.master_source not in ("page", "any"):
                        self.link.drop("not the selected master")
                        continue
                    pose = r[5:21].reshape(4, 4)
                    if self._page_last is not None:
                        self.page_gaps.append(r[1] - self._page_last)
                    self._page_last = r[1]
                    self._admit("page", MasterSample(r[2], pose, bool(r[3]), bool(r[4])), r[1])
            for c in ch.commands():
                self.execute(c)

    def _apply_hand(self) -> None:
        """The simulated hand pulls the tool tip with a spring while hybrid admittance is on
        and the page keeps sending the hand; otherwise it lets go."""
        h = self._hand
        if h is not None and self.ctrl.admittance.enabled:
            if time.perf_counter() - h[1] < HAND_TIMEOUT:
                f = HAND_STIFFNESS * (h[0] - self.plant.tip())
                n = float(np.linalg.norm(f))
                if n > HAND_FORCE_MAX:
                    f *= HAND_FORCE_MAX / n
                self.hand_force = f
                self.plant.push(f)
                return
            self._hand = None
        if self.hand_force.any():
            self.hand_force = np.zeros(3)
            self.plant.push(self.hand_force)

    def _source(self, t: float, ctrl: Controller) -> np.ndarray:
        if self._net is not None and not self._net._closed:
            self._poll_net()
        if self._channels:
            self._poll_pages()
        while True:
            try:
                name, action = self._requests.get_nowait()
            except queue.Empty:
                break
            try:
                d = action()
                if d is not None and not getattr(d, "ok", True):
                    self.refuse(name, d.reason)
            except Exception as e:  # a bad request must not stop the loop
                self.refuse(name, f"{type(e).__name__}: {e}")
            self._transitions()
        while self._device_inbox:
            sample, arrival = self._device_inbox.popleft()
            self._admit("device", sample, arrival)
        self._transitions()
        if self._hand is not None or self.hand_force.any():
            self._apply_hand()
        twist = self.link.twist(step=ctrl.cfg.dt)  # each step whole, however late the tick
        if self._owner is not None and self.link.watchdog == "tripped":
            # a trip (silence, a screened jump) ends the ownership: a fresh engage again
            self._src_engage[self._owner] = True
            self._owner = None
            self.disengaged_by = "watchdog"  # what the page's banner names
        if not self.link.engaged or self.link.holding:
            return None  # nobody drives: the arm holds, a fixture's correction included
        return twist

    def _on_tick(self, t: float, plant: PumaPlant, ctrl: Controller) -> None:
        f = self.link.force(ctrl.force_feedback)
        now = time.perf_counter()
        dt = now - self._last_now
        self._last_now = now
        if dt > self._win_max:
            self._win_max = dt
        q = plant.data.qpos[:6]
        self._snap = (now, q.copy(), f, self._snap[3] + 1)
        hook = self.tick_hook
        if hook is not None:
            try:
                hook(t, plant, ctrl)
            except Exception as e:  # noqa: BLE001 - a failing hook must not stop the loop
                self.tick_hook = None
                if self.study is not None:
                    self.study.state, self.study.current = "waiting", None
                self.refuse("trial", f"aborted, not counted: {type(e).__name__}: {e}")
        rec = self._recorder
        if rec is not None:
            if self._rec_t0 is None:
                self._rec_t0 = t
            rec.add(
                t - self._rec_t0,
                q,
                plant.data.qvel[:6],
                plant.tip(),
                ctrl.commanded_twist,
                ctrl.desired_twist,
                f,
                ctrl.fixture_diag,
                "fault" if ctrl.modes.fault is not None else ctrl.modes.mode.value,
                ctrl.modes.fixture,
                self.engaged,
            )
        out = list(self._channels)
        if self._net is not None and not self._net._closed:
            out.append(self._net.channel)
        for ch in out:
            ch.write_snapshot(now, q, f)
        self._status_countdown -= 1
        if self._status_countdown <= 0:  # the status text at 50 Hz
            self._win_maxes.append(self._win_max)
            self._win_max = 0.0
            if out:
                s = self.status()
                for ch in out:
                    ch.write_status(s)
            self._status_countdown = 20

    def run(
        self, seconds: float | None = None, chunk: float = 1.0, realtime: bool | str = False
    ) -> dict:
        """Run the paced loop for ``seconds`` (None: until :meth:`stop`); returns timing.

        ``realtime`` asks the OS for the FIFO real-time scheduling class for this thread
        (Linux, needs the privilege): ``True`` raises a RuntimeError that says so when it is
        refused, ``"auto"`` goes on without it (:attr:`realtime` says which). Fewer of the
        operating system's stalls reach the loop, and no other program's load (a browser
        rendering the page on the same cores), none of the hypervisor's."""
        was_realtime = False
        if realtime:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
                self.realtime = was_realtime = True
            except (AttributeError, PermissionError, OSError) as e:
                self.realtime = False
                if realtime != "auto":
                    raise RuntimeError(
                        f"real-time scheduling refused ({e}); run without --realtime, or give "
                        "this user the privilege (e.g. CAP_SYS_NICE or an rtprio limit)"
                    ) from None
        nice_was = None
        if realtime and not self.realtime:  # no FIFO class: at least above the page process
            from vfkit.station.pageproc import PAGE_NICE, raise_priority

            tid = threading.get_native_id()
            nice_was = os.getpriority(os.PRIO_PROCESS, tid)
            if not raise_priority(PAGE_NICE - 2):  # this thread only; where the OS allows
                nice_was = None
        prev_switch = sys.getswitchinterval()
        sys.setswitchinterval(1e-4)  # other threads hand the interpreter back within 0.1 ms
        runner = LoopRunner(
            self.plant,
            self.ctrl,
            source=self._source,
            paced=True,
            on_tick=self._on_tick,
            deadline=self.deadline,
            deadline_misses=self.deadline_misses,
        )
        left = math.inf if seconds is None else float(seconds)
        try:
            while left > 1e-9 and not self._stop.is_set():
                step = min(chunk, left)
                stats = runner.run(step)
                self.periods_us.extend(stats.period_us.tolist())
                if stats.period_us.size:
                    self._p99_us = float(np.percentile(stats.period_us, 99))
                self.missed += stats.missed
                self.ticks += stats.ticks
                left -= step
        finally:
            sys.setswitchinterval(prev_switch)
            if was_realtime:  # this thread back in the normal class
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            if nice_was is not None:  # and back to its nice value
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice_was)
        return self.timing()

    def timing(self) -> dict:
        """Loop period p50/p99/max (µs) and missed deadlines so far, plus the latencies."""
        per = np.asarray(self.periods_us)

        def pct(a, q):
            a = np.asarray(a)
            return float(np.percentile(a, q)) if a.size else float("nan")

        lat = np.asarray(self.link.latency) * 1e6
        fl = list(self.force_latency) + (self._net.force_latency if self._net else [])
        flat = np.asarray(fl) * 1e6
        return {
            "ticks": self.ticks,
            "period_us_p50": pct(per, 50),
            "period_us_p99": pct(per, 99),
            "period_us_max": float(per.max()) if per.size else float("nan"),
            "missed_deadlines": self.missed,
            "pose_to_twist_us_p50": pct(lat, 50),
            "pose_to_twist_us_p99": pct(lat, 99),
            "force_to_message_us_p50": pct(flat, 50),
            "force_to_message_us_p99": pct(flat, 99),
        }

    # ------------------------------------------------------------------ status out
    def status(self) -> dict:
        """The station's status for a client (mode, fixture, engaged, watchdog, counts)."""
        st = self.ctrl.status()
        dropped = self.dropped()
        return {
            "mode": st["mode"],
            "fixture": st["fixture"],
            "engaged": self.engaged,
            "clutched": self._owner is not None and self.link.clutched,
            "owner": self._owner,
            "disengaged_by": self.disengaged_by,
            "watchdog": self.link.watchdog,
            "trip_reason": self.link.trip_reason,  # the last trip's: watchdog timeout, a jump
            # the master went quiet for its hold_after (the page: 0.25 s): the arm holds
            "holding": bool(self.link.holding),
            "holds": int(self.link.holds),
            "dropped": int(sum(dropped.values())),
            "dropped_by_reason": dropped,
            "rejected": st["rejected"],
            "fault": st["fault"],
            "refused": [list(x) for x in list(self.refused)[-5:]],
            "refused_total": self.refused_total,
            "outcome": dict(zip(("seq", "ok", "name", "reason"), self.outcome, strict=True)),
            "motors_ready": bool(self.ctrl.modes.ready.all()),
            "fixture_state": _fixture_state(self.ctrl.fixture_diag),
            "realtime": self.realtime,
            "master": self.master_source,
            "study": None if self.study is None else self.study.status(),
            "contour": self._contour_status(),
            "tissue": self.tissue,
            "camera": self.camera_status,
            "surface": None if self.surface is None else {"residual_mm": self.surface.residual_mm},
            "force": [float(x) for x in self._snap[2]],
            "admittance": self.ctrl.modes.admittance,
            "hand_force": [float(x) for x in self.hand_force],
            "gains": self._gains,
            "scene": {
                "version": self.scene_version,
                "path": self.scene_path,
                "contour": self._active_contour_view,
            },
            # absolute paths: the page's reader is not in the station's working folder
            "recording": None if self._recorder is None else _absolute(self._recorder.path),
            "recording_s": (
                0.0
                if self._recorder is None or self._rec_t0 is None
                else float(self.ctrl.t - self._rec_t0)
            ),
            "recordings": [_absolute(r) for r in self.recordings[-5:]],  # the last finished
            "loop": {
                "ticks": self.ticks,
                "missed": self.missed,
                "period_max_us_1s": 1e6 * max(self._win_maxes, default=0.0),
                "period_p99_us": self._p99_us,
                "nominal_us": 1e6 * self.ctrl.cfg.dt,
            },
        }

    @property
    def engaged(self) -> bool:
        """True while the master's owner drives the slave (engaged after a fresh engage,
        not clutched, watchdog ok)."""
        return self._owner is not None and self.link.engaged

    def _contour_status(self) -> dict:
        """The waiting contour's view for the page, and its version."""
        pending = None if self.pending_contour is None else self._pending_view
        return {"version": self.contour_version, "pending": pending}

    def stream_to(self, send: Callable[[bytes], object], rate: float = 250.0) -> None:
        """Start the streamer thread: ``ToolToBase``, ``MasterForce``, ``StationStatus`` at
        ``rate`` Hz through ``send`` (e.g. :meth:`IGTLServer.send`)."""
        from vfkit.teleop.igtl import string_message, transform_message

        if not (math.isfinite(rate) and 1.0 <= rate <= 1000.0):
            raise ValueError(f"stream rate must be in [1, 1000] Hz, got {rate!r}")
        arm = station_arm(plant=self.plant.config)  # its own Pinocchio data: thread-safe
        period = 1.0 / rate

        def loop() -> None:
            nxt = time.perf_counter()
            last_seq = -1
            while not self._stop.is_set():
                t_snap, q, f, seq = self._snap
                T = arm.fk(q)
                data = (
                    transform_message("ToolToBase", T)
                    + string_message("MasterForce", {"force": [float(x) for x in f]})
                    + string_message("StationStatus", self.status())
                )
                send(data)
                if seq != last_seq:
                    self.force_latency.append(time.perf_counter() - t_snap)
                    last_seq = seq
                nxt += period
                time.sleep(max(0.0, nxt - time.perf_counter()))

        self._streamer = threading.Thread(target=loop, name="station-stream", daemon=True)
        self._streamer.start()
