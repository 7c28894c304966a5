"""`calibrate harmonic` on a car's calibration drive in circles with a magnetometer whose hard iron
exceeds the horizontal field, through the API and the command line: what it refuses and why, and
the centred fit it accepts, judged on the same car's road drive."""

from __future__ import annotations

import numpy as np
import pytest

from mpo_ahrs.calibrate import calibrate_harmonic, heading_errors
from mpo_ahrs.cli import main
from mpo_ahrs.io import write_log
from mpo_ahrs.log import LogError, SensorLog
from mpo_ahrs.magcal import load_calibration
from mpo_ahrs.sim import Impairments, simulate

#: A magnetometer as hard as the road's (1.5-2 x the horizontal field) and a GGA-only receiver;
#: calibrated on an open car park (no field anomalies).
HARD = Impairments(hard_iron_ratio=(1.5, 2.0), gps_velocity=False, gps_position_white_m=1.0)


@pytest.fixture(scope="module")
def circles() -> SensorLog:
    return simulate("circles", 3, impairments=HARD)


def _rms_deg(e: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.mean(e**2))))


def test_slow_drive_refusal_names_the_speed_threshold(circles):
    with pytest.raises(LogError, match=r"min_speed = 7 m/s \(command line: --min-speed\).*lower --min-speed"):
        calibrate_harmonic(circles, roll_pitch="accel", min_speed=7.0)


def test_uncentred_fit_refused_because_the_measured_heading_cannot_go_round(circles):
    with pytest.raises(LogError) as e:
        calibrate_harmonic(circles, roll_pitch="accel", min_speed=2.0)
    text = str(e.value)
    assert "insufficient heading excitation" in text and "--centre level" in text
    assert "reference heading went round (12 of 12 sectors)" in text and "hard iron" in text


def test_too_few_turns_refusal_says_drive_more_circles(circles):
    short = SensorLog({k: s.slice(0, int(np.searchsorted(s.t, 30.0))) for k, s in circles.streams.items()},
                      dict(circles.meta))
    with pytest.raises(LogError, match="reference heading itself covers only .* drive full circles"):
        calibrate_harmonic(short, roll_pitch="accel", min_speed=2.0, centre="level")


@pytest.mark.parametrize("seed", [1, 3, 5])
def test_centred_fit_on_circles_corrects_the_road_drive(seed):
    log = simulate("circles", seed, impairments=HARD)
    cal = calibrate_harmonic(log, roll_pitch="accel", min_speed=2.0, centre="level")
    assert cal.span.coverage["sectors"] == 12
    # The offset removed is the vehicle's hard iron (horizontal part; the vertical one is effective).
    np.testing.assert_allclose(cal.offset[:2], np.array(log.meta["hard_iron_uT"])[:2], atol=3.0)
    road = simulate("car", seed, duration_s=400.0, impairments=HARD)
    _, raw = heading_errors(road)
    _, fixed = heading_errors(road, cal)
    assert _rms_deg(raw) > 30.0 and _rms_deg(fixed) < 10.0, (_rms_deg(raw), _rms_deg(fixed))


def test_cli_centred_harmonic_with_the_field_from_the_world_model(tmp_path, circles, capsys):
    # A real log carries no expected field or declination: --date gives both from the world model.
    bare = SensorLog(dict(circles.streams), {k: v for k, v in circles.meta.items()
                                             if k not in ("earth_field_ned_uT", "declination_deg")})
    bare.streams.pop("ref")
    path, out = tmp_path / "circles.h5", tmp_path / "cal.json"
    write_log(bare, path)
    base = ["calibrate", "harmonic", str(path), "-o", str(out), "--min-speed", "2"]
    assert main(base + ["--centre", "level"]) == 2
    assert "pass --field-ned or --date" in capsys.readouterr().err
    assert main(base + ["--centre", "level", "--date", "2024-06-30"]) == 0
    printed = capsys.readouterr().out
    assert "level ellipsoid" in printed and "roll/pitch accel" in printed
    cal = load_calibration(out)
    assert np.any(cal.offset != 0.0)
    assert main(base + ["--centre", "level", "--field-ned", "26.4,2.7,39.9", "--declination-deg", "5.84",
                        "-o", str(tmp_path / "cal2.json")]) == 0
    api = calibrate_harmonic(bare, roll_pitch="accel", min_speed=2.0, centre="level", field_ned=[26.4, 2.7, 39.9],
                             declination=5.84)
    np.testing.assert_allclose(load_calibration(tmp_path / "cal2.json").offset, api.offset, atol=1e-9)


def test_cli_min_sector_weight_reaches_the_fit(tmp_path, circles, capsys):
    path = tmp_path / "circles.h5"
    write_log(circles, path)
    assert main(["calibrate", "harmonic", str(path), "-o", str(tmp_path / "c.json"), "--min-speed", "2",
                 "--centre", "level", "--min-sector-weight", "20"]) == 2
    assert "with at least 20 samples each" in capsys.readouterr().err
