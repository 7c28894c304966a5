"""The in-memory sensor log: time-stamped, multi-rate streams in the project's conventions.

Every stream holds its own timestamps, so a log keeps each sensor at its native rate. Inside a
``SensorLog`` everything is in the project's frames and SI units:

* body frame Forward-Right-Down (FRD), navigation frame North-East-Down (NED);
* quaternions Hamilton, scalar first, body-to-navigation;
* gyroscope rad/s, accelerometer specific force m/s^2, magnetometer in a consistent unit (uT),
  GPS latitude/longitude in degrees, altitude in metres, velocity NED in m/s.

Readers of foreign formats convert at the boundary; estimators and evaluation never see other
frames or units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import _core

__all__ = ["STREAMS", "UNITS", "G0", "VEHICLES", "Stream", "SensorLog", "LogError"]

#: Standard gravity, m/s^2 per g.
G0 = 9.80665

#: For each unit used inside a log (those of ``STREAMS``, seconds, radians), the unit names that
#: files may use and their factor to it: the one table behind every header and mapping unit.
UNITS: dict[str, dict[str, float]] = {
    "s": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9},
    "rad/s": {"rad/s": 1.0, "deg/s": math.pi / 180.0, "rpm": 2.0 * math.pi / 60.0, "mrad/s": 1e-3},
    "m/s^2": {"m/s^2": 1.0, "m/s2": 1.0, "g": G0, "mg": 1e-3 * G0},
    "uT": {"uT": 1.0, "µT": 1.0, "T": 1e6, "mT": 1e3, "nT": 1e-3, "G": 100.0, "gauss": 100.0,
           "mG": 0.1},
    "deg": {"deg": 1.0, "rad": 180.0 / math.pi, "1e-7deg": 1e-7},
    "rad": {"rad": 1.0, "deg": math.pi / 180.0},
    "m": {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "ft": 0.3048},
    "m/s": {"m/s": 1.0, "cm/s": 1e-2, "mm/s": 1e-3, "km/h": 1.0 / 3.6, "knot": 1852.0 / 3600.0,
            "kn": 1852.0 / 3600.0, "mph": 0.44704},
    "1": {"1": 1.0},
}

#: Vehicle kinds a log may declare (``meta["vehicle"]``): the core's presets
#: (``mpo_ahrs._core.VEHICLES``) and their aliases (``_core.VEHICLE_ALIASES``: a log's "flight" is
#: the aircraft). ``_core.vehicle_kind`` says how each moves.
VEHICLES = tuple(_core.VEHICLES) + tuple(_core.VEHICLE_ALIASES)


class LogError(ValueError):
    """Bad input: the message names the file, the stream, and the line or sample concerned.

    A subclass of ``ValueError``.
    """


#: Known stream kinds: column names and their SI units, in storage order.
STREAMS: dict[str, tuple[tuple[str, str], ...]] = {
    "imu": (
        ("gyro_x", "rad/s"), ("gyro_y", "rad/s"), ("gyro_z", "rad/s"),
        ("accel_x", "m/s^2"), ("accel_y", "m/s^2"), ("accel_z", "m/s^2"),
    ),
    "mag": (("mag_x", "uT"), ("mag_y", "uT"), ("mag_z", "uT")),
    "gps": (
        ("lat", "deg"), ("lon", "deg"), ("alt", "m"),
        ("vel_n", "m/s"), ("vel_e", "m/s"), ("vel_d", "m/s"),
    ),
    # Reference attitude (truth, reference INS or an onboard filter), body-to-NED.
    "ref": (("ref_qw", "1"), ("ref_qx", "1"), ("ref_qy", "1"), ("ref_qz", "1")),
    # An estimator's output: attitude body-to-NED and gyroscope bias estimate.
    "est": (
        ("est_qw", "1"), ("est_qx", "1"), ("est_qy", "1"), ("est_qz", "1"),
        ("est_bgx", "rad/s"), ("est_bgy", "rad/s"), ("est_bgz", "rad/s"),
    ),
    # The same estimate's Euler angles (Z-Y-X; roll and yaw in (−π, π]), their one-sigma and the
    # status flags (bits of ``mpo_ahrs.FLAGS``, exact as float64).
    "att": (
        ("est_roll", "rad"), ("est_pitch", "rad"), ("est_yaw", "rad"),
        ("est_sigma_roll", "rad"), ("est_sigma_pitch", "rad"), ("est_sigma_yaw", "rad"),
        ("est_flags", "1"),
    ),
}


@dataclass
class Stream:
    """One sensor stream: ``t`` (n,) seconds, strictly increasing; ``data`` (n, k) in SI units."""

    kind: str
    t: np.ndarray
    data: np.ndarray

    def __post_init__(self) -> None:
        if self.kind not in STREAMS:
            raise LogError(f"unknown stream kind {self.kind!r}; known: {', '.join(STREAMS)}")
        self.t = np.ascontiguousarray(self.t, dtype=np.float64).reshape(-1)
        ncol = len(STREAMS[self.kind])
        self.data = np.ascontiguousarray(self.data, dtype=np.float64).reshape(-1, ncol)
        if len(self.t) != len(self.data):
            raise LogError(
                f"stream {self.kind!r}: {len(self.t)} timestamps but {len(self.data)} rows of data"
            )

    def __len__(self) -> int:
        return len(self.t)

    @property
    def columns(self) -> tuple[str, ...]:
        return tuple(name for name, _ in STREAMS[self.kind])

    def column(self, name: str) -> np.ndarray:
        return self.data[:, self.columns.index(name)]

    def slice(self, start: int, stop: int) -> "Stream":
        return Stream(self.kind, self.t[start:stop], self.data[start:stop])


@dataclass
class SensorLog:
    """A multi-rate log: a mapping from stream kind to ``Stream``, plus JSON-serialisable metadata.

    Stream kinds (columns and SI units in ``mpo_ahrs.log.STREAMS``): ``imu`` (gyroscope rad/s,
    specific force m/s^2), ``mag`` (µT), ``gps`` (latitude, longitude deg, altitude m, velocity
    NED m/s), ``ref`` (a reference attitude, quaternion body-to-NED), and an estimator's output
    ``est`` and ``att``. ``log["imu"]`` is the stream; ``"mag" in log`` tests for one.

    Attributes:
        streams: The streams by kind.
        meta: Metadata; the keys the project reads (all optional) are ``vehicle`` (one of
            ``VEHICLES``: "car", "aircraft" or "flight", "multicopter", "handheld", "unknown"), ``gps_course_is_heading`` (the GPS course over ground is the
            heading: a car without side slip, not an aircraft in wind), ``declination_deg``
            (magnetic declination at the site, degrees east) and ``source`` (where the log came
            from).
    """

    streams: dict[str, Stream] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    def __contains__(self, kind: str) -> bool:
        return kind in self.streams

    def __getitem__(self, kind: str) -> Stream:
        try:
            return self.streams[kind]
        except KeyError:
            raise LogError(
                f"the log has no {kind!r} stream (it has: {', '.join(self.streams) or 'none'})"
            ) from None

    def add(self, kind: str, t: np.ndarray, data: np.ndarray) -> "SensorLog":
        """Add (or replace) the stream ``kind`` with times ``t`` (n,) s and ``data`` (n, k), SI.

        Returns:
            The log itself, so that calls chain.
        """
        self.streams[kind] = Stream(kind, t, data)
        return self

    # Convenience views of the common columns.
    @property
    def gyro(self) -> np.ndarray:
        """(n, 3) gyroscope, rad/s (a view of the ``imu`` stream)."""
        return self["imu"].data[:, 0:3]

    @property
    def accel(self) -> np.ndarray:
        """(n, 3) specific force, m/s^2 (a view of the ``imu`` stream)."""
        return self["imu"].data[:, 3:6]

    @property
    def t_imu(self) -> np.ndarray:
        """(n,) IMU timestamps, s."""
        return self["imu"].t

    def duration(self) -> float:
        """Seconds from the first sample of any stream to the last."""
        ts = [s.t for s in self.streams.values() if len(s)]
        if not ts:
            return 0.0
        return float(max(t[-1] for t in ts) - min(t[0] for t in ts))
