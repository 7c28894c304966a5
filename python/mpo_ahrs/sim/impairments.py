"""Impairments that make a simulated run as hard as a real road: a hard iron larger than the
horizontal field, spatial field anomalies along the path, a position-only GPS receiver, GPS
speed glitches and position jumps, GPS latency, logging gaps in the IMU stream and a
magnetometer at its own rate.

``Impairments()`` (all off) leaves a run exactly as without it; ``IMPAIRMENTS["road"]`` switches
every one on at the strengths seen on real car drives (docs/simulator.md lists them). The
impairments draw from random sub-streams of their own, so switching them on leaves the nominal
part of the run (trajectory, sensor noise) unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from .sensors import VehicleConstants, _event_intervals

__all__ = ["Impairments", "IMPAIRMENTS", "resolve_impairments", "scaled_hard_iron", "field_anomaly_ned",
           "gps_glitches", "imu_gap_mask"]

#: Random features of the anomaly field (per NED component): enough for a Gaussian-like field.
ANOMALY_FEATURES = 64


@dataclass(frozen=True)
class Impairments:
    """Options of the sensor and scenario models beyond the nominal ones; units SI, field in uT.

    * ``hard_iron_ratio`` (lo, hi): the hard iron's horizontal (body x-y) magnitude drawn per
      vehicle uniformly in lo-hi times the Earth field's horizontal strength, in a random
      direction (its vertical part stays the vehicle's); None keeps the vehicle's drawn hard iron.
    * ``field_anomaly``: standard deviation of each NED component of a spatially varying field
      anomaly, as a fraction of the Earth field's strength (0.25: the norm varies by about ±50 %,
      two standard deviations); ``field_anomaly_length_m``: its correlation length (a Gaussian
      covariance ``exp(-d^2 / (2 L^2))`` in the horizontal distance d). The anomaly is a ground
      feature: it decays with height above the start as ``exp(-|k| h)`` for each wavenumber k,
      as a potential field does (a car stays at h = 0, an aircraft leaves it behind).
    * ``gps_velocity``: False for a position-only receiver (GGA only): the log's GPS velocity is
      then derived from the positions by ``mpo_ahrs.sim.geodesy.velocity_from_positions``, as
      the readers do for such receivers.
    * ``gps_position_white_m``: the white part of the horizontal position error (m; vertical
      twice), None: the nominal receiver's 3 m. A receiver that filters its fixes (a USB puck
      giving GGA) jitters less from fix to fix, which is what a velocity from positions sees.
    * ``gps_speed_glitches``: count per run of receiver glitches in which the reported velocity
      is off by ``gps_glitch_speed`` (m/s, a horizontal vector, magnitude drawn in the range) for
      ``gps_glitch_s`` (s), the position running away with it and snapping back at the end.
    * ``gps_position_jumps``: count per run of position steps of ``gps_jump_m`` (m, horizontal)
      held for ``gps_jump_s`` (s) (multipath); the reported velocity is unaffected.
    * ``gps_latency_s``: each fix stamped this much after the instant it describes.
    * ``imu_gaps``: count per run of logging gaps of ``imu_gap_s`` (s) in the IMU and
      magnetometer streams (samples missing; the reference and truth keep them).
    * ``mag_rate_hz``: the magnetometer's own sample rate (None: the IMU rate).

    Events are placed one in each equal slot of the run after ``first_event_s`` (s).
    """

    hard_iron_ratio: tuple[float, float] | None = None
    field_anomaly: float = 0.0
    field_anomaly_length_m: float = 20.0
    gps_velocity: bool = True
    gps_position_white_m: float | None = None
    gps_speed_glitches: int = 0
    gps_glitch_speed: tuple[float, float] = (40.0, 70.0)
    gps_glitch_s: tuple[float, float] = (1.0, 3.0)
    gps_position_jumps: int = 0
    gps_jump_m: tuple[float, float] = (20.0, 80.0)
    gps_jump_s: tuple[float, float] = (5.0, 30.0)
    gps_latency_s: float = 0.0
    imu_gaps: int = 0
    imu_gap_s: tuple[float, float] = (0.05, 0.5)
    mag_rate_hz: float | None = None
    first_event_s: float = 60.0

    def __post_init__(self) -> None:
        def positive_range(name: str, allow_zero: bool = False) -> None:
            lo, hi = getattr(self, name)
            if not (lo >= 0 if allow_zero else lo > 0) or not hi >= lo:
                raise ValueError(f"impairment {name} must be a range 0 {'<=' if allow_zero else '<'} lo <= hi, "
                                 f"got {getattr(self, name)!r}")

        if self.hard_iron_ratio is not None:
            positive_range("hard_iron_ratio", allow_zero=True)
        for name in ("gps_glitch_speed", "gps_glitch_s", "gps_jump_m", "gps_jump_s", "imu_gap_s"):
            positive_range(name)
        for name in ("gps_speed_glitches", "gps_position_jumps", "imu_gaps"):
            if not isinstance(getattr(self, name), (int, np.integer)) or getattr(self, name) < 0:
                raise ValueError(f"impairment {name} must be a non-negative integer, got {getattr(self, name)!r}")
        if not 0.0 <= self.field_anomaly <= 1.0:
            raise ValueError(f"impairment field_anomaly must be in [0, 1] (fraction of the field), "
                             f"got {self.field_anomaly!r}")
        if not self.field_anomaly_length_m > 0:
            raise ValueError(f"impairment field_anomaly_length_m must be positive, got {self.field_anomaly_length_m!r}")
        if not self.gps_latency_s >= 0:
            raise ValueError(f"impairment gps_latency_s must be >= 0, got {self.gps_latency_s!r}")
        if self.gps_position_white_m is not None and not self.gps_position_white_m >= 0:
            raise ValueError(f"impairment gps_position_white_m must be >= 0, got {self.gps_position_white_m!r}")
        if self.mag_rate_hz is not None and not self.mag_rate_hz > 0:
            raise ValueError(f"impairment mag_rate_hz must be positive, got {self.mag_rate_hz!r}")

    def to_meta(self) -> dict[str, Any]:
        """The options that differ from none, JSON-serialisable."""
        off = Impairments()
        return {f.name: (list(v) if isinstance(v, tuple) else v) for f in fields(self)
                if (v := getattr(self, f.name)) != getattr(off, f.name)}


#: Named impairment sets. "road": everything a real car drive with a low-cost magnetometer and a
#: USB GPS puck showed (a 36 uT hard iron against a 20.6 uT horizontal field, the norm between 10
#: and 75 uT along the road, GGA-only fixes of a receiver that filters them, a 72 m/s speed glitch).
IMPAIRMENTS: dict[str, Impairments] = {
    "none": Impairments(),
    "road": Impairments(hard_iron_ratio=(1.0, 2.0), field_anomaly=0.25, field_anomaly_length_m=20.0,
                        gps_velocity=False, gps_position_white_m=1.0, gps_speed_glitches=2, gps_position_jumps=3, gps_latency_s=0.3,
                        imu_gaps=6),
}


def resolve_impairments(impairments: Impairments | str | None) -> Impairments:
    """An ``Impairments`` from itself, a name of ``IMPAIRMENTS`` or None (none)."""
    if impairments is None:
        return IMPAIRMENTS["none"]
    if isinstance(impairments, Impairments):
        return impairments
    try:
        return IMPAIRMENTS[impairments]
    except (KeyError, TypeError):
        raise ValueError(f"unknown impairment set {impairments!r}; known: {', '.join(IMPAIRMENTS)}") from None


def scaled_hard_iron(rng: np.random.Generator, vehicle: VehicleConstants, ratio: tuple[float, float],
                     horizontal_uT: float) -> VehicleConstants:
    """The vehicle with its hard iron's body x-y part replaced by one of magnitude
    ``ratio`` (drawn uniformly in the range) times ``horizontal_uT`` in a random direction."""
    magnitude = rng.uniform(*ratio) * horizontal_uT
    angle = rng.uniform(0.0, 2.0 * np.pi)
    hard = vehicle.hard_iron_uT.copy()
    hard[:2] = magnitude * np.array([np.cos(angle), np.sin(angle)])
    return replace(vehicle, hard_iron_uT=hard)


def field_anomaly_ned(rng: np.random.Generator, pos_ned: np.ndarray, height_m: np.ndarray, sigma_uT: float,
                      length_m: float) -> np.ndarray:
    """A smooth random field anomaly (n, 3) uT NED at the positions ``pos_ned`` (m; north and east
    used) and heights above ground ``height_m`` (m): per component a sum of random Fourier
    features ``sigma sqrt(2/K) sum_k cos(k_k . p + phi_k) exp(-|k_k| h)`` with wavenumbers drawn
    from N(0, I / L^2), whose covariance at ground level is ``sigma^2 exp(-d^2 / (2 L^2))``."""
    k = rng.normal(0.0, 1.0 / length_m, (3, ANOMALY_FEATURES, 2))
    phase = rng.uniform(0.0, 2.0 * np.pi, (3, ANOMALY_FEATURES))
    p = np.asarray(pos_ned, dtype=float)[:, :2]
    h = np.maximum(np.asarray(height_m, dtype=float), 0.0)
    out = np.empty((len(p), 3))
    for j in range(3):
        decay = np.exp(-np.outer(h, np.linalg.norm(k[j], axis=1)))
        out[:, j] = (np.cos(p @ k[j].T + phase[j]) * decay).sum(axis=1)
    return sigma_uT * np.sqrt(2.0 / ANOMALY_FEATURES) * out


def _horizontal(rng: np.random.Generator, magnitude_range: tuple[float, float]) -> np.ndarray:
    angle = rng.uniform(0.0, 2.0 * np.pi)
    return rng.uniform(*magnitude_range) * np.array([np.cos(angle), np.sin(angle), 0.0])


def gps_glitches(rng: np.random.Generator, t_fix: np.ndarray, imp: Impairments, duration_s: float
                 ) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """Position (n, 3) m and velocity (n, 3) m/s errors NED at the fix instants ``t_fix`` (s) from
    the speed glitches and position jumps of ``imp``, and the events (kind, start, end, vector)."""
    pos, vel, events = np.zeros((len(t_fix), 3)), np.zeros((len(t_fix), 3)), []
    count = imp.gps_speed_glitches + imp.gps_position_jumps
    if not count:
        return pos, vel, events
    # Shuffled kinds in the slots, so glitches and jumps are not always in the same order.
    kinds = rng.permutation(["glitch"] * imp.gps_speed_glitches + ["jump"] * imp.gps_position_jumps)
    lengths = [imp.gps_glitch_s if kind == "glitch" else imp.gps_jump_s for kind in kinds]
    for kind, (start, end) in zip(kinds, _event_intervals(rng, count, imp.first_event_s, duration_s - 1.0, lengths)):
        on = (t_fix >= start) & (t_fix < end)
        if kind == "glitch":
            v = _horizontal(rng, imp.gps_glitch_speed)
            vel[on] += v
            pos[on] += np.outer(t_fix[on] - start, v)
        else:
            v = _horizontal(rng, imp.gps_jump_m)
            pos[on] += v
        events.append({"kind": str(kind), "start_s": start, "end_s": end, "vector_ned": v.tolist()})
    return pos, vel, events


def imu_gap_mask(rng: np.random.Generator, t: np.ndarray, imp: Impairments, duration_s: float
                 ) -> tuple[np.ndarray, list[tuple[float, float]]]:
    """Which samples at ``t`` (s) survive the logging gaps of ``imp``, and the gaps (start, end)."""
    gaps = _event_intervals(rng, imp.imu_gaps, imp.first_event_s, duration_s - 1.0, imp.imu_gap_s)
    keep = np.ones(len(t), dtype=bool)
    for start, end in gaps:
        keep &= ~((t >= start) & (t < end))
    return keep, gaps
