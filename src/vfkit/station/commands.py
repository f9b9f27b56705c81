"""The live station's commands: the queue the loop drains between ticks, the refusals, and
the execution of each command a page, a device or an OpenIGTLink client sends.

:class:`StationCommands` is one of the parts :class:`~vfkit.station.live.LiveStation` is
assembled from; its methods run on the loop thread (``execute``) or queue work for it
(``request``), and use the station's state (``ctrl``, ``scene``, ``link``, ...) that
``LiveStation.__init__`` sets. Slow work (a scene file, a recording's file) runs in a thread
of its own and comes back through :meth:`StationCommands.request`. The contour and tissue
commands are in :mod:`vfkit.station.tissue`, the master's in :mod:`vfkit.station.ownership`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from vfkit.teleop.master import MasterConfig

#: The longest refusal (name or reason, characters) kept and shown: a reason that quotes a
#: 9,000-character fixture name is cut here.
REFUSAL_MAX = 300

#: Commands the page and camera send on their own: their success clears no refusal line.
_BACKGROUND_COMMANDS = frozenset(("hand", "camera_report", "surface", "controller", "scale"))

#: Commands refused while a live study's trial runs: they would change its condition.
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


def _flag(c: dict, key: str) -> bool:
    v = c.get(key)
    if not isinstance(v, bool):
        raise ValueError(f"{key!r} must be true or false, got {v!r}")
    return v


class StationCommands:
    """The station's requests, refusals and commands (see the module docstring)."""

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
        "constraint": "name: a scene constraint; on: bool (docs/constraints.md)",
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
        "tlx": "(vfkit study --live) scores: the finished block's NASA-TLX, "
        "{mental, physical, temporal, performance, effort, frustration}: 0-100 in steps of 5; "
        "block: the block it answers (as the status names it)",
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
        running = self.study is not None and self.study.state in ("positioning", "ready", "running")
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

    def _cmd_tlx(self, c):
        if self.study is None:
            raise ValueError("no study is running (start one with vfkit study --live)")
        return self.study.answer_tlx(c.get("scores"), c.get("block"))

    def _cmd_motors_off(self, c):
        return self.ctrl.disable_motors()

    def _cmd_controller(self, c):
        n = c.get("client")
        if n is not None and not (isinstance(n, int) and not isinstance(n, bool) and n >= 0):
            raise ValueError(f"'client' must be a client number or null, got {n!r}")
        self.page_controller = n  # a change is a transition: engagement is cleared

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

    def _cmd_constraint(self, c):
        name = c.get("name")
        if not isinstance(name, str):
            raise ValueError(f"'name' must be a constraint's name, got {name!r}")
        return self.ctrl.constraint_on(name) if _flag(c, "on") else self.ctrl.constraint_off(name)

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
        """Read, build and warm up a scene off the loop thread; the loop swaps it in. Its
        ``imports`` must have been imported at start-up: a page runs no new code."""
        from vfkit.scene import load_scene, with_task_geometry

        try:
            scene = with_task_geometry(load_scene(path, run_imports=False))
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
                for why in self.ctrl.set_constraints(scene.constraints):  # switched on
                    self.refuse("load scene", why)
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
