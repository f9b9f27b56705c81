"""The live station's status and timing, as the page, the OpenIGTLink stream and
``vfkit station``'s report show them.

:class:`StationStatusReport` is one of the parts :class:`~vfkit.station.live.LiveStation`
is assembled from; :meth:`~StationStatusReport.status` is called at 50 Hz on the loop thread
and by the streamer thread, and reads only what the loop has already written.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _fixture_state(diag: np.ndarray) -> str:
    """The active fixture law's state from its diagnostics (status, k, d_plane, d_curve):
    "off", "active" (applied: inside its activation distance), "passing" (outside it: the
    command passes through) or "stopped" (a non-finite input: zero output)."""
    if not np.isfinite(diag[0]):
        return "off"
    return {2: "active", 1: "passing"}.get(int(diag[0]), "stopped")


def _absolute(path) -> str:
    """``path`` as an absolute path (str), as the page and the terminal show it."""
    return str(Path(path).absolute())


class StationStatusReport:
    """The station's status and loop timing (see the module docstring)."""

    def dropped(self) -> dict[str, int]:
        """Rejected master messages by reason: screened samples and network-side drops."""
        out = dict(self.link.dropped)
        if self._net is not None:
            from vfkit.teleop.netproc import NET_DROPS

            for reason, n in zip(NET_DROPS, self._net.drops, strict=True):
                if n:
                    out[reason] = out.get(reason, 0) + int(n)
        return out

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

    def _ghost(self) -> list[float] | None:
        """The commanded pose's position (3,) m while an OpenIGTLink or device owner drives
        (the page's own handle is drawn already), else None."""
        if not self.link.engaged or self._owner not in ("igtl", "device"):
            return None
        g = self._ghost_origin + self.link.commanded
        return [round(float(x), 6) for x in g]

    def _passivity_status(self) -> dict | None:
        """The passivity layer on the OpenIGTLink link: this session's slave port energies
        (J; the bridge's master port's as received), what it dissipated, and in all."""
        port = self.passivity
        if port is None:
            return None
        sl = port.layer.slave
        return {
            "owner": self._pass_owner,
            "slave_in_j": sl.e_in,
            "slave_out_j": sl.e_out,
            "master_in_j": self._energy_rx,
            "observed_j": self._energy_rx - sl.e_out,  # ≥ 0 while the link is passive
            "dissipated_j": sl.dissipated,
            "dissipated_total_j": self.passivity_dissipated_j + sl.dissipated,
        }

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
            # the watchdog's bound now (the timeout grown with the arrivals' jitter) and it
            "watchdog_bound_ms": round(1e3 * self.link.bound, 1),
            "jitter_ms": round(1e3 * self.link.jitter, 2),
            # OpenIGTLink's link: the round trip by echo, the emulated network (None: no
            # OpenIGTLink served)
            "network": None if self._net is None else self._net.network(),
            "passivity": self._passivity_status(),
            # where the master asks the tool to be (m): the tool at the engage plus what it
            # has commanded since; beside the tool, the fixture's and the delay's part
            "ghost": self._ghost(),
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
            "constraints": st["constraints"] if self.ctrl.constraints.constraints else None,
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
