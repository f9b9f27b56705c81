"""The commands that drive the robot: ``vfkit run`` (a headless session), ``station`` (the
live station with its page, OpenIGTLink and the local masters) and ``master-sim`` (a
simulated haptic master for a station), each with its parser and its handler."""

from __future__ import annotations

import argparse
import json
import sys

from ._common import (
    MAX_RUN_SECONDS,
    TASKS,
    _bounded,
    _bounded_int,
    _count,
    _page_access_args,
    _plugin_arg,
    _port,
    _print_fields,
    _record_file,
    _say,
    _scene_and_contour,
    _seconds,
    _seed,
    _station_scene,
)
from ._page import _check_igtl_exposure, _early_page_process, _is_loopback, _page_access, _say_page

TYPE_CHECKING = False  # typing is not imported at run time: vfkit --help stays fast
if TYPE_CHECKING:
    from collections.abc import Callable
    from typing import Any

    from ._common import AddParser


def _cmd_run(a: argparse.Namespace) -> int:
    """vfkit run: one headless session; exit 3 on a fault or a simulator warning."""
    from vfkit.station import run_task

    scene = _scene_and_contour(a)
    record = _record_file(a.record)
    if a.fixture is not None and a.vf == "off":
        raise ValueError("--fixture runs a fixture on the task: leave out --vf off")
    if not a.json:
        which = f"fixture {a.fixture}" if a.fixture else f"fixtures {a.vf}"
        print(f"… {a.task} task, {which}, {a.seconds:g} s simulated", file=sys.stderr)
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
        fixture=a.fixture,
    )
    if a.json:
        print(json.dumps(res))
    else:
        _print_fields(res, 22, ".4f")
    if res["fault"] is not None:
        print(f"vfkit: fault: {res['fault']}", file=sys.stderr)
        return 3
    if res["mujoco_warnings"]:
        print(f"vfkit: simulator warnings: {res['mujoco_warnings']}", file=sys.stderr)
        return 3
    return 0


def _netem(a: argparse.Namespace) -> dict:
    """The emulated network of --net-delay/--net-jitter/--net-loss/--net-trace, as
    serve_igtl's ``netem`` (none when no flag is given)."""
    if a.net_delay is None and a.net_jitter is None and a.net_loss is None and not a.net_trace:
        return {}
    trace = None
    if a.net_trace and a.net_delay is not None:
        raise ValueError(
            "--net-trace replays a measured round trip instead of --net-delay: give one"
        )
    if a.net_trace:
        from vfkit.teleop.delay import load_trace

        trace = load_trace(a.net_trace).tolist()  # ValueError names the line
    netem = {
        "round_trip": 1e-3 * (a.net_delay or 0.0),
        "jitter": 1e-3 * (a.net_jitter or 0.0),
        "loss": a.net_loss or 0.0,
        "trace": trace,
    }
    return {"netem": netem}


def _serve_both(
    st: Any, a: argparse.Namespace, access: dict, say: Callable[[str], None]
) -> tuple[Any, Any]:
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
                **_netem(a),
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


def _station_master(a: argparse.Namespace) -> Any:
    """The master's configuration: the page's handle in the robot frame (holds at 0.25 s,
    trips at 1 s: page_master), else --timeout (default 0.05 s) for the others."""
    if a.master == "browser":
        from vfkit.station.config import page_master

        return page_master(a.timeout, scale=a.scale, force_max=a.force_max)
    from vfkit.teleop import MasterConfig

    timeout = 0.05 if a.timeout is None else a.timeout
    return MasterConfig(scale=a.scale, timeout=timeout, force_max=a.force_max)


def _start_local_master(st: Any, a: argparse.Namespace, say: Callable[[str], None]) -> Any:
    """--master keyboard, gamepad or spacemouse, started on ``st`` (None for the others);
    ``st`` is closed if it cannot start."""
    if a.master not in ("keyboard", "gamepad", "spacemouse"):
        return None
    from vfkit.teleop import devices

    kind = {
        "keyboard": devices.KeyboardMaster,
        "gamepad": devices.GamepadMaster,
        "spacemouse": devices.SpaceMouseMaster,
    }[a.master]
    kw = {"keys": {"x": lambda: _estop_key(st)}} if a.master == "keyboard" else {}
    device = kind(st.device_link(), **kw)
    try:
        device.start()
    except RuntimeError:
        st.close()
        raise
    if a.master == "keyboard":
        say(devices.KEYBOARD_HELP)
    return device


def _estop_key(st: Any) -> None:
    """The emergency stop of key x."""
    st.request("emergency stop (key x)", st.ctrl.estop)


def _start_terminal_keys(st: Any, a: argparse.Namespace, say: Callable[[str], None]) -> Any:
    """x as the emergency stop in the station's terminal, unless the keyboard is the master
    (its x already is) or there is no terminal (input redirected): then None."""
    if a.master == "keyboard":
        return None
    from vfkit.teleop.devices import TerminalKeys

    keys = TerminalKeys({"x": lambda: _estop_key(st)})
    try:
        keys.start()
        say("terminal: x is the emergency stop")
    except RuntimeError:
        return None  # no terminal: the page and OpenIGTLink remain
    return keys


def _run_station(st: Any, a: argparse.Namespace, device: Any, keys: Any) -> None:
    """Run the loop until --seconds, Ctrl-C or SIGTERM; then stop the masters and close."""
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


def _build_station(a: argparse.Namespace, say: Callable[[str], None]) -> Any:
    """The LiveStation of vfkit station's options (checked first), its kernels compiled."""
    from vfkit import _jit

    task = f"station --tissue {a.tissue}"  # what the compile notice counts N of M for
    _jit.expect(task)
    from vfkit.station.live import LiveStation

    scene = _station_scene(a)
    record = _record_file(a.record)  # checked before the station starts
    master = _station_master(a)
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
        passivity=a.passivity == "on",
    )
    for note in st.start_notes:
        say(f"… {note}")
    _jit.compiled(task)
    if a.tissue == "dome" and a.headless:
        say("note: --tissue dome's camera runs with the page; headless, the tissue is the plane")
    if record:
        st.record_start(record, {"condition": a.vf})
    return st


def _cmd_station(a: argparse.Namespace) -> int:
    """vfkit station: the live station until Ctrl-C or --seconds; exit 3 on a fault."""
    a.master = a.master or ("igtl" if a.headless else "browser")
    if a.headless and a.master == "browser":
        raise ValueError("--master browser needs the page: leave out --headless")
    _check_igtl_exposure(a)
    access = _page_access(a)  # a bad token file or --no-token fails before the station starts
    if not a.headless:
        _early_page_process()
    say = _say(a.json)
    st = _build_station(a, say)
    net, _page = _serve_both(st, a, access, say)
    say(f"OpenIGTLink on {net.host}:{net.port}")
    em = getattr(net, "netem", None)
    if em:
        what = "a replayed trace" if em.get("trace") else f"{1e3 * em['round_trip']:.0f} ms"
        say(
            f"… OpenIGTLink behind an emulated network: round trip {what}, jitter "
            f"{1e3 * em['jitter']:.0f} ms, loss {100 * em['loss']:.1f} %"
        )
    if a.passivity == "on":
        say("… passivity layer on the OpenIGTLink link (its bridge sends MasterEnergy)")
    if em or a.passivity == "on":
        if st.master_source not in ("igtl", "any"):
            say(
                f"… note: the master is {st.master_source!r}: OpenIGTLink drives with --master igtl"
            )
    if not _is_loopback(a.igtl_host):
        say(
            "warning: OpenIGTLink has no authentication or encryption; connections are "
            f"accepted from {', '.join(a.igtl_allow)} and loopback only (docs/teleop.md: "
            "reach a remote station through an SSH tunnel instead)"
        )
    device = _start_local_master(st, a, say)
    keys = _start_terminal_keys(st, a, say)
    say("station ready (Ctrl-C to stop)")
    _run_station(st, a, device, keys)
    out = {**st.timing(), **st.status(), "recordings": [str(p) for p in st.recordings]}
    if a.json:  # a latency nobody measured (no master) is null, not NaN: strict JSON
        print(json.dumps({k: None if v != v else v for k, v in out.items()}, allow_nan=False))
    else:  # one line each; the long ones (a contour's points, every gain) cut short
        _print_fields(out, 26, ".4g", cut=True)
    return 3 if out["fault"] is not None else 0


def _cmd_master_sim(a: argparse.Namespace) -> int:
    """vfkit master-sim: a simulated haptic master driving a station over OpenIGTLink."""
    from vfkit.teleop.master_sim import run_master_sim

    say = None if a.json else (lambda m: print(f"… {m}", file=sys.stderr, flush=True))
    try:
        hand = None
        if a.hand:
            from vfkit.teleop.hand import HandParams

            hand = HandParams()
        res = run_master_sim(
            a.seconds,
            a.host,
            a.port,
            a.rate,
            hand_stiffness=a.hand_stiffness,
            progress=say,
            hand=hand,
            passivity=a.passivity == "on",
        )
    except ConnectionRefusedError:
        raise OSError(111, f"no station listening on {a.host}:{a.port}") from None
    if a.json:
        print(json.dumps(res))
    else:
        _print_fields(res, 20, ".4g")
    return 0


def _add_run(sub: argparse._SubParsersAction) -> None:
    """vfkit run's parser."""
    r = sub.add_parser("run", help="headless task-space session on the simulated PUMA 560")
    r.add_argument(
        "--task",
        choices=TASKS,
        required=True,
        help="the seed's task: follow the plane, follow the curve, stay within the curve",
    )
    r.add_argument(
        "--vf", choices=("on", "off"), default="on", help="the task's virtual fixture (default on)"
    )
    r.add_argument(
        "--fixture",
        metavar="NAME",
        help="run this fixture of the scene on the task's operator instead of the one named "
        "like the task (a user type from --plugin or the scene's imports included)",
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
        "task; its [plant] and [controller] tables apply (default: the packaged seed scene, "
        "the fixture as Appendix B applies it; seed_tasks_equations: the equations alone)",
    )
    r.add_argument(
        "--contour",
        metavar="FILE.json",
        help="a drawn region (vfkit specify's contour.json) as the plane 'table' and curve "
        "'circle': the within (and curve) fixture keeps the tool in it",
    )
    _plugin_arg(r)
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


def _station_igtl_args(st: argparse.ArgumentParser) -> None:
    """vfkit station's OpenIGTLink options: interface, port, allowed peers, clients, rate."""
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
        "--net-delay",
        type=_bounded(0.0, 10_000.0, "ms"),
        default=None,
        metavar="MS",
        help="emulate a network on the OpenIGTLink link: this round trip (ms), half each "
        "way, in the network process (docs/teleop.md)",
    )
    st.add_argument(
        "--net-jitter",
        type=_bounded(0.0, 10_000.0, "ms"),
        default=None,
        metavar="MS",
        help="the emulated round trip's spread (ms): each way's delay varies uniformly by "
        "± half of it, samples kept in order",
    )
    st.add_argument(
        "--net-loss",
        type=_bounded(0.0, 0.49, "(a probability)"),
        default=None,
        metavar="P",
        help="the emulated loss per message each way: TCP resends it 200 ms later and what "
        "follows waits behind it (nothing is dropped)",
    )
    st.add_argument(
        "--net-trace",
        default=None,
        metavar="FILE.csv",
        help="replay a measured round trip: rows of time_s, delay_ms (instead of --net-delay)",
    )
    st.add_argument(
        "--passivity",
        choices=("on", "off"),
        default="off",
        help="the passivity layer's slave port on the OpenIGTLink link (off): for a haptic "
        "bridge that sends its port's energy (MasterEnergy), as vfkit master-sim --hand "
        "--passivity on does; a bridge that sends none gets no energy out of the slave",
    )
    st.add_argument(
        "--stream-rate",
        type=_bounded(1.0, 1000.0, "Hz"),
        default=250.0,
        help="rate of ToolToBase / MasterForce / StationStatus, Hz (default 250)",
    )


def _station_loop_args(st: argparse.ArgumentParser) -> None:
    """vfkit station's master and loop options: scaling, watchdog, force, deadlines, time."""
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


def _add_station(sub: argparse._SubParsersAction) -> None:
    """vfkit station's parser."""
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
    st.add_argument("--task", choices=TASKS, default="curve", help="the seed's task")
    st.add_argument("--vf", choices=("on", "off"), default="on", help="the task's fixture")
    st.add_argument("--scene", metavar="FILE", help="scene TOML (as for vfkit run)")
    _plugin_arg(st)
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
    _station_igtl_args(st)
    _station_loop_args(st)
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


def _add_master_sim(sub: argparse._SubParsersAction) -> None:
    """vfkit master-sim's parser."""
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
    ms.add_argument(
        "--hand",
        action="store_true",
        help="a simulated device (0.2 kg handle) held by a simulated arm (mass-spring-damper, "
        "van Beek et al. 2015) that feels MasterForce, instead of --hand-stiffness's spring; "
        "reports the energy the hand put in (docs/teleop.md)",
    )
    ms.add_argument(
        "--passivity",
        choices=("on", "off"),
        default="off",
        help="with --hand, the passivity layer's master port (off): the force damped where "
        "it would give out more than the station took in (for vfkit station --passivity on)",
    )
    ms.add_argument("--json", action="store_true", help="print one JSON object")
    ms.set_defaults(func=_cmd_master_sim)


#: This group's commands: name -> the function that adds its parser to ``sub``.
PARSERS: dict[str, AddParser] = {
    "run": _add_run,
    "station": _add_station,
    "master-sim": _add_master_sim,
}
