"""The page's words: the state banner, the help, the readouts in mm and N, the study's
prompt, the recordings line, and which folder a refusal belongs to, each from one status
mapping of the station (pure functions: no widgets, no state).
"""

from __future__ import annotations

import numpy as np

from vfkit.station.page_view import OFFSET_SHOWN

#: What each built-in gain means and its unit, shown as the gain box's tooltip (values are SI,
#: as the scene and the fixtures take them).
GAIN_HINTS = {
    "ka": "K_a, admittance gain (dimensionless)",
    "k_tau": "K_τ, soft gain: 0 hard … 1 free (dimensionless)",
    "plane_k_tau": "soft gain along the plane normal (dimensionless)",
    "kp_plane": "K_pπ, speed of the pull back onto the plane (m/s)",
    "kp_curve": "K_pc, speed of the pull back onto the curve (m/s)",
    "kp": "speed of the pull back onto the geometry (m/s)",
    "eps_plane": "deadband of the pull onto the plane (m)",
    "eps_curve": "deadband of the pull onto the curve (m)",
    "eps": "deadband of the pull (m)",
    "activation_distance": "the law acts within this distance of its surface (m)",
    "force_stiffness": "force fed back per metre below the surface (N/m); 0: none",
    "tanh_p": "p of eq. II.34, the soft gain's steepness (1/m)",
    "tanh_a": "a of eq. II.34, the soft gain's offset from the contour (m)",
}


def gain_hint(name: str) -> str:
    """The tooltip of gain ``name``: its meaning and SI unit (a user gain: its name)."""
    return GAIN_HINTS.get(name, f"{name} (SI units, as in the scene file)")


def _banner(s: dict, engage: bool, dragging: bool = False) -> tuple[str, str, str]:
    """The controller's banner for status ``s``: (label, colour, kind); ``kind`` names the
    state and what pressing the banner does (:meth:`StationPage._banner_action`). Labels
    are short enough for the panel's width; the readouts say more."""
    fault = s["fault"]
    if fault:
        head = "E-STOP" if "emergency stop" in fault else "FAULT"
        return f"{head} — press to acknowledge", "red", "fault"
    if s.get("clutched"):
        return "CLUTCHED — release Clutch to drive", "yellow", "clutched"
    if s["engaged"]:
        if s["mode"] != "task":
            return f"ENGAGED, but in {s['mode']} space", "yellow", "engaged"
        return "ENGAGED — drag the handle", "green", "engaged"
    if s["mode"] != "task":
        if not s.get("motors_ready", True):
            return f"{s['mode'].upper()} SPACE — press for Motors on", "gray", "motors"
        return f"{s['mode'].upper()} SPACE — press for Task space", "gray", "task"
    if s["master"] not in ("page", "any"):
        return f"MASTER is {s['master']} — see Master", "gray", "master"
    if s["watchdog"] == "tripped" and s.get("disengaged_by") == "watchdog":
        why = s.get("trip_reason") or "watchdog timeout"
        if "jump" in why:  # a screened jump: the handle moved further than one step may
            return "HANDLE JUMPED — press to re-engage", "orange", "tripped"
        if why != "watchdog timeout":
            return "TRIPPED — press to re-engage", "orange", "tripped"
        return "WATCHDOG TRIPPED — press to re-engage", "orange", "tripped"
    if engage:
        return "ENGAGING…", "gray", "engaging"
    if dragging:
        return "NOT ENGAGED: the tool stays", "orange", "idle"
    return "NOT ENGAGED — press to engage", "gray", "idle"


def _refusal_folder(name: str) -> str | None:
    """The panel folder whose own refusal line also shows a refusal of request ``name``
    (the page's label for it): ``contour``, ``record``, ``scene``, ``fixture`` or
    ``gain FIXTURE``; None
    for the drive panel's controls (their refusal shows at the top only)."""
    if name.startswith("gain "):
        return name.split(".", 1)[0]  # "gain plane.k_tau" → "gain plane"
    if "contour" in name:
        return "contour"
    if name.startswith("record") or name == "stop recording":
        return "record"
    if name == "load scene":
        return "scene"
    if name.startswith("fixture"):
        return "fixture"
    if name.startswith("constraint "):
        return "constraint"
    return None


def _recordings_text(s: dict) -> str:
    """The recording folder's list (markdown): the file being written, with its length so
    far, then the last finished ones; absolute paths."""
    out = []
    if s.get("recording"):
        out.append(f"**● Recording** {s.get('recording_s', 0.0):.1f} s to `{s['recording']}`")
    if s.get("recordings"):
        out.append("Recorded: " + ", ".join(f"`{r}`" for r in s["recordings"][-5:]))
    return "  \n".join(out) or "No recordings yet."


def _help_text(s: dict) -> str:
    """The drive panel's three lines of help (markdown) for status ``s``."""
    fixture = s["fixture"]
    held = (
        f"The fixture **{fixture}** guides the tool along its geometry: the trace turns "
        "from green to red as the tool leaves it (red ≥ 5 mm)."
        if fixture
        else "No fixture is on: choose one under *Virtual fixture* and *Apply fixture*."
    )
    if s.get("study") is not None:  # the study sets each trial's condition
        held = (
            f"This trial's fixture, **{fixture}**, guides the tool (set by the study)."
            if fixture
            else "No fixture in this trial (set by the study): do not apply one."
        )
    return (
        "1. Press **Engage**, then drag the handle's arrows at the tool: the tool follows "
        "the handle's motion.  \n"
        f"2. {held}  \n"
        "3. Tick *Clutch* to move the handle back while the tool stays. *Emergency stop* "
        "halts the arm; the banner then names the recovery."
    )


def _readouts(
    s: dict,
    tip: np.ndarray,
    d_plane: float | None,
    d_curve: float | None,
    offset: float | None = None,
) -> str:
    """The live readouts (markdown): tool position, the handle's offset from it, the
    fixture's state and deviations, forces, the loop's timing, the mode. Lengths m in, mm
    shown."""
    x, y, z = 1e3 * np.asarray(tip, dtype=float)
    fx = s["fixture"]
    state = s.get("fixture_state", "off")
    if not fx:
        law = "**Fixture** off"
    elif state == "active":
        law = f"**Fixture** {fx}: law **active** (the tool is inside its activation distance)"
    elif state == "passing":
        law = f"**Fixture** {fx}: outside its activation distance, the command passes through"
    else:
        law = f"**Fixture** {fx}: holding (its input was not finite)"
    dev = []
    if d_plane is not None:
        dev.append(f"plane {1e3 * d_plane:.2f} mm")
    if d_curve is not None:
        dev.append(f"curve {1e3 * d_curve:.2f} mm")
    f_m = float(np.linalg.norm(s["force"]))
    f_h = float(np.linalg.norm(s.get("hand_force", (0.0, 0.0, 0.0))))
    loop = s["loop"]
    mode = s["mode"] + (", motors ready" if s.get("motors_ready") else ", motors not ready")
    lines = [f"**FAULT:** {s['fault']}"] if s["fault"] else []
    if s["fault"]:  # what a stop leaves as it was, and what it does not
        cons = (s.get("constraints") or {}).get("active") or []
        lines[-1] += " · the fixture is switched off by it (switch it on again in task space)" + (
            f"; the constraints stay on ({', '.join(cons)})" if cons else ""
        )
    lines += [
        f"**Tool** x {x:.1f} · y {y:.1f} · z {z:.1f} mm (robot base frame)",
        "**Handle** "
        + (
            "-"
            if offset is None
            else "at the tool"
            if offset < OFFSET_SHOWN
            else f"{1e3 * offset:.1f} mm from the tool (the grey line)"
        ),
        law,
        "**Deviation** " + (" · ".join(dev) if dev else "-"),
        *_constraint_line(s.get("constraints")),
        f"**Force** fed back to the master {f_m:.2f} N · simulated hand {f_h:.2f} N",
        f"**Loop** tick period p99 {1e-3 * loop.get('period_p99_us', 0.0):.2f} ms, longest "
        f"{1e-3 * loop['period_max_us_1s']:.2f} ms in the last second (nominal "
        f"{1e-3 * loop.get('nominal_us', 1000.0):.2f}) · {loop['missed']} missed deadlines "
        "(ticks that started a whole period late)",
        *_network_line(s.get("network"), s.get("watchdog_bound_ms")),
        *_passivity_line(s.get("passivity")),
        *_ghost_line(s.get("ghost"), (x, y, z)),
        f"**Mode** {mode} · **master** {s['master']}"
        + (f" · **recording** `{s['recording']}`" if s["recording"] else "")
        + (f" · {s['dropped']} master samples dropped" if s["dropped"] else ""),
    ]
    return "  \n".join(lines)


def _network_line(n: dict | None, bound_ms: float | None) -> list[str]:
    """OpenIGTLink's link (markdown, one line or none): the round trip measured by echo, the
    emulated network if any, and the watchdog's bound."""
    if not n or (n.get("rtt_ms") is None and n.get("emulated") is None):
        return []
    rtt = n.get("rtt_ms")
    text = "**Network** round trip " + ("- (no echo yet)" if rtt is None else f"{rtt:.0f} ms")
    em = n.get("emulated")
    if em:
        what = (
            "a replayed trace"
            if em.get("trace")
            else f"{1e3 * em.get('round_trip', 0.0):.0f} ms ± {0.5e3 * em.get('jitter', 0.0):.0f}"
        )
        text += f" · emulated: {what}, loss {100 * em.get('loss', 0.0):.1f} %"
        text += f", {em.get('stalls', 0)} stalls"
    if bound_ms is not None:
        text += f" · watchdog {bound_ms:.0f} ms"
    return [text]


def _ghost_line(ghost, tool_mm) -> list[str]:
    """Where the remote master asks the tool to be (the blue ghost), from the tool (mm)."""
    if ghost is None:
        return []
    d = float(np.linalg.norm(1e3 * np.asarray(ghost, dtype=float) - np.asarray(tool_mm)))
    return [f"**Commanded** pose (the blue ghost, the blue line from the tool) {d:.1f} mm away"]


def _passivity_line(p: dict | None) -> list[str]:
    """The passivity layer on the OpenIGTLink link (markdown, one line or none)."""
    if not p:
        return []
    return [
        f"**Passivity** on · observed {1e3 * p['observed_j']:.3f} mJ (the bridge's energy in, "
        f"less the slave's out) · dissipated {1e3 * p['dissipated_j']:.3f} mJ this session, "
        f"{1e3 * p['dissipated_total_j']:.3f} mJ in all"
    ]


def clearance_text(name: str, c: dict) -> str | None:
    """How far the tool is from breaking constraint ``name`` of the status ``c``, in words:
    a forbidden region's clearance in mm (negative: inside it); a port's, a cone's or the
    joint limits' room to spare, or how far beyond (None where none is known)."""
    mm = (c.get("clearance_mm") or {}).get(name)
    deg = (c.get("clearance_deg") or {}).get(name)
    kind = (c.get("kinds") or {}).get(name, "")
    if mm is None and deg is None:
        return None
    v, unit = (mm, " mm") if mm is not None else (deg, "°")
    if kind in ROOM_KINDS:  # a bound to stay within: its room, not a distance to a region
        return f"{v:.1f}{unit} to spare" if v >= 0.0 else f"{-v:.1f}{unit} beyond it"
    return f"{v:.1f}{unit}"


#: The constraints whose clearance is room within a bound (a port's tolerance, a cone's
#: angle, the joint limits), read as "to spare" (the kinds of vfkit.fixtures.constraints).
ROOM_KINDS = frozenset(("remote centre of motion", "tool cone", "joint limits"))


def _constraint_line(c: dict | None) -> list[str]:
    """The constraints' readout (markdown, one line or none): each active one's clearance
    (mm; negative: inside) and its share of the force fed back where it pushes, and the
    QP's failures if any."""
    if not c:
        return []
    parts = []
    mm, deg = c.get("clearance_mm") or {}, c.get("clearance_deg") or {}
    margins = {**(c.get("margin_mm") or {}), **(c.get("margin_deg") or {})}
    for name in mm:
        if name not in c.get("active", []):
            continue
        parts.append(f"{name} {clearance_text(name, c) or '-'}")
        v = mm[name] if deg.get(name) is None else deg[name]
        f = (c.get("force_n") or {}).get(name) or 0.0
        if f >= 0.05:  # its share of the force fed back to the master
            parts[-1] += f", pushing back {f:.1f} N"
        m = margins.get(name)
        if v is not None and m is not None and v < m:  # moved, or switched on, there
            parts[-1] += " (inside its margin: the tool goes no deeper and is not pushed)"
    off = [n for n in mm if n not in c.get("active", [])]
    text = "**Constraints** clearance " + (" · ".join(parts) if parts else "none active")
    if off:
        text += " · off: " + ", ".join(off)
    if c.get("failed"):
        text += f" · {c['failed']} QP failures (the arm held)"
    return [text]


def _study_text(y: dict) -> str:
    """The live study's prompt for the page (markdown)."""
    head = f"**Study** {y['done']}/{y['total']} trials written"
    if y.get("last_mm") is not None:
        head += f" · last trial: weighted deviation {y['last_mm']:.2f} mm"
    if y["state"] == "done":
        where = f" in {y['out']}" if y.get("out") else ""
        return head + f"\n\n**Every trial is done.** The results and report are written{where}."
    line = y.get("prompt", "")
    if y["state"] == "positioning":
        return head + f"\n\n**Moving the tool to the start** of: {line}…"
    if y["state"] == "ready":
        return (
            head + f"\n\n**At the start.** {line}. Press **Engage** (the banner) and begin: "
            "the recording starts when you engage. Keep driving until it ends."
        )
    if y["state"] == "running":
        return head + f"\n\n**Recording:** {line} — {y['left_s']:.1f} s left"
    if y["state"] == "writing":
        return head + "\n\nWriting…"
    if y["state"] == "questionnaire":
        return head + f"\n\n**Questionnaire:** {line}, then press *Submit questionnaire*."
    again = f"\n\n**The last trial was {y['note']}**; it comes again." if y.get("note") else ""
    return head + again + f"\n\n**Next:** {line}. Press *Start trial* when ready."
