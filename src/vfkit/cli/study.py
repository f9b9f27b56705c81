"""The study commands: ``vfkit study`` (in silico, or ``--live`` with participants at the
station's page and an optional NDI tracker), ``sweep`` (a fixture gain varied),
``calibrate`` (the operator population fitted) and ``tables`` (the seed's statistics
recomputed), each with its parser and its handler."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from ._common import (
    TASKS,
    _bounded,
    _count,
    _file_in_folder,
    _int_at_least,
    _page_access_args,
    _parallel_args,
    _plugin_arg,
    _port,
    _progress_bar,
    _results_folder,
    _say,
    _seconds,
    _seed,
    _station_scene,
    _write_atomic,
)
from ._page import _early_page_process, _page_access, _say_page
from .lab import _live_tracker
from .obstacle import add_task_arg, obstacle_cmd

TYPE_CHECKING = False  # typing is not imported at run time: vfkit --help stays fast
if TYPE_CHECKING:
    from typing import Any

    from ._common import AddParser


def _cmd_tables(a: argparse.Namespace) -> int:
    """vfkit tables: the seed's Tables IV.2-IV.4 recomputed; exit 1 unless all reproduce."""
    from vfkit.study.stats import (
        power_analysis,
        recompute_seed_tables,
        seed_group_tests,
        seed_trials,
    )

    rows = recompute_seed_tables()
    if a.json:
        keys = ("task", "user", "p_seed_printed", "p_seed_test", "p_paired")
        print(json.dumps([{k: r[k] for k in keys} for r in rows]))
        return 0 if all(r["reproduced"] for r in rows) else 1
    print(
        "The seed's Tables IV.2-IV.4 recomputed from their tabulated data. The seed's test is "
        "Welch's\nunequal-variance two-sample t-test, right-tailed (MATLAB ttest2 with "
        "'Vartype','unequal',\n'Tail','right'); the seed calls it a paired t-test. p_paired "
        "is the paired t-test on trial k\nwithout VF against trial k with VF, right-tailed. "
        "Means in mm; d: Cohen's d_av (Welch), d_z (paired);\nCI: 95 % of the mean "
        "difference (mm)."
    )
    head = (
        f"{'task':7}{'user':>5}{'printed':>11}{'Welch':>11}{'same':>6}{'d_av':>7}"
        f"{'CI (Welch)':>17}{'paired':>11}{'d_z':>7}{'without':>9}{'with':>7}"
    )
    print(head)
    for r in rows:
        s, pr = r["seed_test"], r["paired"]
        ci = f"[{s['ci_low']:.2f}, {s['ci_high']:.2f}]"
        print(
            f"{r['task']:7}{r['user']:>5}{r['p_seed_printed']:>11.6f}"
            f"{r['p_seed_test_truncated']:>11.6f}{'yes' if r['reproduced'] else 'NO':>6}"
            f"{s['effect']:>7.2f}{ci:>17}{r['p_paired']:>11.6f}{pr['effect']:>7.2f}"
            f"{r['mean_without_mm']:>9.3f}{r['mean_with_mm']:>7.3f}"
        )
    n = sum(r["reproduced"] for r in rows)
    print(f"{n} of {len(rows)} printed p-values reproduced (the seed truncates to 6 decimals)")
    print(
        "\nAcross the six users (not in the seed): the mean reduction with its 95 % CI, the "
        "paired t-test\non the users' means and a mixed model of every trial (right-tailed)."
    )
    print(f"{'task':7}{'reduction (mm)':>16}{'95 % CI':>18}{'p (paired)':>12}{'p (mixed)':>11}")
    for g in seed_group_tests():
        lo, hi = g["effect_mm_ci"]
        print(
            f"{g['task']:7}{g['effect_mm']:>16.3f}{f'[{lo:.2f}, {hi:.2f}]':>18}"
            f"{g['p_paired_users']:>12.6f}{g['p_mixed']:>11.2e}"
        )
    _print_power(power_analysis(seed_trials()), "the seed's")
    return 0 if n == len(rows) else 1


def _print_power(rows: list[dict], whose: str) -> None:
    """The power analysis's lines: users and trials for 80 % power at alpha 0.05."""
    print(
        f"\nPower from {whose} trials (alpha 0.05, power 0.8, right-tailed): users for the "
        "paired test\non user means, trials per condition for a typical user's test."
    )
    print(f"{'task':7}{'d (users)':>11}{'users':>7}{'d (trials)':>12}{'trials':>8}")
    for r in rows:
        users = "-" if r["users_needed"] != r["users_needed"] else f"{r['users_needed']:.0f}"
        trials = "-" if r["trials_needed"] != r["trials_needed"] else f"{r['trials_needed']:.0f}"
        print(
            f"{r['task']:7}{r['effect_d_users']:>11.2f}{users:>7}"
            f"{r['effect_d_trials']:>12.2f}{trials:>8}"
        )


def _triple_mm(text: str) -> tuple[float, float, float]:
    """X,Y,Z in mm (three finite numbers)."""
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise argparse.ArgumentTypeError(f"need X,Y,Z: three numbers in mm, got {text!r}")
    if any(abs(x) > 300.0 for x in v):
        raise argparse.ArgumentTypeError(f"each offset within 300 mm of the tip, got {text!r}")
    return v  # type: ignore[return-value]


def _study_config(a: argparse.Namespace) -> Any:
    """The StudyConfig of vfkit study's options; trial length from the scene's [trial]."""
    from vfkit.scene import scene_file
    from vfkit.study.protocol import StudyConfig

    seconds = a.seconds
    chain = {
        "--registration-model": a.registration_model,
        "--kinematic-error-mm": a.kinematic_error_mm,
        "--marker-mm": a.marker_mm,
        "--tracker-systematic": a.tracker_systematic,
        "--ideal-chain": a.ideal_chain or None,
    }
    given = [k for k, v in chain.items() if v is not None]
    if a.live and a.delay is not None:
        raise ValueError("--delay is the simulated link's; a live study runs on the lab's own")
    if a.live and given:
        raise ValueError(
            f"{given[0]} sets the simulated sensing chain; a live study uses the lab's own "
            "(--registration FILE.json with --tracker ndi)"
        )
    if a.ideal_chain and len(given) > 1:
        raise ValueError(f"--ideal-chain leaves no chain to set: drop {given[0]}")
    over: dict[str, Any] = {}
    if a.ideal_chain:
        from vfkit.study.protocol import IDEAL_CHAIN

        over = dict(IDEAL_CHAIN)
    for key, v in (
        ("registration", a.registration_model),
        ("kinematic_error_mm", a.kinematic_error_mm),
        ("marker_mm", a.marker_mm),
        ("tracker_systematic", a.tracker_systematic),
    ):
        if v is not None:
            over[key] = v
    if a.scene is not None:
        from vfkit.scene import load_scene

        trial = load_scene(a.scene).spec.trial  # the scene's [trial] table, if any
        if seconds is None and trial is not None:
            seconds = trial.seconds
    return StudyConfig(
        users=a.users,
        trials=a.trials,
        seconds=30.0 if seconds is None else seconds,
        seed=a.seed,
        record_rate=a.record_rate,
        scene=None if a.scene is None else str(scene_file(a.scene).resolve()),
        contour=None if a.contour is None else str(Path(a.contour).resolve()),
        order=a.order or ("counterbalanced" if a.live else "seed"),
        participants=a.participants,
        delay_ms=a.delay,
        **over,
    )


def _cmd_study(a: argparse.Namespace) -> int:
    """vfkit study: the seed's protocol, simulated (or --live), its tests and report."""
    from vfkit.study.protocol import run_study, strict

    cfg = _study_config(a)
    out = _results_folder(a.out)
    if a.live:
        return _study_live(a, cfg, out)
    if a.sensitivity or a.task:
        return _sensitivity(a, cfg, out) if a.sensitivity else obstacle_cmd(a, cfg, out)

    def progress(done: int, total: int, eta: float) -> None:
        if not a.json:
            _progress_bar(done, total, "" if eta != eta else f", about {eta:.0f} s left")

    res = run_study(cfg, out, workers=a.workers, ray_address=a.ray, progress=progress)
    if not a.json:
        print(file=sys.stderr)
    if a.report:
        from vfkit.study.protocol import _scene_source
        from vfkit.study.report import write_report
        from vfkit.study.trial import study_scene

        path = write_report(out, res, study_scene(*_scene_source(cfg)))
        if not a.json:
            print(f"report: {path}", file=sys.stderr)
    keys = ("task", "user", "mean_without_mm", "mean_with_mm", "p_seed_test", "p_paired")
    tests = [{k: t[k] for k in (*keys, "p_holm")} for t in res["tests"]]
    gkeys = ("task", "p_paired_users", "p_mixed", "effect_mm", "effect_mm_ci")
    group = [{k: g[k] for k in gkeys} for g in res["group"]]
    if a.json:
        out_json = {"tests": tests, "group": group, "power": res["power"], "out": str(out)}
        print(json.dumps(strict(out_json)))
        return 0
    print(
        f"{'task':7}{'user':>5}{'without (mm)':>14}{'with (mm)':>11}{'p (seed)':>11}"
        f"{'p (Holm)':>11}{'p (paired)':>12}"
    )
    for t in tests:
        print(
            f"{t['task']:7}{t['user']:>5}{t['mean_without_mm']:>14.3f}"
            f"{t['mean_with_mm']:>11.3f}{t['p_seed_test']:>11.6f}{t['p_holm']:>11.6f}"
            f"{t['p_paired']:>12.6f}"
        )
    print("\nacross users (the users' means, paired; a mixed model of every trial):")
    print(f"{'task':7}{'reduction (mm)':>16}{'95 % CI':>18}{'p (paired)':>12}{'p (mixed)':>11}")
    for g in group:
        lo, hi = g["effect_mm_ci"]
        print(
            f"{g['task']:7}{g['effect_mm']:>16.3f}{f'[{lo:.2f}, {hi:.2f}]':>18}"
            f"{g['p_paired_users']:>12.6f}{g['p_mixed']:>11.2e}"
        )
    _print_power(res["power"], "the simulated")
    return 0


def _sensitivity(a: argparse.Namespace, cfg: Any, out: Path) -> int:
    """vfkit study --sensitivity: the with-VF prediction over the unprinted parameters."""
    from vfkit.study.protocol import strict
    from vfkit.study.sensitivity import SensitivityConfig, run_sensitivity

    if cfg.scene is not None or cfg.contour is not None:
        raise ValueError("--sensitivity runs on the seed's tasks: leave out --scene and --contour")
    sc = SensitivityConfig(users=cfg.users, trials=2, seconds=cfg.seconds, seed=cfg.seed)

    def progress(done: int, total: int) -> None:
        if not a.json:
            _progress_bar(done, total, "")

    res = run_sensitivity(sc, out, workers=a.workers, ray_address=a.ray, progress=progress)
    if (out / "results.json").exists() and a.report:  # a study in the same folder: its report
        from vfkit.study.report import write_report

        write_report(out, json.loads((out / "results.json").read_text()))
    if a.json:
        print(json.dumps(strict(res)))
        return 0
    print(file=sys.stderr)
    print(f"{'task':7}{'predicted with VF, band (mm)':>30}{'seed with VF (mm)':>19}")
    for task, b in res["band"].items():
        band = f"{b['low_mm']:.2f} - {b['high_mm']:.2f}"
        print(f"{task:7}{band:>30}{b['seed_with_mm']:>19.2f}")
    print(f"figure: {out / 'sensitivity.png'}", file=sys.stderr)
    return 0


def _study_live(a: argparse.Namespace, cfg: Any, out: Path) -> int:
    """vfkit study --live: the protocol with real participants at the station's page."""
    import threading

    access = _page_access(a)
    _early_page_process()
    from vfkit.station.live import LiveStation
    from vfkit.study.live import LiveStudy

    tracker = _live_tracker(a)
    scene = _station_scene(a)
    from vfkit.station.config import page_master

    st = LiveStation("plane", vf=False, scene=scene, master=page_master(), master_source="page")
    try:
        study = LiveStudy(st, cfg, out, tracker=tracker)
        page = st.serve_page(host=a.host, port=a.port, **access)
        net = st.serve_igtl(port=a.igtl_port)
    except BaseException:
        st.close()
        raise
    print(
        f"OpenIGTLink on {net.port}; {study.status()['done']}/{len(study.specs)} trials "
        "already written; Ctrl-C stops",
        file=sys.stderr,
        flush=True,
    )
    _say_page(page, a, "study page")

    def stop_when_done() -> None:
        while study.state != "done" and not st._stop.is_set():
            time.sleep(0.2)
        time.sleep(2.0)
        st.stop()

    threading.Thread(target=stop_when_done, daemon=True).start()
    try:
        st.run(None, realtime="auto")
    except KeyboardInterrupt:
        pass
    finally:
        st.close()
        if tracker is not None:
            tracker.close()
    y = study.status()
    msg = f"{y['done']}/{y['total']} trials written to {out}"
    if a.json:
        print(json.dumps({"done": y["done"], "total": y["total"], "out": str(out)}))
    else:
        print(msg + ("; results.json and report.html too" if y["state"] == "done" else ""))
    return 0


def _cmd_sweep(a: argparse.Namespace) -> int:
    """vfkit sweep: a fixture gain varied over the simulated population."""
    from vfkit.study.sweep import SweepConfig, run_sweep

    try:
        values = [float(v) for v in a.values.split(",") if v.strip()]
    except ValueError:
        raise ValueError(
            f"--values must be numbers separated by commas, got {a.values!r}"
        ) from None
    cfg = SweepConfig(
        task=a.task,
        gain=a.gain,
        values=values,
        users=a.users,
        trials=a.trials,
        seconds=a.seconds,
        seed=a.seed,
    )

    def progress(done: int, total: int) -> None:
        if not a.json:
            print(f"\r{done}/{total} trials", end="", file=sys.stderr, flush=True)

    res = run_sweep(cfg, a.out, workers=a.workers, ray_address=a.ray, progress=progress)
    if a.json:
        print(json.dumps(res))
        return 0
    print(file=sys.stderr)
    w = res["without_vf"]
    print(
        f"{cfg.task}: {cfg.gain} swept over {len(values)} values, {cfg.users} users x "
        f"{cfg.trials} trials each; figure: {Path(a.out) / 'sweep.png'}"
    )
    print(f"{'value':>12}{'table (mm)':>12}{'task time (s)':>15}")
    print(f"{'without VF':>12}{w['table_mm']:>12.3f}{w['task_time_s']:>15.2f}")
    for p in res["points"]:
        print(f"{p['value']:>12.6g}{p['table_mm']:>12.3f}{p['task_time_s']:>15.2f}")
    return 0


def _cmd_calibrate(a: argparse.Namespace) -> int:
    """vfkit calibrate: the operator population fitted on the seed's without-VF columns."""
    from vfkit.study.calibrate import calibrate

    out = _file_in_folder(a.out)
    say = _say(a.json)
    if a.holdout:
        return _holdout(a, out, say)
    say(f"calibrating the 6 seed users on the without-VF columns ({a.rounds} rounds)")
    cal = calibrate(rounds=a.rounds, trials=a.trials, seconds=a.seconds, seed=a.seed, progress=say)
    _write_atomic(out, json.dumps(cal, indent=1))
    if a.json:
        print(json.dumps(cal))
    else:
        say(f"written: {out}")
    return 0


def _holdout(a: argparse.Namespace, out: Path, say: Any) -> int:
    """vfkit calibrate --holdout: fit on the seed's trials 1-3, predict its trials 4-5."""
    from vfkit.study.calibrate import holdout

    say(f"calibrating on the seed's trials 1-3 ({a.rounds} rounds), predicting trials 4-5")
    res = holdout(rounds=a.rounds, trials=a.trials, seconds=a.seconds, seed=a.seed, progress=say)
    _write_atomic(out, json.dumps(res, indent=1))
    if a.json:
        print(json.dumps({k: v for k, v in res.items() if k != "calibration"}))
        return 0
    print(
        f"{'task':7}{'user':>5}{'fit on 1-3':>12}{'predicted':>11}{'held out 4-5':>14}"
        f"{'error':>8}{'2 SE':>7}{'SD seed/sim':>14}"
    )
    for r in res["rows"]:
        sds = f"{r['seed_sd_mm']:.2f}/{r['simulated_sd_mm']:.2f}"
        print(
            f"{r['task']:7}{r['user']:>5}{r['fit_mm']:>12.2f}{r['predicted_mm']:>11.2f}"
            f"{r['held_out_mm']:>14.2f}{r['error_mm']:>+8.2f}{2 * r['held_out_se_mm']:>7.2f}"
            f"{sds:>14}"
        )
    n = sum(r["within_2se"] for r in res["rows"])
    say(f"{n} of {len(res['rows'])} predictions within 2 SE of the held-out mean; written: {out}")
    return 0


def _live_args(sy: argparse.ArgumentParser) -> None:
    """vfkit study's --live options: the page, OpenIGTLink and the tracker."""
    sy.add_argument(
        "--live",
        action="store_true",
        help="real participants at the station: the page prompts each trial",
    )
    sy.add_argument("--host", default="127.0.0.1", help="--live: the page's host")
    _page_access_args(sy)
    sy.add_argument("--port", type=_port, default=8080, help="--live: the page's port")
    sy.add_argument("--igtl-port", type=_port, default=18944, help="--live: OpenIGTLink port")
    sy.add_argument(
        "--tracker",
        choices=("sim", "ndi"),
        default="sim",
        help="--live: the simulated Vicra (sim) or a real NDI tracker (ndi)",
    )
    sy.add_argument("--rom", metavar="FILE.rom", help="--tracker ndi: the tool's ROM file")
    sy.add_argument("--tracker-port", default=None, help="--tracker ndi: its serial port")
    sy.add_argument(
        "--registration",
        metavar="FILE.json",
        help="--tracker ndi: {T_tracker_robot: 4x4 m, tip_mm: [x, y, z]} (required)",
    )


def _participant_ids(text: str) -> list[str]:
    """--participants: comma-separated IDs (checked against --users by StudyConfig)."""
    ids = [x.strip() for x in text.split(",")]
    bad = [x for x in ids if not x or len(x) > 40 or not all(c.isalnum() or c in "_.-" for c in x)]
    if bad:
        raise argparse.ArgumentTypeError(
            "participant IDs are 1-40 letters, digits, _ . or -, separated by commas; "
            f"got {bad[0]!r}"
        )
    return ids


def _add_study(sub: argparse._SubParsersAction) -> None:
    """vfkit study's parser."""
    sy = sub.add_parser(
        "study", help="the seed's protocol in silico: simulated users, trials, tests, report"
    )
    sy.add_argument("--users", type=_count, default=6, help="simulated users (6)")
    sy.add_argument(
        "--trials", type=_int_at_least(2), default=5, help="trials per condition, task and user (5)"
    )
    sy.add_argument("--out", required=True, metavar="DIR", help="the study folder (resumable)")
    sy.add_argument("--seed", type=_seed, default=0, help="study seed (0)")
    sy.add_argument(
        "--seconds",
        type=_seconds(600.0),
        help="seconds per trial: simulated, or with --live the paced loop's (the scene's "
        "[trial] seconds, else 30)",
    )
    sy.add_argument(
        "--scene",
        metavar="FILE.toml",
        help="the tasks: plane 'table', closed curve 'circle', fixtures plane, curve and "
        "within, [trial] seconds (default: the seed's tasks with Appendix B's fixture; "
        "seed_tasks_equations: the equations alone)",
    )
    _plugin_arg(sy)
    add_task_arg(sy)
    sy.add_argument(
        "--sensitivity",
        action="store_true",
        help="the with-VF prediction over every unprinted parameter, one at a time at 5 "
        "values (--users users, 2 trials each): DIR/sensitivity.json and .png",
    )
    sy.add_argument(
        "--order",
        choices=("seed", "random", "counterbalanced"),
        default=None,
        help="each user's trial order: the seed's (the tasks in turn, five trials without "
        "the fixture, then five with; the default in silico, where the order changes only "
        "what is recorded), random, or counterbalanced across participants (a balanced "
        "Latin square of the tasks, the first condition alternating; the default with --live)",
    )
    sy.add_argument(
        "--registration-model",
        choices=("ideal", "lab"),
        default=None,
        help="in silico, the tracker-to-robot registration: lab (8 fiducials touched by the "
        "PUMA, seen by the Vicra, fitted; one per session; the default) or ideal (the same "
        "fit without measurement errors)",
    )
    sy.add_argument(
        "--kinematic-error-mm",
        type=_bounded(0.0, 20.0, "mm"),
        default=None,
        metavar="MM",
        help="in silico, the controller's kinematic model error: tip position RMS over the "
        "fiducials before registration (mm; default 2; 0: the model is the robot)",
    )
    sy.add_argument(
        "--marker-mm",
        type=_triple_mm,
        default=None,
        metavar="X,Y,Z",
        help="in silico, the tracked marker's offset from the tool tip, tool frame (mm; "
        "default 40,0,-60; 0,0,0: the tracker sees the tip)",
    )
    sy.add_argument(
        "--tracker-systematic",
        type=_bounded(0.0, 1.0, "(a share of the mean square)"),
        default=None,
        metavar="F",
        help="in silico, the share (0-1) of the Vicra's 0.25 mm mean-square error that is a "
        "fixed field over its volume, the rest frame-to-frame noise (default 0)",
    )
    sy.add_argument(
        "--delay",
        type=_bounded(0.0, 2000.0, "ms"),
        default=None,
        metavar="MS",
        help="in silico, the master across a link of this round trip (ms): the operator "
        "model's intent moves a simulated hand on a simulated master, the passivity layer on "
        "(docs/teleop.md; default: none, the seed's rig)",
    )
    sy.add_argument(
        "--ideal-chain",
        action="store_true",
        help="in silico, no sensing chain: the tracker sees the tip through the identity and "
        "the controller's model is the robot",
    )
    sy.add_argument(
        "--participants",
        type=_participant_ids,
        default=None,
        metavar="ID,ID,...",
        help="the participants' IDs, user 1 first, one per --users (letters, digits, _ . -)",
    )
    sy.add_argument(
        "--record-rate",
        type=float,
        default=20.0,
        help="rows per second in each trial file (20, the tracker's rate)",
    )
    _parallel_args(sy)
    sy.add_argument("--no-report", dest="report", action="store_false", help="skip DIR/report.html")
    sy.add_argument("--json", action="store_true", help="print one JSON object")
    sy.add_argument(
        "--contour", metavar="FILE.json", help="a drawn region as the tasks' plane and curve"
    )
    _live_args(sy)
    sy.set_defaults(func=_cmd_study)


def _trial_seconds_arg(p: argparse.ArgumentParser) -> None:
    """--seconds: simulated seconds per trial, 30 unless given."""
    p.add_argument(
        "--seconds", type=_seconds(600.0), default=30.0, help="simulated seconds per trial (30)"
    )


def _add_sweep(sub: argparse._SubParsersAction) -> None:
    """vfkit sweep's parser."""
    sw = sub.add_parser("sweep", help="vary a fixture gain over the simulated population")
    sw.add_argument("--task", choices=TASKS, required=True, help="the task whose fixture is swept")
    sw.add_argument("--gain", required=True, help="a gain of the task's fixture, e.g. k_tau")
    sw.add_argument("--values", required=True, help="comma-separated values, e.g. 0.01,0.1,1")
    sw.add_argument("--out", required=True, metavar="DIR", help="the sweep folder (resumable)")
    sw.add_argument("--users", type=_count, default=6, help="simulated users (6)")
    sw.add_argument("--trials", type=_count, default=2, help="trials per user and value (2)")
    _trial_seconds_arg(sw)
    sw.add_argument("--seed", type=_seed, default=0, help="sweep seed (0)")
    _parallel_args(sw)
    sw.add_argument("--json", action="store_true", help="print the results as JSON")
    sw.set_defaults(func=_cmd_sweep)


def _add_calibrate(sub: argparse._SubParsersAction) -> None:
    """vfkit calibrate's parser."""
    cb = sub.add_parser(
        "calibrate", help="fit the operator population on the seed's without-VF columns"
    )
    cb.add_argument("--out", required=True, metavar="FILE.json", help="the calibration file")
    cb.add_argument("--rounds", type=_count, default=5, help="fixed-point rounds (5)")
    cb.add_argument("--trials", type=_count, default=3, help="trials per task and round")
    _trial_seconds_arg(cb)
    cb.add_argument("--seed", type=_seed, default=0, help="calibration seed (0)")
    cb.add_argument("--json", action="store_true", help="print the calibration as JSON")
    cb.add_argument(
        "--holdout",
        action="store_true",
        help="identifiability: fit on the seed's trials 1-3 only and predict its trials 4-5 "
        "(--out gets the check and its calibration)",
    )
    cb.set_defaults(func=_cmd_calibrate)


def _add_tables(sub: argparse._SubParsersAction) -> None:
    """vfkit tables' parser."""
    tb = sub.add_parser(
        "tables", help="recompute the seed's Tables IV.2-IV.4 and name the test it ran"
    )
    tb.add_argument("--json", action="store_true", help="one JSON list of (task, user) objects")
    tb.set_defaults(func=_cmd_tables)


#: This group's commands: name -> the function that adds its parser to ``sub``.
PARSERS: dict[str, AddParser] = {
    "study": _add_study,
    "sweep": _add_sweep,
    "calibrate": _add_calibrate,
    "tables": _add_tables,
}
