"""Every output of the four estimators on a fixed set of runs, saved or compared bit for bit.

A change that must not change behaviour (a re-layout of the core, settings moved between
languages) is checked by saving the outputs before it and comparing after it::

    python tools/reference_outputs.py save /path/ref.npz     # before
    python tools/reference_outputs.py check /path/ref.npz    # after: exit 1 on any difference

The runs: simulated car and flight, two seeds each, distorted and calibrated as in ``mpo-ahrs
paper`` (the harmonic fit on a calibration drive, the ellipsoid when every drive is refused) and
undistorted without calibration; BROAD trials 9D and one 6D (no magnetometer); the UMN Thor
flight; PX4's sample.ulg. Compare with the same build profile on both sides (floating-point
contraction and inlining differ between profiles).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
ESTIMATORS = ("ekf", "mpo", "eskf", "esmpo")
SEEDS = (0, 1)
BROAD_9D = ("07_undisturbed_fast_rotation_B", "16_undisturbed_fast_translation_B", "25_disturbed_tapping_B",
            "33_disturbed_attached_magnet_2cm")
BROAD_6D = ("09_undisturbed_fast_rotation_with_breaks_B",)
FIELDS = ("quat", "euler", "gyro_bias", "sigma", "flags")


def _runs():
    """(name, log, calibration) for every run."""
    from mpo_ahrs.paper import calibrate_vehicle
    from mpo_ahrs.readers import read_foreign
    from mpo_ahrs.sim import simulate

    for scenario in ("car", "flight"):
        for seed in SEEDS:
            cal = calibrate_vehicle(scenario, seed, None)[0]
            yield f"{scenario}{seed}_calibrated", simulate(scenario, seed, vehicle_seed=seed), cal
            yield f"{scenario}{seed}_undistorted", simulate(scenario, seed, vehicle_seed=seed, distortion=False), None
    for trial in BROAD_9D + BROAD_6D:
        log = read_foreign(SHARED / "broad" / f"{trial}.hdf5")
        if trial in BROAD_6D:
            del log.streams["mag"]
        yield f"broad_{trial[:2]}", log, None
    yield "thor", read_foreign(SHARED / "umn_thor" / "thor_flight75.mat"), None
    yield "px4_sample", read_foreign(SHARED / "px4" / "sample.ulg"), None


def compute() -> dict[str, np.ndarray]:
    from mpo_ahrs.estimate import estimate

    out: dict[str, np.ndarray] = {}
    for name, log, cal in _runs():
        if cal is not None and hasattr(cal, "coefficients"):
            out[f"{name}/cal"] = np.asarray(cal.coefficients, dtype=float)
        for est in ESTIMATORS:
            _, res = estimate(log, est, mag_cal=cal)
            for f in FIELDS:
                out[f"{name}/{est}/{f}"] = getattr(res, f)
        print(name, "done", file=sys.stderr, flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("action", choices=["save", "check"])
    p.add_argument("path", type=Path)
    a = p.parse_args(argv)
    new = compute()
    if a.action == "save":
        np.savez_compressed(a.path, **new)
        print(f"saved {len(new)} arrays to {a.path}")
        return 0
    ref = dict(np.load(a.path))
    missing = sorted(set(ref) ^ set(new))
    differ = sorted(k for k in set(ref) & set(new)
                    if ref[k].dtype != new[k].dtype or not np.array_equal(ref[k], new[k]))
    for k in missing:
        print(f"only in {'reference' if k in ref else 'new'}: {k}")
    for k in differ:
        d = np.abs(ref[k].astype(float) - new[k].astype(float)) if ref[k].shape == new[k].shape else None
        print(f"differs: {k}" + ("" if d is None else f" (max |diff| {np.nanmax(d):.3g}, {np.count_nonzero(d)} entries)"))
    print(f"{len(ref)} reference arrays: {len(differ)} differ, {len(missing)} unmatched")
    return 1 if missing or differ else 0


if __name__ == "__main__":
    sys.exit(main())
