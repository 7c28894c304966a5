"""The command line's help states what the code does: defaults read from the core, the
magnetometer rule of `compare`, and `estimate` keeping each estimator's own defaults."""

from __future__ import annotations

import re

import pytest

from mpo_ahrs import _core
from mpo_ahrs.cli import build_parser, main
from mpo_ahrs.estimate import vehicle_settings
from mpo_ahrs.io import read_log


def _help_text(capsys: pytest.CaptureFixture[str], *command: str) -> str:
    """The ``--help`` text of a subcommand, whitespace collapsed (argparse wraps lines)."""
    with pytest.raises(SystemExit):
        build_parser().parse_args([*command, "--help"])
    return re.sub(r"\s+", " ", capsys.readouterr().out)


def test_estimate_help_gives_each_mpos_own_defaults(capsys):
    text = _help_text(capsys, "estimate")
    mpo, esmpo = _core.PyMpo().settings(), _core.PyEsmpo().settings()
    # The two MPOs differ (Euler 2 s / 5 terms, error-state 20 s / 4): one default for both was wrong.
    assert (mpo["horizon"], mpo["terms"]) != (esmpo["horizon"], esmpo["terms"])
    assert f"default {mpo['horizon']:g} for mpo, {esmpo['horizon']:g} for esmpo" in text
    assert f"default {mpo['terms']} for mpo, {esmpo['terms']} for esmpo" in text
    assert "ellipsoid or vector: corrects the field" in text


def test_estimate_keeps_the_esmpo_default_horizon(tmp_path):
    run, est, est3 = tmp_path / "run.h5", tmp_path / "est.h5", tmp_path / "est3.h5"
    assert main(["simulate", "car", "--seed", "3", "--duration", "40", "-o", str(run)]) == 0
    assert main(["estimate", str(run), "--estimator", "esmpo", "-q", "-o", str(est)]) == 0
    assert main(["estimate", str(run), "--estimator", "esmpo", "--horizon", "3", "--terms", "6", "-q",
                 "-o", str(est3)]) == 0
    used = read_log(est, required=()).meta["estimator_settings"]
    assert (used["horizon"], used["terms"]) == (_core.PyEsmpo().settings()["horizon"],
                                               _core.PyEsmpo().settings()["terms"])
    used3 = read_log(est3, required=()).meta["estimator_settings"]
    assert (used3["horizon"], used3["terms"]) == (3.0, 6)


def test_compare_help_states_the_magnetometer_rule_applied(capsys):
    text = _help_text(capsys, "compare")
    assert "flags as uncalibrated is not used" in text and "sphere fit" not in text
    assert vehicle_settings({"vehicle": "flight", "mag_calibrated": False})["use_mag"] is False


def test_estimate_and_compare_take_the_gap_options(tmp_path, capsys):
    from mpo_ahrs.io import write_log
    from mpo_ahrs.sim import Impairments, simulate

    run, est = tmp_path / "gaps.csv", tmp_path / "est.csv"
    write_log(simulate("car", 3, duration_s=120.0, impairments=Impairments(imu_gaps=2, imu_gap_s=(2.0, 3.0))), run)
    # The reader's refusal names the command-line options that accept the gaps.
    assert main(["estimate", str(run), "-q", "-o", str(est)]) == 2
    err = capsys.readouterr().err
    assert "--max-gap S" in err and "--max-imu-gap S" in err
    assert main(["estimate", str(run), "-q", "--max-gap", "5", "-o", str(est)]) == 0
    assert "IMU_GAP': 2" in capsys.readouterr().out  # restarted at both gaps (default max_imu_gap 1 s)
    assert main(["estimate", str(run), "-q", "--max-gap", "5", "--max-imu-gap", "4", "-o", str(est)]) == 0
    assert "IMU_GAP" not in capsys.readouterr().out
    assert read_log(est, required=(), max_gap_s=5.0).meta["estimator_settings"]["max_imu_gap"] == 4.0
    assert main(["evaluate", str(est), "--max-gap", "5"]) == 0
    assert main(["compare", str(run), "--estimator", "ekf", "--max-gap", "5", "--max-imu-gap", "4", "--json"]) == 0
    assert main(["compare", str(run), "--estimator", "ekf"]) == 2


def test_validation_messages_name_settings_the_command_line_has(capsys):
    """Every command-line option a validation message names exists on estimate and compare."""
    import inspect

    from mpo_ahrs import validate

    named = set(re.findall(r"--[a-z][a-z-]+", inspect.getsource(validate)))
    assert named, "the validator names no option"
    for command in ("estimate", "compare", "evaluate"):
        text = _help_text(capsys, command)
        for option in named - ({"--max-imu-gap"} if command == "evaluate" else set()):
            assert option in text, (command, option)
