"""Telemanipulation across a delayed link, in simulated time: ``vfkit teleop-bench``.

The rig (docs/teleop.md, "Across a network"): a simulated hand on a simulated master, the
link's two directions delayed by half the round trip each and its passivity layer
(:class:`vfkit.teleop.bilateral.BilateralLink`, which says what each tick does), and the
slave station as in the study: the PUMA plant and its controller with the seed's fixture on
(its force feedback at the study's 500 N/m). The hand's intent is the study's operator model
(:class:`~vfkit.study.operator.OperatorModel`: the velocity it commands from the tip it sees,
its own visual delay on top of the network's), or, for the contact test, a press into the
plane.

Measured on the simulator's true state (the plant's tip) and on the hand model's own force
and velocity: ``energy_min_j`` (the lowest value over time of E_hand = ∫ F_hand · v dt, the
energy the hand put into the device; negative: the teleoperator gave the operator energy it
never received), ``contact_osc_mm`` (peak to peak of the true tip along the plane's normal
while the hand presses 10 mm into the plane fixture for 2 s), ``plane_dev_mm`` and
``curve_dev_mm`` (the seed's plane and curve tasks, fixture on, mean deviations of the true
tip) and ``task_time_s`` (the curve task's time for one lap at the pace the tool kept).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from vfkit.teleop.bilateral import BilateralLink
from vfkit.teleop.hand import HandParams

#: The bench's round trips (ms), as the issue's table has them.
DELAYS_MS = (0.0, 50.0, 100.0, 200.0)
#: The contact test: the intended hand goes this far (m) into the plane ...
PRESS_DEPTH = 0.010
#: ... over this long (s), minimum jerk, and stays there this long (s).
PRESS_APPROACH_S, PRESS_HOLD_S = 0.5, 2.0


def run_link(
    task: str,
    delay_ms: float,
    passivity: bool,
    seconds: float = 10.0,
    seed: int = 0,
    vf: bool = True,
    hand: HandParams | None = None,
    jitter_ms: float = 0.0,
    loss: float = 0.0,
) -> dict:
    """One run of the rig: ``task`` one of the seed's ("plane", "curve", "within") with the
    study's operator model, or "contact" (the hand presses into the plane fixture); returns
    the true tip's deviations, the hand's energy and the passivity layer's counts."""
    from vfkit.control import Controller, ControllerConfig
    from vfkit.sim import PlantConfig, PumaPlant
    from vfkit.station.config import Q_START, station_arm
    from vfkit.station.loop import LoopRunner
    from vfkit.station.session import start_task_space
    from vfkit.study.operator import OperatorModel, OperatorParams
    from vfkit.study.trial import _task_time, metrics, operator_intent, study_scene

    contact = task == "contact"
    scene = study_scene()
    plane, curve = scene.planes["table"], scene.curves["circle"]
    ss = np.random.SeedSequence(seed).generate_state(3)
    pc = PlantConfig(seed=int(ss[0]))
    cc = ControllerConfig().model_copy(update={"tool_mass": pc.tool_mass})
    dt = pc.timestep
    one_way = 0.5e-3 * delay_ms
    if contact:  # the slave's press ends one way later than the hand's: its 2 s from there
        seconds = PRESS_APPROACH_S + one_way + PRESS_HOLD_S
    op = OperatorModel(
        "plane" if contact else task, plane, curve, OperatorParams(), seconds, int(ss[1]), dt
    )
    start = op.start
    intent = _press(plane, dt) if contact else operator_intent(op)
    plant = PumaPlant(pc, q0=Q_START)
    ctrl = Controller(station_arm(plant=pc), cc, fixtures=scene.fixtures)
    start_task_space(plant, ctrl, start)
    fixture = "plane" if contact else task
    if vf:
        d = ctrl.fixture_on(fixture)
        if not d.ok:
            raise RuntimeError(f"fixture {fixture!r} refused: {d.reason}")
    link = BilateralLink(
        delay_ms, passivity, plant.tip(), intent, dt, int(ss[2]), hand, jitter_ms, loss
    )
    n = int(round(seconds / dt))
    tips = np.empty((n, 3))
    energy = np.empty(n)
    k_box = [0]
    tip_now = plant.tip_view

    def on_tick(t, pl, c):
        k = k_box[0]
        tips[k] = tip_now
        energy[k] = link.hand.energy
        link.after_tick(c, tip_now)
        k_box[0] = k + 1

    w0 = time.perf_counter()
    LoopRunner(plant, ctrl, source=link.source, on_tick=on_tick, stop_on_fault=True).run(seconds)
    wall = time.perf_counter() - w0
    k = k_box[0]
    out = {
        "task": task,
        "delay_ms": float(delay_ms),
        "passivity": "on" if passivity else "off",
        "vf": bool(vf),
        "seconds": k * dt,
        "fault": ctrl.fault_log[0][1] if ctrl.fault_log else None,
        "energy_min_j": float(min(energy[:k].min(initial=0.0), 0.0)),
        "energy_end_j": float(energy[k - 1]) if k else 0.0,
        "passivity_status": link.layer.status(),
        "wall_s": wall,
        "series_energy_j": energy[:k:20].round(6).tolist(),  # 50 Hz
    }
    if contact:
        hold = tips[int(round((PRESS_APPROACH_S + one_way) / dt)) : k]
        depth = plane.signed_distance(hold)
        out["contact_osc_mm"] = float(1e3 * (depth.max() - depth.min())) if len(hold) else None
        out["contact_depth_mm"] = float(-1e3 * depth.mean()) if len(hold) else None
        out["series_depth_mm"] = (-1e3 * plane.signed_distance(tips[:k:10])).round(4).tolist()
    else:
        m = metrics(task, tips[:k], scene)
        out["plane_dev_mm"] = m["mean_dev_plane_mm"]
        out["curve_dev_mm"] = m["mean_dev_curve_mm"]
        out["task_time_s"] = _task_time(tips[:k], op.ref[:k], plane, k * dt)["task_time_s"]
    return out


def _press(plane, dt: float) -> Callable[[int, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """The contact test's intent: from the start, PRESS_DEPTH into the plane along its normal
    over PRESS_APPROACH_S (minimum jerk), then held."""
    n = -np.asarray(plane.normal, dtype=float)  # into the plane
    w = np.zeros(3)

    def intent(k: int, _seen: np.ndarray):
        s = min(k * dt / PRESS_APPROACH_S, 1.0)
        rate = 30.0 * s * s * (1.0 - s) ** 2 / PRESS_APPROACH_S  # d/dt of 10s³ − 15s⁴ + 6s⁵
        return (PRESS_DEPTH * rate) * n, w

    return intent


def teleop_bench(
    delays_ms=DELAYS_MS,
    passivity=(True, False),
    seconds: float = 10.0,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict]:
    """The table of docs/teleop.md: per round trip and passivity setting, the contact test
    and the plane and curve tasks with their fixtures on (each ``seconds`` s)."""
    rows = []
    total, done = len(delays_ms) * len(passivity) * 3, 0
    for d in delays_ms:
        for on in passivity:
            runs = {}
            for task in ("contact", "plane", "curve"):
                runs[task] = run_link(task, d, on, seconds, seed)
                done += 1
                if progress is not None:
                    progress(done, total)
            rows.append(_row(d, on, runs))
    return rows


def _row(delay_ms: float, on: bool, runs: dict) -> dict:
    c, p, q = runs["contact"], runs["plane"], runs["curve"]
    return {
        "delay_ms": delay_ms,
        "passivity": "on" if on else "off",
        "energy_min_j": min(r["energy_min_j"] for r in runs.values()),
        "contact_osc_mm": c["contact_osc_mm"],
        "plane_dev_mm": p["plane_dev_mm"],
        "curve_dev_mm": q["curve_dev_mm"],
        "task_time_s": q["task_time_s"],
        "dissipated_j": sum(r["passivity_status"]["dissipated_j"] for r in runs.values()),
        "faults": [r["fault"] for r in runs.values() if r["fault"]],
        "runs": {
            k: {kk: v for kk, v in r.items() if not kk.startswith("series")}
            for k, r in runs.items()
        },
        "series": {
            k: {kk: v for kk, v in r.items() if kk.startswith("series")} for k, r in runs.items()
        },
    }


def write_bench(out, rows: list[dict]) -> None:
    """``out``/teleop_bench.json (the rows without their series) and teleop_bench.png: the
    contact test's true tip depth and the hand's energy over time, and the table's columns
    against the round trip, passivity on (solid) and off (dashed). Each file written whole."""
    import json
    from pathlib import Path

    from vfkit.experiments._plots import figure, finish_series, write_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = [{k: v for k, v in r.items() if k != "series"} for r in rows]
    write_atomic(out / "teleop_bench.json", json.dumps(table, indent=1))
    fig = figure(15.0, 4.0)
    depth, energy, cols = (fig.add_subplot(1, 3, i + 1) for i in range(3))
    delays = sorted({r["delay_ms"] for r in rows})
    colours = {d: f"C{i % 10}" for i, d in enumerate(delays)}  # matplotlib's cycle
    for r in rows:
        c = r["series"]["contact"]
        ls = "-" if r["passivity"] == "on" else "--"
        lab = f"{r['delay_ms']:g} ms, passivity {r['passivity']}"
        y = np.asarray(c["series_depth_mm"])
        depth.plot(
            np.arange(len(y)) / 100.0, y, ls, color=colours.get(r["delay_ms"]), lw=1, label=lab
        )
        e = 1e3 * np.asarray(c["series_energy_j"])
        energy.plot(
            np.arange(len(e)) / 50.0, e, ls, color=colours.get(r["delay_ms"]), lw=1, label=lab
        )
    finish_series(depth, "pressing 10 mm into the plane: the true tip's depth", "mm")
    energy.axhline(0.0, color="k", lw=0.6)
    finish_series(energy, "energy the hand put into the master, ∫F·v dt", "mJ")
    for on, ls in (("on", "o-"), ("off", "s--")):
        sel = sorted((r for r in rows if r["passivity"] == on), key=lambda r: r["delay_ms"])
        if not sel:
            continue
        x = [r["delay_ms"] for r in sel]
        cols.plot(
            x,
            [r["contact_osc_mm"] for r in sel],
            ls,
            color="tab:red",
            label=f"contact p-p, passivity {on}",
        )
        cols.plot(
            x,
            [r["plane_dev_mm"] for r in sel],
            ls,
            color="tab:blue",
            label=f"plane task deviation, passivity {on}",
        )
    cols.set_xlabel("round trip (ms)")
    cols.set_ylabel("mm")
    cols.set_title("against the round trip", fontsize=9)
    cols.grid(alpha=0.3)
    cols.legend(fontsize=7)
    fig.tight_layout()
    tmp = out / "teleop_bench.png.partial"
    fig.savefig(tmp, format="png")
    tmp.replace(out / "teleop_bench.png")
