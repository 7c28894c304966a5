"""A PX4 ULog: estimate the attitude and compare with PX4's own onboard estimate.

    python examples/ulog.py [LOG.ulg]

Without an argument it reads the sample log of the shared data folder (``../shared/data/px4``
beside the repository, or the folder ``MPO_AHRS_SHARED`` names).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import mpo_ahrs
from mpo_ahrs.realval import compare_log, format_agreement

root = Path(__file__).resolve().parents[1]
default = Path(os.environ.get("MPO_AHRS_SHARED", root.parent / "shared")) / "data" / "px4" / "sample.ulg"
path = Path(sys.argv[1]) if len(sys.argv) > 1 else default

log = mpo_ahrs.read_log(path)  # sensor_combined, the magnetometer and vehicle_attitude as the reference
print(f"{path.name}: {log.duration():.0f} s, {len(log['imu'])} IMU samples, streams {', '.join(log.streams)}")
comp = compare_log(log, ["ekf", "eskf"], source=str(path))
print(format_agreement([comp]))
print(f"magnetometer: {comp.magnetometer}")
assert all(a.rms_deg["roll"] < 2.0 and a.rms_deg["pitch"] < 2.0 for a in comp.agreements.values())
