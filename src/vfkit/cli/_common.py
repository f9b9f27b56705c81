"""What the command groups share: limits, argparse types, output paths and printing.

- limits: :data:`MAX_DEMO_SECONDS`, :data:`MAX_RUN_SECONDS`, :data:`TASKS`; the type of a
  group's parser-adding functions, :data:`AddParser`;
- argparse types whose messages say what was wrong and what is accepted: :func:`_port`,
  :func:`_float`, :func:`_bounded`, :func:`_seconds`, :func:`_int_at_least`,
  :func:`_bounded_int`, ``_count`` and ``_seed``;
- groups of options more than one command takes: :func:`_page_access_args`,
  :func:`_parallel_args`;
- output paths, checked before a command runs, and the atomic writer: :func:`_out_folder`,
  :func:`_results_folder`, :func:`_out_file`, :func:`_file_in_folder`, :func:`_record_file`,
  :func:`_write_atomic`;
- the scene a command's --scene and --contour name: :func:`_scene_and_contour`,
  :func:`_station_scene`;
- printing: :func:`_say`, :func:`_progress_bar`, :func:`_print_fields`.

Only the standard library is imported here; the library's modules are imported inside the
functions that need them, so that ``vfkit --help`` stays fast.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

TYPE_CHECKING = False  # typing is not imported at run time: vfkit --help stays fast
if TYPE_CHECKING:
    from collections.abc import Callable
    from typing import Any, TypeAlias

    #: A function that adds one command's parser to the ``vfkit`` subparsers (a group's
    #: PARSERS).
    AddParser: TypeAlias = Callable[[argparse._SubParsersAction], None]

#: Longest ``vfkit demo`` run per session (s of simulated time); six sessions run.
MAX_DEMO_SECONDS = 600.0
#: Longest ``vfkit run`` (s of simulated time): the session's own limit.
MAX_RUN_SECONDS = 1e6
#: The seed's three tasks, as ``--task`` accepts them.
TASKS = ("plane", "curve", "within")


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


def _results_folder(path: str) -> Path:
    """The --out folder of a command that creates it itself: anything but an existing file."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file; give a folder")
    return out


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


def _file_in_folder(path: str) -> Path:
    """The --out file of vfkit specify and calibrate: not a folder, in an existing one."""
    out = Path(path)
    if out.is_dir() or not out.parent.is_dir():
        raise ValueError(f"--out {out}: give a file in an existing folder")
    return out


def _record_file(path: str | None) -> str | None:
    """A --record path: a .parquet file in an existing, writable folder."""
    if path is None:
        return None
    p = _out_file(path, "--record")
    if p.suffix != ".parquet":
        raise ValueError(f"--record: a recording is a .parquet file, got {p.name!r}")
    return str(p)


def _write_atomic(p: Path, text: str) -> None:
    """Write ``text`` to ``p`` through a temporary file beside it: ``p`` is whole or absent."""
    tmp = p.with_name(f".{p.name}.tmp{os.getpid()}")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)


def _with_contour(a: argparse.Namespace, scene: Any) -> Any:
    """``scene`` with --contour's drawn region as its plane 'table' and curve 'circle', when
    --contour is given."""
    if getattr(a, "contour", None):
        from vfkit.specify import load_contour, scene_with_contour

        scene = scene_with_contour(load_contour(a.contour), scene)
    return scene


def _scene_and_contour(a: argparse.Namespace) -> Any:
    """The scene of --scene (None: the packaged one), with --contour's drawn region as its
    plane 'table' and curve 'circle' when given."""
    from vfkit.scene import load_scene

    return _with_contour(a, load_scene(a.scene) if getattr(a, "scene", None) else None)


def _station_scene(a: argparse.Namespace) -> Any:
    """The live station's scene: --scene, else the station's default (the seed's tasks and
    the other primitives), with --contour's region as its plane and curve when given."""
    from vfkit.scene import load_scene
    from vfkit.station.live import station_scene

    return _with_contour(a, load_scene(a.scene) if a.scene else station_scene())


def _say(quiet: bool) -> Callable[[str], None]:
    """A progress printer: each message a line on stderr, or nothing when ``quiet``."""
    if quiet:
        return lambda m: None
    return lambda m: print(m, file=sys.stderr, flush=True)


def _progress_bar(done: int, total: int, tail: str = "") -> None:
    """Redraw a 30-character bar of ``done`` of ``total`` trials on stderr's last line."""
    k = int(30 * done / max(total, 1))
    print(
        f"\r[{'#' * k}{'.' * (30 - k)}] {done}/{total} trials{tail}   ",
        end="",
        file=sys.stderr,
        flush=True,
    )


def _print_fields(d: dict, width: int, spec: str, cut: bool = False) -> None:
    """One line per item of ``d``: the key padded to ``width``, floats formatted by ``spec``;
    with ``cut``, values longer than 100 characters are cut short."""
    for k, v in d.items():
        text = format(v, spec) if isinstance(v, float) else str(v)
        if cut and len(text) > 100:
            text = text[:80] + " … (all of it with --json)"
        print(f"{k:{width}} {text}")


def _float(ok: Callable[[float], bool], what: str, rule: str) -> Callable[[str], float]:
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


def _bounded(lo: float, hi: float, unit: str) -> Callable[[str], float]:
    """argparse type: a finite number in [lo, hi]."""
    return _float(lambda v: lo <= v <= hi, "a number", f"in [{lo:g}, {hi:g}] {unit}")


def _seconds(hi: float) -> Callable[[str], float]:
    """argparse type: a finite duration in (0, hi] seconds."""
    return _float(
        lambda v: 0.0 < v <= hi, "a number of seconds", f"a number of seconds in (0, {hi:g}]"
    )


def _int_at_least(lo: int) -> Callable[[str], int]:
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


def _bounded_int(lo: int, hi: int) -> Callable[[str], int]:
    """argparse type: an integer in [lo, hi]."""

    def parse(text: str) -> int:
        v = _int_at_least(lo)(text)
        if v > hi:
            raise argparse.ArgumentTypeError(f"must be in [{lo}, {hi}], got {v}")
        return v

    return parse


def _port(text: str) -> int:
    """argparse type: a TCP port, 0 to 65535."""
    v = _int_at_least(0)(text)
    if v > 65535:
        raise argparse.ArgumentTypeError(f"must be a TCP port in [0, 65535], got {v}")
    return v


_count = _int_at_least(1)
_seed = _int_at_least(0)


def _page_access_args(p: argparse.ArgumentParser) -> None:
    """The page's token options: --no-token, --token-file, --allow-host."""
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


def _plugin_arg(p: argparse.ArgumentParser) -> None:
    """--plugin: modules or .py files imported before the scene is read (repeatable)."""
    p.add_argument(
        "--plugin",
        action="append",
        default=[],
        metavar="MODULE_OR_FILE",
        help="a module or .py file that registers fixture types, imported before the scene "
        "is read (repeatable; a scene may also name them in imports = [...])",
    )


def use_plugins(entries: list[str]) -> None:
    """Import --plugin's entries, and pass them to the processes a command starts (study
    and sweep workers) through ``VFKIT_PLUGINS``."""
    import os

    from vfkit.plugins import import_plugins, plugin_env_entry

    import_plugins(entries)
    have = [e for e in os.environ.get("VFKIT_PLUGINS", "").split(os.pathsep) if e]
    os.environ["VFKIT_PLUGINS"] = os.pathsep.join(have + [plugin_env_entry(e) for e in entries])


def _parallel_args(p: argparse.ArgumentParser) -> None:
    """Where a batch of simulated trials runs: --workers, --ray."""
    p.add_argument(
        "--workers", type=_count, default=None, help="local processes (default: one per core)"
    )
    p.add_argument(
        "--ray",
        metavar="ADDRESS",
        default=None,
        help="run on a Ray cluster: its address, 'auto', or 'local'",
    )
