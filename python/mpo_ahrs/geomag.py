"""Expected Earth magnetic field and declination from the World Magnetic Model, offline.

Wraps the ``pygeomag`` package (a pure-Python port of NOAA/BGS's WMM that ships the coefficient
files of WMM2010, WMM2015v2, WMM2020 and WMM2025), choosing the model whose five-year lifespan
contains the date. Used to turn magnetic heading into true heading (declination) and to check a
measured field's norm and dip against the expected ones.

Frames and units: the field is returned in the local navigation frame NED (north, east, down), uT;
angles in degrees, declination positive east, inclination positive down.
"""

from __future__ import annotations

import datetime as _dt
import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from pygeomag import GeoMag, decimal_year_from_date

__all__ = ["EarthField", "earth_field", "decimal_year", "magnetic_to_true", "MODELS"]

#: (epoch as decimal year, coefficient file inside pygeomag); each model is valid for 5 years.
MODELS: tuple[tuple[float, str], ...] = (
    (2010.0, "wmm/WMM_2010.COF"),
    (2015.0, "wmm/WMM_2015v2.COF"),
    (2020.0, "wmm/WMM_2020.COF"),
    (2025.0, "wmm/WMM_2025.COF"),
)
_LIFESPAN_YEARS = 5.0


class EarthField(NamedTuple):
    """Expected geomagnetic field at a place and date (unpacks as the 4-tuple of the first fields)."""

    field_ned: np.ndarray  # (3,) uT, north/east/down
    declination_deg: float  # east of true north
    inclination_deg: float  # dip, positive down
    total: float  # |field_ned|, uT
    model: str = ""  # coefficient file used


def decimal_year(date: float | _dt.date | _dt.datetime) -> float:
    """Decimal year (e.g. 2025.5) of a date, a datetime or an already decimal year."""
    if isinstance(date, (_dt.date, _dt.datetime)):
        return float(decimal_year_from_date(date))
    year = float(date)
    if not (1900.0 <= year <= 2100.0):
        raise ValueError(f"date {date!r} is not a decimal year (expected e.g. 2025.5)")
    return year


@lru_cache(maxsize=None)
def _model(coefficients_file: str) -> GeoMag:
    return GeoMag(coefficients_file=coefficients_file)


def _model_for(year: float, allow_extrapolation: bool) -> tuple[str, bool]:
    """The coefficient file for ``year`` and whether the date is outside its lifespan."""
    for epoch, path in reversed(MODELS):
        if epoch <= year < epoch + _LIFESPAN_YEARS:
            return path, False
    if not allow_extrapolation:
        first, last = MODELS[0][0], MODELS[-1][0] + _LIFESPAN_YEARS
        raise ValueError(
            f"date {year:.3f} is outside the world magnetic models available ({first:.0f}-{last:.0f}); "
            "pass allow_extrapolation=True to extrapolate the nearest model"
        )
    return (MODELS[0][1] if year < MODELS[0][0] else MODELS[-1][1]), True


def earth_field(lat_deg: float, lon_deg: float, alt_m: float,
                date: float | _dt.date | _dt.datetime, *,
                allow_extrapolation: bool = False) -> EarthField:
    """Expected Earth magnetic field at geodetic ``lat_deg``/``lon_deg`` (degrees, WGS 84),
    height ``alt_m`` (m above the ellipsoid) and ``date`` (decimal year, date or datetime).

    Returns ``EarthField(field_ned (3,) uT, declination_deg, inclination_deg, total uT, model)``.
    Raises ``ValueError`` for coordinates out of range or a date outside the models' lifespans
    (unless ``allow_extrapolation``, which uses the nearest model beyond its five years).
    """
    if not (math.isfinite(lat_deg) and -90.0 <= lat_deg <= 90.0):
        raise ValueError(f"latitude {lat_deg} deg is not in [-90, 90]")
    if not math.isfinite(lon_deg):
        raise ValueError(f"longitude {lon_deg} deg is not finite")
    if not (math.isfinite(alt_m) and -1000.0 <= alt_m <= 850e3):
        raise ValueError(f"altitude {alt_m} m is outside the model's range [-1 km, 850 km]")
    lon = (lon_deg + 180.0) % 360.0 - 180.0
    year = decimal_year(date)
    path, outside = _model_for(year, allow_extrapolation)
    r = _model(path).calculate(glat=float(lat_deg), glon=lon, alt=alt_m / 1000.0, time=year,
                               allow_date_outside_lifespan=outside)
    # pygeomag reports nT.
    ned = np.array([r.x, r.y, r.z]) * 1e-3
    return EarthField(ned, float(r.d), float(r.i), float(r.f) * 1e-3, path)


def magnetic_to_true(psi_mag: np.ndarray | float, declination_deg: float) -> np.ndarray:
    """True heading in [0, 2 pi) (rad) from magnetic heading ``psi_mag`` (rad) and the declination
    (degrees, positive east)."""
    return np.mod(np.asarray(psi_mag, dtype=float) + math.radians(declination_deg), 2.0 * math.pi)
