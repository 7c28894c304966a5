"""Helpers shared by the log formats.

``window_chunks`` cuts multi-rate streams into consecutive time windows without loading them
whole, for the HDF5 reader (sources are h5py datasets, read slice by slice) and for in-memory logs
of foreign formats (numpy arrays): both support ``len`` and slicing. ``meta_json`` for writers;
``mapping_for``, the mapping file beside a user's CSV.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..log import LogError, SensorLog, Stream


class Sliceable(Protocol):
    def __len__(self) -> int: ...
    def __getitem__(self, index: slice) -> Any: ...


def window_chunks(
    sources: Mapping[str, tuple[Sliceable, Sliceable]],
    meta: dict[str, Any],
    max_samples: int,
) -> Iterator[SensorLog]:
    """Yield ``SensorLog`` chunks, each the samples of every stream in a time window [t0, t1).

    ``sources`` maps a stream kind to its ``(t, data)`` (length n, and n rows). The windows are
    consecutive, so a consumer sees every sample exactly once and in time order; each chunk holds at
    most ``max_samples`` samples in total (more only when more streams than that share one
    timestamp), every stream of ``sources`` (possibly empty), and the first chunk alone carries
    ``meta``. At most ``max_samples`` timestamps per stream are held in memory besides the chunk.

    Streams are assumed time-ordered; if one is not (validation off), each of its samples is still
    delivered exactly once, in file order, but the windows no longer separate the streams cleanly.
    """
    if max_samples < 1:
        raise ValueError(f"max_samples must be at least 1, got {max_samples}")
    size = {kind: len(t) for kind, (t, _) in sources.items()}
    pos = dict.fromkeys(sources, 0)
    # The next timestamps of each stream (up to max_samples from pos), kept between chunks.
    head = {kind: np.empty(0) for kind in sources}
    first = True
    while first or any(pos[k] < size[k] for k in sources):
        for kind, (t, _) in sources.items():
            want = min(size[kind], pos[kind] + max_samples)
            have = pos[kind] + len(head[kind])
            if want > have:
                head[kind] = np.concatenate(
                    (head[kind], np.asarray(t[have:want], dtype=np.float64))
                )
        take = _window_counts(head, size, pos, max_samples)
        streams = {}
        for kind, (_, data) in sources.items():
            n = take[kind]
            streams[kind] = Stream(kind, head[kind][:n], data[pos[kind] : pos[kind] + n])
            head[kind] = head[kind][n:]
            pos[kind] += n
        yield SensorLog(streams, dict(meta) if first else {})
        first = False


def _window_counts(
    head: dict[str, np.ndarray], size: dict[str, int], pos: dict[str, int], max_samples: int
) -> dict[str, int]:
    """How many samples of each stream the next window [t0, t1) takes."""
    remaining = sum(size[k] - pos[k] for k in head)
    if remaining <= max_samples:
        return {k: len(h) for k, h in head.items()}  # the heads hold everything left
    candidates = np.concatenate(list(head.values()))
    # Fewer than max_samples samples are earlier than the (max_samples+1)-th smallest timestamp.
    t1 = (
        np.partition(candidates, max_samples)[max_samples]
        if len(candidates) > max_samples
        else np.inf
    )
    for kind, h in head.items():
        if pos[kind] + len(h) < size[kind]:
            # Samples beyond this head are later than its last one, so the window must end there.
            t1 = min(t1, h[-1])
    take = {k: _first_at_or_after(h, t1) for k, h in head.items()}
    if sum(take.values()) == 0:
        # Only when max_samples is smaller than the number of streams sharing the earliest time:
        # take that one timestamp.
        earliest = min(h[0] for h in head.values() if len(h))
        take = {k: int(len(h) > 0 and h[0] == earliest) for k, h in head.items()}
    return take


def _first_at_or_after(t: np.ndarray, t1: float) -> int:
    later = np.flatnonzero(t >= t1)
    return int(later[0]) if len(later) else len(t)


def meta_json(meta: dict[str, Any], path: str | Path) -> str:
    """``meta`` as JSON, or a ``LogError`` saying which value is not serialisable."""
    try:
        return json.dumps(meta)
    except (TypeError, ValueError) as err:
        raise LogError(
            f"{path}: meta must be JSON-serialisable (str, numbers, lists, dicts): {err}"
        ) from err


MAPPING_SUFFIXES = (".mapping.toml", ".mapping.json")


def mapping_for(path: str | Path) -> Path | None:
    """The mapping file beside a CSV (``data.csv`` -> ``data.mapping.toml`` or ``.json``), if any."""
    p = Path(path)
    for suffix in MAPPING_SUFFIXES:
        m = p.with_name(p.stem + suffix)
        if m.is_file():
            return m
    return None
