"""The page's clients: one controlling tab, every other an observer.

The first tab to connect controls the station; the others see it and have the emergency
stop until one takes control (which disengages). The heartbeat sends the controller's
handle to the station while its websocket answers pings (:data:`CONTROLLER_LIVENESS`), and
the engage button's one fresh engage (released, then pressed) follows what the station
reports. :class:`PageClients` is one of the parts :class:`~vfkit.station.page.StationPage`
is assembled from; :class:`_ControllerOnly` is the station as the controller's panel sees
it (its commands are dropped once the tab is no longer the controller).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from vfkit.station.page_text import _banner
from vfkit.station.page_view import (
    CONTROLLER_LIVENESS,
    ENGAGE_TIMEOUT,
    HAND_OFFSET,
    OBSERVER_BANNER,
)

if TYPE_CHECKING:
    from vfkit.station.page import StationPage


class PageClients:
    """The controlling client and the observers (see the module docstring)."""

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
                self._keep_error(e)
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
