"""Numba set-up for vfkit's compiled kernels: where the cache lives, when it is stale, how
processes share it, and a notice while kernels compile.

* **Location.** Compiled kernels are cached in ``$VFKIT_CACHE_DIR``, else
  ``$NUMBA_CACHE_DIR/vfkit``, else the per-user cache folder (``$XDG_CACHE_HOME/vfkit`` or
  ``~/.cache/vfkit``), else a folder in the system's temporary directory: the first one that
  can be written. A read-only install therefore still caches. If none can be written, kernels
  are compiled in memory on every start (a notice says so).
* **Staleness.** Numba keys a cached kernel on its own source file only, so a kernel that
  inlines or calls a function from another file (every fixture law uses the geometry
  kernels) would keep running old code after that file is edited. vfkit's cache folder is
  therefore named by a hash of *all* kernel sources (:data:`KERNEL_SOURCES`) and of the
  Python, NumPy and Numba versions: any edit moves every kernel to a fresh folder. Folders of
  other keys unused for :data:`PRUNE_DAYS` days are removed.
* **Content, not place.** Numba's own locators file a kernel under a hash of its source
  file's absolute folder, so a second clone (or a fresh ``git clone``) compiled everything
  again. Kernels declared with :func:`jit` are filed under their module's dotted name
  (``vfkit.fixtures._kernels``: the path inside the package) and judged fresh by the hash of
  their file's content (:class:`KernelLocator`): every clone and install of the same sources
  shares one cache.
* **Several processes.** The loop, page and network processes, two stations or a test
  suite may compile into one folder at once. Each file is written whole and renamed into
  place (numba's own writes), a compiled signature's data file is named by its index key, so
  two processes never write different code under one name, and the index is read, merged and
  rewritten under a lock (:class:`_LockedIndex`); while one process compiles a kernel another
  that needs it waits and loads the result instead of compiling it again (:data:`WAIT_S`).
* **Specialisations.** An ``inline="always"`` kernel called from Python with a contiguous
  array where it already has code for a strided one runs that code instead of compiling
  another (:class:`_LayoutTolerant`): the fixture laws compile once, not once per layout.
* **Notice.** The first use of a kernel on a machine compiles it; while that happens one line
  on stderr says so and counts the kernels compiled, as N of M for a task announced with
  :func:`expect` that has compiled here before (:data:`COUNTS_FILE`); :func:`compiled` closes
  it with the time taken.

Kernels are declared with :func:`jit` (``numba.njit`` with this cache).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import inspect
import os
import shutil
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from numba.core import caching as _nbc
from numba.core.compiler_lock import global_compiler_lock
from numba.core.registry import CPUDispatcher

#: Files (relative to the vfkit package) holding compiled kernels; their contents key the cache.
KERNEL_SOURCES = (
    "geometry/_kernels.py",
    "fixtures/_kernels.py",
    "fixtures/_prm.py",
    "fixtures/_terms_kernels.py",
    "fixtures/_constraint_kernels.py",
    "fixtures/compiled.py",
    "control/_kernels.py",
    "control/_tick.py",
    "control/_layout.py",
    "robot/resolved_rates.py",
    "sim/plant.py",
    "study/operator.py",
    "station/operator.py",
    "geometry/surface.py",
)
#: Cache folders of other keys older than this are pruned (days).
PRUNE_DAYS = 14
#: The cache's layout (KernelLocator, _LockedIndex); part of the key, so that a change of it
#: starts a fresh folder.
LAYOUT = 2
#: Longest wait (s) for another process compiling the same kernel before compiling it here.
WAIT_S = 300.0

_PKG = Path(__file__).resolve().parent


def source_key(root: Path = _PKG, files: tuple[str, ...] = KERNEL_SOURCES) -> str:
    """Hash (16 hex digits) of the kernel sources and the toolchain versions."""
    import numpy

    h = hashlib.sha256()
    h.update(f"layout {LAYOUT} {sys.version_info[:3]} numpy {numpy.__version__}".encode())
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


# ------------------------------------------------------------------ the cache itself
@functools.lru_cache(maxsize=256)
def _content_hash(path: str, mtime_ns: int, size: int) -> str:
    """sha256 of a file's bytes; mtime and size only key the memo (a changed file is read
    again), never the result."""
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def file_stamp(path: str) -> str:
    """A source file's freshness for the cache: the hash of its content."""
    st = os.stat(path)
    return _content_hash(path, st.st_mtime_ns, st.st_size)


def _try_lock(fd: int, timeout: float) -> bool:
    """Take an exclusive lock on ``fd`` within ``timeout`` s (polled); False if not taken."""
    try:
        import fcntl
    except ImportError:  # no advisory locks here: go ahead unlocked
        return False
    t_end = time.monotonic() + timeout
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if time.monotonic() >= t_end:
                return False
            time.sleep(0.02)
        except OSError:  # a file system without locks
            return False


def _open_lock(path: str, timeout: float) -> int | None:
    """A descriptor holding an exclusive lock on ``path`` (closing it releases the lock), or
    None when the lock could not be had (the caller goes ahead without it)."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        return None
    if _try_lock(fd, timeout):
        return fd
    os.close(fd)
    return None


@contextlib.contextmanager
def _locked(path: str, timeout: float = 60.0) -> Iterator[None]:
    fd = _open_lock(path, timeout)
    try:
        yield
    finally:
        if fd is not None:
            os.close(fd)


class KernelLocator(_nbc._CacheLocator):
    """Where numba caches a kernel declared with :func:`jit`: ``CACHE_DIR/<module's dotted
    name>`` (the path inside the package, not on the disk), fresh while its source file's
    content hash is unchanged (not its mtime)."""

    def __init__(self, py_func, py_file: str, root: Path) -> None:
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = str(root / (py_func.__module__ or "_unnamed"))

    def get_cache_path(self) -> str:
        return self._cache_path

    def get_source_stamp(self) -> str:
        return file_stamp(self._py_file)

    def get_disambiguator(self) -> str:
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file: str) -> KernelLocator | None:
        if CACHE_DIR is None or not os.path.isfile(py_file):
            return None
        self = cls(py_func, py_file, CACHE_DIR)
        try:
            self.ensure_cache_path()
        except OSError:
            return None
        return self


class _KernelCacheImpl(_nbc.CompileResultCacheImpl):
    """numba's compile-result cache with :class:`KernelLocator` as its only locator."""

    def __init__(self, py_func) -> None:
        source = inspect.getfile(py_func)
        locator = KernelLocator.from_function(py_func, source)
        if locator is None:
            raise OSError(f"no cache folder for {py_func.__qualname__}")
        self._lineno = py_func.__code__.co_firstlineno
        self._locator = locator
        modname = os.path.splitext(os.path.basename(source))[0]
        fullname = f"{modname}.{py_func.__qualname__}"
        self._filename_base = self.get_filename_base(fullname, getattr(sys, "abiflags", ""))


class _LockedIndex(_nbc.IndexDataCacheFile):
    """numba's index and data files, safe for several writers: each signature's data file is
    named by a hash of its index key (never reused for other code), written before the index
    names it, and the index is merged under a lock."""

    def __init__(self, cache_path: str, filename_base: str, source_stamp: str) -> None:
        super().__init__(cache_path, filename_base, source_stamp)
        self._base = filename_base

    def save(self, key, data) -> None:
        digest = hashlib.sha256(repr(key).encode()).hexdigest()[:20]
        name = f"{self._base}.{digest}.nbc"
        self._save_data(name, data)  # whole, renamed into place
        with _locked(self._index_path + ".lock"):
            overloads = self._load_index()
            if overloads.get(key) != name:
                overloads[key] = name
                self._save_index(overloads)


class _KernelCache(_nbc.FunctionCache):
    """A kernel's cache (:class:`KernelLocator`, :class:`_LockedIndex`). A miss takes the
    kernel's compile lock, so that another process compiling it is waited for and its result
    loaded; the lock is let go once the result is saved or the compile fails."""

    _impl_class = _KernelCacheImpl

    def __init__(self, py_func) -> None:
        self._name = repr(py_func)
        self._py_func = py_func
        self._impl = self._impl_class(py_func)
        self._cache_path = self._impl.locator.get_cache_path()
        base = self._impl.filename_base
        stamp = self._impl.locator.get_source_stamp()
        self._cache_file = _LockedIndex(self._cache_path, base, stamp)
        self._lock_path = os.path.join(self._cache_path, base + ".compiling")
        self._held: int | None = None
        self.enable()

    def load_overload(self, sig, target_context):
        got = super().load_overload(sig, target_context)
        if got is None and self._enabled and self._held is None:
            self._held = _open_lock(self._lock_path, WAIT_S)
            got = super().load_overload(sig, target_context)  # saved while we waited?
            if got is not None:
                self.release()
        return got

    def save_overload(self, sig, data) -> None:
        try:
            super().save_overload(sig, data)
        finally:
            self.release()

    def release(self) -> None:
        """Let go of the compile lock (if held)."""
        fd, self._held = self._held, None
        if fd is not None:
            os.close(fd)


# ------------------------------------------------------------------ the notice
#: Beside the keyed folders: how many kernels each announced task (:func:`expect`) compiled
#: on its last first start here, the M of the notice's "N of M" (it survives a change of key).
COUNTS_FILE = "compiled-kernels.json"

_DECLARED: set[int] = set()  # ids of the dispatchers declared with jit()


def _counts_path() -> Path | None:
    return None if CACHE_DIR is None else CACHE_DIR.parent / COUNTS_FILE


def _read_counts() -> dict[str, int]:
    import json

    path = _counts_path()
    try:
        data = json.loads(path.read_text()) if path is not None else {}
    except (OSError, ValueError):
        return {}
    return {str(k): int(v) for k, v in data.items()} if isinstance(data, dict) else {}


def _write_count(task: str, n: int) -> None:
    import json

    path = _counts_path()
    if path is None:
        return
    try:
        with _locked(str(path) + ".lock"):
            counts = {**_read_counts(), task: int(n)}
            tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
            tmp.write_text(json.dumps(counts, indent=1, sort_keys=True))
            os.replace(tmp, path)
    except OSError:
        pass


class _CompileNotice:
    """Numba compile-event listener: one line on stderr while kernels compile, counting
    vfkit's own kernels, as N of M once a task announced with :func:`expect` has compiled on
    this machine before."""

    def __init__(self, stream=None) -> None:
        self.stream = stream
        self.started = 0  # compile events begun, numba's own helpers included
        self.done = 0  # ... ended
        self.kernels = 0  # vfkit's kernels compiled since the task was announced
        self.expected = 0  # M: what the task compiled last time (0: not known)
        self.t0 = 0.0
        self.lock = threading.RLock()

    def on_start(self, event) -> None:
        with self.lock:
            if self.started == 0:
                self.t0 = time.perf_counter()
                where = f"cached in {CACHE_DIR}" if CACHE_DIR else "not cached: no writable folder"
                of = f", {self.expected} kernels" if self.expected else ""
                self._write(
                    f"vfkit: compiling numerical kernels for this machine (once{of}; {where})",
                    end="\n" if not self._tty() else "",
                )
            self.started += 1

    def on_end(self, event) -> None:
        with self.lock:
            self.done += 1
            if id((event.data or {}).get("dispatcher")) in _DECLARED:
                self.kernels += 1
            if self._tty():
                self._write(self._progress())

    def _progress(self) -> str:
        dt = time.perf_counter() - self.t0
        n = f"{self.kernels} of {self.expected}" if self.expected else f"{self.kernels}"
        return f"\rvfkit: compiling numerical kernels: {n} done, {dt:.0f} s\x1b[K"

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
            if ev.is_failed:  # no result to save: let others compile it
                cache = getattr((ev.data or {}).get("dispatcher"), "_cache", None)
                if isinstance(cache, _KernelCache):
                    cache.release()
            notice.on_end(ev)

    event.register("numba:compile", _Listener())
    import atexit

    atexit.register(notice.finish)
    return notice


def expect(task: str) -> None:
    """Announce that what compiles next is for ``task`` (``"station"``, say): the notice
    counts its kernels as N of M, M being what it compiled on its last first start here."""
    with _NOTICE.lock:
        _NOTICE.kernels = 0
        _NOTICE.expected = _read_counts().get(task, 0)


def compiled(task: str) -> None:
    """``task`` (announced with :func:`expect`) has compiled what it needs: if it compiled
    any kernel, keep the count (the next first start's M) and say how long it took."""
    with _NOTICE.lock:
        n, notice = _NOTICE.kernels, _NOTICE
        if n == 0:
            return
        dt = time.perf_counter() - notice.t0
        notice.finish()
        what = "kernel" if n == 1 else "kernels"
        notice._write(f"vfkit: {n} {what} compiled in {dt:.0f} s", end="\n")
        notice.started = notice.done = notice.kernels = 0  # a later compile says so anew
    _write_count(task, n)


def _configure() -> Path | None:
    d = choose_cache_dir()
    if d is not None:
        _prune(d)
    return d


#: The cache folder in use (None: kernels compiled in memory, not cached).
CACHE_DIR: Path | None = _configure()
_NOTICE = _install_notice()


class _LayoutTolerant(CPUDispatcher):
    """A dispatcher that compiles a new specialisation only when no compiled one accepts the
    arguments by numba's safe conversions: once a kernel has run on a strided array (the
    tick's column view of the tool pose), a contiguous one is passed to the same code
    instead of compiling it again. For ``inline="always"`` kernels, whose calls from other
    kernels are inlined, so that this governs only calls from Python."""

    def _search_new_conversions(self, *args, **kws):  # numba calls it when nothing matches
        with global_compiler_lock:
            if super()._search_new_conversions(*args, **kws):
                return True
            self._can_compile = True
            try:
                self.compile(tuple(self.typeof_pyval(a) for a in args))
            finally:
                self._can_compile = False
        return True


def _layout_tolerant(disp):
    """``disp`` (a CPU dispatcher) as a :class:`_LayoutTolerant` one."""
    if type(disp) is CPUDispatcher:
        disp.__class__ = _LayoutTolerant
        disp._can_compile = False  # numba then asks _search_new_conversions first
    return disp


def _declared(disp):
    _DECLARED.add(id(disp))
    return disp


def _cached(disp):
    """``disp`` with vfkit's cache (as it is when none can be had)."""
    _DECLARED.add(id(disp))
    if CACHE_DIR is not None and hasattr(disp, "py_func"):
        try:
            disp._cache = _KernelCache(disp.py_func)
        except (OSError, RuntimeError):  # no folder for it: compiled in memory
            pass
    return disp


def jit(*args, **kwargs):
    """``numba.njit`` with vfkit's cache (on when a cache folder could be chosen); used as
    ``@jit`` or ``@jit(option=...)``. An ``inline="always"`` kernel called from Python
    reuses a compiled specialisation that accepts its arguments (:class:`_LayoutTolerant`)."""
    import numba

    cache = kwargs.pop("cache", CACHE_DIR is not None)
    made = numba.njit(*args, **kwargs)
    if args and inspect.isfunction(args[0]):
        return _cached(made) if cache else _declared(made)  # @jit: made is the dispatcher

    def declare(f):
        d = made(f)
        if kwargs.get("inline") == "always":
            d = _layout_tolerant(d)
        return _cached(d) if cache else _declared(d)

    return declare


def entry(kernel: CPUDispatcher, *args: object):
    """``kernel``'s compiled code for exactly the types of ``args`` (a specialisation that a
    call with them has loaded or compiled), to be called without the dispatcher's type
    resolution: about 20 ns less per argument and call, for the control tick.

    Only for arguments whose types never change (the caller's own buffers, and what the same
    library call returns each tick): the compiled code reads each argument as the type it
    was bound for, so a call with another type would read memory wrongly. Raises
    ``LookupError`` if no call with these types has run yet."""
    sig = tuple(kernel.typeof_pyval(a) for a in args)
    found = kernel.overloads.get(sig)
    if found is None:
        raise LookupError(f"{kernel.__name__} has no compiled code for {sig}: call it first")
    return found.entry_point
