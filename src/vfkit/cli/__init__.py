"""The ``vfkit`` command: thin wrappers over the library.

Exit status: 0 success, 1 a runtime failure (a file that cannot be written, a simulation
that fails), 2 a usage error (a bad option or input file: the message names it, says what was
wrong and what is accepted), 3 a run that ended in a controller fault or simulator warning,
130 interrupted. No traceback is printed unless ``vfkit --debug`` is given.

The package holds one module per group of commands, each with its commands' parsers (a
``PARSERS`` table: command name -> the function that adds its parser) and their handlers:

- :mod:`vfkit.cli.run` -- ``run``, ``station`` and ``master-sim``;
- :mod:`vfkit.cli.study` -- ``study`` (in silico and ``--live``), ``sweep``, ``calibrate``,
  ``tables``;
- :mod:`vfkit.cli.specify` -- ``specify``, ``vision``, ``dome``, ``scene``;
- :mod:`vfkit.cli.tools` -- ``demo``, ``bench``, ``safety``, ``soak``, ``export``;
- :mod:`vfkit.cli.teleop` -- ``teleop-bench``;
- :mod:`vfkit.cli._common` -- what they share: limits, argparse types, output paths,
  printing;
- :mod:`vfkit.cli._page` -- the page's and OpenIGTLink's access checks and start-up, for
  ``station`` and ``study --live``.

This module assembles the parser (:func:`build_parser`, the commands in the order of
:data:`COMMANDS`) and turns errors into messages and exit codes (:func:`main`). The groups
import only the standard library at the top; each handler imports the library's modules it
needs, so that ``vfkit --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys

from . import lab, run, specify, study, teleop, tools
from ._common import MAX_DEMO_SECONDS, MAX_RUN_SECONDS, use_plugins

# vfkit export looks the writer up here at call time, so that it can be replaced (tests do)
from ._common import _write_atomic as _write_atomic

__all__ = ["COMMANDS", "MAX_DEMO_SECONDS", "MAX_RUN_SECONDS", "build_parser", "main"]

#: The commands in the order ``vfkit --help`` lists them; the groups interleave in it, so
#: :func:`build_parser` takes each command's parser from its group's PARSERS by name.
COMMANDS = (
    "demo",
    "bench",
    "run",
    "safety",
    "soak",
    "export",
    "station",
    "study",
    "sweep",
    "calibrate",
    "register",
    "specify",
    "dome",
    "vision",
    "tables",
    "master-sim",
    "teleop-bench",
    "scene",
    "check-fixture",
)


def _version() -> str:
    """``vfkit --version``'s line."""
    from vfkit import __version__

    return f"vfkit {__version__}"


def build_parser() -> argparse.ArgumentParser:
    """The ``vfkit`` parser: the global options and every command's subparser."""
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
    adders = {
        **tools.PARSERS,
        **run.PARSERS,
        **study.PARSERS,
        **lab.PARSERS,
        **specify.PARSERS,
        **teleop.PARSERS,
    }
    assert sorted(adders) == sorted(COMMANDS), "COMMANDS lists every group's command once"
    for name in COMMANDS:
        adders[name](sub)
    return p


def _report(kind: str, message: str) -> None:
    """One ``vfkit: kind: message`` line on stderr."""
    print(f"vfkit: {kind}: {message}", file=sys.stderr)


def _readable(e: ValueError) -> str:
    """A bad input's message: a settings model's validation errors one per line, each as
    "field: what is wrong" (pydantic's own text adds its internals), else the message."""
    errors = getattr(e, "errors", None)
    if not callable(errors) or not hasattr(e, "title"):  # not a pydantic ValidationError
        return str(e)
    lines = []
    for err in errors():
        where = ".".join(str(x) for x in err.get("loc", ()))
        msg = str(err.get("msg", "")).removeprefix("Value error, ")
        lines.append(f"{where}: {msg}" if where else msg)
    return "\n".join(lines) or str(e)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (see the module docstring)."""
    args = build_parser().parse_args(argv)  # usage errors exit 2 here, with argparse's message
    try:
        if getattr(args, "plugin", None):
            use_plugins(args.plugin)
        return int(args.func(args))
    except KeyboardInterrupt:
        _report("interrupted", "stopped by the user")
        return 130
    except Exception as e:  # the one place errors become messages and exit codes
        if args.debug:
            raise
        if isinstance(e, ValueError):  # includes SceneError: bad input, named in the message
            _report("error", _readable(e))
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
