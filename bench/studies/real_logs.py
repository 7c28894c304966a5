"""Agreement of our EKF and MPO with the onboard estimators / ground truth of the shared real logs
(issue 6): RMS roll/pitch/yaw difference per log and estimator, the reference checks, and plots.

    python bench/studies/real_logs.py [--out out/real_logs] [--diagnostics]

Writes OUT/agreement.md (the tables), OUT/agreement.json (everything) and OUT/CONFIG_LOG_*.png.
Two configurations, each the same for every log (see ``mpo_ahrs.realval``): ``defaults`` (the
settings ``mpo-ahrs estimate`` uses: an aircraft levels on the accelerometer only without fresh
GPS) and ``accel_when_gps`` (per-sample levelling with GPS compensation also in flight, the one
setting that changes the Thor result). ``--diagnostics`` adds the UMN Thor flight with the IMU as
logged (the onboard filter's gyro and accelerometer bias estimates already removed, from its
first valid solution on): it isolates what the missing accelerometer-bias states of our filters
cost against a GPS/INS reference.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from mpo_ahrs.io import read_log
from mpo_ahrs.log import SensorLog
from mpo_ahrs.readers import read_thor
from mpo_ahrs.realval import compare_log, format_agreement, plot_comparison, reference_checks

DATA = Path(os.environ.get("MPO_AHRS_SHARED", Path(__file__).resolve().parents[3] / "shared")) / "data"
LOGS = {
    "px4_sample": DATA / "px4" / "sample.ulg",
    "px4_sitl": DATA / "px4" / "sitl_with_groundtruth.ulg",
    "umn_thor": DATA / "umn_thor" / "thor_flight75.mat",
}


def thor_onboard_corrected_imu() -> SensorLog:
    """The Thor log with the IMU as logged, from the onboard filter's first valid solution on
    (before it the logged values are raw, so the stream would step)."""
    log = read_thor(LOGS["umn_thor"], imu="logged")
    t0 = log["ref"].t[0]
    for kind, s in list(log.streams.items()):
        keep = s.t >= t0
        log.streams[kind] = type(s)(kind, s.t[keep], s.data[keep])
    log.meta["source"] = str(LOGS["umn_thor"]).replace(".mat", "_onboard_corrected_imu.mat")
    return log


#: Configurations: explicit settings added to the vehicle-derived ones, the same for every log.
CONFIGS: dict[str, dict[str, object]] = {"defaults": {}, "accel_when_gps": {"accel_when_gps": True}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/real_logs", help="output folder (default out/real_logs)")
    ap.add_argument("--diagnostics", action="store_true", help="add the Thor run with the onboard-corrected IMU")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)

    logs = {name: read_log(p) for name, p in LOGS.items()}
    if a.diagnostics:
        logs["umn_thor_onboard_corrected_imu"] = thor_onboard_corrected_imu()
    doc: dict[str, dict] = {}
    tables = []
    for config, settings in CONFIGS.items():
        comps = []
        for name, log in logs.items():
            comp = compare_log(log, settings=settings)
            comps.append(comp)
            plots = [str(p) for p in plot_comparison(comp, out, stem=f"{config}_{name}")]
            doc.setdefault(name, {"reference_checks": reference_checks(log)})[config] = {**comp.summary(),
                                                                                       "plots": plots}
            print(f"{config} {name}: done ({comp.magnetometer})", file=sys.stderr)
        tables.append(f"{config} ({settings or 'vehicle settings only'}):\n\n{format_agreement(comps)}\n")
    text = "\n".join(tables)
    (out / "agreement.md").write_text(text)
    (out / "agreement.json").write_text(json.dumps(doc, indent=2))
    print(text)
    for name, d in doc.items():
        for check, v in d["reference_checks"].items():
            print(f"{name} {check}: " + ", ".join(
                f"{k} {x:.2f}" if isinstance(x, float) else f"{k} {x}" for k, x in v.items()))
    print(f"wrote {out}/agreement.md, agreement.json and the plots")
    return 0


if __name__ == "__main__":
    sys.exit(main())
