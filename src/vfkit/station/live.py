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

The class is assembled from parts, one concern each, that share the state set here:
:mod:`vfkit.station.commands` (the request queue, refusals and the commands),
:mod:`vfkit.station.tissue` (contours and the registered tissue),
:mod:`vfkit.station.ownership` (one owner of the master, engaged afresh) and
:mod:`vfkit.station.status` (status and timing). This module holds the loop's wiring: the
start, the per-tick source and output, the recording, the page's and the network's
processes, and the streamer.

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

import numpy as np

from vfkit.control import Controller, ControllerConfig
from vfkit.scene import Scene, with_task_geometry
from vfkit.sim import PlantConfig, PumaPlant
from vfkit.station.commands import REFUSAL_MAX, StationCommands
from vfkit.station.config import Q_START, station_arm
from vfkit.station.loop import LoopRunner
from vfkit.station.operator import ScriptedOperator
from vfkit.station.ownership import MASTER_SOURCES, NET_COMMANDS, StationOwnership
from vfkit.station.session import TASKS, start_task_space
from vfkit.station.status import StationStatusReport
from vfkit.station.tissue import CONTOUR_REACH, TISSUES, StationTissue
from vfkit.teleop.master import MasterConfig, MasterLink

__all__ = [  # with the parts' constants, where callers have always found them
    "CONTOUR_REACH",
    "HAND_FORCE_MAX",
    "HAND_STIFFNESS",
    "HAND_TIMEOUT",
    "MASTER_SOURCES",
    "NET_COMMANDS",
    "REFUSAL_MAX",
    "STATION_FORCE_STIFFNESS",
    "TISSUES",
    "LiveStation",
    "station_scene",
]

#: Penetration stiffness (N/m) of the station's force feedback when a fixture sets none:
#: 1 mm into a plane is 0.5 N at the master; 16 mm reach the default 8 N saturation.
STATION_FORCE_STIFFNESS = 500.0
#: The page's simulated hand (hybrid admittance): a spring (N/m) from the tool tip to the
#: dragged hand, saturated at HAND_FORCE_MAX (N), let go when the hand is silent for
#: HAND_TIMEOUT (s). 3 cm of pull give 9 N, 3.6 cm/s at the default admittance gain.
HAND_STIFFNESS, HAND_FORCE_MAX, HAND_TIMEOUT = 300.0, 20.0, 0.25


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


#: A recording's columns with the passivity layer on (J, the session's): the bridge's master
#: port energy into the link as received, the slave port's in and out, and its dissipation.
PASSIVITY_COLUMNS = (
    ("passivity_master_in", "J"),
    ("passivity_slave_in", "J"),
    ("passivity_slave_out", "J"),
    ("passivity_dissipated", "J"),
)


class LiveStation(StationCommands, StationTissue, StationOwnership, StationStatusReport):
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
        passivity: bool = False,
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
        self.scene = scene = with_task_geometry(scene or station_scene())
        pc = (scene.plant or PlantConfig()).model_copy(update={"seed": seed})
        cc = scene.controller or ControllerConfig()
        if "tool_mass" not in cc.model_fields_set:
            cc = cc.model_copy(update={"tool_mass": pc.tool_mass})
        self.link = MasterLink(master)
        self._force_stiffness = force_stiffness
        self._prepare(scene)
        self.plant = PumaPlant(pc, q0=Q_START)
        self.ctrl = Controller(
            station_arm(plant=pc), cc, fixtures=scene.fixtures, constraints=scene.constraints
        )
        op = ScriptedOperator(task, scene.planes["table"], scene.curves["circle"])
        # on the dome the tool starts on the tissue, at its top (the plane's origin)
        start = scene.planes["table"].origin if tissue == "dome" else op.reference(0.0)
        start_task_space(self.plant, self.ctrl, np.asarray(start, dtype=float))
        self.task = task
        #: what the station chose at start-up that its caller should say
        self.start_notes: list[str] = []
        if vf and task not in scene.fixtures:
            self.start_notes.append(
                f"the scene has no fixture {task!r}: the station starts with none on (apply "
                f"one of {', '.join(scene.fixtures) or 'none'} in the page or by command)"
            )
        elif vf:
            d = self.ctrl.fixture_on(task)
            if not d.ok:
                raise RuntimeError(f"fixture {task!r} refused: {d.reason}")
        for name in [n for n, c in scene.constraints.items() if c.start_on]:  # on from the start
            d = self.ctrl.constraint_on(name)
            if not d.ok:
                self.start_notes.append(f"constraint {name!r} starts off: {d.reason}")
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
        self._init_link_state(passivity, cc.dt)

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
        # with the passivity layer on: its slave port's energies and what it dissipated (J,
        # this session's; docs/recording.md)
        extra = PASSIVITY_COLUMNS if self.passivity is not None else ()
        rec = Recorder(path, meta, extra=extra)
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

    # ------------------------------------------------------- one owner of the master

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
        port = self.passivity
        fresh = self.link.engages != self._engages_seen  # an engage edge, even within a tick
        if fresh:  # a fresh engage: the ghost starts at the tool
            self._ghost_origin = self.plant.tip() - self.link.commanded
        self._engages_seen = self.link.engages
        if port is not None and (fresh or self._owner != self._pass_owner):  # a new session:
            self._new_passivity_session()  # no energy carries over from before the engage
        if not self.link.engaged or self.link.holding:
            if port is not None:  # nothing commanded, nothing held back to give later
                port.v_cmd[:] = 0.0
                port.drift[:] = 0.0
            return None  # nobody drives: the arm holds, a fixture's correction included
        if port is not None and self._owner == "igtl":  # the haptic bridge's link
            twist = twist.copy()
            twist[:3] = port.command(twist[:3], self._energy_rx)
        return twist

    def _init_link_state(self, passivity: bool, dt: float) -> None:
        """The passivity layer's slave port on the OpenIGTLink link (``passivity``: a haptic
        bridge that owns the master sends its port's energy, ``MasterEnergy``, and gets the
        slave port's with its force; None: off), and the commanded pose's ghost."""
        self.passivity = None
        if passivity:
            from vfkit.teleop.bilateral import SlavePort
            from vfkit.teleop.passivity import PassivityLayer

            self.passivity = SlavePort(PassivityLayer(True), dt)
        self._pass_owner = None  # whose session the counts are (a fresh ownership resets)
        self._energy_rx = 0.0  # J, the owner's master port energy into the link, received
        self.passivity_dissipated_j = 0.0  # J, over every session so far
        self._engages_seen = 0  # the link's engage edges seen
        self._ghost_origin = np.zeros(3)  # m, the tool tip at the engage, less what was then

    def _new_passivity_session(self) -> None:
        """A new owner of the master (or none): the slave port's counts start again, as the
        bridge's do at its engage (docs/teleop.md)."""
        from vfkit.teleop.bilateral import SlavePort
        from vfkit.teleop.passivity import PassivityLayer

        old = self.passivity
        self.passivity_dissipated_j += old.layer.slave.dissipated
        self.passivity = SlavePort(PassivityLayer(True), old.dt)
        self._energy_rx = 0.0
        self._pass_owner = self._owner

    def _on_tick(self, t: float, plant: PumaPlant, ctrl: Controller) -> None:
        f = self.link.force(ctrl.force_feedback)
        port = self.passivity
        if port is not None:
            port.after(ctrl.force_feedback)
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
                ()
                if not rec.extra
                else (
                    self._energy_rx,
                    self.passivity.layer.slave.e_in,
                    self.passivity.layer.slave.e_out,
                    self.passivity.layer.slave.dissipated,
                ),
            )
        out = list(self._channels)
        if self._net is not None and not self._net._closed:
            out.append(self._net.channel)
        e_in = 0.0 if port is None else port.layer.slave.e_in
        for ch in out:
            ch.write_snapshot(now, q, f, e_in)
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

    # ------------------------------------------------------------------ status out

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
