"""The live station's master: one owner at a time, engaged by a fresh act.

Master samples arrive from the page's handle, from OpenIGTLink (the network process) and
from a rate device of the station's host. :class:`StationOwnership` admits them: with nobody
owning the master a source's engage edge makes it the owner; the owner's samples reach the
:class:`~vfkit.teleop.MasterLink`; every transition (e-stop, fault, mode, motors, scene,
master, controlling client) clears the engagement, and each source must let go and engage
again before anything moves. OpenIGTLink station commands are taken only from whoever is in
charge (the e-stop from anyone). It is one of the parts
:class:`~vfkit.station.live.LiveStation` is assembled from; its methods run on the loop
thread.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from vfkit.control import Mode

if TYPE_CHECKING:
    from vfkit.station.live import LiveStation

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


class StationOwnership:
    """Who owns the station's master, and what each source's samples do (see the module
    docstring)."""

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
        if not (m.motors.any() and m.ready[m.motors].all()):
            return "the motors are off: press Motors on, then Task space, then engage"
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
        from vfkit.teleop.netproc import BUTTONS, ENERGY, OWNER_GONE, POSE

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
            if kind == ENERGY:  # the owning bridge's master port energy (the protocol's)
                if self._owner == "igtl":
                    self._energy_rx = float(r[2])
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
