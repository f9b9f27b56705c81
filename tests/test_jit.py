"""The kernel cache: a writable location always chosen (or none, and kernels still run), a
key over every kernel source, a notice while compiling."""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from vfkit import _jit

PKG = Path(_jit.__file__).parent

FIRST_USE = """
import numpy as np
from vfkit.fixtures import PlaneFixture
from vfkit.geometry import Plane
f = PlaneFixture(Plane.from_point_normal([0, 0, 0], [0, 0, 1]), ka=0.5)
print(f.filter(np.zeros(3), np.full(6, 0.01)).twist.tolist())
"""


def run_first_use(env: dict) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if k not in ("VFKIT_CACHE_DIR", "NUMBA_CACHE_DIR")}
    full.update(env)
    return subprocess.run(
        [sys.executable, "-c", FIRST_USE], capture_output=True, text=True, env=full, timeout=600
    )


def test_every_file_with_kernels_is_in_the_cache_key():
    kernel_files = {
        str(p.relative_to(PKG))
        for p in PKG.rglob("*.py")
        if re.search(r"@jit\b|@nb\.njit|numba\.njit", p.read_text()) and p.name != "_jit.py"
    }
    assert kernel_files, "no kernel files found"
    assert kernel_files <= set(_jit.KERNEL_SOURCES)


def test_editing_any_kernel_source_changes_the_key(tmp_path):
    for name in _jit.KERNEL_SOURCES:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(PKG / name, tmp_path / name)
    key = _jit.source_key(tmp_path)
    assert key == _jit.source_key(PKG)  # the key depends on contents, not on where they are
    for name in _jit.KERNEL_SOURCES:
        f = tmp_path / name
        text = f.read_text()
        f.write_text(text + "\n# edited\n")
        assert _jit.source_key(tmp_path) != key, name
        f.write_text(text)
    assert _jit.source_key(tmp_path) == key


def test_first_writable_candidate_wins_and_none_is_handled(tmp_path):
    blocked = tmp_path / "a-file"
    blocked.write_text("not a folder")  # nothing can be created below a file, even by root
    env = {
        "VFKIT_CACHE_DIR": str(blocked / "x"),
        "HOME": str(tmp_path / "home"),
        "TMPDIR": str(blocked / "t"),
    }
    d = _jit.choose_cache_dir(env)
    assert d is not None and d.parent == tmp_path / "home" / ".cache" / "vfkit"
    assert d.name == f"kernels-{_jit.source_key()}"
    env["HOME"] = str(blocked / "h")
    assert _jit.choose_cache_dir(env) is None


def test_kernels_run_without_any_writable_cache(tmp_path):
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    r = run_first_use(
        {
            "VFKIT_CACHE_DIR": str(blocked / "x"),
            "HOME": str(blocked / "h"),
            "XDG_CACHE_HOME": str(blocked / "x"),
            "TMPDIR": str(blocked / "t"),
        }
    )
    assert r.returncode == 0, r.stderr
    assert "not cached: no writable folder" in r.stderr
    assert "cannot cache" not in r.stderr


def test_first_use_compiles_with_a_notice_then_loads_from_the_cache(tmp_path):
    env = {"VFKIT_CACHE_DIR": str(tmp_path / "cache")}
    first = run_first_use(env)
    assert first.returncode == 0, first.stderr
    assert "vfkit: compiling numerical kernels for this machine" in first.stderr
    assert str(tmp_path / "cache" / "kernels-") in first.stderr
    assert list((tmp_path / "cache").rglob("*.nbi")), "nothing was cached"
    second = run_first_use(env)
    assert second.returncode == 0 and second.stdout == first.stdout
    assert "compiling" not in second.stderr


# a small kernel module, copied to several folders (clones) in the tests below
KERNELS = """
from vfkit._jit import jit


@jit
def twice_plus(x):
    return 2 * x + 1
"""

PROBE = """
import json, sys
sys.path.insert(0, sys.argv[1])
from vfkit import _jit
import vfk_probe_kernels as m
if len(sys.argv) > 2:  # wait for the go, so that two probes compile at the same time
    print("ready", flush=True)
    sys.stdin.readline()
args = (1.5, 3) if len(sys.argv) < 4 else (3, 1.5)
r = [m.twice_plus(a) for a in args]
hits = sum(m.twice_plus.stats.cache_hits.values())
print(json.dumps({"compiled": _jit._NOTICE.started, "hits": hits, "r": r}))
"""


def clone(root: Path, text: str = KERNELS, mtime: float | None = None) -> Path:
    """A folder holding the probe's kernel module (a clone of it), with the given mtime."""
    root.mkdir(parents=True, exist_ok=True)
    f = root / "vfk_probe_kernels.py"
    f.write_text(text)
    if mtime is not None:
        os.utime(f, (mtime, mtime))
    return root


def probe(folder: Path, cache: Path, *gate: str, start: bool = False):
    env = {k: v for k, v in os.environ.items() if k not in ("VFKIT_CACHE_DIR", "NUMBA_CACHE_DIR")}
    env["VFKIT_CACHE_DIR"] = str(cache)
    cmd = [sys.executable, "-c", PROBE, str(folder), *gate]
    if start:
        return subprocess.Popen(
            cmd, env=env, text=True, stdin=subprocess.PIPE, stdout=subprocess.PIPE
        )
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.splitlines()[-1])


def test_clones_with_the_same_sources_share_the_cache(tmp_path):
    cache = tmp_path / "cache"
    a = clone(tmp_path / "clone-a", mtime=1_000_000_000)
    b = clone(tmp_path / "elsewhere" / "clone-b", mtime=1_700_000_000)
    first = probe(a, cache)
    assert first["compiled"] > 0 and first["hits"] == 0 and first["r"] == [4.0, 7]
    second = probe(b, cache)  # another path, another mtime, the same content
    assert second == {"compiled": 0, "hits": 2, "r": [4.0, 7]}
    assert [p.name for p in (cache).glob("kernels-*/*")] == ["vfk_probe_kernels"]


def test_an_edited_kernel_is_compiled_not_loaded(tmp_path):
    cache = tmp_path / "cache"
    a = clone(tmp_path / "a")
    assert probe(a, cache)["r"] == [4.0, 7]
    edited = KERNELS.replace("2 * x + 1", "2 * x + 2")
    b = clone(tmp_path / "b", edited, mtime=(a / "vfk_probe_kernels.py").stat().st_mtime)
    got = probe(b, cache)  # the same mtime and size, another content
    assert got["compiled"] > 0 and got["hits"] == 0 and got["r"] == [5.0, 8]
    assert probe(a, cache)["r"] == [4.0, 7]  # and back: never the other clone's code


def test_two_processes_compiling_into_one_empty_cache(tmp_path):
    cache = tmp_path / "cache"
    a, b = clone(tmp_path / "a"), clone(tmp_path / "b")
    # each compiles both signatures, in opposite orders, released at the same moment
    procs = [probe(a, cache, "gate", start=True), probe(b, cache, "gate", "reversed", start=True)]
    try:
        for p in procs:
            assert p.stdout.readline().strip() == "ready"
        for p in procs:
            p.stdin.write("go\n")
            p.stdin.flush()
        outs = [p.communicate(timeout=300)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert [p.returncode for p in procs] == [0, 0]
    got = [json.loads(o.splitlines()[-1]) for o in outs]
    assert got[0]["r"] == [4.0, 7] and got[1]["r"] == [7, 4.0]
    # the index names both signatures, each with its own code
    third = probe(clone(tmp_path / "c"), cache)
    assert third == {"compiled": 0, "hits": 2, "r": [4.0, 7]}
    assert isinstance(third["r"][1], int)


def test_an_inlined_kernel_reuses_a_specialisation_that_accepts_its_arguments():
    import numpy as np

    @_jit.jit(inline="always", cache=False)
    def weighted(p, w):
        return p[0] * w[0] + p[1] * w[1] + p[2] * w[2]

    column = np.arange(16.0).reshape(4, 4)[:3, 3]  # strided, as the tick's tool position
    w = np.array([1.0, 2.0, 3.0])
    assert weighted(column, w) == 3.0 + 14.0 + 33.0
    assert weighted(np.ascontiguousarray(column), w) == 50.0  # no second compile
    assert len(weighted.signatures) == 1
    assert weighted(np.array([1, 2, 3]), w) == 14.0  # integers: compiled anew
    assert len(weighted.signatures) == 2


TASK = """
import sys
sys.path.insert(0, sys.argv[1])
from vfkit import _jit
_jit.expect("probe")
import vfk_probe_kernels as m
m.twice_plus(1.5), m.twice_plus(3)
_jit.compiled("probe")
"""


def test_the_notice_counts_a_task_of_known_size_as_n_of_m(tmp_path):
    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if k not in ("VFKIT_CACHE_DIR", "NUMBA_CACHE_DIR")}
    env["VFKIT_CACHE_DIR"] = str(cache)

    def run(folder: Path) -> str:
        r = subprocess.run(
            [sys.executable, "-c", TASK, str(folder)],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 0, r.stderr
        return r.stderr

    first = run(clone(tmp_path / "a"))
    assert "(once; cached in" in first and "2 kernels compiled in" in first
    assert json.loads((cache / _jit.COUNTS_FILE).read_text()) == {"probe": 2}
    again = run(clone(tmp_path / "a"))  # cached: nothing to say
    assert "compiling" not in again and "compiled" not in again
    edited = run(clone(tmp_path / "b", KERNELS.replace("+ 1", "+ 3")))
    assert "(once, 2 kernels; cached in" in edited  # M from the last first start


STATION_SIGNATURES = """
import importlib, json, sys
from numba.core.registry import CPUDispatcher
from vfkit import _jit
from vfkit.station.config import page_master
from vfkit.station.live import LiveStation, station_scene
st = LiveStation("curve", True, station_scene(), page_master(), master_source="page")
mods = ["vfkit." + f[:-3].replace("/", ".") for f in _jit.KERNEL_SOURCES]
out = {}
for name in mods:
    if name in sys.modules:
        for k, v in vars(sys.modules[name]).items():
            if isinstance(v, CPUDispatcher) and v.__module__ == name:
                out[name + "." + k] = len(v.signatures)
print(json.dumps(out))
"""


def test_a_station_compiles_each_kernel_once_and_no_resolved_rates_for_its_start_pose():
    """What a station's start compiles or loads: at most one specialisation per kernel (the
    closest-point query takes the point as scalars, the rotation update one layout; a
    kernel called only from others shows 0 when its callers came from the cache), and no
    resolved-rates kernel, since the closed form already gives the start pose."""
    got = subprocess.run(
        [sys.executable, "-c", STATION_SIGNATURES], capture_output=True, text=True, timeout=600
    )
    assert got.returncode == 0, got.stderr[-2000:]
    sigs = json.loads(got.stdout.splitlines()[-1])
    assert sigs["vfkit.fixtures._kernels.within_law"] == 1  # called from Python: loaded
    assert sigs["vfkit.control._tick.task_step"] == 1  # the tick's stages: loaded
    assert sigs["vfkit.control._tick.tick_begin"] == 1
    assert sigs["vfkit.robot.resolved_rates._pose_step"] == 0
    assert max(sigs.values()) == 1, {k: n for k, n in sigs.items() if n > 1}
