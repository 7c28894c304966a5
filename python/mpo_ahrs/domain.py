"""Whether a log's motion stays inside the Euler-angle filters' domain, and what the command line
does when it does not.

The Euler-angle EKF and MPO integrate roll, pitch and yaw: their kinematics divide by cos(pitch),
so near ±90° pitch the gyro noise and bias enter the roll and yaw rates multiplied by sec(pitch)
(5.8 at 80°) and the linearisation degrades until, within 0.06° of ±90°, the core saturates the
rates (flag ``PITCH_SATURATED``). The error-state filters (ESKF, ESMPO) carry a quaternion and
follow every attitude. A log leaves the Euler domain when a sample is flagged, or when the
estimated pitch goes beyond ``EULER_PITCH_LIMIT_DEG``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import _core
from .rotations import quat_to_euler

__all__ = ["EULER_PITCH_LIMIT_DEG", "ALL_ATTITUDE", "DomainCheck", "check_pitch", "check_file", "advice"]

#: Pitch (deg) beyond which an Euler-angle filter's estimate is outside its domain.
EULER_PITCH_LIMIT_DEG = 80.0

#: Each Euler-angle filter's all-attitude (error-state) counterpart.
ALL_ATTITUDE = {"ekf": "eskf", "mpo": "esmpo"}


@dataclass
class DomainCheck:
    """Samples of an Euler filter's estimate beyond the pitch limit or flagged ``PITCH_SATURATED``
    (``outside``), out of ``samples``; ``first_t`` (s) the first of them; ``max_pitch_deg`` the
    largest estimated |pitch|."""

    estimator: str
    samples: int
    outside: int
    first_t: float | None
    max_pitch_deg: float

    @property
    def left(self) -> bool:
        return self.outside > 0


def check_pitch(estimator: str, t: np.ndarray, pitch: np.ndarray, saturated: int = 0) -> DomainCheck:
    """The domain check of an estimate's pitch (rad) at times ``t`` (s); ``saturated``: the run's
    ``PITCH_SATURATED`` count (those samples lie beyond the limit too: the band is 0.06° wide)."""
    idx = np.flatnonzero(np.abs(pitch) > np.radians(EULER_PITCH_LIMIT_DEG))
    return DomainCheck(estimator, len(t), max(len(idx), saturated), float(t[idx[0]]) if len(idx) else None,
                       float(np.degrees(np.max(np.abs(pitch)))) if len(pitch) else 0.0)


def check_file(estimator: str, path: str | Path, saturated: int = 0, chunk_samples: int = 1_000_000
               ) -> tuple[DomainCheck, dict[str, Any]]:
    """The domain check of an estimate file written by ``estimate_file``, read chunk by chunk, and
    the file's metadata (the input log's); ``saturated``: its run's ``PITCH_SATURATED`` count (the
    file holds no flags)."""
    from .io import iter_log_chunks

    samples, outside, first, top, meta = 0, 0, None, 0.0, {}
    # Our own output, just written: read as it is (its gaps are the input's, accepted already).
    for chunk in iter_log_chunks(path, max_samples=chunk_samples, validate=False, required=("est",)):
        meta = meta or dict(chunk.meta)
        if "est" not in chunk:
            continue
        est = chunk["est"]
        c = check_pitch(estimator, est.t, quat_to_euler(est.data[:, :4])[1])
        samples += c.samples
        outside += c.outside
        top = max(top, c.max_pitch_deg)
        if first is None:
            first = c.first_t
    return DomainCheck(estimator, samples, max(outside, saturated), first, top), meta


def advice(check: DomainCheck, meta: Mapping[str, Any], chosen: bool, beside: bool = False
           ) -> tuple[str | None, str | None]:
    """What to do about a check: ``(use, message)``. The error-state counterpart ``use`` replaces
    the Euler filter (or runs ``beside`` it, where results are compared) when the user did not
    choose the estimator (``chosen`` False) and the log's vehicle kind may point up (unknown,
    hand-held: ``_core.vehicle_kind``; a car's or an aircraft's presets are tuned for the Euler
    filters, whose attitudes stay far from ±90°); otherwise it is recommended. ``(None, None)``
    inside the domain."""
    if not check.left or check.estimator not in ALL_ATTITUDE:
        return None, None
    other = ALL_ATTITUDE[check.estimator]
    first = "" if check.first_t is None else f"first at {check.first_t:.2f} s, "
    what = (f"{check.estimator}: pitch beyond ±{EULER_PITCH_LIMIT_DEG:g}° on {check.outside} of {check.samples} "
            f"samples ({first}up to {check.max_pitch_deg:.1f}°), outside the Euler-angle filters' domain")
    if not chosen and _core.vehicle_kind(meta.get("vehicle", "unknown"))["points_up"]:
        if beside:
            return other, f"{what}: also running {other}, the all-attitude error-state filter"
        return other, f"{what}: using {other}, the all-attitude error-state filter, instead " \
                      f"(--estimator {check.estimator} keeps the Euler-angle one)"
    return None, f"{what}: --estimator {other} (the all-attitude error-state filter) follows every attitude"
