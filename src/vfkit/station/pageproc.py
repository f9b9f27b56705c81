"""The station page in a process of its own, so the page server never holds the control
loop's interpreter lock.

The loop process (:class:`PageProcess`, started by :meth:`LiveStation.serve_page`) owns a
:class:`~vfkit.teleop.netproc.Channel`: the page process writes its handle's poses into the
record ring and its commands (JSON mappings, :meth:`LiveStation.execute`) into the command
ring; the loop reads both once per tick and writes back the snapshot (joint values, master
force) every tick and the status text at 50 Hz. :class:`RemoteStation` is the page
process's view of the station: what :class:`~vfkit.station.page.StationPage` reads and sends.

The child is ``python -m vfkit.station.pageproc``; it loads what the page needs (viser, the
arm's model and meshes, the plots' matplotlib), then reads one line of JSON configuration
from stdin (the channel's name and the page's token among it: the parent makes it, so it
never travels on a command line or in a log), answers ``ready PORT`` or ``error MESSAGE``,
then serves until stdin says ``stop`` or closes; ``errors`` asks for the page's kept
view-refresh errors and ``stats`` for its heartbeat's record (one line of JSON back each).
Because the child loads before it needs its configuration, :func:`prestart` can start it at
once, while the loop process is still building the station: the next :class:`PageProcess`
takes it over.
"""

from __future__ import annotations

import atexit
import json
import select
import subprocess
import sys
import threading
import time

import numpy as np

from vfkit.teleop.netproc import POSE, Channel

#: Modules the page imports as it builds its first view, loaded by the child before its
#: configuration arrives (a missing one is left to the page to report).
PRELOAD = (
    "viser",
    "pinocchio",
    "yourdfpy",
    "trimesh.creation",
    "matplotlib.figure",
    "matplotlib.backends.backend_agg",
    "vfkit.scene",
    "vfkit.sim",
    "vfkit.specify",
    "vfkit.robot.export",
    "vfkit.station.config",
    "vfkit.station.webguard",
    "vfkit.station.page",
)

#: The child's command line (the parent may start it before importing this module).
COMMAND = ("-m", "vfkit.station.pageproc")

_prestarted: subprocess.Popen | None = None

#: The page process's nice value when the OS allows it (root, CAP_SYS_NICE, an RLIMIT_NICE):
#: that of chromium's display threads, which run at −8 when they may. The page's heartbeat is
#: the operator's link to the arm; at the default 0 it got a sixth of the CPU a browser at −8
#: got, and came up to 0.9 s late (``vfkit soak --page``).
PAGE_NICE = -8


def raise_priority(nice: int = PAGE_NICE) -> bool:
    """Lower this thread's nice value to ``nice`` (threads it starts inherit it) if the OS
    allows; True if it now runs at ``nice`` or better, False otherwise (nothing changes)."""
    import os
    import threading

    tid = threading.get_native_id()
    try:
        if os.getpriority(os.PRIO_PROCESS, tid) > nice:
            os.setpriority(os.PRIO_PROCESS, tid, nice)
        return os.getpriority(os.PRIO_PROCESS, tid) <= nice
    except (AttributeError, OSError):  # not permitted, or no per-thread priorities here
        return False


def _spawn() -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, *COMMAND],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        bufsize=1,
    )


def prestart(proc: subprocess.Popen | None = None) -> None:
    """Start a page process now (or adopt ``proc``, started as ``python`` + :data:`COMMAND`
    with piped text stdin and stdout), so that it loads while the caller builds its station;
    the next :class:`PageProcess` takes it over (one left unused ends with this process)."""
    global _prestarted
    if proc is not None:
        _discard_prestarted()
        _prestarted = proc
    elif _prestarted is None or _prestarted.poll() is not None:
        _prestarted = _spawn()


def _take_prestarted() -> subprocess.Popen:
    """The prestarted page process if one is alive, else a fresh one."""
    global _prestarted
    proc, _prestarted = _prestarted, None
    return proc if proc is not None and proc.poll() is None else _spawn()


@atexit.register
def _discard_prestarted() -> None:
    global _prestarted
    proc, _prestarted = _prestarted, None
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait(10)


def _display_spec(scene) -> dict:
    """The scene's planes and curves as a self-contained spec (curves as their built
    points), plus each fixture's type and plane and curve names and the constraints'
    geometry: what the page draws."""
    from vfkit.station.page_view import constraint_geometry

    spec = scene.spec.model_dump(mode="json", exclude_none=True)
    curves = {
        name: {"points": c.points.tolist(), "closed": bool(c.closed)}
        for name, c in scene.curves.items()
    }
    fixtures = {
        name: {
            k: f[k] for k in ("type", "plane", "curve", "target", "point", "direction") if k in f
        }
        for name, f in spec.get("fixtures", {}).items()
    }
    return {
        "planes": spec.get("planes", {}),
        "curves": curves,
        "fixtures": fixtures,
        "constraints": constraint_geometry(scene.constraints),
    }


class PageProcess:
    """Start and stop the page process for ``station`` (loop-process side).

    ``token``: None (the default) makes a fresh one; ``no_token=True`` serves without one,
    accepted only on a loopback host. ``allow_hosts``: more host names the page may be
    reached by (DNS names of a host it is bound to, for example). :attr:`url` is the address
    to open, with the token."""

    def __init__(
        self,
        station,
        host: str = "127.0.0.1",
        port: int = 8080,
        heartbeat: float = 30.0,
        view_rate: float = 20.0,
        start_timeout: float = 60.0,
        token: str | None = None,
        no_token: bool = False,
        allow_hosts: tuple[str, ...] | list[str] = (),
    ) -> None:
        from vfkit.station.webguard import LOOPBACK_HOSTS, new_token

        if no_token and host not in LOOPBACK_HOSTS:
            raise ValueError(
                f"a page without a token is served on loopback only, not on {host!r}: any "
                "machine that reaches it could drive the robot"
            )
        if token is not None and (not isinstance(token, str) or len(token) < 22):
            raise ValueError("a page token needs at least 22 characters (128 bits)")
        if token is not None and not token.replace("-", "").replace("_", "").isalnum():
            raise ValueError("a page token is URL-safe text: letters, digits, - and _")
        self.token = None if no_token else (token or new_token())
        for name, v, lo, hi in (
            ("heartbeat", heartbeat, 20.0, 200.0),
            ("view rate", view_rate, 1.0, 60.0),
        ):
            if not (np.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"page {name} must be in [{lo:g}, {hi:g}] Hz, got {v!r}")
        self.channel = Channel()
        config = {
            "host": host,
            "port": int(port),
            "heartbeat": float(heartbeat),
            "view_rate": float(view_rate),
            "plant": station.plant.config.model_dump(mode="json"),
            "scene": _display_spec(station.scene),
            "R_master_to_robot": station.link.R.tolist(),
            "q_min": station.ctrl.arm.q_min.tolist(),
            "q_max": station.ctrl.arm.q_max.tolist(),
            "status": station.status(),
            "q": station.plant.data.qpos[:6].tolist(),
            "tissue": getattr(station, "tissue", "plane"),
            "camera_rate": float(getattr(station, "camera_rate", 15.0)),
            "token": self.token,
            "allow_hosts": [str(h) for h in allow_hosts],
            "channel": self.channel.name,
        }
        self.channel.write_status(config["status"])
        self.channel.write_snapshot(time.perf_counter(), station.plant.data.qpos[:6], np.zeros(3))
        self.proc = _take_prestarted()
        self._lock = threading.Lock()
        self._closed = False
        try:
            self.proc.stdin.write(json.dumps(config) + "\n")
            self.proc.stdin.flush()
            line = self._readline(start_timeout)
        except BaseException:  # interrupted while starting: leave nothing behind
            self._kill()
            raise
        if not line.startswith("ready "):
            self._kill()
            why = line.removeprefix("error ") or "it exited without a word"
            raise OSError(98, f"the page process did not start: {why}")
        self.host, self.port = host, int(line.split()[1])

    @property
    def url(self) -> str:
        """The page's address, with its token (what an operator opens)."""
        base = f"http://{self.host}:{self.port}/"
        return base if self.token is None else f"{base}?token={self.token}"

    def _readline(self, timeout: float) -> str:
        ready = select.select([self.proc.stdout], [], [], timeout)[0]
        return self.proc.stdout.readline().strip() if ready else ""

    def _kill(self) -> None:
        self.proc.kill()
        self.proc.wait(10)
        self.channel.close(unlink=True)
        self._closed = True

    def errors(self) -> list[str]:
        """The page's view-refresh errors so far (kept by the page, never raised)."""
        with self._lock:
            if self._closed:
                return list(getattr(self, "_final_errors", []))
            self.proc.stdin.write("errors\n")
            self.proc.stdin.flush()
            line = self._readline(10.0)
        return json.loads(line) if line.startswith("[") else [f"no answer: {line!r}"]

    def stats(self) -> dict:
        """The page's heartbeat record (:meth:`StationPage.stats`), or {} once closed."""
        with self._lock:
            if self._closed:
                return {}
            self.proc.stdin.write("stats\n")
            self.proc.stdin.flush()
            line = self._readline(10.0)
        return json.loads(line) if line.startswith("{") else {}

    def close(self) -> None:
        """Stop the page process (its errors stay readable through :meth:`errors`)."""
        with self._lock:
            if self._closed:
                return
            try:
                self.proc.stdin.write("stop\n")
                self.proc.stdin.flush()
                out, _ = self.proc.communicate(timeout=15)
                lines = [ln for ln in out.splitlines() if ln.startswith("[")]
                self._final_errors = json.loads(lines[-1]) if lines else []
            except (OSError, ValueError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(5)
            self.channel.close(unlink=True)
            self._closed = True


class RemoteStation:
    """The page process's view of the station: snapshot and status in, commands and the
    handle's poses out, all through the channel."""

    def __init__(self, channel: Channel, config: dict) -> None:
        from vfkit.scene import build_scene
        from vfkit.sim import PlantConfig
        from vfkit.station.config import station_arm

        self.ch = channel
        self.config = config
        self.plant_config = PlantConfig.model_validate(config["plant"])
        self.arm = station_arm(plant=self.plant_config)
        self.R = np.array(config["R_master_to_robot"])
        self.q_min, self.q_max = np.array(config["q_min"]), np.array(config["q_max"])
        spec = config["scene"]
        self.fixture_geometry = spec["fixtures"]  # name → {type, plane, curve}
        self.constraint_geometry = spec.get("constraints", {})  # name → what is drawn
        self.scene = build_scene(
            {"planes": spec["planes"], "curves": spec["curves"]}, source="page scene"
        )
        self.tissue = config.get("tissue", "plane")
        self.camera_rate = float(config.get("camera_rate", 15.0))
        self.contour_points: np.ndarray | None = None  # the accepted contour, as drawn
        self._status = config["status"]
        self._text = ""
        self._q = np.array(config["q"], dtype=float)
        self._f = np.zeros(3)
        self._lock = threading.Lock()

    def _read(self) -> None:
        snap = self.ch.read_snapshot()
        if snap is None:
            return
        _, q, f, text, _ = snap
        self._q, self._f = q, f
        if text and text != self._text:
            try:
                self._status = json.loads(text)
                self._text = text
            except ValueError:
                pass  # a status cut mid-write: keep the last good one

    def snapshot(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint values (6,) rad and master force (3,) N (master frame), newest."""
        self._read()
        return self._q.copy(), self._f.copy()

    def status(self) -> dict:
        """The station's newest status (:meth:`LiveStation.status`)."""
        self._read()
        return self._status

    def send(self, cmd: str, **args) -> None:
        """Queue one command for the loop (:meth:`LiveStation.execute`); nothing once the
        channel is closed (the page shutting down)."""
        with self._lock:
            if self.ch.cmd_head is not None:
                self.ch.put_command({"cmd": cmd, **args})

    def push_pose(self, pose: np.ndarray, engage: bool, clutch: bool) -> None:
        """One browser-handle sample (4×4 pose, robot frame, m) with its buttons; nothing
        once the channel is closed."""
        with self._lock:
            if self.ch.head is not None:
                self.ch.put(POSE, time.perf_counter(), time.monotonic(), engage, clutch, pose)

    def set_contour(self, view: dict) -> None:
        """The accepted contour (the status's view: points, origin, normal) as the drawn
        plane ``table`` and curve ``circle``."""
        from vfkit.specify import Contour, scene_with_contour

        c = Contour(
            np.array(view["points"]),
            np.array(view["origin"]),
            np.array(view["normal"]),
            float(view.get("residual_mm", 0.0)),
            surface=view.get("surface"),
        )
        self.scene = scene_with_contour(c, self.scene)
        self.contour_points = np.array(view["points"])

    def load_scene(self, path: str) -> None:
        """Reload the drawn geometry from a scene file the loop has just swapped in."""
        from vfkit.scene import load_scene, with_task_geometry

        scene = with_task_geometry(load_scene(path))
        shown = _display_spec(scene)
        self.fixture_geometry, self.constraint_geometry = shown["fixtures"], shown["constraints"]
        self.scene = scene
        self.contour_points = None


def _preload() -> None:
    """Before the configuration arrives: import :data:`PRELOAD`, build the arm's frame
    registration (the page's model is built on it) and load (on a first start: compile) the
    curve kernels of the first view (a curve's index, the tool tip's closest point)."""
    import importlib

    for name in PRELOAD:
        try:
            importlib.import_module(name)
        except ImportError:
            pass
    from vfkit.geometry import Curve
    from vfkit.robot.puma import seed_frame_map

    seed_frame_map()
    th = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
    ring = Curve(np.column_stack([np.cos(th), np.sin(th), np.zeros_like(th)]), closed=True)
    ring.closest_point(np.eye(4)[:3, 3])  # the tip: a column of the tool's pose


def _serve() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops us
    raise_priority()  # before any other thread starts: they all inherit it
    out, sys.stdout = sys.stdout, sys.stderr  # nothing but our answers reaches the parent
    try:
        _preload()
    except Exception:  # noqa: BLE001 - the page's own build reports what is missing
        pass
    line = sys.stdin.readline()
    if not line.strip():
        return  # prestarted, and its parent went away (or never served a page)
    config = json.loads(line)
    try:  # viser's own banner names the address without its token: the parent prints ours
        import rich

        rich.get_console().quiet = True
    except ImportError:
        pass
    ch = Channel(config["channel"])
    page = None
    try:
        from vfkit.station.page import StationPage

        remote = RemoteStation(ch, config)
        page = StationPage(
            remote,
            host=config["host"],
            port=config["port"],
            heartbeat=config["heartbeat"],
            view_rate=config["view_rate"],
            token=config.get("token"),
            allow_hosts=tuple(config.get("allow_hosts", ())),
        )
    except Exception as e:  # noqa: BLE001 - reported to the parent, which raises it
        print(f"error {type(e).__name__}: {e}".replace("\n", " "), file=out, flush=True)
        ch.close()
        return
    print(f"ready {page.port}", file=out, flush=True)
    try:
        for line in sys.stdin:
            word = line.strip()
            if word == "stop":
                break
            if word == "errors":
                print(json.dumps(list(page.errors)), file=out, flush=True)
            if word == "stats":
                print(json.dumps(page.stats()), file=out, flush=True)
    finally:
        errors = list(page.errors)
        page.close()
        try:
            print(json.dumps(errors), file=out, flush=True)
        except BrokenPipeError:  # the parent is gone already
            pass
        ch.close()


if __name__ == "__main__":
    _serve()
