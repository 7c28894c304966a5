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
