"""The Euler filters' pitch domain on the command line: `estimate` switches to the error-state
filter (or recommends it) and `compare` runs it beside, on a real BROAD trial whose pitch reaches
89.8°, and say so; a trial that stays level is left alone."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mpo_ahrs.cli import main
from mpo_ahrs.domain import EULER_PITCH_LIMIT_DEG, advice, check_pitch
from mpo_ahrs.io import read_log, write_log

SHARED = Path(os.environ.get("MPO_AHRS_SHARED", Path(__file__).resolve().parents[2] / "shared"))
BROAD = SHARED / "data" / "broad"
STEEP = BROAD / "24_disturbed_tapping_A.hdf5"  # hand-held rotations up to 89.8° pitch
LEVEL = BROAD / "10_undisturbed_slow_translation_A.hdf5"  # translations, pitch below 15°


def _pitch_beyond(path: Path) -> int:
    """Samples of an estimate file whose pitch (scipy's Z-Y-X angles) exceeds the limit."""
    q = read_log(path, required=("est",))["est"].data[:, :4]
    pitch = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler("ZYX", degrees=True)[:, 1]
    return int(np.count_nonzero(np.abs(pitch) > EULER_PITCH_LIMIT_DEG))


def test_check_and_advice_by_hand() -> None:
    t = np.arange(6) * 0.5
    pitch = np.radians([0.0, 79.0, 81.0, -85.0, 10.0, 80.5])
    c = check_pitch("ekf", t, pitch)
    assert (c.outside, c.first_t, c.samples) == (3, 1.0, 6) and c.max_pitch_deg == pytest.approx(85.0)
    assert check_pitch("ekf", t, pitch, saturated=4).outside == 4
    assert advice(check_pitch("ekf", t, np.zeros(6)), {}, chosen=False) == (None, None)
    use, msg = advice(c, {"vehicle": "unknown"}, chosen=False)
    assert use == "eskf" and "3 of 6 samples" in msg and "using eskf" in msg
    assert advice(check_pitch("mpo", t, pitch), {}, chosen=False, beside=True)[0] == "esmpo"
    for meta, chosen in (({"vehicle": "car"}, False), ({}, True)):
        use, msg = advice(c, meta, chosen)
        assert use is None and "--estimator eskf" in msg


def test_estimate_switches_or_recommends(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    kept = tmp_path / "ekf.h5"
    assert main(["estimate", str(STEEP), "--estimator", "ekf", "-o", str(kept), "-q"]) == 0
    text = capsys.readouterr().out
    n = _pitch_beyond(kept)
    assert n > 500  # the EKF follows the trial's steep pitch: its own estimate leaves the domain
    assert f"ekf: pitch beyond ±80° on {n} of" in text and "--estimator eskf (the all-attitude" in text
    assert "wrote" in text and "(ekf)" in text and read_log(kept, required=("est",)).meta["estimator"] == "ekf"

    auto = tmp_path / "auto.h5"
    assert main(["estimate", str(STEEP), "-o", str(auto), "-q"]) == 0
    text = capsys.readouterr().out
    assert f"on {n} of" in text and "using eskf, the all-attitude error-state filter, instead" in text
    assert "(eskf)" in text and read_log(auto, required=("est",)).meta["estimator"] == "eskf"

    # A log that names its vehicle keeps the Euler filter (its presets are tuned for it), with the advice.
    log = read_log(STEEP)
    log.meta["vehicle"] = "car"
    car = tmp_path / "car_in.h5"
    write_log(log, car)
    assert main(["estimate", str(car), "-o", str(tmp_path / "car.h5"), "-q"]) == 0
    text = capsys.readouterr().out
    assert "(ekf)" in text and "--estimator eskf (the all-attitude" in text

    level = tmp_path / "level.h5"
    assert main(["estimate", str(LEVEL), "-o", str(level), "-q"]) == 0
    text = capsys.readouterr().out
    assert _pitch_beyond(level) == 0 and "pitch beyond" not in text and "(ekf)" in text


def test_compare_runs_the_error_state_filter_beside(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", str(STEEP), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert list(rep["estimators"]) == ["ekf", "mpo", "eskf", "esmpo"]
    assert len(rep["notes"]) == 2 and all(re.search(r"also running es(kf|mpo)", n) for n in rep["notes"])
    assert main(["compare", str(STEEP), "--estimator", "ekf", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert list(rep["estimators"]) == ["ekf"] and "--estimator eskf" in rep["notes"][0]
    assert main(["compare", str(LEVEL), "--estimator", "ekf", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["notes"] == []
