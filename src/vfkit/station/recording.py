"""Recordings of the station: one Parquet file per trial, the schema of docs/recording.md.

A :class:`Recorder` takes one row per control tick from the loop (:meth:`Recorder.add`, a
few µs: values copied into a preallocated block), hands full blocks to a writer thread that
appends them as Parquet row groups to ``<path>.partial``, and on :meth:`Recorder.close`
writes the footer and renames the file to ``path`` — a reader never sees a half-written
recording under the final name. The file's key-value metadata holds ``schema_version``,
the vfkit version, the units of every column and the caller's metadata (task, condition,
gains, seed, …) as JSON.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import queue
import threading
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import pyarrow as pa

#: Version of the recording schema (docs/recording.md); bump on any incompatible change.
SCHEMA_VERSION = 1

#: Numeric columns (float64) and their SI units, in file order.
COLUMNS: tuple[tuple[str, str], ...] = (
    ("t", "s"),
    *((f"q{i}", "rad") for i in range(1, 7)),
    *((f"qd{i}", "rad/s") for i in range(1, 7)),
    ("tip_x", "m"),
    ("tip_y", "m"),
    ("tip_z", "m"),
    *(
        (f"cmd_{k}", u)
        for k, u in zip(
            ("vx", "vy", "vz", "wx", "wy", "wz"), ("m/s",) * 3 + ("rad/s",) * 3, strict=True
        )
    ),
    *(
        (f"des_{k}", u)
        for k, u in zip(
            ("vx", "vy", "vz", "wx", "wy", "wz"), ("m/s",) * 3 + ("rad/s",) * 3, strict=True
        )
    ),
    ("force_x", "N"),
    ("force_y", "N"),
    ("force_z", "N"),
    ("k_soft", "1"),
    ("plane_distance", "m"),
    ("curve_distance", "m"),
)
#: Small-integer and text columns: fixture status (0 bad input, 1 passed, 2 law applied),
#: the mode machine's mode, the active fixture ("" for none), the master link's state.
EXTRA = (("fixture_status", "int8"), ("mode", "string"), ("fixture", "string"), ("engaged", "bool"))
_N = len(COLUMNS)


class Recorder:
    """Append-only recording of one trial to ``path`` (.parquet)."""

    def __init__(
        self,
        path: str | Path,
        metadata: dict | None = None,
        block: int = 2000,
        extra: tuple[tuple[str, str], ...] = (),
    ):
        """``extra``: further float64 columns (name, unit) at the end, each row's values
        given to :meth:`add` (a run with constraints: ``clearance`` in m)."""
        import pyarrow  # noqa: F401 (fail here, not in the writer thread)

        self.path = check_record_path(path)
        self.partial = self.path.with_name(self.path.name + ".partial")
        self.metadata = dict(metadata or {})
        self.block = int(block)
        self._num = np.empty((self.block, _N))
        self._status = np.empty(self.block, dtype=np.int8)
        self._mode: list[str] = []
        self._fixture: list[str] = []
        self._engaged = np.empty(self.block, dtype=bool)
        self.extra = tuple(extra)
        self._x = np.full((self.block, len(self.extra)), np.nan)
        self._k = 0
        self.rows = 0
        self._q: queue.Queue = queue.Queue(maxsize=64)
        self._error: BaseException | None = None
        self._writer = threading.Thread(target=self._write, name="recorder", daemon=True)
        self._writer.start()

    def add(
        self,
        t: float,
        q: np.ndarray,
        qd: np.ndarray,
        tip: np.ndarray,
        cmd: np.ndarray,
        des: np.ndarray,
        force: np.ndarray,
        diag: np.ndarray,
        mode: str,
        fixture: str | None,
        engaged: bool,
        extra: tuple[float, ...] = (),
    ) -> None:
        """One tick: time (s), joints (6,) rad and rad/s, true tool tip (3,) m, commanded and
        fixture-filtered twists (6,), force feedback (3,) N, the fixture's diag (4,), and the
        ``extra`` columns' values."""
        k = self._k
        if self.extra:
            self._x[k] = extra
        r = self._num[k]
        r[0] = t
        r[1:7] = q
        r[7:13] = qd
        r[13:16] = tip
        r[16:22] = cmd if cmd is not None else 0.0
        r[22:28] = des
        r[28:31] = force
        r[31:34] = diag[1:4]
        s = diag[0]
        self._status[k] = int(s) if s == s else -1
        self._mode.append(mode)
        self._fixture.append(fixture or "")
        self._engaged[k] = engaged
        self._k = k + 1
        if self._k == self.block:
            self._flush()

    def _flush(self) -> None:
        if self._k == 0:
            return
        k = self._k
        item = (
            self._num[:k].copy(),
            self._status[:k].copy(),
            self._mode,
            self._fixture,
            self._engaged[:k].copy(),
            self._x[:k].copy(),
        )
        self._mode, self._fixture = [], []
        self._k = 0
        self.rows += k
        self._q.put(item)

    def _schema(self):
        return _schema(self.metadata, self.extra)

    def _write(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        schema = self._schema()
        writer = None
        try:
            writer = pq.ParquetWriter(self.partial, schema, compression="zstd")
            while True:
                item = self._q.get()
                if item is None:
                    break
                cols = _columns(schema, *item[:-1])
                cols += [pa.array(item[-1][:, j]) for j in range(len(self.extra))]
                writer.write_table(pa.Table.from_arrays(cols, schema=schema))
        except BaseException as e:  # reported by close(); the loop never sees it
            self._error = e
        finally:
            if writer is not None:
                writer.close()

    def close(self) -> Path:
        """Write what is buffered, finish the file and move it to ``path``; returns it."""
        self._flush()
        self._q.put(None)
        self._writer.join()
        if self._error is not None:
            raise OSError(f"recording {self.path} failed: {self._error}") from self._error
        if self.rows == 0:
            import pyarrow.parquet as pq

            pq.write_table(self._schema().empty_table(), self.partial)
        os.replace(self.partial, self.path)
        return self.path


def check_record_path(path: str | Path) -> Path:
    """``path`` as a recording's file: a .parquet file in a folder that exists."""
    p = Path(path)
    if p.suffix != ".parquet":
        raise ValueError(f"a recording is a .parquet file, got {p.name!r}")
    if not p.parent.is_dir():
        raise ValueError(f"folder {p.parent} does not exist")
    return p


def fill_row(r: np.ndarray, t: float, plant, ctrl) -> int:
    """Write one tick of the simulator's true state and the controller's twists, force and
    fixture diagnostics into ``r`` (len(COLUMNS),), in :data:`COLUMNS` order; returns the
    fixture status (−1: no fixture)."""
    d = plant.data
    r[0] = t
    r[1:7] = d.qpos[:6]
    r[7:13] = d.qvel[:6]
    r[13:16] = plant.tip()
    r[16:22] = ctrl.commanded_twist
    r[22:28] = ctrl.desired_twist
    r[28:31] = ctrl.force_feedback
    diag = ctrl.fixture_diag
    r[31:34] = diag[1:4]
    s = diag[0]
    return int(s) if s == s else -1


def _schema(metadata: dict, extra: tuple[tuple[str, str], ...] = ()):
    """The recording schema; ``extra``: further float64 columns (name, unit) at the end."""
    import pyarrow as pa

    from vfkit import __version__

    fields = [pa.field(n, pa.float64()) for n, _ in COLUMNS]
    fields += [
        pa.field("fixture_status", pa.int8()),
        pa.field("mode", pa.dictionary(pa.int8(), pa.string())),
        pa.field("fixture", pa.dictionary(pa.int8(), pa.string())),
        pa.field("engaged", pa.bool_()),
    ]
    fields += [pa.field(n, pa.float64()) for n, _ in extra]
    meta = {
        "schema_version": str(SCHEMA_VERSION),
        "vfkit_version": __version__,
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "units": json.dumps({**dict(COLUMNS), **dict(extra)}),
        "metadata": json.dumps(_strict(metadata), default=_jsonable, allow_nan=False),
    }
    return pa.schema(fields, metadata=meta)


def _columns(
    schema: pa.Schema,
    num: np.ndarray,
    status: np.ndarray,
    mode: list[str],
    fixture: list[str],
    engaged: np.ndarray,
) -> list[pa.Array]:
    """The arrow columns of the recording schema's rows (``extra`` columns not included):
    ``num`` (rows, len(COLUMNS)) in :data:`COLUMNS` order, then the fixture status, mode,
    fixture and engaged columns, the two names dictionary-encoded as ``schema`` says."""
    import pyarrow as pa

    cols = [pa.array(num[:, i]) for i in range(_N)]
    cols += [
        pa.array(status, pa.int8()),
        pa.array(mode).dictionary_encode().cast(schema.field("mode").type),
        pa.array(fixture).dictionary_encode().cast(schema.field("fixture").type),
        pa.array(engaged),
    ]
    return cols


def write_recording(
    path: str | Path,
    num: np.ndarray,
    status: np.ndarray,
    mode: list[str],
    fixture: list[str],
    engaged: np.ndarray,
    metadata: dict,
    extra: dict[str, tuple[np.ndarray, str]] | None = None,
) -> Path:
    """Write a whole recording at once, atomically (``<path>.partial``, then renamed):
    ``num`` (rows, len(COLUMNS)) in :data:`COLUMNS` order, the fixture status, mode, fixture
    and engaged columns, and ``extra`` float64 columns {name: (values (rows,), unit)}."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    extra = extra or {}
    schema = _schema(metadata, tuple((k, u) for k, (_, u) in extra.items()))
    cols = _columns(schema, num, status, mode, fixture, engaged)
    cols += [pa.array(np.asarray(v, dtype=np.float64)) for v, _ in extra.values()]
    partial = path.with_name(path.name + ".partial")
    pq.write_table(pa.Table.from_arrays(cols, schema=schema), partial, compression="zstd")
    os.replace(partial, path)
    return path


def _strict(x):
    """``x`` with every non-finite float as the string ``"inf"``, ``"-inf"`` or ``"nan"``:
    strict JSON has no Infinity or NaN (pydantic reads the strings back as floats)."""
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else str(float(x))
    if isinstance(x, dict):
        return {k: _strict(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_strict(v) for v in x]
    if isinstance(x, np.ndarray) and x.dtype.kind == "f":
        return [_strict(v) for v in x.tolist()]
    return x


_NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def _unstrict(x):
    """:func:`_strict` undone: the strings it wrote for non-finite floats are floats again
    (a study that resumes from its files compares and sums the same numbers)."""
    if isinstance(x, str):
        return _NON_FINITE.get(x, x)
    if isinstance(x, dict):
        return {k: _unstrict(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_unstrict(v) for v in x]
    return x


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


def read_recording(path: str | Path):
    """A recording as (pyarrow Table, metadata dict with schema_version, units, …)."""
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    raw = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
    meta = {
        "schema_version": int(raw.get("schema_version", "0")),
        "vfkit_version": raw.get("vfkit_version"),
        "created_utc": raw.get("created_utc"),
        "units": json.loads(raw.get("units", "{}")),
        **_unstrict(json.loads(raw.get("metadata", "{}"))),
    }
    return table, meta
