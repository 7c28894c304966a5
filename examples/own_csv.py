"""Your own CSV: write sensor data with units in the header, read it back, estimate, score.

The CSV here is made from a simulated drive so that the example runs anywhere; with your own
file, start at ``read_log``. The header names each column with its unit in brackets; the reader
converts deg/s, g, gauss and the other units it knows to SI, and refuses values whose magnitude
betrays another unit than the one written.

    python examples/own_csv.py [OUT_DIR]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

import mpo_ahrs

out_dir = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp())
out_dir.mkdir(parents=True, exist_ok=True)
csv = out_dir / "my_drive.csv"

# A 2-minute car drive as a logger would write it: gyro in deg/s, accelerometer in g, field in
# uT, one row per IMU sample, the GPS columns filled once a second.
log = mpo_ahrs.simulate("car", 7, duration_s=120.0, distortion=False)
imu, mag, gps = log["imu"], log["mag"], log["gps"]
fix = {round(t, 6): row for t, row in zip(gps.t, gps.data)}
with csv.open("w") as f:
    f.write("# vehicle: \"car\"\n")
    f.write("time [s],gyro_x [deg/s],gyro_y [deg/s],gyro_z [deg/s],accel_x [g],accel_y [g],accel_z [g],"
            "mag_x [uT],mag_y [uT],mag_z [uT],lat [deg],lon [deg],alt [m],vel_n [m/s],vel_e [m/s],vel_d [m/s]\n")
    for t, row, m in zip(imu.t, imu.data, mag.data):
        g = fix.get(round(t, 6))
        cells = [*np.degrees(row[:3]), *(row[3:] / 9.80665), *m] + (list(g) if g is not None else [""] * 6)
        f.write(f"{float(t)!r}," + ",".join(c if c == "" else repr(float(c)) for c in cells) + "\n")

# Read it (validated: units, finite values, increasing timestamps), estimate, look at the result.
drive = mpo_ahrs.read_log(csv)
est_log, res = mpo_ahrs.estimate(drive, "ekf")
roll, pitch, yaw = np.degrees(res.euler[-1])
print(f"{csv.name}: {len(res.t)} samples; final roll {roll:.2f}°, pitch {pitch:.2f}°, yaw {yaw:.2f}° "
      f"(yaw in (-180, 180]); flags used: {', '.join(k for k, v in res.flag_counts().items() if v)}")

# The output file holds the quaternion and gyro bias ('est'), the Euler angles, their one-sigma
# and the flags ('att'); this log has no reference attitude of its own, so score against the
# simulator's truth.
est_log.streams["ref"] = log["ref"]
mpo_ahrs.write_log(est_log, out_dir / "my_drive_est.h5")
summary, _ = mpo_ahrs.evaluate_log(est_log, skip_s=10.0)
errors = summary["errors_deg"]
print("mean |error| after 10 s: " + ", ".join(f"{a} {errors[a]['mean']:.2f}°" for a in ("roll", "pitch", "yaw")))
assert errors["yaw"]["mean"] < 2.0
