"""World magnetic model wrapper: the expected field at the scenario site and its consistency."""

from __future__ import annotations

import datetime as dt
import math

import numpy as np
import pytest

from mpo_ahrs.geomag import decimal_year, earth_field, magnetic_to_true

TABRIZ = (38.08, 46.29, 1350.0)


def test_tabriz_field_matches_scenarios():
    # docs/simulator.md: about 26.4 N, 2.7 E, 39.9 D uT, declination +5.8 deg, at the WMM2025 epoch.
    f = earth_field(*TABRIZ, 2025.0)
    assert f.model.endswith("WMM_2025.COF")
    np.testing.assert_allclose(f.field_ned, [26.4, 2.7, 39.9], atol=2.0)
    assert f.declination_deg == pytest.approx(5.8, abs=0.3)
    # Consistency of the returned figures with the vector itself.
    n, e, d = f.field_ned
    assert f.total == pytest.approx(np.linalg.norm(f.field_ned), rel=1e-9)
    assert f.declination_deg == pytest.approx(math.degrees(math.atan2(e, n)), abs=1e-9)
    assert f.inclination_deg == pytest.approx(math.degrees(math.atan2(d, math.hypot(n, e))), abs=1e-9)
    field, dec, inc, total = f[:4]
    assert total == f.total and dec == f.declination_deg


def test_model_choice_dates_and_errors():
    # A 2017 log uses WMM2015v2; a date object equals its decimal year.
    assert earth_field(*TABRIZ, 2017.3).model.endswith("WMM_2015v2.COF")
    a = earth_field(*TABRIZ, dt.date(2022, 7, 2))
    b = earth_field(*TABRIZ, decimal_year(dt.date(2022, 7, 2)))
    np.testing.assert_array_equal(a.field_ned, b.field_ned)
    assert decimal_year(dt.datetime(2020, 7, 2, 12)) == pytest.approx(2020.5, abs=0.01)
    # Secular variation is slow: the field changes by well under 1 uT a year here.
    assert np.linalg.norm(earth_field(*TABRIZ, 2021.0).field_ned - earth_field(*TABRIZ, 2022.0).field_ned) < 1.0
    with pytest.raises(ValueError, match="outside the world magnetic models"):
        earth_field(*TABRIZ, 2031.0)
    assert earth_field(*TABRIZ, 2031.0, allow_extrapolation=True).model.endswith("WMM_2025.COF")
    with pytest.raises(ValueError, match="latitude"):
        earth_field(91.0, 0.0, 0.0, 2025.0)
    with pytest.raises(ValueError, match="not a decimal year"):
        earth_field(*TABRIZ, 1.7e9)
    # Longitude is periodic.
    np.testing.assert_allclose(earth_field(38.08, 46.29 - 360.0, 1350.0, 2025.0).field_ned,
                               earth_field(*TABRIZ, 2025.0).field_ned)


def test_magnetic_to_true():
    np.testing.assert_allclose(magnetic_to_true(np.array([0.0, 6.2]), 5.8),
                               np.mod([math.radians(5.8), 6.2 + math.radians(5.8)], 2 * math.pi))
    assert magnetic_to_true(0.01, -5.0) == pytest.approx(2 * math.pi + 0.01 - math.radians(5.0))
