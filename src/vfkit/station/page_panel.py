"""The controller's panel, built folder by folder, and kept true to the station.

:meth:`PagePanel._build_panel` adds the drive panel (banner, help, Engage, emergency stop,
Acknowledge, Clutch, Scale, readouts, the refusal line) and then one folder per concern, each
from a builder of its own that adds the folder's widgets and wires them to the station's
commands (:class:`~vfkit.station.page_clients._ControllerOnly`: nothing is sent once the tab
no longer controls). :meth:`PagePanel._refresh_panels` shows each status update: the banner,
the controls the station changes on its own, the readouts, the joint targets, the gains and
the last refusal, beside the control pressed. :class:`PagePanel` is one of the parts
:class:`~vfkit.station.page.StationPage` is assembled from.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from vfkit.station.page_clients import _ControllerOnly
from vfkit.station.page_constraints import follow_constraints, panel_constraints
from vfkit.station.page_text import (
    _banner,
    _help_text,
    _readouts,
    _recordings_text,
    _refusal_folder,
    _study_text,
    gain_hint,
)
from vfkit.station.page_view import (
    DRAG_QUIET,
    HAND_OFFSET,
    READOUT_PERIOD,
    _quat_wxyz,
    _set,
    markdown_safe,
)

#: How long a success stays beside the control that asked for it (s).
DONE_SHOWN = 5.0


@dataclass
class _Panel:
    """What a folder's builder needs: the client's gui, the station as the controller
    sees it, the client's id and page state, the status the panel starts from, and the
    folders' own refusal lines (folder key → markdown)."""

    gui: object
    st: _ControllerOnly
    cid: int
    state: dict
    s: dict
    near: dict

    def send(self, cmd: str, label: str | None = None, **args):
        """A click callback that sends ``cmd`` (with its label for the refusal line)."""
        return lambda _e: self.st.send(cmd, **({"label": label} if label else {}), **args)


class PagePanel:
    """The controller's panel (see the module docstring)."""

    def _build_panel(self, client) -> None:
        """The controlling client's panel, top to bottom, and its handle and hand gizmos."""
        cid = client.client_id
        state = self._clients.get(cid)
        if state is None:
            return
        st = _ControllerOnly(self, cid)
        p = _Panel(client.gui, st, cid, state, st.status(), near={})
        state["near"] = p.near
        if p.s.get("study") is not None:  # vfkit study --live: the trial first, at the top
            self._panel_study(p)
        self._panel_drive(p)
        self._panel_modes(p)
        self._panel_fixture(p)
        panel_constraints(p)
        self._panel_view(p, client)
        with p.gui.add_folder("Plots"):
            state["plot"] = p.gui.add_image(np.full((272, 320, 3), 255, np.uint8), format="png")
        self._panel_joints(p)
        self._panel_motors(p)
        self._panel_admittance(p)
        self._panel_gains(p)
        self._panel_scene(p)
        if self.camera is not None:
            with p.gui.add_folder("Camera", expand_by_default=True):
                state["camera_text"] = p.gui.add_markdown("camera: calibrating…")
                state["camera_img"] = p.gui.add_image(
                    np.full((240, 320, 3), 90, dtype=np.uint8), format="jpeg"
                )
        self._panel_contour(p)
        self._panel_master(p)
        self._panel_recording(p)
        self._frame_task(client)
        self._add_gizmos(client, p)

    def _panel_drive(self, p: _Panel) -> None:
        """The drive panel: what a first run needs, at the top."""
        gui, s, cid = p.gui, p.s, p.cid
        banner = gui.add_button("…", color="gray")
        help_md = gui.add_markdown(markdown_safe(_help_text(s)))
        engage = gui.add_button("Engage", color="green")
        estop = gui.add_button("Emergency stop", color="red")
        ack = gui.add_button("Acknowledge", color="gray")  # yellow while a fault waits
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
        p.state.update(
            banner=banner,
            help=help_md,
            engage_button=engage,
            ack_button=ack,
            readouts=readouts,
            refused=refused,
            refused_seen=s["refused_total"],
            outcome_seen=s["outcome"]["seq"],
            refusal_at=None,
        )
        estop.on_click(p.send("estop", "emergency stop"))
        ack.on_click(p.send("ack", "acknowledge"))
        scale.on_update(lambda _e: p.st.send("scale", value=float(scale.value)))
        banner.on_click(self._only_controller(cid, lambda _e: self._banner_action(p.st)))

        @engage.on_click
        def _(_e) -> None:
            if not self.is_controller(cid):
                return
            if engage.label == "Disengage":
                self._disengage()
            else:
                self._engage_fresh()

        @clutch.on_update
        def _(_e) -> None:
            if self.is_controller(cid):
                self._clutch = bool(clutch.value)

    @staticmethod
    def _panel_study(p: _Panel) -> None:
        from vfkit.station.questionnaire import TLX_LABELS, TLX_SCALES

        with p.gui.add_folder("Study"):
            p.state["study"] = p.gui.add_markdown("…")
            start_trial = p.gui.add_button("Start trial", color="green")
            abort_trial = p.gui.add_button("Abort trial", disabled=True)
            # the NASA-TLX after each block, shown only while it is asked
            tlx = p.gui.add_folder("NASA-TLX", visible=False)
            with tlx:
                p.gui.add_markdown(
                    "0 = very low, 100 = very high (performance: 0 = perfect, 100 = failure). "
                    "Move every slider."
                )
                sliders = {k: p.gui.add_slider(TLX_LABELS[k], 0, 100, 5, 50) for k in TLX_SCALES}
                submit = p.gui.add_button("Submit questionnaire", color="blue")
                note = p.gui.add_markdown("")
                confirm = p.gui.add_button("Confirm ratings", color="green", visible=False)
        p.state.update(tlx_folder=tlx, tlx_sliders=sliders, tlx_note=note, tlx_confirm=confirm)
        p.state.update(tlx_touched=set(), start_trial=start_trial, abort_trial=abort_trial)
        start_trial.on_click(p.send("trial_start", "start trial"))
        abort_trial.on_click(p.send("trial_abort", "abort trial"))

        def moved(key: str):
            def on_update(e) -> None:
                if getattr(e, "client", None) is None:
                    return  # the page resetting it, not the participant
                p.state["tlx_touched"].add(key)
                confirm.visible = False  # a change: check the ratings again
                _set(note, "content", "")

            return on_update

        for key, sl in sliders.items():
            sl.on_update(moved(key))

        @submit.on_click
        def _(_e) -> None:
            # the page's sender keeps only the newest of updates 50 ms apart, so a slider
            # moved just before another may never have reached the station: every slider
            # must have been received, and the participant checks what the station holds
            missing = [TLX_LABELS[k] for k in TLX_SCALES if k not in p.state["tlx_touched"]]
            if missing:
                _set(note, "content", f"Move every slider first (not yet: {', '.join(missing)}).")
                return
            got = {k: int(round(float(sl.value))) for k, sl in sliders.items()}
            for k, sl in sliders.items():
                sl.value = got[k]  # the page shows what the station holds
            shown = " · ".join(f"{TLX_LABELS[k]} **{got[k]}**" for k in TLX_SCALES)
            _set(note, "content", f"Check: {shown}. Press *Confirm ratings*, or move a slider.")
            p.state["tlx_pending"] = got
            confirm.visible = True

        @confirm.on_click
        def _(_e) -> None:
            now = time.monotonic()
            got = p.state.get("tlx_pending")
            if got is None or now - p.state.get("tlx_sent_at", -1e9) < 1.0:  # sent once
                return
            p.state["tlx_sent_at"] = now
            confirm.visible = False
            block = p.state.get("tlx_block")  # an answer for the block the page shows
            p.st.send("tlx", label="questionnaire", scores=got, block=block)

    @staticmethod
    def _follow_study(state: dict, y: dict) -> None:
        """The Study folder for the study's status ``y``: its prompt, the questionnaire
        while it is asked (reset for each new block), and which buttons apply."""
        _set(state["study"], "content", _study_text(y))
        asked = y["state"] == "questionnaire"
        block = (y.get("tlx") or {}).get("block") if asked else None
        if block is not None and block != state.get("tlx_block"):
            for sl in state["tlx_sliders"].values():  # a new block: from the middle
                sl.value = 50
            state["tlx_touched"].clear()
            state["tlx_pending"] = None
            _set(state["tlx_note"], "content", "")
            _set(state["tlx_confirm"], "visible", False)
        state["tlx_block"] = block if asked else state.get("tlx_block")
        _set(state["tlx_folder"], "visible", asked)
        _set(state["start_trial"], "disabled", y["state"] != "waiting")
        busy = y["state"] in ("positioning", "ready", "running")
        _set(state["abort_trial"], "disabled", not busy)

    @staticmethod
    def _panel_modes(p: _Panel) -> None:
        with p.gui.add_folder("Task select"):
            for text, cmd in (
                ("Task space", "task_space"),
                ("Joint space", "joint_space"),
                ("Motors on", "motors_on"),
                ("Motors off", "motors_off"),
            ):
                p.gui.add_button(text).on_click(p.send(cmd, text.lower()))

    @staticmethod
    def _panel_fixture(p: _Panel) -> None:
        s = p.s
        with p.gui.add_folder("Virtual fixture"):
            names = ["off", *s["gains"]]
            fx = p.gui.add_dropdown("Fixture", names, initial_value=s["fixture"] or "off")
            apply_fx = p.gui.add_button("Apply fixture")
            p.near["fixture"] = p.gui.add_markdown("")
        p.state.update(fixture_dropdown=fx, fixture_shown=s["fixture"] or "off")

        @apply_fx.on_click
        def _(_e) -> None:
            name = None if fx.value == "off" else fx.value
            p.st.send("fixture", label=f"fixture {fx.value}", name=name)

    def _panel_view(self, p: _Panel, client) -> None:
        with p.gui.add_folder("View"):
            frame = p.gui.add_button("Frame task", hint="aim the view at the task and the tool")
            show_trace = p.gui.add_checkbox("Show trace", True)
            clear_trace = p.gui.add_button("Clear trace")
        frame.on_click(lambda _e: self._frame_task(client))

        @show_trace.on_update
        def _(_e) -> None:
            self._trace_lines.visible = bool(show_trace.value)

        @clear_trace.on_click
        def _(_e) -> None:
            self._trace.clear()
            self._trace_sent = None
            self._trace_lines.points = np.zeros((1, 2, 3))

    @staticmethod
    def _panel_joints(p: _Panel) -> None:
        """Joint targets (deg) and a quintic move. A target the operator has not edited
        follows the arm, so *Go* never moves a joint nobody asked to move; an edited one
        holds until the move is requested."""
        gui, st = p.gui, p.st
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
        edited = [False] * 6
        shown = [float(b.value) for b in targets]  # what the page last wrote into each box
        p.state.update(targets=targets, edited=edited, targets_shown=shown)
        for i, b in enumerate(targets):

            def mark(_e, i=i, b=b) -> None:
                if float(b.value) != shown[i]:  # the operator's edit, not the page's refresh
                    edited[i] = True

            b.on_update(mark)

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

    @staticmethod
    def _panel_motors(p: _Panel) -> None:
        with p.gui.add_folder("Motors and gravity", expand_by_default=False):
            motor_boxes = [p.gui.add_checkbox(f"Motor {i + 1}", True) for i in range(6)]
            apply_motors = p.gui.add_button("Apply motor enables")
            gravity = p.gui.add_checkbox("Gravity compensation", False)
        apply_motors.on_click(
            lambda _e: p.st.send("motor_enables", on=[bool(b.value) for b in motor_boxes])
        )
        gravity.on_update(lambda _e: p.st.send("gravity", on=bool(gravity.value)))

    def _panel_admittance(self, p: _Panel) -> None:
        gui, s = p.gui, p.s
        with gui.add_folder("Hybrid admittance (simulated hand)", expand_by_default=False):
            admittance = gui.add_checkbox("Hybrid admittance", bool(s["admittance"]))
            p.state.update(admittance_box=admittance, admittance_shown=bool(s["admittance"]))
            release = gui.add_button("Release hand")
            gui.add_markdown("Drag the green gizmo above the tool to push the arm.")
        release.on_click(self._only_controller(p.cid, lambda _e: self._release_hand()))

        @admittance.on_update
        def _(e) -> None:
            if e.client_id is None:
                return  # the page showing the station's value, not the operator's click
            p.st.send("admittance", on=bool(admittance.value))
            if not admittance.value:
                self._release_hand()

    def _panel_gains(self, p: _Panel) -> None:
        """One folder per fixture: each gain's box, validated by the fixture in the loop."""
        gain_inputs = []
        for fx_name, gains in p.s["gains"].items():
            with p.gui.add_folder(f"Gains: {fx_name}", expand_by_default=False):
                for g, value in gains.items():
                    if value is None:
                        continue  # an unbounded activation distance: edited in the scene
                    box = p.gui.add_number(
                        g, initial_value=float(value), step=1e-4, hint=gain_hint(g)
                    )
                    gain_inputs.append((fx_name, g, box))
                    on_update = self._gain_callback(fx_name, g, box)
                    box.on_update(self._only_controller(p.cid, on_update))
                p.near[f"gain {fx_name}"] = p.gui.add_markdown("")
        p.state["gains"] = gain_inputs

    @staticmethod
    def _panel_scene(p: _Panel) -> None:
        with p.gui.add_folder("Scene", expand_by_default=False):
            scene_path = p.gui.add_text("Scene file (.toml)", initial_value="")
            load = p.gui.add_button("Load scene")
            p.near["scene"] = p.gui.add_markdown("")
        load.on_click(lambda _e: p.st.send("load_scene", label="load scene", path=scene_path.value))

    def _panel_contour(self, p: _Panel) -> None:
        gui, st, cid = p.gui, p.st, p.cid
        with gui.add_folder("Contour (draw the region)", expand_by_default=False):
            p.state["contour"] = gui.add_markdown("No new contour.")
            p.near["contour"] = gui.add_markdown("")
            draw = gui.add_button(
                "Draw on the tissue" if self.camera is not None else "Draw on the plane"
            )
            finish = gui.add_button("Finish drawing")
            contour_path = gui.add_text("Contour file (.json)", initial_value="")
            load_contour = gui.add_button("Load contour")
            accept = gui.add_button("Accept new contour", color="green", disabled=True)
            reject = gui.add_button("Reject new contour", disabled=True)  # until one is drawn
        p.state.update(contour_accept=accept, contour_reject=reject)
        draw.on_click(self._only_controller(cid, lambda _e: self._start_drawing()))
        finish.on_click(self._only_controller(cid, lambda _e: self._finish_drawing()))
        load_contour.on_click(
            lambda _e: st.send("contour_load", label="load contour", path=contour_path.value)
        )
        accept.on_click(p.send("contour_accept", "accept contour"))
        reject.on_click(p.send("contour_reject", "reject contour"))

    @staticmethod
    def _panel_master(p: _Panel) -> None:
        with p.gui.add_folder("Master", expand_by_default=False):
            source = p.gui.add_dropdown(
                "Master device",
                ("page", "igtl", "device", "any"),
                initial_value=p.s["master"],
                hint="page: the browser handle; igtl: OpenIGTLink; device: the station's "
                "keyboard, gamepad or SpaceMouse; any: whichever sends",
            )
            apply_source = p.gui.add_button("Use this master")
        p.state.update(source_dropdown=source, source_shown=p.s["master"])
        apply_source.on_click(lambda _e: p.st.send("master", source=source.value))

    @staticmethod
    def _panel_recording(p: _Panel) -> None:
        gui = p.gui
        with gui.add_folder("Trial recording", expand_by_default=False):
            rec_path = gui.add_text(
                "File (.parquet)",
                initial_value="out/trial-{time}.parquet",
                hint="{time} becomes the time Record is pressed; the folder is created",
            )
            rec = gui.add_button("Record")
            rec_stop = gui.add_button("Stop recording")
            p.state["recordings"] = gui.add_markdown("No recordings yet.")
            p.state["record_button"] = rec
            p.near["record"] = gui.add_markdown("")
        rec_stop.on_click(p.send("record_stop", "stop recording"))
        rec.on_click(lambda _e: p.st.send("record_start", label="record", path=rec_path.value))

    def _add_gizmos(self, client, p: _Panel) -> None:
        """The handle (the master) at the tool, translation only, and the simulated hand
        above it (shown while hybrid admittance is on)."""
        cid, st, state = p.cid, p.st, p.state
        q, _ = st.snapshot()
        T = st.arm.fk(q)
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
            visible=bool(p.s["admittance"]),  # shown while hybrid admittance is on
        )
        state["hand"] = hand
        state["handle_gizmo"] = handle
        with self._lock:
            self._handle_pose = T.copy()
        R0 = T[:3, :3].copy()  # the handle's orientation: the page offers no rotation

        @handle.on_update
        def _(_e) -> None:
            pos = np.asarray(handle.position, dtype=float).ravel()
            if pos.shape != (3,):
                return  # not a position this page sends (the link screens the rest)
            P = np.eye(4)
            P[:3, :3] = R0  # a rotation in a handle message was not made on this page
            P[:3, 3] = pos
            with self._lock:
                if cid == self._controller:
                    self._handle_pose = P
                    self._handle_moved_at = time.monotonic()

        @hand.on_update
        def _(_e) -> None:
            pos = np.asarray(hand.position, dtype=float).ravel()
            if pos.shape == (3,) and self.is_controller(cid) and st.status()["admittance"]:
                with self._lock:
                    self._hand = pos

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
                can = s.get("mode") == "task" and not s.get("fault")  # else refused
                _set(state["engage_button"], "color", "gray" if engaged or not can else "green")
                _set(state["ack_button"], "color", "yellow" if s.get("fault") else "gray")
                pending = bool((s.get("contour") or {}).get("pending"))
                for key in ("contour_accept", "contour_reject"):
                    if key in state:
                        _set(state[key], "disabled", not pending)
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
                self._follow_study(state, s["study"])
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
        follow_constraints(state, s)

    @staticmethod
    def _show_outcome(state: dict, s: dict, now: float) -> None:
        """The refusal line: the last refusal with its age, until the next success."""
        out = s.get("outcome") or {}
        if out.get("seq") != state.get("outcome_seen"):
            state["outcome_seen"] = out.get("seq")
            ok = out.get("ok", True)
            state["refusal"] = None if ok else (out["name"], out["reason"], now)
            state["done"] = (out.get("name"), now) if ok and out.get("name") else None
        r = state.get("refusal")
        if r is None:
            _set(state["refused"], "content", "")
            done = state.get("done")
            recent = done is not None and now - done[1] < DONE_SHOWN
            here = _refusal_folder(done[0]) if recent else None
            for key, line in state.get("near", {}).items():  # a success, beside its control
                _set(line, "content", f"Done — {done[0]}." if key == here else "")
            return
        age = int(now - r[2])
        when = "just now" if age < 2 else f"{age} s ago"
        text = f"**Refused — {r[0]}** ({when}): {r[1]}"
        _set(state["refused"], "content", text)
        here = _refusal_folder(r[0])
        for key, line in state.get("near", {}).items():  # and beside the control pressed
            _set(line, "content", text if key == here else "")
