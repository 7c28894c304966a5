"""The CSV log format, for people: one merged timeline, one row per distinct timestamp.

::

    # meta: {"vehicle": "car"}
    time [s],gyro_x [rad/s],...,accel_z [m/s^2],gps lat [deg],...
    0.0,0.001,...,9.81,,,,,,
    0.01,0.002,...,9.80,47.1,8.5,430.0,0.0,0.0,0.0

* optional leading comment lines ``# key: value``; ``# meta: {...}`` holds the whole ``meta`` as a
  JSON object, any other key adds one entry (its value parsed as JSON, else kept as a string);
* the header: ``time [s]`` (or ``[ms]``, ``[us]``, ``[ns]``), then the columns of each stream
  present, named as in ``mpo_ahrs.log.STREAMS`` with the unit in brackets (any order; every column
  of a stream present); fields may be quoted;
* a row holds the samples of every stream that has a sample at that time; the cells of the other
  streams are empty. A stream's part of a row is complete (all its columns) or empty.

The writer writes SI units and shortest round-trip floats (pyarrow's CSV writer: ``0``, ``0.1``,
``1e-7``), so a log read back is bit-identical. The reader also converts the other units of ``mpo_ahrs.log.UNITS``; it parses with
pyarrow (``mpo_ahrs.io._table``).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ..log import STREAMS, UNITS, LogError, SensorLog, Stream
from ..validate import ChunkValidator
from ._shared import meta_json
from ._table import Block, header_fields, iter_blocks, sample_rows

__all__ = [
    "TIME_HEADER",
    "looks_like_ours",
    "read_csv",
    "iter_csv_chunks",
    "CsvWriter",
]

TIME_HEADER = "time [s]"

_COLUMN = re.compile(r"^(?P<name>[^\[\]]*?)\s*\[(?P<unit>[^\[\]]*)\]$")
_TIME_UNITS = UNITS["s"]
_COLUMN_KIND = {
    name: (kind, i) for kind, cols in STREAMS.items() for i, (name, _) in enumerate(cols)
}


def looks_like_ours(path: str | Path) -> bool:
    """Whether the file's first non-comment line starts with ``time [UNIT],`` (our CSV header)."""
    with open(path, encoding="utf-8", errors="replace") as f:
        in_comment = False
        # Bounded reads: a binary foreign file may have no newline for megabytes.
        while piece := f.readline(4096):
            if not in_comment and not piece.lstrip("\ufeff").startswith("#"):
                first = piece.lstrip("\ufeff").split(",", 1)[0].strip().strip('"')
                match = _COLUMN.match(first)
                return bool(match) and match["name"] == "time"
            in_comment = not piece.endswith("\n")  # a long comment line continues
    return False


def read_csv(
    path: str | Path,
    *,
    validate: bool = True,
    max_gap_s: float | None = None,
    required: Sequence[str] = ("imu",),
) -> SensorLog:
    """Read a CSV log, validated (errors name ``file line N``) unless ``validate`` is false."""
    # Unpacking runs the generator to its end, where the header-only and the whole-log checks are.
    (log,) = iter_csv_chunks(path, None, validate=validate, max_gap_s=max_gap_s, required=required)
    return log


def iter_csv_chunks(
    path: str | Path,
    max_samples: int | None = 1_000_000,
    *,
    validate: bool = True,
    max_gap_s: float | None = None,
    required: Sequence[str] = ("imu",),
) -> Iterator[SensorLog]:
    """Yield the log in consecutive pieces of at most ``max_samples`` samples (``None``: all).

    A chunk is a run of whole rows and never splits rows that share a timestamp, so chunks are
    consecutive time windows when the rows are in time order (as the writer writes them). Only a
    block of rows at a time is parsed, so memory stays bounded by the chunk size.
    """
    if max_samples is not None and max_samples < 1:
        raise ValueError(f"max_samples must be at least 1, got {max_samples}")
    try:
        f = open(path, "rb")
    except OSError as err:
        raise LogError(f"{path}: cannot open the file: {err}") from err
    with f, _text_errors(path):
        header = _read_header(f, path)
        validator = ChunkValidator(str(path), max_gap_s=max_gap_s, required=required)
        validator.time_columns = dict.fromkeys(STREAMS, header.names[0])
        offsets = dict.fromkeys(header.kinds, 0)
        count = 0
        for rows in _cut(_blocks(f, header, path), max_samples):
            log = rows.log(header, first=count == 0)
            if validate:
                validator.check(log, _Locator(rows, offsets))
            count += 1
            for kind in header.kinds:
                offsets[kind] += len(rows.samples[kind][0])
            yield log
        if count == 0:
            raise LogError(
                f"{path}: has a header but no data rows; write at least one sample "
                f"(an empty log has nothing to estimate from)"
            )
        if validate:
            validator.finish()


@contextmanager
def _text_errors(path: str | Path) -> Iterator[None]:
    """A file that is not UTF-8 text is not one of ours: say so instead of a raw traceback."""
    try:
        yield
    except UnicodeDecodeError as err:
        raise LogError(
            f"{path}: not a UTF-8 text file, so not an mpo-ahrs CSV log ({err})"
        ) from err


class CsvWriter:
    """Create a CSV log with the columns of ``kinds``, append chunks to it (see ``LogWriter``)."""

    def __init__(self, path: str | Path, kinds: Sequence[str], meta: dict[str, Any]) -> None:
        unknown = [k for k in kinds if k not in STREAMS]
        if unknown:
            raise LogError(f"{path}: unknown stream kinds {unknown}; known: {', '.join(STREAMS)}")
        self.path = path
        self.kinds = [k for k in STREAMS if k in kinds]
        meta_text = meta_json(meta, path)
        try:
            self._file: BinaryIO = open(path, "wb")
        except OSError as err:
            raise LogError(f"{path}: cannot create the CSV file: {err}") from err
        if meta:
            self._file.write(f"# meta: {meta_text}\n".encode())
        names = [TIME_HEADER] + [f"{n} [{u}]" for k in self.kinds for n, u in STREAMS[k]]
        self._file.write((",".join(names) + "\n").encode())

    def append(self, chunk: SensorLog) -> None:
        """Append ``chunk`` as rows of one merged, time-sorted timeline (nothing is reordered)."""
        for kind, stream in chunk.streams.items():
            if kind not in self.kinds:
                raise LogError(
                    f"{self.path}: the chunk has a {kind!r} stream but the file was created with "
                    f"streams {', '.join(self.kinds)}; pass every kind to LogWriter(kinds=...)"
                )
            t = stream.t
            bad = np.flatnonzero(~(np.diff(t) > 0))
            if len(bad) or (len(t) and not np.isfinite(t[0])):
                i = int(bad[0]) + 1 if len(bad) else 0
                raise LogError(
                    f"{self.path}: cannot write stream {kind!r}: timestamps must be finite and "
                    f"strictly increasing, sample {i} has t = {float(t[i])!r} s; a merged CSV "
                    f"timeline cannot hold them (validate_log reports every such problem)"
                )
        present = [(k, s) for k, s in chunk.streams.items() if len(s)]
        if not present:
            return
        import pyarrow as pa
        import pyarrow.csv as pc

        times = np.unique(np.concatenate([s.t for _, s in present]))
        columns = [pa.array(times)]
        for kind in self.kinds:
            stream = chunk.streams.get(kind)
            values = np.zeros((len(times), len(STREAMS[kind])))
            empty = np.ones(len(times), dtype=bool)
            if stream is not None and len(stream):
                rows = np.searchsorted(times, stream.t)
                values[rows], empty[rows] = stream.data, False
            columns += [pa.array(values[:, i], mask=empty) for i in range(values.shape[1])]
        # pyarrow formats a double as its shortest round-trip decimal, as repr does, and a null
        # as an empty cell; it never quotes a number.
        table = pa.Table.from_arrays(columns, names=[str(i) for i in range(len(columns))])
        pc.write_csv(table, self._file, pc.WriteOptions(include_header=False))

    def close(self) -> None:
        self._file.close()


@dataclass
class _Header:
    meta: dict[str, Any]
    n_fields: int
    first_data_line: int
    # Per stream kind present, in STREAMS order: the field index of each column, and SI factors.
    fields: dict[str, list[int]]
    factors: dict[str, np.ndarray]
    names: list[str]  # the header's column names as written, by field index
    time_factor: float  # the time column's unit in seconds

    @property
    def kinds(self) -> list[str]:
        return list(self.fields)


def _read_header(f: BinaryIO, path: str | Path) -> _Header:
    meta: dict[str, Any] = {}
    explicit_keys: set[str] = set()
    line_no = 0
    while raw := f.readline():
        line_no += 1
        line = raw.decode("utf-8").rstrip("\r\n")
        if line_no == 1:
            line = line.lstrip("\ufeff")
        if line.startswith("#"):
            _comment(line, line_no, path, meta, explicit_keys)
            continue
        return _columns(line, line_no, path, meta)
    raise LogError(
        f"{path}: is empty"
        if line_no == 0
        else f"{path}: has comment lines but no header line "
        f"(expected a line starting with {TIME_HEADER!r})"
    )


def _comment(line: str, line_no: int, path: str | Path, meta: dict, keys: set[str]) -> None:
    """Merge one ``# key: value`` line into ``meta``."""
    key, sep, value = line[1:].partition(":")
    key, value = key.strip(), value.strip()
    if not sep or not key:
        raise LogError(
            f"{path} line {line_no}: comment lines must read '# key: value', got {line!r}"
        )
    if key == "meta":
        try:
            entries = json.loads(value)
        except json.JSONDecodeError as err:
            raise LogError(
                f"{path} line {line_no}: '# meta:' must be followed by JSON: {err}"
            ) from err
        if not isinstance(entries, dict):
            raise LogError(f"{path} line {line_no}: '# meta:' must hold a JSON object {{...}}")
    else:
        try:
            entries = {key: json.loads(value)}
        except json.JSONDecodeError:
            entries = {key: value}  # a plain string, e.g. '# vehicle: car'
    clash = keys & entries.keys()
    if clash:
        raise LogError(f"{path} line {line_no}: meta key(s) {sorted(clash)} given twice")
    keys.update(entries)
    meta.update(entries)


def _columns(line: str, line_no: int, path: str | Path, meta: dict[str, Any]) -> _Header:
    names = header_fields(line, ",")
    first = _COLUMN.match(names[0])
    if not first or first["name"] != "time":
        raise LogError(
            f"{path} line {line_no}: the first column must be the time with its unit, e.g. "
            f"{TIME_HEADER!r}, got {names[0]!r}"
        )
    if first["unit"].strip() not in _TIME_UNITS:
        raise LogError(
            f"{path} line {line_no}: column {names[0]!r}: unknown time unit "
            f"{first['unit'].strip()!r}; accepted: {', '.join(_TIME_UNITS)}"
        )
    time_factor = _TIME_UNITS[first["unit"].strip()]
    where: dict[str, dict[int, int]] = {}
    factor: dict[str, dict[int, float]] = {}
    for field, column in enumerate(names[1:], 1):
        match = _COLUMN.match(column)
        if not match:
            raise LogError(
                f"{path} line {line_no}: column {column!r} has no unit in brackets; write e.g. "
                f"'gyro_x [rad/s]'"
            )
        name, unit = match["name"], match["unit"].strip()
        if name not in _COLUMN_KIND:
            raise LogError(
                f"{path} line {line_no}: unknown column {column!r}; known columns: "
                f"{', '.join(_COLUMN_KIND)}"
            )
        kind, i = _COLUMN_KIND[name]
        if i in where.get(kind, {}):
            raise LogError(f"{path} line {line_no}: column {name!r} appears twice")
        accepted = UNITS[STREAMS[kind][i][1]]
        if unit not in accepted:
            raise LogError(
                f"{path} line {line_no}: column {column!r}: unknown unit {unit!r}; accepted for "
                f"{name}: {', '.join(accepted)}"
            )
        where.setdefault(kind, {})[i] = field
        factor.setdefault(kind, {})[i] = accepted[unit]
    fields, factors = {}, {}
    for kind in (k for k in STREAMS if k in where):
        missing = [n for i, (n, _) in enumerate(STREAMS[kind]) if i not in where[kind]]
        if missing:
            raise LogError(
                f"{path} line {line_no}: stream {kind!r} lacks the columns {', '.join(missing)} "
                f"(a stream needs all of {', '.join(n for n, _ in STREAMS[kind])})"
            )
        fields[kind] = [where[kind][i] for i in range(len(STREAMS[kind]))]
        factors[kind] = np.array([factor[kind][i] for i in range(len(STREAMS[kind]))])
    return _Header(meta, len(names), line_no + 1, fields, factors, names, time_factor)


@dataclass
class _Rows:
    """Parsed consecutive data rows: times and file lines per row, samples per stream."""

    time: np.ndarray  # (n,) seconds
    line: np.ndarray  # (n,) file line number of each row
    # Per kind: (row indices (m,) of the rows holding a sample, values (m, k) in SI units).
    samples: dict[str, tuple[np.ndarray, np.ndarray]]

    def __len__(self) -> int:
        return len(self.time)

    @property
    def n_samples(self) -> int:
        return sum(len(rows) for rows, _ in self.samples.values())

    def per_row(self) -> np.ndarray:
        """Number of samples in each row."""
        counts = np.zeros(len(self), dtype=np.int64)
        for rows, _ in self.samples.values():
            counts[rows] += 1
        return counts

    def slice(self, a: int, b: int) -> _Rows:
        """Rows ``a`` to ``b`` (views of the arrays, no copy of the values)."""
        samples = {}
        for kind, (rows, values) in self.samples.items():
            i, j = np.searchsorted(rows, (a, b))
            samples[kind] = (rows[i:j] - a, values[i:j])
        return _Rows(self.time[a:b], self.line[a:b], samples)

    @staticmethod
    def concat(parts: list[_Rows]) -> _Rows:
        if len(parts) == 1:
            return parts[0]
        starts = np.cumsum([0] + [len(p) for p in parts[:-1]])
        samples = {
            kind: (
                np.concatenate([p.samples[kind][0] + s for p, s in zip(parts, starts)]),
                np.concatenate([p.samples[kind][1] for p in parts]),
            )
            for kind in parts[0].samples
        }
        return _Rows(
            np.concatenate([p.time for p in parts]),
            np.concatenate([p.line for p in parts]),
            samples,
        )

    def log(self, header: _Header, first: bool) -> SensorLog:
        streams = {
            k: Stream(k, self.time[rows], values) for k, (rows, values) in self.samples.items()
        }
        return SensorLog(streams, dict(header.meta) if first else {})


class _Locator:
    """``locate(kind, global sample index) -> "line N"`` for one chunk of rows."""

    def __init__(self, rows: _Rows, offsets: dict[str, int]) -> None:
        self.rows = rows
        self.offsets = dict(offsets)

    def __call__(self, kind: str, i: int) -> str:
        local = i - self.offsets[kind]
        return f"line {self.rows.line[self.rows.samples[kind][0][local]]}"


def _cut(blocks: Iterable[_Rows], max_samples: int | None) -> Iterator[_Rows]:
    """Regroup parsed blocks into chunks of at most ``max_samples`` samples (``None``: one)."""
    pending: list[_Rows] = []
    total = 0
    for block in blocks:
        pending.append(block)
        total += block.n_samples
        if max_samples is not None and total > max_samples:
            rows = _Rows.concat(pending)
            cuts = _cut_points(rows, max_samples, final=False)
            yield from (rows.slice(a, b) for a, b in pairwise(cuts))
            rest = rows.slice(cuts[-1], len(rows))
            pending, total = [rest], rest.n_samples
    if pending:
        rows = _Rows.concat(pending)
        yield from (
            rows.slice(a, b) for a, b in pairwise(_cut_points(rows, max_samples, final=True))
        )


def _cut_points(rows: _Rows, max_samples: int | None, final: bool) -> list[int]:
    """Row indices where chunks start, then where the rows left for later begin (``final``: none).

    Rows sharing a timestamp stay in one chunk, which exceeds ``max_samples`` only when a single
    timestamp holds more samples than that.
    """
    cuts = [0]
    if max_samples is None:
        return cuts + [len(rows)] if final else cuts
    cum = np.cumsum(rows.per_row())
    while cuts[-1] < len(rows):
        start = cuts[-1]
        done = int(cum[start - 1]) if start else 0
        if cum[-1] - done <= max_samples:
            # What is left fits: a chunk at the end of the file, else wait for more rows.
            return cuts + [len(rows)] if final else cuts
        n = int(np.searchsorted(cum, done + max_samples, side="right"))  # < len(rows) here
        while n > start and rows.time[n] == rows.time[n - 1]:
            n -= 1
        if n == start:
            later = np.flatnonzero(rows.time[start:] != rows.time[start])
            if not len(later):  # the next block may hold more rows of this timestamp
                return cuts + [len(rows)] if final else cuts
            n = start + int(later[0])
        cuts.append(n)
    return cuts


def _blocks(f: BinaryIO, header: _Header, path: str | Path) -> Iterator[_Rows]:
    """Parse the data lines a block at a time."""
    for block in iter_blocks(path, f.tell(), header.first_data_line, header.names, header.names):
        yield _rows(block, header, path)


def _rows(block: Block, header: _Header, path: str | Path) -> _Rows:
    """Split a parsed block into rows and per-stream samples (SI units)."""
    line = np.arange(block.first_line, block.first_line + len(block))
    time_name = header.names[0]
    empty_time = np.flatnonzero(~block.filled[time_name])
    if len(empty_time):
        raise LogError(f"{path} line {line[empty_time[0]]}, column {time_name!r}: empty time cell")
    time = block.values[time_name]
    if header.time_factor != 1.0:
        time = time * header.time_factor
    samples = {}
    n_samples = np.zeros(len(block), dtype=np.int64)
    for kind, cols in header.fields.items():
        names = [header.names[c] for c in cols]
        rows = sample_rows(block.filled, names, line, path, kind)
        values = np.column_stack([block.values[n][rows] for n in names])
        if (header.factors[kind] != 1.0).any():
            values *= header.factors[kind]
        samples[kind] = (rows, values)
        n_samples[rows] += 1
    no_sample = np.flatnonzero(n_samples == 0)
    if len(no_sample):
        raise LogError(
            f"{path} line {line[no_sample[0]]}: a time but no sample of any stream (all other "
            f"cells empty); remove the line"
        )
    return _Rows(time, line, samples)
