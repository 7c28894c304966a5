"""Streaming: feed samples one at a time as they arrive, read the attitude after each IMU sample.

The calls in time order (at equal timestamps the IMU sample first, then the magnetometer, then
the GPS) give exactly what the batch call ``process`` gives on the same samples;
``mpo_ahrs.stream_order`` yields that order for recorded data.

    python examples/streaming.py
"""

from __future__ import annotations

import numpy as np

import mpo_ahrs

log = mpo_ahrs.simulate("flight", 3, duration_s=60.0)
imu, mag, gps = log["imu"], log["mag"], log["gps"]

# Settings in SI units; an aircraft's GPS course is its track, not its heading.
ekf = mpo_ahrs.Ekf(gps_course_is_heading=False, declination=np.radians(log.meta["declination_deg"]))
rows = []
for kind, i in mpo_ahrs.stream_order(imu.t, mag.t, gps.t):
    if kind == "imu":
        ekf.update_imu(imu.t[i], imu.data[i, :3], imu.data[i, 3:])   # rad/s, m/s^2
    elif kind == "mag":
        ekf.update_mag(mag.t[i], mag.data[i])                         # uT
    elif kind == "gps":
        ekf.update_gps(gps.t[i], gps.data[i, :3], gps.data[i, 3:])   # lat deg, lon deg, alt m; NED m/s
    else:  # "output": the estimate at IMU sample i
        out = ekf.output()
        rows.append(out["euler"])
        if i % 2000 == 0:
            r, p, y = np.degrees(out["euler"])
            s = np.degrees(out["sigma"])
            print(f"t = {imu.t[i]:5.1f} s  roll {r:6.2f}°  pitch {p:6.2f}°  yaw {y:7.2f}°  "
                  f"(1-sigma {s[0]:.2f}, {s[1]:.2f}, {s[2]:.2f}°)")

# The same samples in one batch call: identical, bit for bit.
batch = mpo_ahrs.Ekf(gps_course_is_heading=False, declination=np.radians(log.meta["declination_deg"])).process(
    imu.t, imu.data, mag.t, mag.data, gps.t, gps.data)
assert np.array_equal(np.array(rows), batch["euler"])
print(f"streamed {len(rows)} IMU samples: identical to process()")
