"""NMEA 0183 GPS text reader (pynmea2): RMC, GGA and VTG sentences -> a ``gps`` stream.

Sentences between two new UTC times belong to one fix (receivers send an epoch's sentences
together). Times come from the sentences: UTC time of day from RMC/GGA, the date from the last
RMC; with a date, ``t`` is seconds since 1970-01-01 UTC, without one seconds of the day (a
wrap at midnight adds a day). Position from RMC or GGA (degrees), altitude above mean sea level
from GGA (m), velocity from the speed and course over ground of RMC or VTG: ``vel_n = v cos(cog)``,
``vel_e = v sin(cog)``; NMEA carries no vertical velocity: ``vel_d`` is then 0 (``meta`` says so).
A fix without speed and course (a receiver sending GGA only) takes its velocity from the
positions (``mpo_ahrs.sim.geodesy.velocity_from_positions``, central differences).
Invalid fixes (RMC status V, GGA quality 0, empty fields) are skipped; sentences failing their
checksum are counted, and more than ``max_bad_fraction`` of them is a ``LogError``.
"""

from __future__ import annotations

import datetime as dt
import re
from pathlib import Path

import numpy as np

from ..log import SensorLog
from ..sim.geodesy import velocity_from_positions
from ._common import add_stream, check_file, course_velocity, fail, guarded

__all__ = ["read_nmea", "looks_like_nmea"]

KNOT = 1852.0 / 3600.0  # m/s
_SENTENCE = re.compile(r"^\$[A-Z]{2}[A-Z]{3},")
_USED = ("RMC", "GGA", "VTG")


def looks_like_nmea(head: bytes) -> bool:
    """True if the first non-empty lines of ``head`` are NMEA sentences."""
    lines = [ln.strip() for ln in head.decode("ascii", "replace").splitlines() if ln.strip()][:5]
    return bool(lines) and sum(bool(_SENTENCE.match(ln)) for ln in lines) >= min(2, len(lines))


def _seconds_of_day(t: dt.time) -> float:
    return t.hour * 3600 + t.minute * 60 + t.second + t.microsecond * 1e-6


class _Epoch:
    """The fields gathered for one fix."""

    def __init__(self, tod: float):
        self.tod = tod
        self.date: dt.date | None = None
        self.lat = self.lon = self.alt = self.speed = self.course = None

    def row(self, need_alt: bool) -> list[float] | None:
        """Position, speed and course (rad; NaN without speed: velocity from the positions)."""
        if self.lat is None or (need_alt and self.alt is None):
            return None
        if self.speed is None:
            return [self.lat, self.lon, self.alt or 0.0, np.nan, np.nan]
        # Receivers leave the course empty when stationary.
        return [self.lat, self.lon, self.alt or 0.0, self.speed, np.radians(self.course or 0.0)]


@guarded("NMEA 0183")
def read_nmea(path: str | Path, *, max_bad_fraction: float = 0.01) -> SensorLog:
    """Read NMEA 0183 text into a ``SensorLog`` with one ``gps`` stream (see the module doc)."""
    import pynmea2

    p = check_file(path)
    lines = p.read_text(encoding="ascii", errors="replace").splitlines()
    epochs: list[_Epoch] = []
    cur: _Epoch | None = None
    bad, used, date, has_gga = 0, 0, None, False
    first_bad = None
    for lineno, line in enumerate(lines, 1):
        line = line.strip()
        if not line.startswith("$") or line[3:6] not in _USED:
            continue
        used += 1
        try:
            m = pynmea2.parse(line, check=True)
        except pynmea2.ParseError:
            bad += 1
            first_bad = first_bad or lineno
            continue
        kind = m.sentence_type
        if kind in ("RMC", "GGA") and m.timestamp is not None:
            tod = _seconds_of_day(m.timestamp)
            if cur is None or tod != cur.tod:
                cur = _Epoch(tod)
                cur.date = date  # the RMC of this epoch, if any, updates it
                epochs.append(cur)
        if cur is None:
            continue  # a VTG before the first timed sentence belongs to no known epoch
        if kind == "RMC":
            if m.datestamp is not None:
                date = m.datestamp
            cur.date = date
            if m.status == "A" and m.lat and m.lon:
                cur.lat, cur.lon = m.latitude, m.longitude
                if m.spd_over_grnd is not None:
                    cur.speed, cur.course = m.spd_over_grnd * KNOT, m.true_course
        elif kind == "GGA":
            has_gga = True
            if m.gps_qual and m.lat and m.lon and m.altitude is not None:
                cur.lat, cur.lon, cur.alt = m.latitude, m.longitude, float(m.altitude)
        elif kind == "VTG" and m.spd_over_grnd_kmph is not None:
            cur.speed, cur.course = m.spd_over_grnd_kmph / 3.6, m.true_track
    if used == 0:
        raise fail(p, "no RMC, GGA or VTG sentence")
    if bad > max_bad_fraction * used:
        raise fail(p, f"corrupted: {bad} of {used} sentences fail their checksum (first at line {first_bad})")
    first_date = next((e.date for e in epochs if e.date is not None), None)
    dated = first_date is not None
    rows, times = [], []
    day_offset, last_tod = 0.0, None
    for e in epochs:
        if last_tod is not None and e.tod < last_tod - 43200:
            day_offset += 86400.0  # past midnight
        last_tod = e.tod
        r = e.row(need_alt=has_gga)
        if r is None:
            continue
        if dated:
            # Epochs before the first RMC take its date.
            day = e.date or first_date
            times.append(dt.datetime.combine(day, dt.time(), tzinfo=dt.UTC).timestamp() + e.tod)
        else:
            times.append(day_offset + e.tod)
        rows.append(r)
    if not rows:
        raise fail(p, "no valid fix (a position) in the RMC/GGA/VTG sentences")
    log = SensorLog(meta={
        "source": str(p), "format": "nmea", "vehicle": "unknown", "gps_course_is_heading": False,
        "time_base": "UTC seconds since 1970" if dated else "UTC seconds of day",
        "vel_d": "not in NMEA: set to 0", "nmea_bad_sentences": bad,
    })
    if not has_gga:
        log.meta["alt"] = "no GGA sentences: altitude set to 0"
    t, fix = np.array(times), np.array(rows)
    given = np.isfinite(fix[:, 3])
    vel = np.zeros((len(fix), 3))
    vel[given] = course_velocity(fix[given, 3], fix[given, 4])
    if not given.all():
        vel[~given] = velocity_from_positions(t, fix[:, :3])[~given]
        log.meta["gps_velocity"] = (f"{int((~given).sum())} of {len(fix)} fixes without speed and course: "
                                    f"velocity derived from the positions (central differences)")
        if not given.any():
            log.meta["vel_d"] = "derived from the GGA altitudes"
            # The estimators then derive their own velocity, with its noise (gps_velocity_from_positions).
            log.meta["gps_position_only"] = True
    add_stream(log, "gps", t, np.hstack([fix[:, :3], vel]), p, "RMC/GGA/VTG fixes")
    return log
