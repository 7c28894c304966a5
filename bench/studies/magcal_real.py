"""Ellipsoid calibration on the real recordings (issue 3): field-norm spread before and after.

For each recording (x-io Fusion, PX4 ``sample.ulg``, the BROAD trials) read with
``mpo_ahrs.io.read_log``: the raw field-norm spread (std of |m| over its mean, all samples), and
the attitude-independent ellipsoid fit (``model="auto"``, robust, no expected strength: these
logs carry no site or date) with its before/after norm spread (std of |m|/B over the inliers, %),
its model, inliers and coverage, or the refusal and its reason.

    python bench/studies/magcal_real.py [--data DIR]   # DIR default ../shared/data (or $MPO_AHRS_SHARED/data)
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from mpo_ahrs.calibrate import calibrate_ellipsoid
from mpo_ahrs.io import read_log
from mpo_ahrs.log import LogError


def default_data() -> Path:
    shared = os.environ.get("MPO_AHRS_SHARED")
    root = Path(shared) if shared else Path(__file__).resolve().parents[3] / "shared"
    return root / "data"


def recordings(data: Path) -> list[Path]:
    return [data / "xio_fusion" / "sensor_data.csv", data / "px4" / "sample.ulg",
            *sorted((data / "broad").glob("*.hdf5"))]


def row(path: Path, data: Path) -> str:
    name = str(path.relative_to(data))
    try:
        log = read_log(path, required=("mag",))
    except LogError as e:
        return f"| {name} | - | unreadable: {e} | | | |"
    m = log["mag"].data
    norm = np.linalg.norm(m, axis=1)
    raw = f"{100 * norm.std() / norm.mean():.2f}"
    try:
        cal = calibrate_ellipsoid(log, "auto", level_fallback=False)
    except LogError as e:
        reason = str(e).split("refused: ", 1)[-1]
        return f"| {name} | {len(m)} | {raw} | refused: {reason} | | |"
    return (f"| {name} | {len(m)} | {raw} | {cal.model}: {cal.before['std_pct']:.2f} → {cal.after['std_pct']:.2f} | "
            f"{cal.n_inliers} | {cal.span.coverage['coverage']:.2f} |")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, default=default_data())
    a = p.parse_args(argv)
    print("| recording | samples | raw norm spread (%) | ellipsoid fit: norm spread before → after (%) | "
          "inliers | coverage |")
    print("|---|---|---|---|---|---|")
    for path in recordings(a.data):
        print(row(path, a.data), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
