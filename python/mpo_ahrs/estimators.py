"""The estimators as Python classes: :class:`Ekf`, :class:`Mpo`, :class:`Eskf`, :class:`Esmpo`.

Each wraps its class in the compiled core (``mpo_ahrs._core``), which does all the estimation;
this layer only converts what a caller passes (numpy arrays of any real dtype or memory order,
lists, tuples) to the float64 row-major arrays the core reads, and checks the units with the
checks of :mod:`mpo_ahrs.validate` (accelerometer in g, gyroscope in deg/s, magnetometer in
gauss or nT, GPS degrees x 1e7...), so that wrong units raise instead of giving a wrong attitude.

Conventions: inputs and outputs in SI units; body frame FRD, navigation frame NED; quaternions
Hamilton, scalar first, body-to-NED; Euler angles Z-Y-X ``(roll, pitch, yaw)`` in rad with roll
and yaw in (−π, π] and pitch in [−π/2, π/2].

Batch and streaming give the same result: ``process(t_imu, imu, t_mag, mag, t_gps, gps)``
equals the streaming calls made in time order, with, at equal timestamps, the IMU sample first,
then the magnetometer, then the GPS, and ``output()`` read once per IMU sample, after the last
sample at or before its time and before any later one (:func:`stream_order` gives that order).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _core
from .log import SensorLog
from .validate import ChunkValidator

__all__ = ["Ekf", "Mpo", "Eskf", "Esmpo", "Estimator", "FLAGS", "stream_order"]

#: Status flag bits of the ``flags`` output, by name.
FLAGS: dict[str, int] = dict(_core.FLAGS)

#: Streamed samples are checked in windows of this many samples of a stream: enough intervals for
#: the checks that judge a stream's rate and the gyroscope against the magnetometer, at a
#: negligible cost per sample. The first window is shorter (``CHECK_FIRST``), so that a wrong unit
#: is caught within the first seconds, yet long enough that the median magnitudes the checks judge
#: are not those of a few odd samples (a start in free fall, a sensor's first zero readings).
CHECK_WINDOW = 1000
CHECK_FIRST = 200

_WIDTHS = {"imu": 6, "mag": 3, "gps": 6}


def _array(name: str, value: ArrayLike, shape: tuple[int | None, ...]) -> NDArray[np.float64]:
    """``value`` as a C-contiguous float64 array of ``shape`` (None: any length), or TypeError /
    ValueError naming the argument."""
    a = np.asarray(value)
    if a.dtype.kind not in "fiu":
        raise TypeError(f"{name} must hold real numbers, got an array of dtype {a.dtype}")
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    return np.ascontiguousarray(a, dtype=np.float64)


def _triple(name: str, value: ArrayLike) -> tuple[float, float, float]:
    if isinstance(value, (str, bytes)):
        raise TypeError(f"{name} must be 3 numbers, got {value!r}")
    try:
        x, y, z = (float(v) for v in value)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be 3 numbers, got {value!r}") from None
    return x, y, z


class Estimator:
    """Shared batch and streaming interface of the four estimators.

    ``Estimator(**settings)``: keyword settings in SI units (rad, rad/s, m/s^2, m/s, s), listed by
    ``setting_names()``; an unknown or invalid one raises ``ValueError`` naming it.
    ``check_units`` (default True) runs the unit checks of :mod:`mpo_ahrs.validate` on every
    input; pass False only for input already validated (e.g. read by :func:`mpo_ahrs.read_log`).
    """

    _CORE: ClassVar[type]
    name: ClassVar[str]

    def __init__(self, *, check_units: bool = True, **settings: Any) -> None:
        self._core = self._CORE(**settings)
        self._validator = ChunkValidator(f"{type(self).__name__} input", max_gap_s=math.inf, required=()) \
            if check_units else None
        self._pending: dict[str, tuple[list[float], list[tuple[float, ...]]]] = {k: ([], []) for k in _WIDTHS}
        self._checked: set[str] = set()  # streams whose first window has been checked

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self.settings().items())})"

    @classmethod
    def setting_names(cls) -> list[str]:
        """Names of the keyword settings."""
        return list(cls._CORE.setting_names())

    def settings(self) -> dict[str, Any]:
        """The settings in force (defaults and the ones passed)."""
        return dict(self._core.settings())

    def stats(self) -> dict[str, Any]:
        """Estimator-specific counters (the MPOs: gain computations and failures)."""
        return dict(self._core.stats())

    def calibration(self) -> dict[str, Any]:
        """The magnetometer's verdict against the GPS course and the state of its online
        calibration (where the course is a heading): ``trust`` ("unproven", "trusted",
        "distrusted") and ``disagreement_rms`` (rad, None before a comparison); ``online``
        (whether the online calibration runs, setting ``online_harmonic``), ``stage`` ("off",
        "collecting", "level": the level field model learned, "harmonic": its harmonic deviation
        too), ``published`` (its heading replaces the configured one), ``fixes`` (course fixes
        learned from), ``turns`` (full turns of the course seen), ``sectors`` of
        ``sectors_total`` 30° sectors occupied and ``largest_gap_deg``, ``level_field``
        (``field`` north/east and ``offset`` forward/right, in the magnetometer's unit, or None)
        and ``harmonic`` (``[A, B, C, D, E]`` rad, or None)."""
        return dict(self._core.calibration())

    # --------------------------------------------------------------------------------- batch

    def process(
        self,
        t_imu: ArrayLike,
        imu: ArrayLike,
        t_mag: ArrayLike | None = None,
        mag: ArrayLike | None = None,
        t_gps: ArrayLike | None = None,
        gps: ArrayLike | None = None,
    ) -> dict[str, NDArray[Any]]:
        """Estimate over a chunk of samples; the state carries over to the next call.

        ``t_imu`` (n,) s; ``imu`` (n, 6): gyroscope rad/s (the mean rate over the interval ending
        at the sample) then specific force m/s^2, body frame; ``t_mag``/``mag`` (m, 3) uT (any
        consistent unit of about Earth's field strength); ``t_gps``/``gps`` (k, 6): latitude deg,
        longitude deg, altitude m, velocity north, east, down m/s. Timestamps strictly increase
        per stream (across calls too).

        Returns one row per IMU sample: ``quat`` (n, 4) body-to-NED, ``euler`` (n, 3) rad,
        ``gyro_bias`` (n, 3) rad/s, ``sigma`` (n, 3) rad (one-sigma of roll, pitch, yaw),
        ``flags`` (n,) uint32 (bits of :data:`FLAGS`).
        """
        streams = {"imu": (_array("t_imu", t_imu, (None,)), _array("imu", imu, (None, 6)))}
        for kind, t, v in (("mag", t_mag, mag), ("gps", t_gps, gps)):
            if (t is None) != (v is None):
                raise TypeError(f"give t_{kind} and {kind} together")
            if t is not None:
                streams[kind] = (_array(f"t_{kind}", t, (None,)), _array(kind, v, (None, _WIDTHS[kind])))
        for kind, (t, v) in streams.items():
            if len(t) != len(v):
                raise ValueError(f"t_{kind} has {len(t)} timestamps but {kind} has {len(v)} rows")
        if self._validator is not None:
            self._check_pending()
            chunk = SensorLog()
            for kind, (t, v) in streams.items():
                chunk.add(kind, t, v)
            self._validator.check(chunk)
        kw = {f"{p}{kind}": a for kind, (t, v) in streams.items() if kind != "imu" for p, a in (("t_", t), ("", v))}
        return dict(self._core.process(*streams["imu"], **kw))

    # ----------------------------------------------------------------------------- streaming

    def update_imu(self, t: float, gyro: ArrayLike, accel: ArrayLike) -> None:
        """One IMU sample at ``t`` (s): ``gyro`` (3,) rad/s, the mean rate over the interval
        ending at ``t``; ``accel`` (3,) specific force, m/s^2."""
        g, a = _triple("gyro", gyro), _triple("accel", accel)
        self._queue("imu", t, g + a)
        self._core.update_imu(float(t), g, a)

    def update_mag(self, t: float, mag: ArrayLike) -> None:
        """One magnetometer sample at ``t`` (s), body frame, uT."""
        m = _triple("mag", mag)
        self._queue("mag", t, m)
        self._core.update_mag(float(t), m)

    def update_gps(self, t: float, lla: ArrayLike, vel_ned: ArrayLike) -> None:
        """One GPS fix at ``t`` (s): ``lla`` latitude deg, longitude deg, altitude m;
        ``vel_ned`` (3,) m/s."""
        p, v = _triple("lla", lla), _triple("vel_ned", vel_ned)
        self._queue("gps", t, p + v)
        self._core.update_gps(float(t), p, v)

    def output(self) -> dict[str, Any]:
        """The current estimate, as one row of :meth:`process`'s result: ``quat`` (4,),
        ``euler`` (3,) rad, ``gyro_bias`` (3,) rad/s, ``sigma`` (3,) rad (numpy float64
        arrays) and ``flags`` (numpy uint32: what happened since the previous call)."""
        o = self._core.output()
        out: dict[str, Any] = {k: np.array(o[k], dtype=np.float64) for k in ("quat", "euler", "gyro_bias", "sigma")}
        out["flags"] = np.uint32(o["flags"])
        return out

    def _queue(self, kind: str, t: float, row: tuple[float, ...]) -> None:
        """Keep a streamed sample for the unit checks, made on the first ``CHECK_FIRST`` samples of
        a stream and then on windows of ``CHECK_WINDOW``."""
        if self._validator is None:
            return
        times, rows = self._pending[kind]
        times.append(float(t))
        rows.append(row)
        if len(times) >= (CHECK_WINDOW if kind in self._checked else CHECK_FIRST):
            self._checked.add(kind)
            self._check_pending()

    def _check_pending(self) -> None:
        assert self._validator is not None
        chunk = SensorLog()
        for kind, (times, rows) in self._pending.items():
            if times:
                chunk.add(kind, np.array(times), np.array(rows))
                times.clear()
                rows.clear()
        if chunk.streams:
            self._validator.check(chunk)


class Ekf(Estimator):
    """Euler-angle extended Kalman filter: roll, pitch, yaw and gyroscope biases, GPS-aided
    levelling and heading. The fastest of the four; for cars and aircraft (pitch within ±90°)."""

    _CORE = _core.PyEkf
    name = "ekf"


class Mpo(Estimator):
    """Kautz-basis Model Predictive Observer on the EKF's state and measurements: its gain
    minimises a predicted error over the horizon ``horizon`` (s) with ``terms`` Kautz functions
    per input; every EKF setting is also one of its weights."""

    _CORE = _core.PyMpo
    name = "mpo"


class Eskf(Estimator):
    """Error-state (multiplicative quaternion) Kalman filter: every attitude, rest detection,
    rejection of accelerations and magnetic disturbances. For anything that can point up or down
    or is moved by hand."""

    _CORE = _core.PyEskf
    name = "eskf"


class Esmpo(Estimator):
    """The ESKF's model and measurements with the Model Predictive Observer's gain (``horizon``
    s, ``terms``, ``alpha`` 1/s, ``q_scale``)."""

    _CORE = _core.PyEsmpo
    name = "esmpo"


def stream_order(
    t_imu: ArrayLike, t_mag: ArrayLike | None = None, t_gps: ArrayLike | None = None
) -> Iterator[tuple[Literal["imu", "mag", "gps", "output"], int]]:
    """The sequence of streaming calls that reproduces ``process``: ``(kind, index)`` pairs,
    ``kind`` "imu", "mag" or "gps" (call ``update_<kind>`` with sample ``index``) or "output"
    (read ``output()``, the row of IMU sample ``index``). Samples in time order; at equal
    timestamps the IMU sample first, then the magnetometer, then the GPS."""
    times: dict[str, Sequence[float]] = {
        "imu": np.asarray(t_imu, dtype=np.float64),
        "mag": np.asarray(t_mag if t_mag is not None else [], dtype=np.float64),
        "gps": np.asarray(t_gps if t_gps is not None else [], dtype=np.float64),
    }
    rank = {"imu": 0, "mag": 1, "gps": 2}
    events = sorted(((float(t), rank[k], k, i) for k, ts in times.items() for i, t in enumerate(ts)))
    pending: int | None = None
    for t, _, kind, i in events:
        if pending is not None and t > float(times["imu"][pending]):
            yield "output", pending
            pending = None
        yield kind, i  # type: ignore[misc]
        if kind == "imu":
            pending = i
    if pending is not None:
        yield "output", pending
