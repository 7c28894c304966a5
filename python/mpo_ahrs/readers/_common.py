"""Shared helpers of the foreign-format readers: error wrapping, stream validation, held values."""

from __future__ import annotations

import contextlib
import functools
import io
import warnings
from pathlib import Path
from typing import TypeVar
from collections.abc import Callable, Iterator

import numpy as np

from ..log import STREAMS, UNITS, LogError, SensorLog

F = TypeVar("F", bound=Callable)

#: 1 gauss = 100 microtesla.
UT_PER_GAUSS = UNITS["uT"]["G"]


class DuplicateSamplesWarning(UserWarning):
    """A reader removed exact duplicate samples (same timestamp, same values: a message logged
    twice); the warning names the file, the stream and the count, ``meta["duplicates_dropped"]``
    holds the count per stream."""


def fail(path: str | Path, message: str) -> LogError:
    """A ``LogError`` whose message starts with the file name."""
    return LogError(f"{path}: {message}")


@contextlib.contextmanager
def parser_guard(path: str | Path, fmt: str) -> Iterator[None]:
    """Turn any exception of a third-party parser into a ``LogError`` naming the file and format.

    Parsers of untrusted bytes fail in many ways (struct.error, KeyError, UnicodeDecodeError,
    MemoryError...); callers only need to know the file is unreadable and why. Chatter the
    parsers print on stdout (pyulog reports corruption that way) is swallowed.
    """
    try:
        # Garbage input converts to inf/NaN, which add_stream then reports: no numpy warnings.
        with contextlib.redirect_stdout(io.StringIO()), np.errstate(over="ignore", invalid="ignore"):
            yield
    except LogError:
        raise
    except ImportError as e:
        raise fail(path, f"reading {fmt} needs the optional package {e.name!r} (pip install it)") from e
    except Exception as e:  # noqa: BLE001 - see docstring
        raise fail(path, f"cannot be read as {fmt}: {type(e).__name__}: {e}") from e


def guarded(fmt: str) -> Callable[[F], F]:
    """Decorator: run a reader ``f(path, ...)`` inside ``parser_guard(path, fmt)``."""

    def wrap(f: F) -> F:
        @functools.wraps(f)
        def inner(path: str | Path, *args, **kwargs):
            with parser_guard(path, fmt):
                return f(path, *args, **kwargs)

        return inner  # type: ignore[return-value]

    return wrap


def check_file(path: str | Path) -> Path:
    """The path as a ``Path``, after checking it is a readable, non-empty regular file."""
    p = Path(path)
    if not p.exists():
        raise fail(p, "no such file")
    if not p.is_file():
        raise fail(p, "not a regular file")
    if p.stat().st_size == 0:
        raise fail(p, "the file is empty")
    return p


_AXIS_LETTERS = {"F": (0, 1.0), "B": (0, -1.0), "R": (1, 1.0), "L": (1, -1.0), "D": (2, 1.0), "U": (2, -1.0)}


def axis_map(code: str) -> np.ndarray:
    """The matrix ``M`` with ``v_FRD = M v_sensor`` for a sensor whose x, y, z axes point the
    directions of the three letters of ``code`` (F/B forward/back, R/L right/left, D/U down/up):
    ``"FRD"`` is the identity, ``"FLU"`` gives ``(x, −y, −z)``. One of the 24 proper rotations;
    anything else (a repeated axis, a mirror image) raises ``LogError``."""
    code = code.upper()
    if len(code) != 3 or any(c not in _AXIS_LETTERS for c in code):
        raise LogError(f"axes {code!r}: three letters of F/B, R/L, D/U expected, e.g. 'FLU'")
    m = np.zeros((3, 3))
    for i, c in enumerate(code):
        row, sign = _AXIS_LETTERS[c]
        m[row, i] = sign
    if not np.isclose(np.linalg.det(m), 1.0):
        raise LogError(f"axes {code!r}: not a right-handed frame (a repeated axis or a mirror image)")
    return m


def remap_axes(log: SensorLog, axes: str) -> SensorLog:
    """The log re-expressed in the FRD body frame, for sensor axes pointing as ``axes`` says
    (see ``axis_map``); see ``rotate_to_body``."""
    return rotate_to_body(log, axis_map(axes), f"sensor {axes.upper()} mapped to FRD")


def rotate_to_body(log: SensorLog, mount: np.ndarray, description: str) -> SensorLog:
    """The log re-expressed in the body frame of a sensor mounted with rotation ``mount``
    (``v_b = mount v_s``, a proper rotation matrix): vectors ``v_b = M v_s``; attitudes
    ``q_b^n = q_s^n ⊗ q(C_b^s)``, ``C_b^s = M^T``. Streams without a sensor frame (GPS) are
    unchanged; ``meta["axes"]`` records ``description``."""
    from ..rotations import dcm_to_quat, quat_multiply, quat_normalize

    m = np.asarray(mount, dtype=float)
    out = SensorLog(meta={**log.meta, "axes": description})
    q_sb = dcm_to_quat(m.T)
    for kind, s in log.streams.items():
        d = s.data.copy()
        if kind == "imu":
            d[:, :3], d[:, 3:] = d[:, :3] @ m.T, d[:, 3:] @ m.T
        elif kind == "mag":
            d = d @ m.T
        elif kind in ("ref", "est"):
            d[:, :4] = quat_normalize(quat_multiply(d[:, :4], q_sb))
            if kind == "est":
                d[:, 4:] = d[:, 4:] @ m.T
        out.add(kind, s.t, d)
    return out


def course_velocity(speed: np.ndarray, course_rad: np.ndarray, vel_d: np.ndarray | float = 0.0) -> np.ndarray:
    """GPS ``vel_n, vel_e, vel_d`` (n, 3) from the speed and course over ground (rad from north,
    clockwise) a receiver reports, and the down velocity where it gives one."""
    speed = np.asarray(speed, dtype=float)
    return np.column_stack([speed * np.cos(course_rad), speed * np.sin(course_rad),
                            np.broadcast_to(vel_d, speed.shape)])


def changed_rows(values: np.ndarray) -> np.ndarray:
    """Boolean mask: True for the first row and every row that differs from the previous one.

    Loggers that sample a slow sensor at a fast rate repeat its last value (held values); the
    rows where the value changes are the real new measurements.
    """
    v = np.asarray(values)
    v = v.reshape(len(v), -1)
    mask = np.ones(len(v), dtype=bool)
    if len(v) > 1:
        # NaN != NaN would mark held NaNs as new: compare with NaNs made equal.
        a, b = v[1:], v[:-1]
        same = (a == b) | (np.isnan(a) & np.isnan(b)) if v.dtype.kind == "f" else a == b
        mask[1:] = ~np.all(same, axis=1)
    return mask


def add_stream(
    log: SensorLog, kind: str, t: np.ndarray, data: np.ndarray, path: str | Path, source: str
) -> None:
    """Validate a converted stream and add it to ``log``.

    Exact duplicates (same timestamp, same values: a message logged twice) are removed, counted in
    ``log.meta["duplicates_dropped"]`` and reported by a ``DuplicateSamplesWarning`` naming the
    file, the stream, its source and the count. Anything else that breaks the model's contract raises
    a ``LogError`` naming the file, the stream, its source in the file and the sample: non-finite
    values, and timestamps that do not increase (a clock jump backwards, or two different
    samples with one timestamp).
    """
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    data = np.asarray(data, dtype=np.float64).reshape(len(t), len(STREAMS[kind]))
    where = f"stream {kind!r} (from {source})"
    if len(t) == 0:
        raise fail(path, f"{where} has no samples")
    bad = ~np.isfinite(t) | ~np.all(np.isfinite(data), axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise fail(path, f"{where}: non-finite value at sample {i} (t={t[i]!r}, {data[i].tolist()})")
    dup = np.zeros(len(t), dtype=bool)
    dup[1:] = (t[1:] == t[:-1]) & np.all(data[1:] == data[:-1], axis=1)
    if dup.any():
        n, first = int(dup.sum()), int(np.flatnonzero(dup)[0])
        warnings.warn(f"{path}: {where}: {n} exact duplicate sample(s) removed (same time and values as the "
                      f"sample before; the first is sample {first}, t={t[first]:.6f} s); counted in "
                      f"meta['duplicates_dropped']", DuplicateSamplesWarning, stacklevel=2)
        t, data = t[~dup], data[~dup]
        counts = log.meta.setdefault("duplicates_dropped", {})
        counts[kind] = counts.get(kind, 0) + n
    dt = np.diff(t)
    if (dt <= 0).any():
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        what = "a clock jump backwards" if dt[i - 1] < 0 else "two different samples at one time"
        raise fail(
            path,
            f"{where}: timestamp of sample {i} (t={t[i]:.6f} s) is not after sample {i - 1} "
            f"(t={t[i - 1]:.6f} s): {what}",
        )
    log.add(kind, t, data)
