"""The study's report: ``DIR/report.html``, self-contained (figures embedded, opens offline),
and every figure as a PNG in ``DIR/figures``.

Figures (matplotlib): per task, the deviation over time of each user's first trial without
and with VF (the seed's Figures IV.2–IV.4); per task, the predicted against the seed's means
per user, without VF (the calibration's fit) and with VF (the prediction); tables of the
per-user tests beside the seed's printed p-values.
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path

import numpy as np

TASK_TITLES = {
    "plane": "Follow a plane",
    "curve": "Follow a curve",
    "within": "Stay within a curve",
}


def _fig_to_png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return buf.getvalue()


def _deviation_over_time(out: Path, res: dict, task: str, scene):
    from matplotlib.figure import Figure

    from vfkit.station.recording import read_recording
    from vfkit.study.trial import deviations

    users = sorted({t["user"] for t in res["trials"]})[:6]
    fig = Figure(figsize=(10, 1.9 * len(users) + 0.6))
    axes = fig.subplots(len(users), 1, sharex=True, squeeze=False)[:, 0]
    for ax, user in zip(axes, users, strict=True):
        for cond, colour in (("no_vf", "tab:red"), ("vf", "tab:blue")):
            rows = [
                t
                for t in res["trials"]
                if t["task"] == task and t["user"] == user and t["condition"] == cond
            ]
            if not rows:
                continue
            first = min(rows, key=lambda t: t["trial"])
            table, _ = read_recording(out / "trials" / f"{first['name']}.parquet")
            t = table.column("t").to_numpy()
            p = np.column_stack([table.column(c).to_numpy() for c in ("trk_x", "trk_y", "trk_z")])
            ok = np.isfinite(p).all(axis=1)
            dp, dc = deviations(task, p[ok], scene)
            d = dp if task == "plane" else dc + 0.75 * dp
            label = ("without VF" if cond == "no_vf" else "with VF") + f" (trial {first['trial']})"
            ax.plot(t[ok], d, color=colour, lw=0.9, label=label)
        ax.set_ylabel(f"user {user}\n(mm)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time (s)")
    what = "deviation from the plane" if task == "plane" else "weighted deviation"
    fig.suptitle(f"{TASK_TITLES[task]}: {what} measured by the tracker")
    fig.tight_layout()
    return fig


#: The two conditions of :func:`_predicted_vs_seed`: (name, colour, how the simulated mean
#: came about: fitted on the seed's without-VF columns, predicted with VF).
_CONDITIONS = (("without", "tab:red", "fitted"), ("with", "tab:blue", "predicted"))


def _predicted_vs_seed(res: dict, live: bool = False):
    from matplotlib.figure import Figure

    from vfkit.study.stats import seed_table_data

    seed = seed_table_data()
    from matplotlib.ticker import ScalarFormatter

    fig = Figure(figsize=(10, 3.9))
    axes = fig.subplots(1, 3)
    for ax, task in zip(axes, ("plane", "curve", "within"), strict=True):
        tests = [t for t in res["tests"] if t["task"] == task and (task, t["user"]) in seed]
        u = np.array([t["user"] for t in tests])
        if len(u) == 0:
            continue
        for cond, colour, _ in _CONDITIONS:
            s = [seed[task, k][cond].mean() for k in u]
            ax.plot(u - 0.1, s, "s", color=colour, mfc="none", label=f"seed, {cond} VF")
        for cond, colour, how in _CONDITIONS:
            m = [t[f"mean_{cond}_mm"] for t in tests]
            who = "participants" if live else "simulated"
            label = f"{who}, {cond} VF" + ("" if live else f" ({how})")
            ax.plot(u + 0.1, m, "o", color=colour, label=label)
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(ScalarFormatter())
        ax.yaxis.set_minor_formatter(ScalarFormatter())
        ax.tick_params(axis="y", which="minor", labelsize=6)
        ax.set_xticks(u)
        ax.set_xlabel("user")
        ax.set_title(TASK_TITLES[task], fontsize=10)
        ax.grid(alpha=0.3, which="both")
    axes[0].set_ylabel("table metric (mm)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return fig


def _table_html(res: dict) -> str:
    from vfkit.study.stats import seed_table_data

    seed = seed_table_data()
    head = (
        "<tr><th>task</th><th>user</th><th>without VF (mm)</th><th>with VF (mm)</th>"
        "<th>seed: without</th><th>seed: with</th><th>p, seed's test</th>"
        "<th>p, Holm (all tests)</th><th>p, paired</th><th>seed's printed p</th></tr>"
    )
    rows = []
    for t in res["tests"]:
        s = seed.get((t["task"], t["user"]))
        cells = [
            t["task"],
            t["user"],
            f"{t['mean_without_mm']:.3f}",
            f"{t['mean_with_mm']:.3f}",
            f"{s['without'].mean():.3f}" if s else "—",
            f"{s['with'].mean():.3f}" if s else "—",
            _num(t["p_seed_test"], ".6f"),
            _num(t.get("p_holm"), ".6f"),
            _num(t["p_paired"], ".6f"),
            s["p_printed"] if s else "—",
        ]
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in cells) + "</tr>")
    return f"<table>{head}{''.join(rows)}</table>"


def _num(x: object, fmt: str) -> str:
    """A number as ``fmt``, or "—" where there is none (None, NaN)."""
    return "—" if not isinstance(x, float | int) or x != x else format(x, fmt)


def _group_html(res: dict) -> str:
    """Across users, per task: the mean reduction with its CI, the paired test on the
    users' means and the mixed model's p."""
    head = (
        "<tr><th>task</th><th>users</th><th>mean reduction (mm)</th><th>95 % CI (mm)</th>"
        "<th>p, paired on user means</th><th>p, mixed model</th></tr>"
    )
    rows = []
    for g in res.get("group", []):
        lo, hi = g["effect_mm_ci"]
        cells = [
            g["task"],
            g["users"],
            _num(g["effect_mm"], ".3f"),
            f"[{_num(lo, '.3f')}, {_num(hi, '.3f')}]",
            _num(g["p_paired_users"], ".2e"),
            _num(g["p_mixed"], ".2e"),
        ]
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in cells) + "</tr>")
    return f"<table>{head}{''.join(rows)}</table>"


def _power_html(res: dict) -> str:
    """Users and trials for 80 % power, per task, from the simulated population."""
    head = (
        "<tr><th>task</th><th>d_z of the users' reductions</th><th>users needed</th>"
        "<th>d of a typical user's trials</th><th>trials per condition needed</th></tr>"
    )
    rows = []
    for r in res.get("power", []):
        cells = [
            r["task"],
            _num(r["effect_d_users"], ".2f"),
            _num(r["users_needed"], ".0f"),
            _num(r["effect_d_trials"], ".2f"),
            _num(r["trials_needed"], ".0f"),
        ]
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in cells) + "</tr>")
    return f"<table>{head}{''.join(rows)}</table>"


def _lap_html(res: dict) -> str:
    """The task completion time per task and condition: the mean time per lap round the
    task (s, over the trials that went an eighth of a lap or more)."""
    head = "<tr><th>task</th><th>without VF (s per lap)</th><th>with VF (s per lap)</th></tr>"
    rows = []
    for task in ("plane", "curve", "within"):
        cells = [task]
        for cond in ("no_vf", "vf"):
            laps = [
                t["lap_time_s"]
                for t in res["trials"]
                if t["task"] == task and t["condition"] == cond and t.get("lap_time_s")
            ]
            cells.append(_num(float(np.mean(laps)), ".1f") if laps else "—")
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in cells) + "</tr>")
    return f"<table>{head}{''.join(rows)}</table>"


def _tlx_html(res: dict) -> str:
    """The NASA-TLX per task (a live study's): the participants' mean raw TLX without and
    with the fixture and the paired test; empty for a study without questionnaires."""
    tlx = res.get("tlx")
    if not tlx:
        return ""
    head = (
        "<tr><th>task</th><th>participants</th><th>raw TLX without VF</th>"
        "<th>raw TLX with VF</th><th>95 % CI of the reduction</th><th>p, paired</th></tr>"
    )
    rows = []
    for t in tlx["tests"]:
        lo, hi = t["reduction_ci"]
        cells = [
            t["task"],
            t["participants"],
            _num(t["mean_without"], ".1f"),
            _num(t["mean_with"], ".1f"),
            f"[{_num(lo, '.1f')}, {_num(hi, '.1f')}]",
            _num(t["p_paired"], ".2e"),
        ]
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in cells) + "</tr>")
    return (
        "<h2>Workload (NASA-TLX)</h2><p>Each participant rated each block (a task under one "
        "condition) right after it on the six NASA-TLX scales, 0–100; the raw TLX is their "
        "mean (Hart 2006). The paired t-test is right-tailed (H1: a lower workload with the "
        f"fixture).</p><table>{head}{''.join(rows)}</table>"
    )


def write_report(out: str | Path, res: dict, scene=None) -> Path:
    """Write ``out/report.html`` and ``out/figures/*.png`` for the study results ``res``
    (:func:`vfkit.study.protocol.run_study`'s) of a study on ``scene`` (default: the seed's
    tasks); returns the report's path."""
    from vfkit.study.trial import study_scene

    out = Path(out)
    scene = scene or study_scene()
    figdir = out / "figures"
    figdir.mkdir(exist_ok=True)
    figs = {}
    for task in ("plane", "curve", "within"):
        if any(t["task"] == task for t in res["trials"]):
            figs[f"deviation_{task}"] = _deviation_over_time(out, res, task, scene)
    live = bool(res.get("live"))
    figs["predicted_vs_seed"] = _predicted_vs_seed(res, live)
    parts = []
    for name, fig in figs.items():
        png = _fig_to_png(fig)
        (figdir / f"{name}.png").write_bytes(png)
        parts.append(
            f'<figure><img alt="{name}" src="data:image/png;base64,'
            f'{base64.b64encode(png).decode()}"><figcaption>{name}</figcaption></figure>'
        )
    for name, caption in (  # vfkit study --sensitivity / --task obstacle in the same folder
        ("sensitivity", "sensitivity: the with-VF prediction over each unprinted parameter"),
        ("obstacle", "the obstacle task: the curve past a forbidden sphere, its constraint on "
         "and off (vfkit study --task obstacle)"),
    ):  # fmt: skip
        png = out / f"{name}.png"
        if png.is_file():
            parts.append(
                f'<figure><img alt="{name}" src="data:image/png;base64,'
                f'{base64.b64encode(png.read_bytes()).decode()}"><figcaption>{caption}'
                "</figcaption></figure>"
            )
    cal = "" if live else f"<h2>Calibration</h2>{_calibration_html()}"
    if live:
        title = "vfkit study: the seed's protocol with participants"
        intro = (
            f"{len(res['trials'])} trials by participants at the station (vfkit study "
            "--live), measured by the tracker."
        )
    else:
        title = "vfkit study: the seed's protocol in silico"
        intro = (
            f"{len(res['trials'])} trials. Without-VF columns: the calibration's fit; with-VF "
            "columns: a prediction (the population was calibrated on the seed's without-VF "
            "columns only)."
        )
    doc = f"""<!doctype html><html><head><meta charset="utf-8"><title>vfkit study</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}}
table{{border-collapse:collapse;font-size:13px}}td,th{{border:1px solid #ccc;padding:3px 6px}}
img{{max-width:100%}}</style></head><body>
<h1>{title}</h1>
<p>{intro} The seed's test is Welch's unequal-variance two-sample t-test, right-tailed;
"paired" is the paired t-test on trial k without VF against trial k with VF.</p>
<h2>Per task and user</h2>{_table_html(res)}
<p>Holm's correction is over all the per-user tests of the seed's test.</p>
<h2>Across users</h2>{_group_html(res)}
<p>The paired t-test (right-tailed) on the users' mean deviations without and with the
fixture; the linear mixed model of every trial's deviation on the condition, with a random
intercept and a random fixture effect per user (statsmodels, REML; right-tailed Wald
test).</p>
<h2>Task completion time</h2>{_lap_html(res)}
<p>The time one lap round the task's curve takes at each trial's pace: the trial's length
times 2π over the angle the tracked tool turned about the curve's centre. A dash: no trial of
that task and condition went an eighth of a lap or more (too short, or not moved round).</p>
{_tlx_html(res)}
<h2>Power</h2>{_power_html(res)}
<p>For a study with real participants, from this population: the participants the paired test
on user means needs, and the trials per condition a typical participant's own test needs,
to find the fixture's effect at α = 0.05 with 80 % power (right-tailed).</p>
{cal}
<h2>Figures</h2>{"".join(parts)}
</body></html>"""
    path = out / "report.html"
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(doc)
    tmp.replace(path)
    return path


def _calibration_html() -> str:
    from vfkit.study.calibrate import load_calibration

    cal = load_calibration()
    rows = []
    for u, rec in sorted(cal["users"].items(), key=lambda kv: int(kv[0])):
        p = rec["params"]
        for task in ("plane", "curve", "within"):
            rows.append(
                f"<tr><td>{u}</td><td>{task}</td><td>{rec['target_mm'][task]:.3f}</td>"
                f"<td>{rec['simulated_mm'][task]:.3f}</td>"
                f"<td>{1e3 * p['depth_sd']:.2f}</td><td>{1e3 * p['lateral_sd']:.2f}</td>"
                f"<td>{1e3 * (p['within_lateral_sd'] or p['lateral_sd']):.2f}</td></tr>"
            )
    head = (
        "<tr><th>user</th><th>task</th><th>seed without VF (mm)</th><th>fitted (mm)</th>"
        "<th>depth sd (mm)</th><th>lateral sd (mm)</th><th>within lateral sd (mm)</th></tr>"
    )
    return f"<p>Fitted on: {html.escape(cal['on'])}.</p><table>{head}{''.join(rows)}</table>"
