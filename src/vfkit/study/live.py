"""The seed's protocol with real participants at the live station (``vfkit study --live``).

The station (:class:`~vfkit.station.live.LiveStation`, its page and masters) runs as usual; a
:class:`LiveStudy` attached to it walks the same plan as the in-silico study (users, tasks and
conditions in their randomised, recorded order). The page shows the next trial — task,
condition, its number — and the participant's "Start trial". Starting it brings the tool to
the task's start point (a joint-space move, the fixture off), returns to task space and
switches the task's fixture on or off through the mode machine (a refusal is shown with its
reason). The recording begins at the participant's fresh engage and takes ``seconds`` of
the loop: rows at 20 Hz in the recording schema and the tracker's frames (the simulated
Vicra on the true tool by default; a real NDI tracker polled by a thread of its own when one
is given). A trial engaged for less than half of its rows is not counted. The finished trial
is scored and written in a thread (same file, same metadata as in silico, with
``"live": true``); "Abort trial" discards it, so an interrupted trial is never counted. When
every trial is written, ``results.json`` and the report follow. Run again on the same
folder, the study resumes with the first trial not yet written.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np

from vfkit.station.questionnaire import TLX_SCALES, tlx_scores
from vfkit.station.recording import COLUMNS, fill_row
from vfkit.study.protocol import (
    IDEAL_CHAIN,
    StudyConfig,
    _done,
    _manifest,
    _write_json,
    plan,
    summarise,
)
from vfkit.study.tracker import VICRA_RATE_HZ, SimulatedVicra, tool_position
from vfkit.study.trial import (
    SIMULATED_TRACKER,
    lap_time,
    metrics,
    tracker_columns,
    trial_metadata,
)

#: The tracker a trial file names when a real one measured it.
NDI_TRACKER = "NDI tracker (scikit-surgerynditracker)"

TASK_PROMPTS = {
    "plane": "trace the blue circle, keeping the tool on the plane",
    "curve": "trace the blue circle, keeping the tool on it",
    "within": "move the tool about inside the blue circle, on the plane, without leaving it",
}
#: The least share of a trial's rows with the master engaged for it to count.
MIN_ENGAGED = 0.5
#: How long the arm rests at the start point before task space (s).
SETTLE_S = 0.3


class TrackerThread:
    """A real tracker polled at its own pace by a thread (``get_frame()`` blocks on the
    device); :meth:`latest` gives the newest tool position (3,) m in the robot frame, or NaN
    when the tool is not seen, the newest frame is older than ``stale`` s, or the tracker
    failed (:attr:`error`). ``T_tracker_robot`` (4×4, m: the robot base in the tracker's
    frame) and ``tip_mm`` (the tool tip in the marker's frame) place the tip."""

    def __init__(
        self,
        tracker,
        T_tracker_robot: np.ndarray | None = None,
        tip_mm: np.ndarray | None = None,
        rate: float = 60.0,
        stale: float = 0.25,
    ) -> None:
        self.tracker, self.T, self.tip = tracker, T_tracker_robot, tip_mm
        self.period = 1.0 / rate  # at most this often, so it never spins on the lock
        self.stale = stale
        self._latest = np.full(3, np.nan)
        self._when = -np.inf
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="tracker", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                t0 = time.monotonic()
                _, _, _, tracking, _ = self.tracker.get_frame()
                self._latest = tool_position(tracking[0], self.T, self.tip)
                self._when = time.monotonic()
                self._stop.wait(max(0.0, self.period - (time.monotonic() - t0)))
        except BaseException as e:  # reported in the status; the loop never sees it
            self.error = e

    def latest(self) -> np.ndarray:
        if self.error is not None or time.monotonic() - self._when > self.stale:
            return np.full(3, np.nan)
        return self._latest.copy()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)


def block_key(spec) -> str:
    """A block's name: one user's trials of one task under one condition."""
    return f"u{spec.user:02d}-{spec.task}-{spec.condition}"


class LiveStudy:
    """The protocol driven from the station's page (see the module docstring)."""

    def __init__(self, station, config: StudyConfig, out: str | Path, tracker=None) -> None:
        self.st = station
        if config.order == "random":
            raise ValueError(
                "a live study asks the NASA-TLX after each block of one task and condition; "
                "--order random interleaves the conditions: use seed or counterbalanced"
            )
        config = config.model_copy(update=IDEAL_CHAIN)  # the lab's rig is the chain
        self.config = config
        self.out = Path(out)
        (self.out / "trials").mkdir(parents=True, exist_ok=True)
        self.specs = plan(config)
        manifest = {**_manifest(config, self.specs), "live": True}
        for t in manifest["trials"]:
            t["operator"] = None  # real participants: no simulated operator
        mpath = self.out / "study.json"
        if mpath.exists():
            try:
                old = json.loads(mpath.read_text())
            except (OSError, ValueError, RecursionError) as e:
                raise ValueError(
                    f"{mpath} is damaged ({type(e).__name__}); use another folder"
                ) from None
            keys = ("config", "trials", "scene_sha256", "vfkit_version")
            if not isinstance(old, dict) or any(old.get(k) != manifest.get(k) for k in keys):
                raise ValueError(
                    f"{self.out} holds a study with other settings or another vfkit version"
                )
        else:
            _write_json(mpath, manifest)
        for spec in self.specs:
            spec.params = None  # a person, not the operator model
        self.results: dict[str, dict] = {}
        for s in self.specs:
            m = _done(self._path(s), s)
            if m is not None:
                self.results[s.name] = m
        self.tracker = tracker  # a TrackerThread, or None for the simulated Vicra
        # waiting, running, writing, questionnaire (a block's NASA-TLX), done
        self.state = "waiting"
        self.current = None
        self.last = None  # the last finished trial's table metric (mm)
        self.note: str | None = None  # why the last trial was not counted
        self._k = 0
        self._lock = threading.Lock()
        self.tlx: dict[str, dict] = self._read_tlx()
        self.asking: str | None = None  # the block whose NASA-TLX is asked
        self._settle()
        station.study = self

    # ------------------------------------------------------------ the questionnaire
    def _read_tlx(self) -> dict[str, dict]:
        """The answers kept in ``tlx.json``: each checked against this study's blocks and
        the scales, and kept only where every trial of its block is on file; a damaged file or
        entry is dropped, and its block asked again."""
        path = self.out / "tlx.json"
        if not path.is_file():
            return {}
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError, RecursionError):
            return {}
        blocks = {block_key(s): s for s in self.specs}
        done = {
            key
            for key in blocks
            if all(x.name in self.results for x in self.specs if block_key(x) == key)
        }
        out = {}
        for key, v in data.items() if isinstance(data, dict) else ():
            spec = blocks.get(key)
            try:
                rated = tlx_scores({k: v[k] for k in TLX_SCALES})
            except (KeyError, TypeError, ValueError):
                continue
            same = (v.get("user"), v.get("task"), v.get("condition"))
            if key in done and same == (spec.user, spec.task, spec.condition):
                out[key] = self._entry(spec, rated)  # an answer for trials on file only
        return out

    def _entry(self, spec, rated: dict[str, int]) -> dict:
        ids = self.config.participants
        return {
            "user": spec.user,
            **({} if ids is None else {"participant": ids[spec.user - 1]}),
            "task": spec.task,
            "condition": spec.condition,
            **rated,
            "raw_tlx": float(np.mean([rated[k] for k in TLX_SCALES])),
        }

    def _unanswered(self) -> str | None:
        """The first finished block (in the plan's order) without its NASA-TLX."""
        for s in self.specs:
            key = block_key(s)
            if key in self.tlx:
                continue
            block = [x for x in self.specs if block_key(x) == key]
            if all(x.name in self.results for x in block):
                return key
        return None

    def _settle(self) -> None:
        """The state once no trial runs: a block's questionnaire first, then the next
        trial, else the results (written when the last answer or trial comes in, and on a
        resume of a finished study). A failure to write them is reported, never raised: the
        study is done, and run again on the folder it writes them."""
        asking = self._unanswered()
        if asking is not None:
            self.asking, self.state = asking, "questionnaire"
        elif self._next() is not None:
            self.asking, self.state = None, "waiting"
        else:
            self.asking = None
            if self.state != "done":
                try:
                    self._write_results()
                except Exception as e:  # noqa: BLE001 - reported; the trial files stand
                    self.st.refuse(
                        "study",
                        f"results.json not written ({type(e).__name__}: {e}); run the study "
                        "again on the same folder to write it",
                    )
            self.state = "done"

    def answer_tlx(self, scores: object, block: object = None):
        """The asked block's NASA-TLX from the page (loop thread): ``scores`` maps each of
        :data:`TLX_SCALES` to 0-100, ``block`` names the block the page showed (an answer
        meant for another block is refused); kept in ``tlx.json`` (written whole, by a
        thread of its own, as are the results when it was the last)."""
        from vfkit.control.modes import Decision

        asking = self.asking
        if self.state != "questionnaire" or asking is None:
            return Decision(False, "no questionnaire is asked now")
        if not isinstance(block, str) or block != asking:
            return Decision(
                False,
                f"that answer was for {block!r}; the page now asks {asking!r} (send its block)",
            )
        rated = tlx_scores(scores)
        spec = next(s for s in self.specs if block_key(s) == asking)
        self.tlx[asking] = self._entry(spec, rated)
        self.state, self.asking = "writing", None

        def write() -> None:
            try:
                _write_json(self.out / "tlx.json", self.tlx)
            except OSError as e:  # kept in memory; written with the next answer
                self.st.refuse("questionnaire", f"tlx.json not written: {e}")
            self._settle()

        threading.Thread(target=write, name="tlx-write", daemon=True).start()
        return Decision(True)

    def _path(self, spec) -> Path:
        return self.out / "trials" / f"{spec.name}.parquet"

    def _next(self):
        return next((s for s in self.specs if s.name not in self.results), None)

    # ------------------------------------------------------------- loop thread
    def start(self):
        """Start the next trial (loop thread, the page's "Start trial"): the tool is moved to
        the task's start point, then the trial waits for a fresh engage."""
        from vfkit.control.modes import Decision

        if self.state == "questionnaire":
            return Decision(False, "answer the NASA-TLX for the block just finished first")
        if self.state != "waiting":
            busy = {"positioning": "moving to its start", "ready": "waiting for Engage"}
            return Decision(
                False,
                f"a trial is {busy.get(self.state, self.state)}"
                if self.state != "done"
                else "every trial of the study is done",
            )
        spec = self._next()
        ctrl = self.st.ctrl
        m = ctrl.modes
        if m.fault is not None or m.mode.value not in ("task", "joint") or not m.ready.all():
            return Decision(
                False,
                "the station must have its motors on, in task or joint space and without a "
                "fault, to start a trial",
            )
        q = self._start_joints(spec.task)
        if m.fixture is not None:
            ctrl.fixture_off()
        if m.mode.value == "task":
            d = ctrl.joint_mode()
            if not d.ok:
                return d
        d = ctrl.move_joints(q)
        if not d.ok:
            return d
        dt = self.st.plant.config.timestep
        n = int(round(spec.seconds / dt))
        self._every = max(1, int(round(1.0 / (VICRA_RATE_HZ * dt))))
        if n < 2 * self._every:
            return Decision(False, f"a trial of {spec.seconds:g} s is shorter than two frames")
        self._prepare_arrays(spec, n)
        self.current = spec
        self.state = "positioning"
        self.note = None
        self._rest = 0
        self.st.tick_hook = self._position
        return Decision(True)

    def _start_joints(self, task: str) -> np.ndarray:
        """The joints (6,) rad of the task's start point, the tool down (as at start-up)."""
        from vfkit.station.config import Q_START
        from vfkit.station.operator import ScriptedOperator

        scene = self.st.scene
        op = ScriptedOperator(task, scene.planes["table"], scene.curves["circle"])
        arm = self.st.ctrl.arm
        T = arm.fk(Q_START)
        T[:3, 3] = op.reference(0.0)
        ik = arm.ik(T, Q_START)
        if not ik.converged:
            raise ValueError("the task's start point is out of reach with the tool down")
        return ik.q

    def _prepare_arrays(self, spec, n: int) -> None:
        self._scene = self.st.scene  # what the trial is scored against, fixed at its start
        fx = self._scene.fixtures.get(spec.task)
        self._gains = fx.gains() if fx is not None else {}
        self._mode: list[str] = []
        self._fixture: list[str] = []
        rows = (n + self._every - 1) // self._every
        self._n = n
        self._tips = np.empty((n, 3))
        self._num = np.full((rows, len(COLUMNS)), np.nan)
        self._status = np.full(rows, -1, dtype=np.int8)
        self._trk = np.full((rows, 3), np.nan)
        self._engaged = np.zeros(rows, dtype=bool)
        self._k = 0
        self._t0 = None
        if self.tracker is None:
            self._vicra = SimulatedVicra(
                lambda: _pose(self.st.plant.tip()), lambda: self.st.plant.t, seed=spec.seed
            )

    def _stop(self, why: str) -> None:
        """End a trial before its recording: not counted, the same trial comes next."""
        self.st.tick_hook = None
        self.state, self.current = "waiting", None
        self.note = why
        self.st.refuse("trial", why)

    def _position(self, t: float, plant, ctrl) -> None:
        """Each tick while the tool moves to the start: then task space, the condition's
        fixture, and a wait for the participant's engage."""
        m = ctrl.modes
        if m.fault is not None:
            return self._stop(f"stopped while moving to the start: {m.fault}")
        if m.moving:
            return
        self._rest += 1
        if self._rest * plant.config.timestep < SETTLE_S:
            return
        spec = self.current
        d = ctrl.task_mode()
        if d.ok and spec.condition == "vf":
            d = ctrl.fixture_on(spec.task)
        if not d.ok:
            return self._stop(f"not started: {d.reason}")
        self.state = "ready"
        self.st.tick_hook = self._await_engage

    def _await_engage(self, t: float, plant, ctrl) -> None:
        """Each tick at the start point: the recording begins with a fresh engage."""
        if ctrl.modes.fault is not None:
            return self._stop(f"stopped before the trial began: {ctrl.modes.fault}")
        if self.st.engaged:
            self.state = "running"
            self.st.tick_hook = self.tick
            self.tick(t, plant, ctrl)

    def abort(self):
        """Discard the running trial (it is not counted; the same trial comes next)."""
        from vfkit.control.modes import Decision

        if self.state not in ("positioning", "ready", "running"):
            return Decision(False, "no trial is running")
        self.st.tick_hook = None
        self.state = "waiting"
        self.current = None
        return Decision(True)

    def tick(self, t: float, plant, ctrl) -> None:
        """One control tick of a running trial (loop thread): a few array writes."""
        k = self._k
        if self._t0 is None:
            self._t0 = t
        tip = plant.tip()
        self._tips[k] = tip
        if k % self._every == 0:
            i = k // self._every
            self._status[i] = fill_row(self._num[i], t - self._t0, plant, ctrl)
            self._mode.append(ctrl.modes.mode.value)  # what happened, not what was planned
            self._fixture.append(ctrl.modes.fixture or "")
            self._engaged[i] = self.st.engaged
            if self.tracker is None:
                _, _, _, tracking, _ = self._vicra.get_frame()
                self._trk[i] = tool_position(tracking[0])
            else:
                self._trk[i] = self.tracker.latest()
        self._k = k + 1
        if self._k >= self._n or ctrl.modes.fault is not None:
            self.st.tick_hook = None
            faulted = ctrl.modes.fault is not None
            if faulted:  # a fault ends the trial: not counted, the same trial comes next
                self.state = "waiting"
                self.note = f"aborted by a fault: {ctrl.modes.fault}"
                self.st.refuse("trial", self.note)
                self.current = None
                return
            self.state = "writing"
            threading.Thread(target=self._finish, name="trial-write", daemon=True).start()

    # ------------------------------------------------------------ writer thread
    def _finish(self) -> None:
        from vfkit.station.recording import write_recording

        spec = self.current
        scene = self._scene
        try:
            rows = len(self._mode)
            engaged = self._engaged[:rows]
            if engaged.mean() < MIN_ENGAGED:
                raise ValueError(
                    f"the master was engaged for {100 * engaged.mean():.0f} % of the trial (at "
                    f"least {100 * MIN_ENGAGED:.0f} %): keep driving until it ends"
                )
            trk = self._trk[:rows]
            seen = np.isfinite(trk).all(axis=1)
            if seen.mean() < 0.8:
                raise ValueError(
                    f"the tracker saw the tool on {100 * seen.mean():.0f} % of the frames "
                    "(at least 80 %)"
                )
            m = {
                **metrics(spec.task, trk, scene),
                **metrics(spec.task, self._tips[: self._k], scene, prefix="true_"),
                "lap_time_s": lap_time(trk, scene, self._k * self.st.plant.config.timestep),
                "ticks": self._k,
                "fault": None,
                "tracker_frames": int(seen.sum()),
                "engaged_share": float(engaged.mean()),
            }
            model = SIMULATED_TRACKER if self.tracker is None else NDI_TRACKER
            gains = self._gains  # as they were when the trial started
            meta = trial_metadata(spec, VICRA_RATE_HZ, model, gains, None, m, live=True)
            write_recording(
                self._path(spec),
                self._num[:rows],
                self._status[:rows],
                self._mode,  # recorded per row: what happened, not what was planned
                self._fixture,
                engaged,
                meta,
                tracker_columns(trk),
            )
        except Exception as e:  # noqa: BLE001 - the trial is not counted; reported
            why = str(e) if isinstance(e, ValueError) else f"{type(e).__name__}: {e}"
            self.note = f"not counted: {why}"
            self.st.refuse("trial", self.note)
            self.state, self.current = "waiting", None
            return
        with self._lock:
            self.results[spec.name] = m
            self.last = m["table_mm"]
        self.current = None
        self._settle()

    def _write_results(self) -> None:
        """results.json (with the questionnaires) and report.html, once every trial and
        questionnaire is in."""
        from vfkit.study.stats import tlx_tests

        res = {**summarise(self.specs, self.results, self.config.participants), "live": True}
        blocks = [self.tlx[k] for k in dict.fromkeys(block_key(s) for s in self.specs)]
        res["tlx"] = {"blocks": blocks, "tests": tlx_tests(blocks)}
        _write_json(self.out / "results.json", res)
        try:
            from vfkit.study.report import write_report

            write_report(self.out, res, getattr(self, "_scene", None) or self.st.scene)
        except Exception as e:  # noqa: BLE001 - the results stand without the report
            self.st.refuse("report", f"{type(e).__name__}: {e}")

    # ------------------------------------------------------------------ status
    def status(self) -> dict:
        """What the page shows: the next (or running) trial and the progress."""
        state, asking = self.state, self.asking  # once: the loop thread moves them
        spec = self.current or self._next()
        left = None
        if state == "running" and self.current is not None:
            left = max(0.0, self.current.seconds - self._k * self.st.plant.config.timestep)
        out = {
            "state": state,
            "done": len(self.results),
            "total": len(self.specs),
            "last_mm": self.last,
            "left_s": left,
            "out": str(self.out),
            "note": self.note,
            "tracker_error": None
            if self.tracker is None or self.tracker.error is None
            else str(self.tracker.error),
        }
        if state == "questionnaire" and asking is not None:
            spec = next(s for s in self.specs if block_key(s) == asking)
            ids = self.config.participants
            who = f"User {spec.user}" if ids is None else f"Participant {ids[spec.user - 1]}"
            cond = "with the virtual fixture" if spec.condition == "vf" else "without assistance"
            out["tlx"] = {"block": asking, "scales": list(TLX_SCALES)}
            out["prompt"] = (
                f"{who}: rate the trials you just finished ({TASK_PROMPTS[spec.task]}, {cond}) "
                "on the six NASA-TLX scales"
            )
            return out
        if spec is not None:
            ids = self.config.participants
            who = f"User {spec.user}" if ids is None else f"Participant {ids[spec.user - 1]}"
            out.update(
                name=spec.name,
                user=spec.user,
                participant=None if ids is None else ids[spec.user - 1],
                task=spec.task,
                condition=spec.condition,
                prompt=f"{who}, trial {len(self.results) + 1} of {len(self.specs)}: "
                f"{TASK_PROMPTS[spec.task]}, "
                + ("with the virtual fixture" if spec.condition == "vf" else "without assistance")
                + f" ({spec.seconds:g} s)",
            )
        return out


def _pose(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def wait_done(study: LiveStudy, timeout: float) -> bool:
    """Block until the study is done (tests, scripts); False on timeout."""
    t0 = time.monotonic()
    while study.state != "done":
        if time.monotonic() - t0 > timeout:
            return False
        time.sleep(0.05)
    return True
