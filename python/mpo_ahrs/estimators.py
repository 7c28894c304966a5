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

FLAGS: dict[str, int] = dict(_core.FLAGS)
"""Status flag bits of the ``flags`` output, by name (``FLAGS["GPS_REJECTED"]`` is one bit); the
flags are listed with their meaning in the estimators' documentation."""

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
        # A real 1-D array converts to Python numbers in one call (iterating it makes a numpy
        # scalar of each element: the most of a streamed sample's cost).
        fast = isinstance(value, np.ndarray) and value.ndim == 1 and value.dtype.kind in "fiub"
        x, y, z = value.tolist() if fast else value  # type: ignore[union-attr,misc]
        return float(x), float(y), float(z)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be 3 numbers, got {value!r}") from None


def _streams(
    validator: ChunkValidator | None,
    t_imu: ArrayLike,
    imu: ArrayLike,
    t_mag: ArrayLike | None,
    mag: ArrayLike | None,
    t_gps: ArrayLike | None,
    gps: ArrayLike | None,
) -> tuple[tuple[NDArray[np.float64], NDArray[np.float64]], dict[str, NDArray[np.float64]]]:
    """The streams of a chunk as the core's arguments (the IMU arrays, the others by keyword),
    checked by ``validator`` (None: not checked)."""
    streams = {"imu": (_array("t_imu", t_imu, (None,)), _array("imu", imu, (None, 6)))}
    for kind, t, v in (("mag", t_mag, mag), ("gps", t_gps, gps)):
        if (t is None) != (v is None):
            raise TypeError(f"give t_{kind} and {kind} together")
        if t is not None:
            streams[kind] = (_array(f"t_{kind}", t, (None,)), _array(kind, v, (None, _WIDTHS[kind])))
    for kind, (t, v) in streams.items():
        if len(t) != len(v):
            raise ValueError(f"t_{kind} has {len(t)} timestamps but {kind} has {len(v)} rows")
    if validator is not None:
        chunk = SensorLog()
        for kind, (t, v) in streams.items():
            chunk.add(kind, t, v)
        validator.check(chunk)
    kw = {f"{p}{kind}": a for kind, (t, v) in streams.items() if kind != "imu" for p, a in (("t_", t), ("", v))}
    return streams["imu"], kw


def _validator(name: str, check_units: bool) -> ChunkValidator | None:
    return ChunkValidator(f"{name} input", max_gap_s=math.inf, required=()) if check_units else None


class Estimator:
    """Shared batch and streaming interface of the four estimators.

    Batch and streaming give the same result: ``process`` equals the ``update_*`` calls made in
    time order (at equal timestamps the IMU sample first, then the magnetometer, then the GPS)
    with ``output()`` read once per IMU sample; ``stream_order`` gives that order.

    Args:
        check_units: Run the unit checks of ``mpo_ahrs.validate`` on every input (an
            accelerometer in g, a gyroscope in deg/s or a clock in ms raise ``LogError``). Pass
            False only for input already validated, e.g. read by ``read_log``.
        **settings: Keyword settings in SI units (rad, rad/s, m/s^2, m/s, s); ``setting_names()``
            lists them, the estimators' documentation gives each one's unit, default and meaning.

    Raises:
        ValueError: An unknown setting, or a value out of its range, named in the message.
    """

    _CORE: ClassVar[type]
    name: ClassVar[str]

    def __init__(self, *, check_units: bool = True, **settings: Any) -> None:
        self._core = self._CORE(**settings)
        self._check_units = check_units
        self._start_checks()

    def _start_checks(self) -> None:
        """Unit checks from scratch: the samples to come are a stream of their own."""
        self._validator = _validator(type(self).__name__, self._check_units)
        self._pending: dict[str, tuple[list[float], list[tuple[float, ...]]]] = {k: ([], []) for k in _WIDTHS}
        self._checked: set[str] = set()  # streams whose first window has been checked

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self.settings().items())})"

    @classmethod
    def setting_names(cls) -> list[str]:
        """The names of the keyword settings.

        Returns:
            The names, in the order of the estimators' documentation.
        """
        return list(cls._CORE.setting_names())

    def settings(self) -> dict[str, Any]:
        """The settings in force.

        Returns:
            Every setting by name, the defaults and the ones passed.
        """
        return dict(self._core.settings())

    def stats(self) -> dict[str, Any]:
        """Estimator-specific counters.

        Returns:
            The counters by name (the MPOs' gain computations and failures; none for the EKFs).
        """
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
        and ``harmonic`` (``[A, B, C, D, E]`` rad, or None); ``hard_iron``: the hard iron
        learned from the turns where the vehicle kind learns it (setting ``online_hard_iron``,
        else None): ``stage`` ("collecting", "published"), ``samples``, ``turns``, ``sectors``,
        ``largest_gap_deg``, ``relative_sigma`` and once published ``offset`` and ``sigma``
        (body x, y, z), ``norm`` and ``vertical`` of the field it leaves and the fit's ``rms``,
        in the magnetometer's unit."""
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

        Arrays may be numpy arrays of any real dtype or nested sequences. Timestamps strictly
        increase within each stream, across calls too.

        Args:
            t_imu: (n,) IMU timestamps, s.
            imu: (n, 6) gyroscope, rad/s (the mean rate over the interval ending at the sample),
                then specific force, m/s^2; body frame FRD.
            t_mag: (m,) magnetometer timestamps, s; given with ``mag``.
            mag: (m, 3) magnetic field, body frame, µT (or any consistent unit of about Earth's
                field strength).
            t_gps: (k,) GPS timestamps, s; given with ``gps``.
            gps: (k, 6) latitude deg, longitude deg, altitude m, velocity north, east, down m/s.

        Returns:
            One row per IMU sample, by name. ``quat`` (n, 4) body-to-NED, ``euler`` (n, 3) roll,
            pitch, yaw in rad, ``gyro_bias`` (n, 3) rad/s, ``sigma`` (n, 3) one-sigma of roll, pitch
            and yaw in rad, ``flags`` (n,) uint32, bits of ``FLAGS``.

        Raises:
            TypeError: A time array without its values or the reverse, or non-numeric input.
            ValueError: A wrong shape, mismatched lengths, non-finite values or timestamps that
                do not increase.
            LogError: Input in the wrong unit (with ``check_units``).
        """
        if self._validator is not None:
            self._check_pending()
        args, kw = _streams(self._validator, t_imu, imu, t_mag, mag, t_gps, gps)
        return dict(self._core.process(*args, **kw))

    # ----------------------------------------------------------------------------- streaming

    def update_imu(self, t: float, gyro: ArrayLike, accel: ArrayLike) -> None:
        """Feed one IMU sample.

        Args:
            t: Time, s.
            gyro: (3,) angular rate, rad/s: the mean rate over the interval ending at ``t``.
            accel: (3,) specific force, m/s^2.
        """
        g, a = _triple("gyro", gyro), _triple("accel", accel)
        self._queue("imu", t, g + a)
        self._core.update_imu(float(t), g, a)

    def update_mag(self, t: float, mag: ArrayLike) -> None:
        """Feed one magnetometer sample.

        Args:
            t: Time, s.
            mag: (3,) magnetic field, body frame, µT.
        """
        m = _triple("mag", mag)
        self._queue("mag", t, m)
        self._core.update_mag(float(t), m)

    def update_gps(self, t: float, lla: ArrayLike, vel_ned: ArrayLike) -> None:
        """Feed one GPS fix.

        Args:
            t: Time, s.
            lla: Latitude deg, longitude deg, altitude m.
            vel_ned: (3,) velocity north, east, down, m/s.
        """
        p, v = _triple("lla", lla), _triple("vel_ned", vel_ned)
        self._queue("gps", t, p + v)
        self._core.update_gps(float(t), p, v)

    def output(self) -> dict[str, Any]:
        """The current estimate.

        Returns:
            One row of the result of ``process``, by name. ``quat`` (4,), ``euler`` (3,) rad,
            ``gyro_bias`` (3,) rad/s, ``sigma`` (3,) rad as numpy float64 arrays, and ``flags`` (numpy uint32:
            what happened since the previous call).
        """
        out: dict[str, Any] = dict(self._core.output())  # float64 arrays made by the core
        out["flags"] = np.uint32(out["flags"])
        return out

    # ------------------------------------------------------------------------------ lifecycle

    def reset(self) -> None:
        """Back to the un-started state of a new estimator with the same settings."""
        self._core.reset()
        self._start_checks()

    def set_heading(self, yaw: float) -> None:
        """Set the heading (yaw, rad, NED) outright, keeping roll, pitch and the gyroscope bias,
        with the uncertainty ``init_heading_sigma``; later magnetometer or course samples correct
        it. ``ValueError`` before the estimator has started (levelled its first accelerometer
        sample) or for a non-finite yaw."""
        self._core.set_heading(float(yaw))

    def state(self) -> _core.EstimatorState:
        """The whole state of the estimator (attitude, bias, covariance and the memory of its
        aiding), opaque, for :meth:`set_state`."""
        return self._core.state()

    def set_state(self, state: _core.EstimatorState) -> None:
        """Restore a state taken with :meth:`state` from an estimator of the same class and
        settings (``ValueError`` otherwise): given the same samples, this estimator then gives
        exactly, bit for bit, the output that one gave after the state was taken."""
        self._core.set_state(state)
        self._start_checks()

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
    """Euler-angle extended Kalman filter.

    Its state is roll, pitch, yaw and the gyroscope biases, with GPS-aided levelling and heading.
    The fastest of the four; for cars and aircraft (pitch within ±90°). Arguments, methods and
    errors as in ``Estimator``.
    """

    _CORE = _core.PyEkf
    name = "ekf"


class Mpo(Estimator):
    """Kautz-basis Model Predictive Observer on the EKF's state and measurements.

    Its gain minimises a predicted error over the horizon ``horizon`` (s) with ``terms`` Kautz
    functions per input; every EKF setting is also one of its weights. Arguments, methods and
    errors as in ``Estimator``.
    """

    _CORE = _core.PyMpo
    name = "mpo"


class Eskf(Estimator):
    """Error-state (multiplicative quaternion) Kalman filter.

    It follows every attitude, detects rest and rejects accelerations and magnetic disturbances:
    for anything that can point up or down or is moved by hand. Arguments, methods and errors as
    in ``Estimator``.
    """

    _CORE = _core.PyEskf
    name = "eskf"

    def smooth(
        self,
        t_imu: ArrayLike,
        imu: ArrayLike,
        t_mag: ArrayLike | None = None,
        mag: ArrayLike | None = None,
        t_gps: ArrayLike | None = None,
        gps: ArrayLike | None = None,
        *,
        segment: int = 0,
    ) -> dict[str, NDArray[Any]]:
        """Rauch-Tung-Striebel smoothing of a whole log with this filter's settings: every row
        uses the samples after it as well as those before (non-causal, for post-processing).

        The arguments and the result are those of :meth:`process`, for one complete log; the
        streaming state is neither used nor changed. ``sigma`` is the smoothed one-sigma, at most
        the filter's; ``flags`` are the filter's. ``segment``: the IMU samples between the copies
        of the filter that the backward pass restarts from (0: the square root of their number),
        which bounds the memory; the result does not depend on it.
        """
        if segment < 0:
            raise ValueError(f"segment must be non-negative, got {segment}")
        args, kw = _streams(_validator(type(self).__name__, self._check_units), t_imu, imu, t_mag, mag, t_gps, gps)
        return dict(_core.eskf_smooth(self._core, *args, segment=segment, **kw))


class Esmpo(Estimator):
    """The ESKF's model and measurements with the Model Predictive Observer's gain.

    The gain's own settings are ``horizon`` (s), ``terms``, ``alpha`` (1/s) and ``q_scale``.
    Arguments, methods and errors as in ``Estimator``.
    """

    _CORE = _core.PyEsmpo
    name = "esmpo"


def stream_order(
    t_imu: ArrayLike, t_mag: ArrayLike | None = None, t_gps: ArrayLike | None = None
) -> Iterator[tuple[Literal["imu", "mag", "gps", "output"], int]]:
    """The sequence of streaming calls that reproduces ``process``.

    Samples come in time order; at equal timestamps the IMU sample first, then the magnetometer,
    then the GPS.

    Args:
        t_imu: (n,) IMU timestamps, s.
        t_mag: (m,) magnetometer timestamps, s, if any.
        t_gps: (k,) GPS timestamps, s, if any.

    Yields:
        ``(kind, index)`` pairs. For ``kind`` "imu", "mag" or "gps", call ``update_<kind>`` with
        sample ``index`` of that stream; for "output", read ``output()``, the row of IMU sample
        ``index``.
    """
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


def event_lines(log: SensorLog) -> Iterator[str]:
    """The log as the C example (crates/ffi/examples/replay.c) reads it: one event per line in
    the order of :func:`stream_order`, values printed exactly (``repr``).

    Lines: ``imu,t,gx,gy,gz,ax,ay,az``, ``mag,t,mx,my,mz``, ``gps,t,lat,lon,alt,vn,ve,vd`` and
    ``out`` where the estimate of the IMU sample before it is read.
    """
    streams = {k: log[k] for k in ("imu", "mag", "gps") if k in log}
    t = {k: s.t for k, s in streams.items()}
    for kind, i in stream_order(t["imu"], t.get("mag"), t.get("gps")):
        if kind == "output":
            yield "out\n"
        else:
            yield ",".join([kind, repr(float(t[kind][i]))] + [repr(float(x)) for x in streams[kind].data[i]]) + "\n"
