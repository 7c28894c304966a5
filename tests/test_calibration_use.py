"""Applying a calibration cannot hurt: the field gate only with GPS, the declination from the
world model, and `compare` with a calibration, in seconds from the start, with plot names from
the log's file and magnetometer labels that say what is known; the CLI's output file holds the
Euler angles, their sigma and the flags."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from mpo_ahrs.calibrate import calibrate_ellipsoid, calibrate_harmonic
from mpo_ahrs.cli import main
from mpo_ahrs.estimate import DeclinationWarning, estimate, site_declination
from mpo_ahrs.evaluate import evaluate_log
from mpo_ahrs.geomag import earth_field
from mpo_ahrs.io import read_log, write_log
from mpo_ahrs.log import SensorLog
from mpo_ahrs.realval import compare_log, file_stem
from mpo_ahrs.sim import simulate


def _without(log: SensorLog, *kinds: str, meta_drop: tuple[str, ...] = ()) -> SensorLog:
    return SensorLog({k: v for k, v in log.streams.items() if k not in kinds},
                     {k: v for k, v in log.meta.items() if k not in meta_drop})


def _yaw_error(log: SensorLog, **kw) -> tuple[float, dict[str, int]]:
    out, res = estimate(log, "ekf", **kw)
    return evaluate_log(out)[0]["errors_deg"]["yaw"]["mean"], res.flag_counts()


@pytest.fixture(scope="module")
def car_drive() -> SensorLog:
    return simulate("car", 1, duration_s=300.0)


def test_field_calibration_without_gps_improves_the_heading(car_drive) -> None:
    """A level-ellipsoid fit that recovers the hard iron, applied to a GPS-less car drive: the
    heading gets better, not worse, and the calibrated field is used. Before, the field gate was
    switched on with the calibration and, with no GPS to keep the estimated vertical right,
    rejected four samples in five (yaw 28.9° against 25.4° uncalibrated)."""
    cal = calibrate_ellipsoid(car_drive, model="level")
    no_gps = _without(car_drive, "gps")
    raw, _ = _yaw_error(no_gps)
    calibrated, flags = _yaw_error(no_gps, mag_cal=cal)
    assert calibrated < 0.6 * raw, (raw, calibrated)
    assert flags["MAG_USED"] > 0.95 * len(no_gps["imu"])
    # With GPS the gate stays on (its reference is kept right by the GPS-aided levelling).
    out, _ = estimate(car_drive, "ekf", mag_cal=cal)
    assert out.meta["estimator_settings"]["mag_rejection"] is True
    assert estimate(no_gps, "ekf", mag_cal=cal)[0].meta["estimator_settings"]["mag_rejection"] is False


def test_declination_from_the_world_model_at_the_gps_position(car_drive) -> None:
    """A log without a declination: the world model's at the GPS position (the simulator's
    site and its own declination, an independent figure, agree to a few tenths of a degree), and
    the heading is as good as with the log's declination."""
    bare = _without(car_drive, meta_drop=("declination_deg",))
    dec, source = site_declination(bare)
    assert dec == pytest.approx(car_drive.meta["declination_deg"], abs=0.5)
    assert "world magnetic model" in source and "no date" in source
    lat, lon, alt = car_drive.meta["site"]
    assert dec == pytest.approx(earth_field(lat, lon, alt, 2026.0).declination_deg, abs=0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeclinationWarning)
        out, _ = estimate(bare, "ekf")
    assert out.meta["declination_deg"] == dec and out.meta["declination_source"] == source
    assert out.meta["estimator_settings"]["declination"] == pytest.approx(math.radians(dec))


def test_unknown_declination_is_a_warning() -> None:
    log = simulate("car", 2, duration_s=30.0)
    bare = _without(log, "gps", meta_drop=("declination_deg",))
    with pytest.warns(DeclinationWarning, match="declination is unknown"):
        out, _ = estimate(bare, "ekf")
    assert "declination_deg" not in out.meta
    # No warning where the heading does not come from the magnetometer, or the declination is given.
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeclinationWarning)
        estimate(bare, "ekf", {"use_mag": False})
        estimate(bare, "ekf", {"declination": 0.1})
        estimate(_without(bare, "mag"), "ekf")


def test_cli_estimate_warns_without_a_declination(tmp_path, capsys) -> None:
    log = _without(simulate("car", 2, duration_s=20.0), "gps", meta_drop=("declination_deg",))
    write_log(log, tmp_path / "drive.h5")
    assert main(["estimate", str(tmp_path / "drive.h5"), "-o", str(tmp_path / "est.h5"), "-q"]) == 0
    assert "mpo-ahrs: warning:" in capsys.readouterr().err


@pytest.mark.parametrize("fmt", ["h5", "csv"])
def test_cli_output_holds_euler_sigma_and_flags(tmp_path, fmt) -> None:
    log = simulate("car", 4, duration_s=30.0)
    write_log(log, tmp_path / f"run.{fmt}")
    assert main(["estimate", str(tmp_path / f"run.{fmt}"), "-o", str(tmp_path / f"est.{fmt}"), "-q"]) == 0
    out = read_log(tmp_path / f"est.{fmt}", required=())
    _, res = estimate(read_log(tmp_path / f"run.{fmt}"), "ekf")
    att = out["att"]
    assert att.columns == ("est_roll", "est_pitch", "est_yaw", "est_sigma_roll", "est_sigma_pitch", "est_sigma_yaw",
                           "est_flags")
    np.testing.assert_array_equal(att.t, res.t)
    np.testing.assert_array_equal(att.data[:, :3], res.euler)
    np.testing.assert_array_equal(att.data[:, 3:6], res.sigma)
    np.testing.assert_array_equal(att.data[:, 6].astype(np.uint32), res.flags)


# ---------------------------------------------------------------------------------- compare


@pytest.fixture(scope="module")
def distorted_drives():
    """A calibration drive and a second drive of the same vehicle (distorted magnetometer)."""
    cal_drive = simulate("car", 2001, vehicle_seed=1001, duration_s=600.0)
    drive = simulate("car", 1001, duration_s=150.0)
    return cal_drive, drive


def test_compare_with_mag_cal_labels_and_seconds_from_start(distorted_drives, tmp_path, capsys) -> None:
    cal_drive, drive = distorted_drives
    calibrate_harmonic(cal_drive, "gps").to_json(tmp_path / "cal.json")
    # The drive on an epoch clock: reports and plots count seconds from the start.
    epoch = 1.7e9
    shifted = SensorLog({k: type(s)(s.kind, s.t + epoch, s.data) for k, s in drive.streams.items()}, dict(drive.meta))
    path = tmp_path / "drive.h5"
    write_log(shifted, path)
    runs = {}
    for extra in ([], ["--mag-cal", str(tmp_path / "cal.json")]):
        assert main(["compare", str(path), "--estimator", "ekf", "--json", "--plots", str(tmp_path / "plots"), *extra]) == 0
        runs[bool(extra)] = json.loads(capsys.readouterr().out)
    raw, cal = runs[False], runs[True]
    assert raw["magnetometer"] == "as logged: simulated with hard- and soft-iron distortion, no calibration applied"
    assert cal["magnetometer"] == "calibrated here: harmonic calibration from cal.json"
    assert cal["estimators"]["ekf"]["rms_deg"]["yaw"] < 0.5 * raw["estimators"]["ekf"]["rms_deg"]["yaw"]
    assert raw["window_s"] == pytest.approx([10.0, drive.t_imu[-1] - drive.t_imu[0]])
    assert raw["log_start_s"] == pytest.approx(epoch + drive.t_imu[0])
    # Plot names from the file name (the log's metadata source has colons).
    assert ":" in drive.meta["source"]
    assert sorted(p.split("/")[-1] for p in raw["plots"]) == ["drive_angles.png", "drive_diff.png"]
    assert main(["compare", str(path), "--estimator", "ekf"]) == 0
    text = capsys.readouterr().out
    assert f"scored 10.0-{drive.t_imu[-1] - drive.t_imu[0]:.1f} s from the start" in text
    assert f"| drive.h5 | truth | 10.0-" in text


def test_plot_axes_in_seconds_from_start(distorted_drives, tmp_path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpo_ahrs import realval

    _, drive = distorted_drives
    shifted = SensorLog({k: type(s)(s.kind, s.t + 1.7e9, s.data) for k, s in drive.streams.items()}, dict(drive.meta))
    comp = compare_log(shifted, ["ekf"])
    seen = []
    original = realval.save_figure

    def keep(fig, path):
        seen.append([ax.get_xlim() for ax in fig.axes])
        return original(fig, path)

    realval.save_figure = keep
    try:
        paths = realval.plot_comparison(comp, tmp_path)
    finally:
        realval.save_figure = original
    assert [p.name for p in paths] == ["sim_car_seed_1001_vehicle_seed_1001_angles.png",
                                       "sim_car_seed_1001_vehicle_seed_1001_diff.png"]
    for limits in seen:
        for lo, hi in limits:
            assert -20.0 < lo < 5.0 and hi < drive.duration() + 20.0
    plt.close("all")


def test_file_stem() -> None:
    assert file_stem("sim:car:seed=1:vehicle_seed=1") == "sim_car_seed_1_vehicle_seed_1"
    assert file_stem("flight 75.v2-a_b") == "flight_75.v2-a_b"


def test_magnetometer_labels_say_what_is_known() -> None:
    from mpo_ahrs.realval import magnetometer_rule

    log = SensorLog(meta={"source": "x.csv"})
    log.add("mag", [0.0, 1.0], [[20.0, 0.0, 40.0]] * 2)
    assert "does not say whether the logger calibrated it" in magnetometer_rule(log)[2]
    log.meta["mag_calibrated"] = True
    assert "calibrated by the logger (the reader says so)" in magnetometer_rule(log)[2]
    sim = SensorLog(log.streams, {"source": "sim:car:seed=1", "distortion": False})
    assert magnetometer_rule(sim)[2] == "as logged: simulated without distortion, no calibration applied"
