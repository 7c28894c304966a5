"""Magnetometer calibration: fit on one drive, apply to another drive of the same vehicle.

The harmonic (swinging) calibration fits the heading error against the GPS course of a car; the
field calibrations (``calibrate_ellipsoid``, ``calibrate_vector``) fit the hard and soft iron.
Each is saved as JSON and applied with ``estimate(..., mag_cal=...)`` or
``mpo-ahrs estimate --mag-cal FILE``.

    python examples/calibration.py [OUT_DIR]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import mpo_ahrs

out_dir = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp())
out_dir.mkdir(parents=True, exist_ok=True)

# Vehicle 1000's magnetometer is distorted by its hard and soft iron; drive 2000 calibrates it.
cal_drive = mpo_ahrs.simulate("car", 2000, vehicle_seed=1000, duration_s=600.0)
drive = mpo_ahrs.simulate("car", 1000, duration_s=300.0)

cal = mpo_ahrs.calibrate_harmonic(cal_drive, "gps")
cal.to_json(out_dir / "cal.json")
print(f"harmonic calibration: RMS heading error {cal.rms_before * 57.2958:.2f}° -> {cal.rms_residual * 57.2958:.2f}° "
      f"on the calibration drive; written to {out_dir / 'cal.json'}")

for label, mag_cal in (("raw", None), ("calibrated", mpo_ahrs.load_calibration(out_dir / "cal.json"))):
    est_log, _ = mpo_ahrs.estimate(drive, "ekf", mag_cal=mag_cal)
    yaw = mpo_ahrs.evaluate_log(est_log, skip_s=10.0)[0]["errors_deg"]["yaw"]["mean"]
    print(f"{label:>10}: mean |yaw error| {yaw:.2f}°")
    if mag_cal is not None:
        assert yaw < 1.0
