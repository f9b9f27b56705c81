"""The ``vfkit`` command: thin wrappers over the library.

Exit status: 0 success, 1 a runtime failure (a file that cannot be written, a simulation
that fails), 2 a usage error (a bad option or input file: the message names it, says what was
wrong and what is accepted), 3 a run that ended in a controller fault or simulator warning,
130 interrupted. No traceback is printed unless ``vfkit --debug`` is given.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

#: Longest ``vfkit demo`` run per session (s of simulated time); six sessions run.
MAX_DEMO_SECONDS = 600.0
#: Longest ``vfkit run`` (s of simulated time): the session's own limit.
MAX_RUN_SECONDS = 1e6


def _out_folder(path: str, flag: str) -> Path:
    """A folder to write into, created if missing; ValueError names ``flag`` if it cannot be."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag}: {p} is a file; give a folder to write into")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{flag}: cannot create folder {p}: {e.strerror or e}") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise ValueError(f"{flag}: folder {p} is not writable")
    return p


def _out_file(path: str, flag: str) -> Path:
    """A file path to write; its folder must exist and it must not be a folder."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{flag}: {p} is a folder; give a file name")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"{flag}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise ValueError(f"{flag}: {p} is not writable")
    return p


def _record_file(path: str | None) -> str | None:
    """A --record path: a .parquet file in an existing, writable folder."""
    if path is None:
        return None
    p = _out_file(path, "--record")
    if p.suffix != ".parquet":
        raise ValueError(f"--record: a recording is a .parquet file, got {p.name!r}")
    return str(p)


def _write_atomic(p: Path, text: str) -> None:
    tmp = p.with_name(f".{p.name}.tmp{os.getpid()}")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)


def _cmd_demo(a: argparse.Namespace) -> int:
    from vfkit.demo import main

    main(out_dir=_out_folder(a.out, "--out"), seconds=a.seconds, seed=a.seed)
    return 0


def _cmd_bench(a: argparse.Namespace) -> int:
    from vfkit import bench

    progress = None if a.json else (lambda m: print(f"… {m}", file=sys.stderr, flush=True))
    res = bench.run(quick=a.quick, progress=progress, cold=a.cold)
    if a.json:
        print(json.dumps(res))
    else:
        print(bench.report(res))
    if a.check and not res["all_met"]:
        missed = [k for k, t in res["targets"].items() if not t["met"]]
        print(f"vfkit: targets missed: {', '.join(missed)}", file=sys.stderr)
        return 1
    return 0


def _cmd_export(a: argparse.Namespace) -> int:
    from vfkit.robot import puma560
    from vfkit.robot.export import to_mjcf, to_urdf

    out = _out_file(a.output, "-o/--output") if a.output else None
    text = to_urdf(puma560()) if a.format == "urdf" else to_mjcf(puma560())
    if out is not None:
        _write_atomic(out, text)
        print(f"wrote {out}")
    else:
        sys.stdout.write(text)
    return 0


def _cmd_scene(a: argparse.Namespace) -> int:
    from vfkit.scene import load_scene

    scene = load_scene(a.file)
    for name, fx in scene.fixtures.items():
        print(f"{name}: {type(fx).__name__}")
    print(f"ok: {scene}")
    return 0


def _scene_and_contour(a: argparse.Namespace):
    """The scene of --scene (None: the packaged one), with --contour's drawn region as its
    plane 'table' and curve 'circle' when given."""
    from vfkit.scene import load_scene

    scene = load_scene(a.scene) if getattr(a, "scene", None) else None
    if getattr(a, "contour", None):
        from vfkit.specify import load_contour, scene_with_contour

        scene = scene_with_contour(load_contour(a.contour), scene)
    return scene


def _station_scene(a: argparse.Namespace):
    """The live station's scene: --scene, else the station's default (the seed's tasks and
    the other primitives), with --contour's region as its plane and curve when given."""
    from vfkit.scene import load_scene
    from vfkit.station.live import station_scene

    scene = load_scene(a.scene) if a.scene else station_scene()
    if getattr(a, "contour", None):
        from vfkit.specify import load_contour, scene_with_contour

        scene = scene_with_contour(load_contour(a.contour), scene)
    return scene


def _cmd_vision(a: argparse.Namespace) -> int:
    from vfkit.experiments.camera import run_vision
    from vfkit.vision.scene import VisionConfig

    out = Path(a.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file; give a folder")
    cfg = VisionConfig(width=a.width, height=a.height, rate_hz=a.rate)  # ValueError: says why
    t0 = time.monotonic()

    def say(step: str) -> None:
        if not a.json:
            print(f"[{time.monotonic() - t0:6.1f} s] {step}", file=sys.stderr, flush=True)

    res = run_vision(out, cfg, moving=not a.still, seconds=a.seconds, seed=a.seed, progress=say)
    if a.json:
        print(json.dumps(res))
        return 0
    c, g = res["calibration"], res["registration"]
    print(
        f"camera {a.width} x {a.height} px, {c['mm_per_px']:.2f} mm/px at the tissue; "
        f"calibration RMS {c['rms_px']:.3f} px over {c['views']} views, focal error "
        f"{c['focal_error_percent']:+.2f} %, centre {c['centre_error_mm']:.2f} mm off"
    )
    print(
        f"registration: {g['points']} of {g['dots']} dots triangulated, surface error in "
        f"the contour <= {g['surface_error_in_contour_max_mm']:.2f} mm"
    )
    for name, t in res["trace"].items():
        print(
            f"contour from vision ({name.replace('_', ' ')}): mean {t['contour_mean_mm']:.2f} "
            f"mm, Hausdorff {t['contour_hausdorff_mm']:.2f} mm; {t['by_colour']} frames by "
            f"colour, {t['by_flow']} by optical flow; {t['achieved_hz_wall']:.0f} frames/s"
        )
    if "moving" in res:
        print("breathing tissue (curve task)    surface mm   contour mm   update jump mm/s")
        for u, r in res["moving"]["runs"].items():
            print(
                f"  update {u:<8} {'':15} {r['surface_mm']:8.2f} {r['contour_mm']:12.2f} "
                f"{r['update_jump_median_mm_s']:10.3f} (max {r['update_jump_mm_s']:.2f})"
            )
    print(f"figures and numbers: {out}")
    return 0


def _cmd_dome(a: argparse.Namespace) -> int:
    from vfkit.experiments.dome import run_dome

    out = Path(a.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file; give a folder")

    def progress(done: int, total: int) -> None:
        if not a.json:
            k = int(30 * done / max(total, 1))
            print(
                f"\r[{'#' * k}{'.' * (30 - k)}] {done}/{total} trials   ",
                end="",
                file=sys.stderr,
                flush=True,
            )

    res = run_dome(out, a.users, a.seconds, a.seed, a.workers, progress)
    if a.json:
        print(json.dumps(res))
        return 0
    print(file=sys.stderr)
    print("task      deviation (mm, mean over users)   without    with")
    for r in res["tasks"]:
        print(f"{r['task']:<9} {'':<33} {r['none_mm']:7.2f} {r['vf_mm']:7.2f}")
    print(f"figure: {out / 'dome.png'}   results: {out / 'dome.json'}")
    return 0


def _cmd_specify(a: argparse.Namespace) -> int:
    from vfkit.specify import TraceParams, read_trace_csv, trace_to_contour

    out = Path(a.out)
    if out.is_dir() or not out.parent.is_dir():
        raise ValueError(f"--out {out}: give a file in an existing folder")
    pts, t = read_trace_csv(a.trace)
    params = TraceParams(spacing_mm=a.spacing)
    if a.surface_points is not None:  # curved tissue: the contour on the fitted surface
        from vfkit.specify.surface import QuadricSurface, trace_to_surface_contour

        sp, _ = read_trace_csv(a.surface_points)
        c, _ = trace_to_surface_contour(pts, QuadricSurface.fit(sp), t, params)
    else:
        c = trace_to_contour(pts, t, params)
    data = c.to_json()
    tmp = out.with_name(out.name + ".partial")
    tmp.write_text(json.dumps(data))
    os.replace(tmp, out)
    summary = {
        "points": len(c.points),
        "length_mm": data["length_mm"],
        "residual_mm": c.residual_mm,
        "outliers": c.outliers,
        "gap_mm": c.gap_mm,
        "overlap_points": c.overlap_points,
        "overlap_mm": c.overlap_mm,
        "out": str(out),
    }
    if a.json:
        print(json.dumps(summary))
    else:
        what = "surface" if c.surface is not None else "plane"
        print(
            f"contour: {len(c.points)} points, {data['length_mm']:.1f} mm long, {what} residual "
            f"{c.residual_mm:.3f} mm, {c.outliers} outliers dropped"
            + (f", a {c.gap_mm:.1f} mm gap closed" if c.gap_mm else "")
            + f", {c.overlap_mm:.1f} mm drawn past the start discarded ({c.overlap_points} points)"
            + f" -> {out}"
        )
    return 0


def _cmd_run(a: argparse.Namespace) -> int:
    from vfkit.station import run_task

    scene = _scene_and_contour(a)
    record = _record_file(a.record)
    if not a.json:
        print(f"… {a.task} task, fixtures {a.vf}, {a.seconds:g} s simulated", file=sys.stderr)
    res = run_task(
        a.task,
        a.vf == "on",
        a.seconds,
        seed=a.seed,
        scene=scene,
        paced=a.paced,
        deadline=a.deadline,
        deadline_misses=a.deadline_misses,
        record=record,
    )
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:22} {v:.4f}" if isinstance(v, float) else f"{k:22} {v}")
    if res["fault"] is not None:
        print(f"vfkit: fault: {res['fault']}", file=sys.stderr)
        return 3
    if res["mujoco_warnings"]:
        print(f"vfkit: simulator warnings: {res['mujoco_warnings']}", file=sys.stderr)
        return 3
    return 0


def _cmd_safety(a: argparse.Namespace) -> int:
    from vfkit.station import safety

    names = a.only or list(safety.SCENARIOS)
    unknown = [n for n in names if n not in safety.SCENARIOS]
    if unknown:
        have = ", ".join(safety.SCENARIOS)
        raise ValueError(f"--only: unknown scenario {unknown[0]!r} (have: {have})")
    res = {}
    for n in names:
        if not a.json:
            print(f"… {n}", file=sys.stderr, flush=True)
        res[n] = safety.SCENARIOS[n]()
    if a.json:
        print(json.dumps(res))
        return 0
    for n, figs in res.items():
        print(n)
        for k, v in figs.items():
            print(f"  {k:28} {v:.4g}")
    return 0


def _cmd_page_soak(a: argparse.Namespace) -> int:
    from vfkit.station.pagesoak import page_soak, write_report

    say = (lambda m: None) if a.json else (lambda m: print(m, file=sys.stderr, flush=True))
    say(f"… page soak: {a.minutes:g} min of dragging in headless chromium, {a.load} extra load")
    rep = page_soak(a.minutes, load=a.load, progress=say, timeout=a.timeout)
    if a.out:
        write_report(rep, a.out)
    if a.json:
        print(json.dumps(rep))
    else:
        hb, gaps = rep.get("page_heartbeat", {}), rep["station_page_gaps_s"]
        rate = rep["trips_per_10_min"]
        print(
            f"driven {rep.get('driven_s', 0.0) / 60:.1f} min, {len(rep['trips'])} trips"
            f" ({'-' if rate is None else f'{rate:.2f}'} per 10 min), "
            f"{rep.get('frames_per_s') or 0.0:.1f} frames/s"
        )
        for name, d in (
            ("handle arrivals at the station", gaps),
            ("page heartbeat passes", hb.get("beat_gaps_s", {})),
            ("controlling tab's pong age", hb.get("pong_age_s", {})),
        ):
            if d.get("n"):
                print(
                    f"  {name:32} p50 {d['p50'] * 1e3:.0f} ms, p99 {d['p99'] * 1e3:.0f} ms, "
                    f"max {d['max'] * 1e3:.0f} ms"
                )
        print(f"  handle withheld (tab not answering): {hb.get('beats_withheld', '?')} passes")
        for t in rep["trips"]:
            why = ", ".join(t["why"]) or "?"
            ok = t.get("recovered")
            print(f"  trip at {t['t_s']:.0f} s ({why}): recovered in one press {ok}")
    if rep.get("error"):
        print(f"  stopped early: {rep['error']}")
    return 1 if rep["interrupted"] or rep.get("error") else 0


def _cmd_soak(a: argparse.Namespace) -> int:
    if a.page:
        return _cmd_page_soak(a)
    from vfkit.station.soak import FIGURES, soak

    def progress(done: int, worst: dict) -> None:
        figs = ", ".join(f"{k} {worst[k]:.3g}" for k in FIGURES)
        print(f"… {done:,}/{a.ticks:,} ticks: {figs}", file=sys.stderr, flush=True)

    rep = soak(a.ticks, seed=a.seed, progress=None if a.json else progress)
    if a.json:
        print(json.dumps(rep))
    else:
        print(f"ticks {rep['ticks']:,} (seed {rep['seed']}) in {rep['wall_s']:.1f} s")
        for k, v in rep["worst"].items():
            print(f"  worst {k:26} {v:.4g}")
        for k in ("non_finite_ticks", "faults", "rejected", "exceptions", "mujoco_warnings"):
            print(f"  {k:32} {rep[k]}")
        print("violations: " + ("; ".join(rep["violations"]) or "none"))
    bad = rep["violations"] or rep["exceptions"] or rep["mujoco_warnings"]
    return 1 if bad else 0


def _is_loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _check_igtl_exposure(a: argparse.Namespace) -> None:
    """OpenIGTLink beyond loopback is a decision: it needs the addresses it may serve."""
    if not _is_loopback(a.igtl_host) and not a.igtl_allow:
        raise ValueError(
            f"--igtl-host {a.igtl_host} opens OpenIGTLink, which has no authentication or "
            "encryption, beyond this machine: name who may connect with --igtl-allow "
            "ADDR[/PREFIX] ... (or keep 127.0.0.1 and use an SSH tunnel, docs/teleop.md)"
        )
    if a.igtl_allow:
        from vfkit.teleop.igtl import parse_allow

        parse_allow(a.igtl_allow)


def _page_access(a: argparse.Namespace) -> dict:
    """The page's token options from --no-token, --token-file and --allow-host."""
    token = None
    if a.token_file:
        if a.no_token:
            raise ValueError("--no-token and --token-file exclude each other")
        try:
            token = Path(a.token_file).read_text().strip()
        except OSError as e:
            raise ValueError(f"--token-file {a.token_file}: {e.strerror}") from None
        if len(token) < 22:
            raise ValueError(
                f"--token-file {a.token_file} holds {len(token)} characters; a token needs at "
                "least 22 (128 bits), e.g. python -c 'import secrets; "
                "print(secrets.token_urlsafe(24))'"
            )
    if a.no_token and not _is_loopback(a.host):
        raise ValueError(
            f"--no-token is accepted on loopback only, not with --host {a.host}: any machine "
            "that reaches the page could drive the robot"
        )
    return {"token": token, "no_token": a.no_token, "allow_hosts": tuple(a.allow_host or ())}


def _say_page(page, a: argparse.Namespace, what: str) -> None:
    """The page's URL on stdout (the one place its token is shown), and the warning of a
    page without one."""
    print(f"{what}: {page.url}", flush=True)
    if page.token is None:
        print(
            "warning: the page has no token (--no-token): any program on this machine, any "
            "web page in its browsers included, can reach it; only the Origin check stands",
            file=sys.stderr,
            flush=True,
        )


def _early_page_process():
    """The page process, started before the station's own imports so that it loads beside
    them and the station's build (:func:`vfkit.station.pageproc.prestart` adopts it), or
    None if it cannot be started (serve_page then starts one)."""
    import subprocess

    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "vfkit.station.pageproc"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
    except OSError:
        return None
    try:
        from vfkit.station import pageproc
    except BaseException:
        proc.kill()
        raise
    pageproc.prestart(proc)
    return proc


def _serve_both(st, a: argparse.Namespace, access: dict, say):
    """OpenIGTLink's process and the page's, started at once: (net, page or None). The
    page's URL is printed as soon as it is served."""
    import threading

    got: dict = {}

    def igtl() -> None:
        try:
            got["net"] = st.serve_igtl(
                host=a.igtl_host,
                port=a.igtl_port,
                rate=a.stream_rate,
                max_clients=a.igtl_max_clients,
                allow=a.igtl_allow,
            )
        except BaseException as e:  # noqa: BLE001 - raised below, in the caller's thread
            got["error"] = e

    th = threading.Thread(target=igtl, name="igtl-start", daemon=True)
    th.start()
    page = None
    try:
        if not a.headless:
            say("… starting the page")
            page = st.serve_page(host=a.host, port=a.port, **access)
            _say_page(page, a, "station page")
    except BaseException:
        th.join()
        st.close()
        raise
    th.join()
    if "error" in got:
        st.close()
        raise got["error"]
    return got["net"], page


def _cmd_station(a: argparse.Namespace) -> int:
    a.master = a.master or ("igtl" if a.headless else "browser")
    if a.headless and a.master == "browser":
        raise ValueError("--master browser needs the page: leave out --headless")
    _check_igtl_exposure(a)
    access = _page_access(a)  # a bad token file or --no-token fails before the station starts
    if not a.headless:
        _early_page_process()
    from vfkit import _jit

    task = f"station --tissue {a.tissue}"  # what the compile notice counts N of M for
    _jit.expect(task)
    from vfkit.station.live import LiveStation
    from vfkit.teleop import MasterConfig

    scene = _station_scene(a)
    record = _record_file(a.record)  # checked before the station starts
    if a.master == "browser":  # robot frame, holds at 0.25 s, trips at 1 s (page_master)
        from vfkit.station.config import page_master

        master = page_master(a.timeout, scale=a.scale, force_max=a.force_max)
    else:
        timeout = 0.05 if a.timeout is None else a.timeout
        master = MasterConfig(scale=a.scale, timeout=timeout, force_max=a.force_max)
    say = (lambda m: None) if a.json else (lambda m: print(m, file=sys.stderr, flush=True))
    say(f"… starting the station: {a.task} task, fixtures {a.vf}")
    source = {"browser": "page", "igtl": "igtl"}.get(a.master, "device")
    st = LiveStation(
        a.task,
        a.vf == "on",
        scene,
        master,
        deadline=a.deadline,
        deadline_misses=a.deadline_misses,
        master_source=source,
        tissue=a.tissue,
        camera_rate=a.camera_rate,
    )
    _jit.compiled(task)
    if a.tissue == "dome" and a.headless:
        say("note: --tissue dome's camera runs with the page; headless, the tissue is the plane")
    if record:
        st.record_start(record, {"condition": a.vf})
    net, _page = _serve_both(st, a, access, say)
    say(f"OpenIGTLink on {net.host}:{net.port}")
    if not _is_loopback(a.igtl_host):
        say(
            "warning: OpenIGTLink has no authentication or encryption; connections are "
            f"accepted from {', '.join(a.igtl_allow)} and loopback only (docs/teleop.md: "
            "reach a remote station through an SSH tunnel instead)"
        )
    device = None

    def estop_key() -> None:
        st.request("emergency stop (key x)", st.ctrl.estop)

    if a.master in ("keyboard", "gamepad", "spacemouse"):
        from vfkit.teleop import devices

        kind = {
            "keyboard": devices.KeyboardMaster,
            "gamepad": devices.GamepadMaster,
            "spacemouse": devices.SpaceMouseMaster,
        }[a.master]
        kw = {"keys": {"x": estop_key}} if a.master == "keyboard" else {}
        device = kind(st.device_link(), **kw)
        try:
            device.start()
        except RuntimeError:
            st.close()
            raise
        if a.master == "keyboard":
            say(devices.KEYBOARD_HELP)
    keys = None
    if a.master != "keyboard":  # x is the emergency stop in the terminal
        from vfkit.teleop.devices import TerminalKeys

        keys = TerminalKeys({"x": estop_key})
        try:
            keys.start()
            say("terminal: x is the emergency stop")
        except RuntimeError:
            keys = None  # no terminal (input redirected): the page and OpenIGTLink remain
    say("station ready (Ctrl-C to stop)")
    import signal

    # a service manager's stop (SIGTERM) ends the run as Ctrl-C does: the loop finishes its
    # tick, a recording is closed, the page and network processes and their memory go
    old_term = signal.signal(signal.SIGTERM, lambda *_: st.stop())
    try:
        st.run(a.seconds, realtime={"on": True, "off": False}.get(a.realtime, "auto"))
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old_term)
        if device is not None:
            device.stop()
        if keys is not None:
            keys.stop()
        st.close()  # the page and network processes with it
    out = {**st.timing(), **st.status(), "recordings": [str(p) for p in st.recordings]}
    if a.json:  # a latency nobody measured (no master) is null, not NaN: strict JSON
        print(json.dumps({k: None if v != v else v for k, v in out.items()}, allow_nan=False))
    else:  # one line each; the long ones (a contour's points, every gain) cut short
        for k, v in out.items():
            text = f"{v:.4g}" if isinstance(v, float) else str(v)
            if len(text) > 100:
                text = text[:80] + " … (all of it with --json)"
            print(f"{k:26} {text}")
    return 3 if out["fault"] is not None else 0


def _cmd_tables(a: argparse.Namespace) -> int:
    from vfkit.study.stats import recompute_seed_tables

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
    return 0 if n == len(rows) else 1


def _cmd_study(a: argparse.Namespace) -> int:
    from vfkit.study.protocol import StudyConfig, run_study

    seconds = a.seconds
    if a.scene is not None:
        from vfkit.scene import load_scene

        trial = load_scene(a.scene).spec.trial  # the scene's [trial] table, if any
        if seconds is None and trial is not None:
            seconds = trial.seconds
    cfg = StudyConfig(
        users=a.users,
        trials=a.trials,
        seconds=30.0 if seconds is None else seconds,
        seed=a.seed,
        record_rate=a.record_rate,
        scene=None if a.scene is None else str(Path(a.scene).resolve()),
        contour=None if a.contour is None else str(Path(a.contour).resolve()),
    )
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file; give a folder")
    if a.live:
        return _study_live(a, cfg, out)
    width = 30

    def progress(done: int, total: int, eta: float) -> None:
        if a.json:
            return
        k = int(width * done / max(total, 1))
        left = "" if eta != eta else f", about {eta:.0f} s left"
        print(
            f"\r[{'#' * k}{'.' * (width - k)}] {done}/{total} trials{left}   ",
            end="",
            file=sys.stderr,
            flush=True,
        )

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
    tests = [{k: t[k] for k in keys} for t in res["tests"]]
    if a.json:
        print(json.dumps({"tests": tests, "out": str(out)}))
    else:
        print(
            f"{'task':7}{'user':>5}{'without (mm)':>14}{'with (mm)':>11}{'p (seed)':>11}"
            f"{'p (paired)':>12}"
        )
        for t in tests:
            print(
                f"{t['task']:7}{t['user']:>5}{t['mean_without_mm']:>14.3f}"
                f"{t['mean_with_mm']:>11.3f}{t['p_seed_test']:>11.6f}{t['p_paired']:>12.6f}"
            )
    return 0


def _registration(path: str):
    """A tracker registration file: (T_tracker_robot (4, 4) m, tip_mm (3,))."""
    import numpy as np

    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        T = np.asarray(data["T_tracker_robot"], dtype=float)
        tip = np.asarray(data.get("tip_mm", [0.0, 0.0, 0.0]), dtype=float)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"--registration {path}: {e}") from None
    R = T[:3, :3] if T.shape == (4, 4) else None
    rigid = R is not None and np.allclose(R @ R.T, np.eye(3), atol=1e-6)
    if not (rigid and np.isfinite(T).all() and np.allclose(T[3], [0, 0, 0, 1])):
        raise ValueError(f"--registration {path}: T_tracker_robot must be a rigid 4x4 transform")
    if tip.shape != (3,) or not np.isfinite(tip).all():
        raise ValueError(f"--registration {path}: tip_mm must be [x, y, z]")
    return T, tip


def _study_live(a: argparse.Namespace, cfg, out: Path) -> int:
    """vfkit study --live: the protocol with real participants at the station's page."""
    import threading

    access = _page_access(a)
    _early_page_process()
    from vfkit.station.live import LiveStation
    from vfkit.study.live import LiveStudy, TrackerThread

    tracker = None
    if a.tracker == "ndi":
        if not a.rom:
            raise ValueError("--tracker ndi needs --rom FILE.rom (the tool's NDI ROM file)")
        if not a.registration:
            raise ValueError(
                '--tracker ndi needs --registration FILE.json: {"T_tracker_robot": 4x4 '
                '(the robot base in the tracker\'s frame, m), "tip_mm": [x, y, z] (the tool '
                "tip in the marker's frame)}; without it the tracker's positions are not in "
                "the robot's frame"
            )
        T, tip = _registration(a.registration)
        from vfkit.study.tracker import ndi_tracker

        tracker = TrackerThread(ndi_tracker(a.rom, a.tracker_port), T, tip)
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
    from vfkit.study.calibrate import calibrate

    out = Path(a.out)
    if out.is_dir() or not out.parent.is_dir():
        raise ValueError(f"--out {out}: give a file in an existing folder")
    say = (lambda m: None) if a.json else (lambda m: print(m, file=sys.stderr, flush=True))
    say(f"calibrating the 6 seed users on the without-VF columns ({a.rounds} rounds)")
    cal = calibrate(rounds=a.rounds, trials=a.trials, seconds=a.seconds, seed=a.seed, progress=say)
    tmp = out.with_name(out.name + ".partial")
    tmp.write_text(json.dumps(cal, indent=1))
    os.replace(tmp, out)
    if a.json:
        print(json.dumps(cal))
    else:
        say(f"written: {out}")
    return 0


def _cmd_master_sim(a: argparse.Namespace) -> int:
    from vfkit.teleop.master_sim import run_master_sim

    say = None if a.json else (lambda m: print(f"… {m}", file=sys.stderr, flush=True))
    try:
        res = run_master_sim(
            a.seconds, a.host, a.port, a.rate, hand_stiffness=a.hand_stiffness, progress=say
        )
    except ConnectionRefusedError:
        raise OSError(111, f"no station listening on {a.host}:{a.port}") from None
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:20} {v:.4g}" if isinstance(v, float) else f"{k:20} {v}")
    return 0


def _port(text: str) -> int:
    v = _int_at_least(0)(text)
    if v > 65535:
        raise argparse.ArgumentTypeError(f"must be a TCP port in [0, 65535], got {v}")
    return v


def _float(ok, what: str, rule: str):
    """argparse type: a finite float for which ``ok(v)``; messages name ``what`` and ``rule``."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not (math.isfinite(v) and ok(v)):
            raise argparse.ArgumentTypeError(f"must be {rule}, got {text}")
        return v

    return parse


def _bounded(lo: float, hi: float, unit: str):
    """argparse type: a finite number in [lo, hi]."""
    return _float(lambda v: lo <= v <= hi, "a number", f"in [{lo:g}, {hi:g}] {unit}")


def _seconds(hi: float):
    """argparse type: a finite duration in (0, hi] seconds."""
    return _float(
        lambda v: 0.0 < v <= hi, "a number of seconds", f"a number of seconds in (0, {hi:g}]"
    )


def _int_at_least(lo: int):
    """argparse type: an integer >= lo, with a message naming what was wrong."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {v}")
        return v

    return parse


def _page_access_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--no-token",
        action="store_true",
        help="serve the page without a token (loopback only; prints a warning)",
    )
    p.add_argument(
        "--token-file",
        metavar="FILE",
        help="read the page's token from FILE (for service managers) instead of a fresh one",
    )
    p.add_argument(
        "--allow-host",
        action="append",
        metavar="NAME",
        help="a host name the page may be reached by besides the bound host, localhost and "
        "127.0.0.1 (repeatable; others are refused against DNS rebinding)",
    )


def _bounded_int(lo: int, hi: int):
    """argparse type: an integer in [lo, hi]."""

    def parse(text: str) -> int:
        v = _int_at_least(lo)(text)
        if v > hi:
            raise argparse.ArgumentTypeError(f"must be in [{lo}, {hi}], got {v}")
        return v

    return parse


_count = _int_at_least(1)
_seed = _int_at_least(0)


def _version() -> str:
    from vfkit import __version__

    return f"vfkit {__version__}"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="vfkit",
        description="Virtual fixtures on a simulated PUMA 560: the live station, the seed's "
        "tasks and study in silico, the seed's statistics, safety and speed measurements, the "
        "model's export, scene validation.",
        epilog="Exit status: 0 ok, 1 runtime failure, 2 usage error, 3 fault during a run.",
    )
    p.add_argument("--version", action="version", version=_version())
    p.add_argument(
        "--debug", action="store_true", help="show a Python traceback when a command fails"
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    d = sub.add_parser("demo", help="the seed's three tasks, fixtures off and on: table + figure")
    d.add_argument("--out", default="out", help="folder for the figure demo.png (default: out)")
    d.add_argument(
        "--seconds",
        type=_seconds(MAX_DEMO_SECONDS),
        default=5.0,
        help=f"simulated time of each of the six sessions, s (default 5, at most "
        f"{MAX_DEMO_SECONDS:g})",
    )
    d.add_argument("--seed", type=_seed, default=0, help="noise and tremor seed, >= 0 (default 0)")
    d.set_defaults(func=_cmd_demo)
    b = sub.add_parser("bench", help="measure the hot-path speed targets")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--quick", action="store_true", help="fewer repetitions, no cold start")
    b.add_argument("--check", action="store_true", help="exit 1 if any speed target is missed")
    b.add_argument(
        "--cold",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also time a first start with an empty kernel cache (default: unless --quick)",
    )
    b.set_defaults(func=_cmd_bench)
    r = sub.add_parser("run", help="headless task-space session on the simulated PUMA 560")
    r.add_argument(
        "--task",
        choices=("plane", "curve", "within"),
        required=True,
        help="the seed's task: follow the plane, follow the curve, stay within the curve",
    )
    r.add_argument(
        "--vf", choices=("on", "off"), default="on", help="the task's virtual fixture (default on)"
    )
    r.add_argument(
        "--seconds",
        type=_seconds(MAX_RUN_SECONDS),
        default=10.0,
        help=f"simulated time, s (default 10, at most {MAX_RUN_SECONDS:g})",
    )
    r.add_argument(
        "--seed", type=_seed, default=0, help="sensor-noise and tremor seed, >= 0 (default 0)"
    )
    r.add_argument(
        "--scene",
        metavar="FILE",
        help="scene TOML with a plane 'table', a curve 'circle' and a fixture named like the "
        "task; its [plant] and [controller] tables apply (default: the packaged seed scene)",
    )
    r.add_argument(
        "--contour",
        metavar="FILE.json",
        help="a drawn region (vfkit specify's contour.json) as the plane 'table' and curve "
        "'circle': the within (and curve) fixture keeps the tool in it",
    )
    r.add_argument("--paced", action="store_true", help="pace the loop to the wall clock")
    r.add_argument("--record", metavar="FILE.parquet", help="record every tick (docs/recording.md)")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.add_argument(
        "--deadline",
        choices=("count", "hold"),
        default="count",
        help="on missed deadlines: count them (default) or hold the slave and fault",
    )
    r.add_argument(
        "--deadline-misses",
        type=_count,
        default=10,
        metavar="K",
        help="consecutive missed periods that trip the hold policy (default 10)",
    )
    r.set_defaults(func=_cmd_run)
    sf = sub.add_parser("safety", help="measure the station's safety scenarios (true state)")
    sf.add_argument("--only", nargs="+", metavar="NAME", help="run only these scenarios")
    sf.add_argument("--json", action="store_true", help="print one JSON object")
    sf.set_defaults(func=_cmd_safety)
    so = sub.add_parser("soak", help="random requests and adversarial inputs, worst cases")
    so.add_argument(
        "--ticks", type=_count, default=1_000_000, help="control ticks of 1 ms (default 1e6)"
    )
    so.add_argument("--seed", type=_seed, default=0, help="random seed, >= 0 (default 0)")
    so.add_argument(
        "--page",
        action="store_true",
        help="instead: drag the page's handle in headless chromium, count watchdog trips",
    )
    so.add_argument(
        "--minutes", type=float, default=10.0, help="--page: minutes of driving (default 10)"
    )
    so.add_argument("--load", type=int, default=0, help="--page: extra busy processes (default 0)")
    so.add_argument(
        "--timeout",
        type=_bounded(0.001, 10.0, "s"),
        default=None,
        help="--page: the page master's watchdog, s (default vfkit station's, 1)",
    )
    so.add_argument("--out", metavar="FILE", help="--page: also write the report (JSON) here")
    so.add_argument("--json", action="store_true", help="print one JSON object")
    so.set_defaults(func=_cmd_soak)
    e = sub.add_parser("export", help="write the PUMA 560 model as URDF or MJCF")
    e.add_argument("--format", choices=("urdf", "mjcf"), required=True, help="file format")
    e.add_argument("-o", "--output", metavar="FILE", help="file to write (default: stdout)")
    e.set_defaults(func=_cmd_export)
    st = sub.add_parser("station", help="the live station, driven by a master over OpenIGTLink")
    st.add_argument(
        "--headless", action="store_true", help="no page: the paced loop and OpenIGTLink only"
    )
    st.add_argument(
        "--host",
        default="127.0.0.1",
        help="interface for the page (default 127.0.0.1); the URL printed at start-up "
        "carries the page's token",
    )
    st.add_argument("--port", type=_port, default=8080, help="the page's port (default 8080)")
    _page_access_args(st)
    st.add_argument(
        "--task", choices=("plane", "curve", "within"), default="curve", help="the seed's task"
    )
    st.add_argument("--vf", choices=("on", "off"), default="on", help="the task's fixture")
    st.add_argument("--scene", metavar="FILE", help="scene TOML (as for vfkit run)")
    st.add_argument(
        "--contour", metavar="FILE.json", help="a drawn region as the plane and curve (vfkit run)"
    )
    st.add_argument(
        "--master",
        choices=("browser", "igtl", "keyboard", "gamepad", "spacemouse"),
        default=None,
        help="the master: the page's handle (default with the page), OpenIGTLink (default "
        "with --headless), the station's terminal keys, a gamepad (the inputs package) or a "
        "SpaceMouse (pyspacemouse)",
    )
    st.add_argument(
        "--igtl-host",
        default="127.0.0.1",
        help="interface for OpenIGTLink (default 127.0.0.1; OpenIGTLink has no "
        "authentication: open it to a network only behind your own protection)",
    )
    st.add_argument("--igtl-port", type=_port, default=18944, help="OpenIGTLink port (18944)")
    st.add_argument(
        "--igtl-allow",
        nargs="+",
        metavar="ADDR[/PREFIX]",
        default=None,
        help="addresses or networks OpenIGTLink accepts besides loopback (required with an "
        "--igtl-host other than loopback; others are refused and counted)",
    )
    st.add_argument(
        "--igtl-max-clients",
        type=_bounded_int(1, 64),
        default=8,
        help="OpenIGTLink connections at once (default 8); a newcomer beyond them displaces "
        "one that has not yet sent a valid message, or is refused",
    )
    st.add_argument(
        "--stream-rate",
        type=_bounded(1.0, 1000.0, "Hz"),
        default=250.0,
        help="rate of ToolToBase / MasterForce / StationStatus, Hz (default 250)",
    )
    st.add_argument(
        "--scale", type=_bounded(0.01, 10.0, ""), default=1.0, help="motion scaling (default 1)"
    )
    st.add_argument(
        "--timeout",
        type=_bounded(0.001, 10.0, "s"),
        default=None,
        help="watchdog: master silence that trips it, s (default 0.05 for OpenIGTLink; 1 "
        "for the browser handle, which holds the slave from 0.25 s of silence when the "
        "timeout is longer)",
    )
    st.add_argument(
        "--force-max",
        type=_bounded(0.0, 100.0, "N"),
        default=8.0,
        help="force feedback saturation, N (default 8)",
    )
    st.add_argument(
        "--deadline", choices=("count", "hold"), default="count", help="missed-deadline policy"
    )
    st.add_argument(
        "--deadline-misses", type=_count, default=10, metavar="K", help="for --deadline hold"
    )
    st.add_argument(
        "--seconds",
        type=_seconds(MAX_RUN_SECONDS),
        default=None,
        help="stop after this long (default: run until Ctrl-C)",
    )
    st.add_argument(
        "--realtime",
        choices=("auto", "on", "off"),
        nargs="?",
        const="on",
        default="auto",
        help="the loop in the OS's FIFO real-time class (Linux, needs the privilege): auto "
        "(default) asks and goes on without it when refused, on requires it, off",
    )
    st.add_argument(
        "--record", metavar="FILE.parquet", help="record every tick (docs/recording.md)"
    )
    st.add_argument(
        "--tissue",
        choices=("plane", "dome"),
        default="plane",
        help="plane: the seed's table; dome: a curved phantom seen by the simulated camera, "
        "registered by structured light, the tasks' fixtures on its surface",
    )
    st.add_argument(
        "--camera-rate",
        type=float,
        default=15.0,
        help="the camera's frames per second with --tissue dome (15; the page shows the rate "
        "achieved)",
    )
    st.add_argument("--json", action="store_true", help="print the final timing as JSON")
    st.set_defaults(func=_cmd_station)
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
        default=None,
        help="simulated seconds per trial (the scene's [trial] seconds, else 30)",
    )
    sy.add_argument(
        "--scene",
        metavar="FILE.toml",
        default=None,
        help="the tasks: plane 'table', closed curve 'circle', fixtures plane, curve and "
        "within, [trial] seconds (default: the seed's tasks)",
    )
    sy.add_argument(
        "--record-rate",
        type=float,
        default=20.0,
        help="rows per second in each trial file (20, the tracker's rate)",
    )
    sy.add_argument(
        "--workers", type=_count, default=None, help="local processes (default: one per core)"
    )
    sy.add_argument(
        "--ray",
        metavar="ADDRESS",
        default=None,
        help="run on a Ray cluster: its address, 'auto', or 'local'",
    )
    sy.add_argument("--no-report", dest="report", action="store_false", help="skip DIR/report.html")
    sy.add_argument("--json", action="store_true", help="print one JSON object")
    sy.add_argument(
        "--contour", metavar="FILE.json", help="a drawn region as the tasks' plane and curve"
    )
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
    sy.set_defaults(func=_cmd_study)
    sw = sub.add_parser("sweep", help="vary a fixture gain over the simulated population")
    sw.add_argument(
        "--task",
        choices=("plane", "curve", "within"),
        required=True,
        help="the task whose fixture is swept",
    )
    sw.add_argument("--gain", required=True, help="a gain of the task's fixture, e.g. k_tau")
    sw.add_argument("--values", required=True, help="comma-separated values, e.g. 0.01,0.1,1")
    sw.add_argument("--out", required=True, metavar="DIR", help="the sweep folder (resumable)")
    sw.add_argument("--users", type=_count, default=6, help="simulated users (6)")
    sw.add_argument("--trials", type=_count, default=2, help="trials per user and value (2)")
    sw.add_argument(
        "--seconds", type=_seconds(600.0), default=30.0, help="simulated seconds per trial (30)"
    )
    sw.add_argument("--seed", type=_seed, default=0, help="sweep seed (0)")
    sw.add_argument(
        "--workers", type=_count, default=None, help="local processes (default: one per core)"
    )
    sw.add_argument(
        "--ray",
        metavar="ADDRESS",
        default=None,
        help="run on a Ray cluster: its address, 'auto', or 'local'",
    )
    sw.add_argument("--json", action="store_true", help="print the results as JSON")
    sw.set_defaults(func=_cmd_sweep)
    cb = sub.add_parser(
        "calibrate", help="fit the operator population on the seed's without-VF columns"
    )
    cb.add_argument("--out", required=True, metavar="FILE.json", help="the calibration file")
    cb.add_argument("--rounds", type=_count, default=5, help="fixed-point rounds (5)")
    cb.add_argument("--trials", type=_count, default=3, help="trials per task and round")
    cb.add_argument(
        "--seconds", type=_seconds(600.0), default=30.0, help="simulated seconds per trial (30)"
    )
    cb.add_argument("--seed", type=_seed, default=0, help="calibration seed (0)")
    cb.add_argument("--json", action="store_true", help="print the calibration as JSON")
    cb.set_defaults(func=_cmd_calibrate)
    sp = sub.add_parser("specify", help="a traced stream of points -> a closed contour")
    sp.add_argument(
        "--trace",
        required=True,
        metavar="FILE.csv",
        help="columns x,y,z in metres (robot base frame), t optional",
    )
    sp.add_argument("--out", required=True, metavar="contour.json", help="the contour file")
    sp.add_argument(
        "--spacing", type=float, default=1.0, help="the contour's point spacing, mm (1)"
    )
    sp.add_argument(
        "--surface-points",
        metavar="FILE.csv",
        help="registered points on curved tissue (x,y,z in m): the contour lies on the "
        "quadric fitted to them and contour.json gets its 'surface'",
    )
    sp.add_argument("--json", action="store_true", help="print a JSON summary")
    sp.set_defaults(func=_cmd_specify)
    dm = sub.add_parser(
        "dome", help="the three tasks on a curved phantom, fixtures off and on: table + figure"
    )
    dm.add_argument("--out", default="out/dome", metavar="DIR", help="results folder (out/dome)")
    dm.add_argument("--users", type=_count, default=3, help="simulated operators (3)")
    dm.add_argument(
        "--seconds", type=_seconds(600.0), default=20.0, help="simulated seconds per trial (20)"
    )
    dm.add_argument("--seed", type=_seed, default=0, help="the operators' seed (0)")
    dm.add_argument("--workers", type=_count, default=None, help="local processes (CPUs)")
    dm.add_argument("--json", action="store_true", help="print the summary as JSON")
    dm.set_defaults(func=_cmd_dome)
    vi = sub.add_parser(
        "vision",
        help="the camera pipeline in simulation: calibrate, register, trace, moving tissue",
    )
    vi.add_argument("--out", default="out/vision", metavar="DIR", help="results (out/vision)")
    vi.add_argument("--rate", type=float, default=15.0, help="camera frames per simulated s (15)")
    vi.add_argument("--width", type=int, default=640, help="image width, px (640)")
    vi.add_argument("--height", type=int, default=480, help="image height, px (480)")
    vi.add_argument(
        "--seconds", type=_seconds(600.0), default=20.0, help="moving-tissue task length, s (20)"
    )
    vi.add_argument("--still", action="store_true", help="skip the moving-tissue runs")
    vi.add_argument("--seed", type=_seed, default=0, help="seed (0)")
    vi.add_argument("--json", action="store_true", help="print vision.json's numbers as JSON")
    vi.set_defaults(func=_cmd_vision)
    tb = sub.add_parser(
        "tables", help="recompute the seed's Tables IV.2-IV.4 and name the test it ran"
    )
    tb.add_argument("--json", action="store_true", help="one JSON list of (task, user) objects")
    tb.set_defaults(func=_cmd_tables)
    ms = sub.add_parser("master-sim", help="a simulated haptic master on OpenIGTLink")
    ms.add_argument("--host", default="127.0.0.1", help="the station's host (127.0.0.1)")
    ms.add_argument("--port", type=_port, default=18944, help="the station's port (18944)")
    ms.add_argument(
        "--seconds", type=_seconds(MAX_RUN_SECONDS), default=10.0, help="how long, s (10)"
    )
    ms.add_argument(
        "--rate", type=_bounded(1.0, 2000.0, "Hz"), default=250.0, help="MasterPose rate (250)"
    )
    ms.add_argument(
        "--hand-stiffness",
        type=_bounded(1.0, 1e5, "N/m"),
        default=300.0,
        help="the simulated hand's grip on the handle, N/m (300)",
    )
    ms.add_argument("--json", action="store_true", help="print one JSON object")
    ms.set_defaults(func=_cmd_master_sim)
    s = sub.add_parser("scene", help="validate a scene TOML file")
    s.add_argument("file", help="the scene TOML file")
    s.set_defaults(func=_cmd_scene)
    return p


def _report(kind: str, message: str) -> None:
    print(f"vfkit: {kind}: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (see the module docstring)."""
    args = build_parser().parse_args(argv)  # usage errors exit 2 here, with argparse's message
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        _report("interrupted", "stopped by the user")
        return 130
    except Exception as e:  # the one place errors become messages and exit codes
        if args.debug:
            raise
        if isinstance(e, ValueError):  # includes SceneError: bad input, named in the message
            _report("error", str(e))
            return 2
        if isinstance(e, OSError):
            where = f" {e.filename}" if e.filename else ""
            _report("error", f"{e.strerror or e}{where}")
        elif isinstance(e, RuntimeError) and str(e):  # vfkit's own runtime failures say why
            _report("error", str(e))
        elif isinstance(e, MemoryError):
            _report("error", "out of memory (try a shorter run or a smaller scene)")
        else:
            _report("error", f"{type(e).__name__}: {e} (rerun with vfkit --debug for details)")
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
