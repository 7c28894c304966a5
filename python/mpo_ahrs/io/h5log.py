"""The binary columnar log format (HDF5), for long logs.

Layout (version 1)::

    /                  attributes: format = "mpo-ahrs-log", version = 1, meta = JSON string
    /<kind>/t          float64 (n,), seconds, chunked and resizable
    /<kind>/data       float64 (n, k), SI units, chunked and resizable;
                       attributes columns, units (as in ``mpo_ahrs.log.STREAMS``)

one group per stream kind present (``imu``, ``mag``, ``gps``, ``ref``, ``est``). Values are stored
exactly (bit-identical float64), always in SI units; there is no compression, so reading costs
little more than the disk.
"""

from __future__ import annotations

import json
from collections.abc import Generator, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..log import STREAMS, LogError, SensorLog, Stream
from ..validate import ChunkValidator, validate_log
from ._shared import meta_json, window_chunks

__all__ = ["FORMAT", "VERSION", "is_ours", "read_h5", "iter_h5_chunks", "H5Writer"]

FORMAT = "mpo-ahrs-log"
VERSION = 1
# Rows per HDF5 chunk: chunks of 0.5-1 MB read at close to disk speed and keep small appends cheap.
T_CHUNK_ROWS = 65536
DATA_CHUNK_ROWS = 16384


def is_ours(path: str | Path) -> bool:
    """Whether ``path`` is HDF5 with our ``format`` attribute (``LogError`` if unreadable)."""
    with _open(path) as f:
        return _attr_str(f.attrs.get("format")) == FORMAT


def read_h5(
    path: str | Path,
    *,
    validate: bool = True,
    max_gap_s: float | None = None,
    required: Sequence[str] = ("imu",),
) -> SensorLog:
    """Read a whole HDF5 log; validated (see ``mpo_ahrs.validate``) unless ``validate`` is false."""
    with _open(path) as f:
        meta, layout = _layout(f, path)
        with _h5_errors(path):
            log = SensorLog({k: Stream(k, t[()], d[()]) for k, (t, d) in layout.items()}, meta)
    if validate:
        validate_log(log, str(path), _locate, max_gap_s=max_gap_s, required=required)
    return log


def iter_h5_chunks(
    path: str | Path,
    max_samples: int = 1_000_000,
    *,
    validate: bool = True,
    max_gap_s: float | None = None,
    required: Sequence[str] = ("imu",),
) -> Iterator[SensorLog]:
    """Yield the log in consecutive time windows of at most ``max_samples`` samples in total.

    Only the current window is read from disk (see ``_shared.window_chunks``); with ``validate``
    each chunk and each boundary between chunks is checked, with global sample indices.
    """
    with _open(path) as f:
        meta, layout = _layout(f, path)
        validator = ChunkValidator(str(path), max_gap_s=max_gap_s, required=required)
        chunks = window_chunks(layout, meta, max_samples)
        while True:
            with _h5_errors(path):
                chunk = next(chunks, None)
            if chunk is None:
                break
            yield validator.check(chunk, _locate) if validate else chunk
        if validate:
            validator.finish()


class H5Writer:
    """Create an HDF5 log with the streams ``kinds`` and append chunks to it (see ``LogWriter``)."""

    def __init__(self, path: str | Path, kinds: Sequence[str], meta: dict[str, Any]) -> None:
        self.path = path
        unknown = [k for k in kinds if k not in STREAMS]
        if unknown:
            raise LogError(f"{path}: unknown stream kinds {unknown}; known: {', '.join(STREAMS)}")
        meta_text = meta_json(meta, path)
        try:
            self._file = h5py.File(path, "w")
        except OSError as err:
            raise LogError(f"{path}: cannot create the HDF5 file: {err}") from err
        self._file.attrs["format"] = FORMAT
        self._file.attrs["version"] = VERSION
        self._file.attrs["meta"] = meta_text
        for kind in (k for k in STREAMS if k in kinds):
            ncol = len(STREAMS[kind])
            group = self._file.create_group(kind)
            group.create_dataset("t", (0,), np.float64, maxshape=(None,), chunks=(T_CHUNK_ROWS,))
            data = group.create_dataset(
                "data", (0, ncol), np.float64, maxshape=(None, ncol), chunks=(DATA_CHUNK_ROWS, ncol)
            )
            data.attrs["columns"] = [name for name, _ in STREAMS[kind]]
            data.attrs["units"] = [unit for _, unit in STREAMS[kind]]

    def append(self, chunk: SensorLog) -> None:
        """Append every stream of ``chunk`` after what was written so far (nothing is reordered)."""
        for kind, stream in chunk.streams.items():
            if kind not in self._file:
                raise LogError(
                    f"{self.path}: the chunk has a {kind!r} stream but the file was created with "
                    f"streams {', '.join(self._file)}; pass every kind to LogWriter(kinds=...)"
                )
            n = len(stream)
            if n == 0:
                continue
            group = self._file[kind]
            start = group["t"].shape[0]
            group["t"].resize((start + n,))
            group["t"][start:] = stream.t
            group["data"].resize(start + n, axis=0)
            group["data"][start:] = stream.data

    def close(self) -> None:
        self._file.close()


def _locate(kind: str, i: int) -> str:
    return f"/{kind}/t[{i}]"


@contextmanager
def _h5_errors(path: str | Path) -> Generator[None, None, None]:
    """Turn h5py's low-level errors (truncated, corrupt files) into ``LogError``s naming it."""
    try:
        yield
    except LogError:
        raise
    except (OSError, KeyError, ValueError, RuntimeError) as err:
        raise LogError(f"{path}: cannot read the HDF5 file (truncated or corrupt?): {err}") from err


@contextmanager
def _open(path: str | Path) -> Generator[h5py.File, None, None]:
    with _h5_errors(path):
        f = h5py.File(path, "r")
    with f:
        yield f


def _attr_str(value: Any) -> str | None:
    return value.decode() if isinstance(value, bytes) else value if isinstance(value, str) else None


def _layout(f: h5py.File, path: str | Path) -> tuple[dict[str, Any], dict[str, tuple[Any, Any]]]:
    """Check the file's structure; return ``meta`` and, per stream kind, ``(t, data)`` datasets."""
    with _h5_errors(path):
        attrs = dict(f.attrs)
        if _attr_str(attrs.get("format")) != FORMAT:
            raise LogError(f"{path}: not an mpo-ahrs log (root attribute format != {FORMAT!r})")
        version = attrs.get("version")
        version = version.item() if isinstance(version, np.generic) else version
        if version != VERSION:
            raise LogError(
                f"{path}: format version {version!r} is not supported (this reader reads version "
                f"{VERSION}); upgrade mpo-ahrs"
            )
        try:
            meta = json.loads(_attr_str(attrs.get("meta")) or "{}")
        except json.JSONDecodeError as err:
            raise LogError(f"{path}: root attribute 'meta' is not valid JSON: {err}") from err
        if not isinstance(meta, dict):
            raise LogError(f"{path}: root attribute 'meta' must be a JSON object, got {meta!r}")
        unknown = [name for name in f if name not in STREAMS]
        if unknown:
            raise LogError(
                f"{path}: unknown groups {unknown}; the format has one group per stream kind "
                f"({', '.join(STREAMS)})"
            )
        layout = {}
        for kind in (k for k in STREAMS if k in f):
            layout[kind] = _stream_datasets(f[kind], kind, path)
    return meta, layout


def _stream_datasets(group: Any, kind: str, path: str | Path) -> tuple[Any, Any]:
    where = f"{path}: stream {kind!r} (group /{kind})"
    if not isinstance(group, h5py.Group) or "t" not in group or "data" not in group:
        raise LogError(f"{where} must be a group holding the datasets 't' and 'data'")
    t, data = group["t"], group["data"]
    columns = [name for name, _ in STREAMS[kind]]
    units = [unit for _, unit in STREAMS[kind]]
    if t.ndim != 1 or data.ndim != 2 or data.shape[1] != len(columns) or len(t) != len(data):
        raise LogError(
            f"{where}: t has shape {t.shape} and data {data.shape}; expected (n,) and "
            f"(n, {len(columns)})"
        )
    for name, expected in (("columns", columns), ("units", units)):
        found = [_attr_str(v) for v in data.attrs.get(name, [])]
        if found != expected:
            raise LogError(f"{where}: data attribute {name!r} is {found}; expected {expected}")
    return t, data
