"""User modules that register fixture types, without packaging them: a scene's top-level
``imports = ["myfix.py", "lab.fixtures"]`` and the command line's ``--plugin``.

An entry names a Python file (``*.py``, relative to the scene file's folder, or to the
working directory for ``--plugin``) or an importable module (``lab.fixtures``). Importing it
runs it, so its :func:`~vfkit.fixtures.register_fixture` calls make its types known before
the scene is validated. A file is imported once per content: loading the scene again
(the page's *Load scene*) reuses it, and an edited file is imported anew, its types
replacing those of its earlier version.

``VFKIT_PLUGINS`` (entries separated by ``os.pathsep``) is imported by every process before
its first scene: it carries ``--plugin`` to a command's worker processes, and may be set by
hand.

Importing runs code: the station's page loads a scene only if its imports were already
imported when the station started (``--plugin`` or ``--scene``); see :func:`import_plugins`.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import os
import re
import sys
from pathlib import Path

__all__ = [
    "PluginError",
    "import_env_plugins",
    "import_plugin",
    "import_plugins",
    "imported_plugins",
    "load_entry_points",
    "plugin_env_entry",
]

_MODULE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")
#: file path (resolved) -> (content digest, module name)
_FILES: dict[Path, tuple[str, str]] = {}
#: module name of a plug-in file -> the fixture types it registered
_TYPES: dict[str, dict[str, type]] = {}


class PluginError(ValueError):
    """A plug-in that cannot be imported: the entry, and why."""


def _is_file_entry(entry: str) -> bool:
    return entry.endswith(".py") or "/" in entry or "\\" in entry


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def import_plugin(entry: str, base: Path | None = None, run: bool = True) -> str:
    """Import one plug-in (a ``.py`` file, relative to ``base``, or a module name) and
    return its module name. With ``run=False`` nothing new is imported: the entry must have
    been imported already (the same file content), else :class:`PluginError`."""
    if not isinstance(entry, str) or not entry.strip():
        raise PluginError(f"a plug-in must be a .py file or a module name, got {entry!r}")
    if _is_file_entry(entry):
        return _import_file(entry, base, run)
    if not _MODULE.fullmatch(entry):
        raise PluginError(
            f"plug-in {entry!r} is neither a .py file nor a module name (like lab.fixtures)"
        )
    if entry in sys.modules:
        return entry
    if not run:
        raise PluginError(_not_loaded(entry))
    try:
        importlib.import_module(entry)
    except ModuleNotFoundError as e:
        raise PluginError(
            f"plug-in module {entry!r} not found ({e}); give a .py file, or put the module "
            "on PYTHONPATH"
        ) from None
    except Exception as e:
        raise PluginError(f"plug-in {entry!r} failed: {type(e).__name__}: {e}") from None
    return entry


def _import_file(entry: str, base: Path | None, run: bool) -> str:
    path = Path(entry).expanduser()
    if not path.is_absolute():
        path = (base or Path.cwd()) / path
    try:
        path = path.resolve(strict=True)
        digest = _digest(path)
    except OSError as e:
        raise PluginError(f"plug-in file {path}: {e.strerror or e}") from None
    if path.suffix != ".py":
        raise PluginError(f"plug-in file {path} must be a .py file")
    have = _FILES.get(path)
    if have is not None and have[0] == digest:
        _register_again(have[1])
        return have[1]
    if not run:
        raise PluginError(_not_loaded(str(path)))
    name = f"vfkit_plugin_{re.sub(r'[^0-9A-Za-z_]', '_', path.stem)}_{digest[:8]}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise PluginError(f"plug-in file {path} cannot be imported")
    module = importlib.util.module_from_spec(spec)
    module.__vfkit_plugin_file__ = str(path)  # type: ignore[attr-defined]
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as e:
        sys.modules.pop(name, None)
        raise PluginError(f"plug-in {path} failed: {type(e).__name__}: {e}") from None
    _FILES[path] = (digest, name)
    from vfkit.fixtures import fixture_types

    _TYPES[name] = {n: c for n, c in fixture_types().items() if c.__module__ == name}
    return name


def _register_again(module: str) -> None:
    """The types a plug-in file registered, registered again where they were forgotten
    (``unregister_fixture``) since: a scene naming the file knows them once more."""
    from vfkit.fixtures import fixture_types, register_fixture

    for n, c in _TYPES.get(module, {}).items():
        if n not in fixture_types():
            register_fixture(n, c)


def _not_loaded(entry: str) -> str:
    return (
        f"plug-in {entry} was not imported when the station started, and a scene loaded from "
        "the page may not run new code: start the station with --plugin naming it (or with "
        "--scene naming this scene)"
    )


def import_plugins(entries: object, base: Path | None = None, run: bool = True) -> list[str]:
    """Import every entry of a scene's ``imports`` (a list of strings) or of ``--plugin``;
    returns their module names. :class:`PluginError` names the first that fails."""
    if entries is None:
        return []
    if not isinstance(entries, list) or not all(isinstance(e, str) for e in entries):
        raise PluginError(f"imports must be a list of .py files or module names, got {entries!r}")
    return [import_plugin(e, base, run) for e in entries]


def plugin_env_entry(entry: str) -> str:
    """An entry as ``VFKIT_PLUGINS`` carries it to other processes: files absolute."""
    if _is_file_entry(entry):
        return str(Path(entry).expanduser().resolve())
    return entry


def import_env_plugins() -> None:
    """Import the entries of ``VFKIT_PLUGINS`` (os.pathsep-separated files or modules), once
    per process: how ``--plugin`` reaches a command's worker processes. A failing entry is
    reported by the scene that needs its types, not here."""
    global _ENV_DONE
    if _ENV_DONE:
        return
    _ENV_DONE = True
    for entry in os.environ.get("VFKIT_PLUGINS", "").split(os.pathsep):
        if entry:
            try:
                import_plugin(entry)
            except PluginError as e:
                ENV_ERRORS[entry] = str(e)


_ENV_DONE = False
#: VFKIT_PLUGINS entries that failed to import, and why
ENV_ERRORS: dict[str, str] = {}


#: entry points of the group ``vfkit.fixtures`` that failed to load, and why
ENTRY_POINT_ERRORS: dict[str, str] = {}
_ENTRY_POINTS_LOADED = False


def load_entry_points() -> None:
    """Register the fixture types installed packages declare (entry-point group
    ``vfkit.fixtures``), once per process; a failing one is kept in ENTRY_POINT_ERRORS."""
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED = True
    from importlib.metadata import entry_points

    from vfkit.fixtures import fixture_types, register_fixture

    for ep in entry_points(group="vfkit.fixtures"):
        if ep.name in fixture_types():
            continue
        try:
            register_fixture(ep.name, ep.load())
        except Exception as e:  # a broken plugin must not break every scene
            ENTRY_POINT_ERRORS[ep.name] = f"{type(e).__name__}: {e}"


def imported_plugins() -> dict[str, str]:
    """The plug-in files imported so far: path -> module name."""
    return {str(p): name for p, (_, name) in _FILES.items()}
