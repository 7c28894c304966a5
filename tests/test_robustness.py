"""Adversarial input to the four estimators through their public API: invalid settings, and
(further below) degenerate samples and timing. Every failure must be a clear error naming the
setting or sample; every output a finite, honest estimate."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from mpo_ahrs.estimate import ESTIMATORS, make_estimator
from mpo_ahrs.log import LogError

NAMES = list(ESTIMATORS)


#: Values of the wrong type for a setting (the right type is a float, bool, int or string).
WRONG_TYPES = [("tilt_noise", "abc"), ("tilt_noise", None), ("tilt_noise", [1.0, 2.0]), ("gyro_bias", "yes"),
               ("use_mag", 0), ("body_velocity", 3), ("gate_timeout", "x"), ("gate_recover", -3), ("terms", -1),
               ("terms", 1.5)]


@pytest.mark.parametrize("name, key, value", [(n, k, v) for n in NAMES for k, v in WRONG_TYPES
                                              if k in ESTIMATORS[n].setting_names()])
def test_wrongly_typed_setting_is_a_value_error_naming_it(name: str, key: str, value: object) -> None:
    with pytest.raises(ValueError, match=key) as info:
        ESTIMATORS[name](**{key: value})
    assert repr(value) in str(info.value)
    with pytest.raises(LogError, match=key):
        make_estimator(name, {}, {key: value})


@pytest.mark.parametrize("name", NAMES)
def test_invalid_values_name_the_setting(name: str) -> None:
    cls = ESTIMATORS[name]
    with pytest.raises(ValueError, match="heading_correction"):
        cls(heading_correction=[0.0, float("nan"), 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="gps_min_speed"):
        cls(gps_min_speed=float("inf"))
    # Degrees where radians are expected: 10 "rad" of declination is no angle east of north.
    with pytest.raises(ValueError, match="declination"):
        cls(declination=10.0)
    assert cls(declination=-3.0).settings()["declination"] == -3.0
    if "gain_param" in cls.setting_names():
        with pytest.raises(ValueError, match="gain_param"):
            cls(gain_policy="on-change", gain_param=-1.0)
        with pytest.raises(ValueError, match="gain_param"):
            cls(gain_policy="periodic", gain_param=float("nan"))


def test_cli_reports_a_wrongly_typed_setting(tmp_path) -> None:
    """``--set tilt_noise=abc`` used to end in a TypeError traceback."""
    from mpo_ahrs.io import write_log
    from mpo_ahrs.sim import simulate

    log_path = tmp_path / "run.h5"
    write_log(simulate("car", 0, duration_s=5.0), log_path)
    r = subprocess.run([sys.executable, "-m", "mpo_ahrs.cli", "estimate", str(log_path), "-q", "--set", "tilt_noise=abc",
                        "-o", str(tmp_path / "est.h5")], capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    assert "tilt_noise" in r.stderr and "'abc'" in r.stderr and "Traceback" not in r.stderr
