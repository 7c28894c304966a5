"""The CSV log format, for people: one merged timeline, one row per distinct timestamp.

::

    # meta: {"vehicle": "car"}
    time [s],gyro_x [rad/s],...,accel_z [m/s^2],gps lat [deg],...
    0.0,0.001,...,9.81,,,,,,
    0.01,0.002,...,9.80,47.1,8.5,430.0,0.0,0.0,0.0

* optional leading comment lines ``# key: value``; ``# meta: {...}`` holds the whole ``meta`` as a
  JSON object, any other key adds one entry (its value parsed as JSON, else kept as a string);
* the header: ``time [s]``, then the columns of each stream present, named as in
  ``mpo_ahrs.log.STREAMS`` with the unit in brackets (any order; every column of a stream present);
* a row holds the samples of every stream that has a sample at that time; the cells of the other
  streams are empty. A stream's part of a row is complete (all its columns) or empty.

The writer writes SI units and shortest round-trip floats (``repr``), so a log read back is
bit-identical. The reader also converts the non-SI units of ``UNIT_CONVERSIONS``.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import islice, pairwise
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from ..log import STREAMS, LogError, SensorLog, Stream
from ..validate import G0, ChunkValidator
from ._shared import meta_json

__all__ = [
    "TIME_HEADER",
    "UNIT_CONVERSIONS",
    "looks_like_ours",
    "read_csv",
    "iter_csv_chunks",
    "CsvWriter",
]

TIME_HEADER = "time [s]"

#: For each SI unit of ``STREAMS``, the header units the reader accepts and their factor to SI.
UNIT_CONVERSIONS: dict[str, dict[str, float]] = {
    "rad/s": {"rad/s": 1.0, "deg/s": math.pi / 180.0},
    "m/s^2": {"m/s^2": 1.0, "g": G0},
    "uT": {"uT": 1.0, "µT": 1.0, "gauss": 100.0, "G": 100.0, "mG": 0.1, "nT": 1e-3},
    "deg": {"deg": 1.0, "rad": 180.0 / math.pi},
    "rad": {"rad": 1.0, "deg": math.pi / 180.0},
    "m": {"m": 1.0},
    "m/s": {"m/s": 1.0},
    "1": {"1": 1.0},
}

# Lines parsed at once: bounds the parser's memory (~10 MB of strings) whatever the file size.
BLOCK_ROWS = 8192
_COLUMN = re.compile(r"^(?P<name>[^\[\]]*?)\s*\[(?P<unit>[^\[\]]*)\]$")
_COLUMN_KIND = {
    name: (kind, i) for kind, cols in STREAMS.items() for i, (name, _) in enumerate(cols)
}


def looks_like_ours(path: str | Path) -> bool:
    """Whether the file's first non-comment line starts with ``time [s]`` (our CSV header)."""
    with open(path, encoding="utf-8", errors="replace") as f:
        in_comment = False
        # Bounded reads: a binary foreign file may have no newline for megabytes.
        while piece := f.readline(4096):
            if not in_comment and not piece.lstrip("\ufeff").startswith("#"):
                return piece.lstrip("\ufeff").startswith(TIME_HEADER)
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
        f = open(path, encoding="utf-8", newline="")
    except OSError as err:
        raise LogError(f"{path}: cannot open the file: {err}") from err
    with f, _text_errors(path):
        header = _read_header(f, path)
        validator = ChunkValidator(str(path), max_gap_s=max_gap_s, required=required)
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
            self._file: TextIO = open(path, "w", encoding="utf-8", newline="\n")
        except OSError as err:
            raise LogError(f"{path}: cannot create the CSV file: {err}") from err
        if meta:
            self._file.write(f"# meta: {meta_text}\n")
        names = [TIME_HEADER] + [f"{n} [{u}]" for k in self.kinds for n, u in STREAMS[k]]
        self._file.write(",".join(names) + "\n")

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
        times = np.unique(np.concatenate([s.t for _, s in present]))
        cells = [list(map(repr, times.tolist()))]
        for kind in self.kinds:
            column = np.full(len(times), "," * (len(STREAMS[kind]) - 1), dtype=object)
            if kind in chunk.streams and len(chunk.streams[kind]):
                stream = chunk.streams[kind]
                column[np.searchsorted(times, stream.t)] = [
                    ",".join(map(repr, row)) for row in stream.data.tolist()
                ]
            cells.append(column.tolist())
        self._file.write("".join(",".join(row) + "\n" for row in zip(*cells)))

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

    @property
    def kinds(self) -> list[str]:
        return list(self.fields)


def _read_header(f: TextIO, path: str | Path) -> _Header:
    meta: dict[str, Any] = {}
    explicit_keys: set[str] = set()
    line_no = 0
    for line_no, raw in enumerate(f, 1):
        line = raw.rstrip("\r\n").lstrip("\ufeff") if line_no == 1 else raw.rstrip("\r\n")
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
    names = [c.strip() for c in line.split(",")]
    if names[0] != TIME_HEADER:
        raise LogError(
            f"{path} line {line_no}: the first column must be {TIME_HEADER!r}, got {names[0]!r}"
        )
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
        accepted = UNIT_CONVERSIONS[STREAMS[kind][i][1]]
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
    return _Header(meta, len(names), line_no + 1, fields, factors, names)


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


def _blocks(f: TextIO, header: _Header, path: str | Path) -> Iterator[_Rows]:
    """Parse the data lines ``BLOCK_ROWS`` at a time."""
    line_no = header.first_data_line
    while lines := list(islice(f, BLOCK_ROWS)):
        yield _parse(lines, line_no, header, path)
        line_no += len(lines)


def _parse(lines: list[str], first_line: int, header: _Header, path: str | Path) -> _Rows:
    """Parse data lines (the first is file line ``first_line``) into rows and samples (SI units)."""
    fields = [line.rstrip("\r\n").split(",") for line in lines]
    n_fields = np.fromiter(map(len, fields), dtype=np.int64, count=len(fields))
    bad = np.flatnonzero(n_fields != header.n_fields)
    if len(bad):
        i = int(bad[0])
        text = lines[i].rstrip("\r\n")
        where = f"{path} line {first_line + i}"
        if text.startswith("#"):
            raise LogError(f"{where}: comment lines are only allowed before the header")
        if not text.strip():
            raise LogError(f"{where}: the line is empty (remove empty lines)")
        raise LogError(
            f"{where}: {n_fields[i]} fields, expected {header.n_fields} (one per header column; "
            f"leave the cells of streams without a sample empty)"
        )
    cells = np.array(fields, dtype=object)
    line = np.arange(first_line, first_line + len(lines))
    empty_time = np.flatnonzero(cells[:, 0] == "")
    if len(empty_time):
        raise LogError(
            f"{path} line {line[empty_time[0]]}, column {TIME_HEADER!r}: empty time cell"
        )
    time = _floats(cells[:, :1], line, [0], header, path)[:, 0]
    samples = {}
    n_samples = np.zeros(len(lines), dtype=np.int64)
    for kind, cols in header.fields.items():
        sub = cells[:, cols]
        filled = sub != ""
        some, full = filled.any(axis=1), filled.all(axis=1)
        partial = np.flatnonzero(some & ~full)
        if len(partial):
            r = int(partial[0])
            missing = [header.names[c] for c, ok in zip(cols, filled[r]) if not ok]
            raise LogError(
                f"{path} line {line[r]}, column {missing[0]!r}: stream {kind!r} is incomplete "
                f"(empty: {', '.join(missing)}); fill every column of a stream's sample or none"
            )
        rows = np.flatnonzero(some)
        values = _floats(sub[rows], line[rows], cols, header, path)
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


def _floats(
    cells: np.ndarray, line: np.ndarray, cols: list[int], header: _Header, path: str | Path
) -> np.ndarray:
    """``cells`` (m, k) of strings as float64; a bad cell is reported with its line and column."""
    try:
        return cells.astype(np.float64)
    except ValueError:
        pass
    for r, row in enumerate(cells):
        for c, cell in zip(cols, row):
            try:
                float(cell)
            except ValueError:
                raise LogError(
                    f"{path} line {line[r]}, column {header.names[c]!r}: cannot read {cell!r} as "
                    f"a number"
                ) from None
    # Not reached (astype and float() share the parser); a LogError rather than a raw traceback.
    raise LogError(f"{path} lines {line[0]}-{line[-1]}: cannot read the numbers")
