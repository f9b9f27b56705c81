"""Numba set-up for vfkit's compiled kernels: where the cache lives, when it is stale, and a
notice while kernels compile.

* **Location.** Compiled kernels are cached in ``$VFKIT_CACHE_DIR``, else
  ``$NUMBA_CACHE_DIR/vfkit``, else the per-user cache folder (``$XDG_CACHE_HOME/vfkit`` or
  ``~/.cache/vfkit``), else a folder in the system's temporary directory: the first one that
  can be written. A read-only install therefore still caches. If none can be written, kernels
  are compiled in memory on every start (a notice says so).
* **Staleness.** Numba keys a cached kernel on its own source file only, so a kernel that
  inlines a function from another file (every fixture law inlines the geometry kernels) would
  keep running old code after that file is edited. vfkit's cache folder is therefore named by
  a hash of *all* kernel sources (:data:`KERNEL_SOURCES`) and of the Python, NumPy and Numba
  versions: any edit moves every kernel to a fresh folder. Folders of other keys unused for
  :data:`PRUNE_DAYS` days are removed.
* **Notice.** The first use of a kernel on a machine compiles it (about a minute for the
  whole station on one core); while that happens one line on stderr says so and counts the
  kernels compiled.

Kernels are declared with :func:`jit` (``numba.njit`` with this cache).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

#: Files (relative to the vfkit package) holding compiled kernels; their contents key the cache.
KERNEL_SOURCES = (
    "geometry/_kernels.py",
    "fixtures/_kernels.py",
    "fixtures/_prm.py",
    "control/_kernels.py",
    "control/_layout.py",
    "robot/resolved_rates.py",
    "sim/plant.py",
    "study/operator.py",
    "specify/surface.py",
)
#: Cache folders of other keys older than this are pruned (days).
PRUNE_DAYS = 14

_PKG = Path(__file__).resolve().parent


def source_key(root: Path = _PKG, files: tuple[str, ...] = KERNEL_SOURCES) -> str:
    """Hash (16 hex digits) of the kernel sources and the toolchain versions."""
    import numpy

    h = hashlib.sha256()
    h.update(f"{sys.version_info[:3]} numpy {numpy.__version__}".encode())
    try:
        from importlib.metadata import version

        h.update(f" numba {version('numba')}".encode())
    except Exception:  # metadata missing: the versions above still separate most set-ups
        pass
    for name in files:
        h.update(name.encode())
        try:
            h.update((root / name).read_bytes())
        except OSError:
            h.update(b"<missing>")
    return h.hexdigest()[:16]


def _writable(d: Path) -> bool:
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=d, prefix=".probe")
        os.close(fd)
        os.unlink(probe)
        return True
    except OSError:
        return False


def candidate_dirs(env: dict[str, str] | os._Environ = os.environ) -> list[Path]:
    """Cache base folders, in order of preference (see the module docstring)."""
    out = []
    if env.get("VFKIT_CACHE_DIR"):
        out.append(Path(env["VFKIT_CACHE_DIR"]))
    if env.get("NUMBA_CACHE_DIR"):
        out.append(Path(env["NUMBA_CACHE_DIR"]) / "vfkit")
    xdg = env.get("XDG_CACHE_HOME")
    if xdg:
        out.append(Path(xdg) / "vfkit")
    home = env.get("HOME")
    if home:
        out.append(Path(home) / ".cache" / "vfkit")
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    out.append(Path(env.get("TMPDIR") or tempfile.gettempdir()) / f"vfkit-cache-{uid}")
    return out


def choose_cache_dir(env: dict[str, str] | os._Environ = os.environ) -> Path | None:
    """The keyed cache folder to use, or None if no candidate can be written."""
    key = source_key()
    for base in candidate_dirs(env):
        d = base / f"kernels-{key}"
        if _writable(d):
            return d
    return None


def _prune(current: Path) -> None:
    cutoff = time.time() - PRUNE_DAYS * 86400.0
    try:
        for d in current.parent.glob("kernels-*"):
            if d != current and d.is_dir() and d.stat().st_mtime < cutoff:
                shutil.rmtree(d, ignore_errors=True)
    except OSError:
        pass


class _CompileNotice:
    """Numba compile-event listener: one line on stderr while kernels compile."""

    def __init__(self, stream=None) -> None:
        self.stream = stream
        self.started = 0
        self.done = 0
        self.t0 = 0.0
        self.lock = threading.Lock()

    def on_start(self, event) -> None:
        with self.lock:
            if self.started == 0:
                self.t0 = time.perf_counter()
                where = f"cached in {CACHE_DIR}" if CACHE_DIR else "not cached: no writable folder"
                self._write(
                    f"vfkit: compiling numerical kernels for this machine (once; {where})",
                    end="\n" if not self._tty() else "",
                )
            self.started += 1

    def on_end(self, event) -> None:
        with self.lock:
            self.done += 1
            if self._tty():
                dt = time.perf_counter() - self.t0
                self._write(f"\rvfkit: compiling numerical kernels: {self.done} done, {dt:.0f} s")

    def _tty(self) -> bool:
        s = self.stream or sys.stderr
        return bool(getattr(s, "isatty", lambda: False)())

    def _write(self, text: str, end: str = "") -> None:
        s = self.stream or sys.stderr
        try:
            s.write(text + end)
            s.flush()
        except (OSError, ValueError):
            pass

    def finish(self) -> None:
        if self.started and self._tty():
            self._write("\n")


def _install_notice() -> _CompileNotice:
    from numba.core import event

    notice = _CompileNotice()

    class _Listener(event.Listener):
        def on_start(self, ev) -> None:
            notice.on_start(ev)

        def on_end(self, ev) -> None:
            notice.on_end(ev)

    event.register("numba:compile", _Listener())
    import atexit

    atexit.register(notice.finish)
    return notice


def _configure() -> Path | None:
    d = choose_cache_dir()
    if d is not None:
        from numba.core import config

        # read when each kernel is declared; set here, not in os.environ, so that child
        # processes choose their own folder from the user's settings
        config.CACHE_DIR = str(d)
        _prune(d)
    return d


#: The cache folder in use (None: kernels compiled in memory, not cached).
CACHE_DIR: Path | None = _configure()
_NOTICE = _install_notice()


def jit(*args, **kwargs):
    """``numba.njit`` with vfkit's cache (on when a cache folder could be chosen)."""
    import numba

    kwargs.setdefault("cache", CACHE_DIR is not None)
    return numba.njit(*args, **kwargs)
