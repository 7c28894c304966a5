"""Reading and writing sensor logs: our CSV and HDF5 formats, and dispatch to foreign formats.

* ``read_log(path)`` / ``write_log(log, path)``: whole logs, format chosen by content (reading) or
  extension (writing: ``.csv``, ``.h5``/``.hdf5``);
* ``iter_chunks(path, max_samples)``: one of our files in consecutive time windows, with memory
  bounded by the chunk size; ``iter_log_chunks`` also accepts foreign formats (read whole, sliced);
* ``LogWriter(path, kinds, meta)``: append chunks to a new file;
* ``mapping=``: users' own CSV files, read through a mapping (``mpo_ahrs.readers.csvmap``).

Every read is validated by default (``mpo_ahrs.validate``); problems raise ``LogError`` naming the
file, stream, sample, line and column.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import h5py

from ..log import LogError, SensorLog
from ..validate import Locate, validate_log
from ._shared import mapping_for, window_chunks
from .csvlog import CsvWriter, iter_csv_chunks, looks_like_ours, read_csv
from .h5log import H5Writer, is_ours, iter_h5_chunks, read_h5

__all__ = [
    "read_log",
    "write_log",
    "iter_chunks",
    "iter_log_chunks",
    "LogWriter",
    "detect_format",
    "SUPPORTED_FORMATS",
]

SUPPORTED_FORMATS = (
    "mpo-ahrs CSV (first line 'time [s],...', optionally after '# key: value' lines); "
    "mpo-ahrs HDF5 (root attribute format='mpo-ahrs-log'); "
    "and the foreign formats of mpo_ahrs.readers.read_foreign"
)
_H5_SUFFIXES = (".h5", ".hdf5")


def detect_format(path: str | Path) -> Literal["csv", "h5", "foreign"]:
    """Which reader reads ``path``, by content: a foreign ``.csv`` or ``.h5`` gives ``foreign``.

    Raises ``LogError`` for a missing, empty or unreadable file.
    """
    p = Path(path)
    if not p.is_file():
        raise LogError(f"{path}: no such file" if not p.exists() else f"{path}: not a file")
    if p.stat().st_size == 0:
        raise LogError(f"{path}: the file is empty")
    if h5py.is_hdf5(p) or p.suffix.lower() in _H5_SUFFIXES:
        # A truncated or non-HDF5 '.h5' file raises a LogError here, naming the file.
        return "h5" if is_ours(p) else "foreign"
    if mapping_for(p) is not None:
        return "foreign"  # a user's CSV, whatever its header: its mapping says how to read it
    try:
        return "csv" if looks_like_ours(p) else "foreign"
    except OSError as err:
        raise LogError(f"{path}: cannot read the file: {err}") from err


def read_log(
    path: str | Path | None,
    *,
    validate: bool = True,
    max_gap_s: float | None = None,
    required: Sequence[str] = ("imu",),
    mapping: str | Path | dict[str, Any] | None = None,
) -> SensorLog:
    """Read a whole log of any supported format, validated by default.

    The format is recognised from the file's content: the project's CSV and HDF5 logs, users'
    CSV files through a mapping, and the foreign formats of ``mpo_ahrs.readers`` (PX4 ULog,
    ArduPilot DataFlash, ROS bags, NMEA, ...). Units and frames are converted to the project's.

    Args:
        path: The log file; None when ``mapping`` names every file.
        validate: Check the units, rates, gaps and values, naming the file, line or sample of
            each problem.
        max_gap_s: The largest gap between timestamps to accept (default: the validator's
            rule); pass it for logs with genuine outages.
        required: The stream kinds that must be present and non-empty (``()`` for, e.g., an
            estimator's output without IMU).
        mapping: Read users' CSV files as this mapping (a TOML file or a dict) describes;
            ``path`` is then the data file of the streams whose table names none.

    Returns:
        The log, in SI units, body frame FRD, navigation frame NED.

    Raises:
        LogError: The file cannot be read, or fails validation; the message names the file and
            the line, column or sample.
    """
    if mapping is None:
        if path is None:
            raise LogError("no log given: pass a file (or a mapping that names the files)")
        fmt = detect_format(path)
        if fmt == "csv":
            return read_csv(path, validate=validate, max_gap_s=max_gap_s, required=required)
        if fmt == "h5":
            return read_h5(path, validate=validate, max_gap_s=max_gap_s, required=required)
    log, locate, source = _read_foreign(path, mapping)
    if not validate:
        return log
    return validate_log(log, source, locate, max_gap_s=max_gap_s, required=required)


def write_log(log: SensorLog, path: str | Path) -> None:
    """Write a log in the project's format; read back, it is bit for bit the same.

    Args:
        log: The log to write.
        path: The file: CSV for ``.csv``, HDF5 for ``.h5`` or ``.hdf5``; SI units.

    Raises:
        LogError: An unknown extension, a file that cannot be created, or streams whose
            timestamps do not strictly increase.
    """
    with LogWriter(path, list(log.streams), log.meta) as writer:
        writer.append(log)


def iter_chunks(
    path: str | Path,
    max_samples: int = 1_000_000,
    *,
    validate: bool = True,
    max_gap_s: float | None = None,
    required: Sequence[str] = ("imu",),
) -> Iterator[SensorLog]:
    """Yield one of our logs (CSV or HDF5) in consecutive time windows [t0, t1).

    Each chunk holds at most ``max_samples`` samples over all streams (more only if more samples
    than that share one timestamp) and every stream of the file, possibly empty; the first chunk
    alone carries ``meta``. Fed chunk after chunk, a consumer sees every sample exactly once, in
    time order. Memory is bounded by the chunk size. With ``validate``, each chunk and each
    boundary is checked (global sample indices in messages).
    """
    fmt = detect_format(path)
    if fmt == "foreign":
        raise LogError(
            f"{path}: not an mpo-ahrs CSV or HDF5 log; iter_chunks streams only those "
            f"(use iter_log_chunks for foreign formats, which reads them whole)"
        )
    reader = iter_csv_chunks if fmt == "csv" else iter_h5_chunks
    return reader(path, max_samples, validate=validate, max_gap_s=max_gap_s, required=required)


def iter_log_chunks(
    path: str | Path | None,
    max_samples: int = 1_000_000,
    *,
    validate: bool = True,
    max_gap_s: float | None = None,
    required: Sequence[str] = ("imu",),
    mapping: str | Path | dict[str, Any] | None = None,
) -> Iterator[SensorLog]:
    """Like ``iter_chunks``, for every supported format: foreign logs (and files read through a
    ``mapping``, see ``read_log``) are read whole and sliced."""
    if mapping is None and path is not None and detect_format(path) != "foreign":
        return iter_chunks(
            path, max_samples, validate=validate, max_gap_s=max_gap_s, required=required
        )
    log = read_log(path, validate=validate, max_gap_s=max_gap_s, required=required, mapping=mapping)
    return window_chunks({k: (s.t, s.data) for k, s in log.streams.items()}, log.meta, max_samples)


class LogWriter:
    """Write a log chunk by chunk: ``with LogWriter(path, kinds, meta) as w: w.append(chunk)``.

    The format follows the extension (``.csv``; ``.h5``/``.hdf5``). ``kinds`` are the stream kinds
    the file holds; each ``append`` adds the chunk's samples after the previous ones (HDF5:
    resizable datasets; CSV: the chunk's streams merged into rows). Chunks should be consecutive
    time windows, as ``iter_chunks`` yields them; the writer never reorders.
    """

    def __init__(self, path: str | Path, kinds: Sequence[str], meta: dict[str, Any]) -> None:
        suffix = Path(path).suffix.lower()
        if suffix == ".csv":
            self._writer: CsvWriter | H5Writer = CsvWriter(path, kinds, meta)
        elif suffix in _H5_SUFFIXES:
            self._writer = H5Writer(path, kinds, meta)
        else:
            raise LogError(
                f"{path}: cannot choose a format from the extension {suffix!r}; use .csv "
                f"(for people) or .h5/.hdf5 (for long logs)"
            )

    def append(self, chunk: SensorLog) -> None:
        self._writer.append(chunk)

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _read_foreign(
    path: str | Path | None, mapping: str | Path | dict[str, Any] | None
) -> tuple[SensorLog, Locate | None, str]:
    """The log, where its samples are in its files (or ``None``), and its name for messages:
    users' CSV files through a mapping, else ``mpo_ahrs.readers.read_foreign`` (imported lazily:
    heavy dependencies)."""
    if mapping is not None or mapping_for(path) is not None:
        from ..readers._common import parser_guard
        from ..readers.csvmap import read_mapped

        with parser_guard(path if mapping is None or isinstance(mapping, dict) else mapping, "mapped CSV"):
            return read_mapped(path, mapping)
    try:
        from ..readers import read_foreign
    except ImportError as err:
        raise LogError(
            f"{path}: format not recognised: not an mpo-ahrs log, and no foreign-format reader is "
            f"available ({err}). Supported formats: {SUPPORTED_FORMATS}"
        ) from err
    try:
        return read_foreign(path), None, str(path)
    except LogError as err:
        raise LogError(
            f"{path}: format not recognised: not an mpo-ahrs log, and the foreign-format reader "
            f"says: {err}. Supported formats: {SUPPORTED_FORMATS}"
        ) from err
