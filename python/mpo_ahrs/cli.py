"""The ``mpo-ahrs`` command line: simulate, estimate, evaluate, and the feature subcommands
(calibrate, compare, paper, ...) that their modules register.

Every subcommand explains its options with ``--help``; units are SI unless an option says
otherwise (angles on the command line are in degrees where the name says ``_deg``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

from .log import LogError

__all__ = ["main", "build_parser"]

#: Modules that contribute subcommands through a ``register_cli(subparsers)`` function.
PLUGIN_MODULES = (".calibrate", ".realval", ".paper", ".bench")

def _parse_settings(items: Sequence[str]) -> dict[str, Any]:
    """``key=value`` pairs; values parsed as JSON when they can be (numbers, true/false, lists)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise LogError(f"--set expects key=value, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def _cmd_simulate(a: argparse.Namespace) -> int:
    from .io import write_log
    from .sim import simulate

    log = simulate(
        a.scenario,
        a.seed,
        vehicle_seed=a.vehicle_seed,
        rate_hz=a.rate,
        duration_s=a.duration,
        distortion=not a.no_distortion,
        ideal=a.ideal,
        reference=a.reference,
    )
    write_log(log, a.output)
    print(f"wrote {a.output}: {a.scenario} seed {a.seed}, {log.duration():.0f} s, "
          f"{len(log['imu'])} IMU samples, {len(log['gps'])} GPS fixes")
    return 0


def _cmd_estimate(a: argparse.Namespace) -> int:
    from .domain import advice, check_file
    from .estimate import estimate_file

    settings = _parse_settings(a.set)
    estimator = a.estimator or "ekf"
    if estimator in ("mpo", "esmpo"):
        settings.update({k: v for k, v in (("horizon", a.horizon), ("terms", a.terms)) if v is not None})
    elif a.horizon is not None or a.terms is not None:
        raise LogError("--horizon and --terms apply to --estimator mpo and esmpo only")

    def run(name: str) -> dict[str, int]:
        return estimate_file(a.log, a.output, name, settings, chunk_samples=a.chunk, progress=not a.quiet,
                             mag_cal=a.mag_cal)

    counts = run(estimator)
    if estimator in ("ekf", "mpo"):
        check, meta = check_file(estimator, a.output, counts.get("PITCH_SATURATED", 0), a.chunk)
        switch, message = advice(check, meta, chosen=a.estimator is not None)
        if message:
            print(message)
        if switch:
            estimator = switch
            counts = run(estimator)
    used = {k: v for k, v in counts.items() if v}
    print(f"wrote {a.output} ({estimator}); status counts: {used}")
    return 0


def _cmd_evaluate(a: argparse.Namespace) -> int:
    from .evaluate import evaluate_log, format_table
    from .io import read_log

    log = read_log(a.estimate, required=())
    summary, _ = evaluate_log(log, skip_s=a.skip)
    if a.json:
        print(json.dumps(summary, indent=2))
    else:
        name = (summary["estimator"] or "estimate").upper()
        print(format_table({name: summary["errors_deg"]}, title=f"{a.estimate}: absolute errors (deg), "
                           f"{summary['samples']} samples"))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mpo-ahrs",
        description="GPS-aided attitude and heading estimation (EKF and Kautz-basis MPO): simulate the "
        "paper's car and flight tests, estimate roll/pitch/yaw from logs, and score estimates.",
    )
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="simulate a car or flight test and write the sensor log",
                       description="Simulate the scenarios of SCENARIOS.md with ADIS16407-class sensors and a "
                       "1 Hz GPS; deterministic per seed. Writes CSV (.csv) or HDF5 (.h5).")
    s.add_argument("scenario", choices=["car", "flight"])
    s.add_argument("--seed", type=int, default=0, help="trajectory and noise seed (default 0)")
    s.add_argument("--vehicle-seed", type=int, default=None,
                   help="seed of the vehicle's constant errors (magnetic distortion, turn-on biases, scale "
                   "factors, misalignment); default: the same as --seed")
    s.add_argument("--rate", type=float, default=100.0, help="IMU and magnetometer rate, Hz (default 100)")
    s.add_argument("--duration", type=float, default=None,
                   help="run length, s (default: the scenario's, car 1200 s, flight 900 s)")
    s.add_argument("--no-distortion", action="store_true", help="switch the vehicle's magnetic distortion off")
    s.add_argument("--ideal", action="store_true", help="perfect sensors (no noise, bias or distortion)")
    s.add_argument("--reference", choices=["truth", "ins"], default="truth",
                   help="reference attitude: the exact truth, or a reference INS with 0.05-0.1 deg errors")
    s.add_argument("-o", "--output", required=True, help="output log (.csv or .h5)")
    s.set_defaults(func=_cmd_simulate)

    e = sub.add_parser("estimate", help="estimate roll/pitch/yaw from a log",
                       description="Run an estimator over a log, streaming it in chunks so that memory stays "
                       "bounded; writes the estimate (body-to-NED quaternion, gyro bias) and the log's reference.")
    e.add_argument("log", help="input log (our .csv/.h5, or a supported foreign format)")
    from . import _core
    from .estimate import ESTIMATORS

    e.add_argument("--estimator", default=None, choices=list(ESTIMATORS),
                   help="ekf: the Euler-angle EKF; mpo: the Kautz-basis Model Predictive Observer; eskf, esmpo: "
                   "their all-attitude error-state (quaternion) forms with disturbance rejection (default ekf; "
                   "eskf when the log names no vehicle and the EKF's pitch goes beyond ±80°, said in the output). "
                   "An Euler-angle filter chosen here is kept, with a recommendation when the pitch goes beyond")

    mpo, esmpo = _core.PyMpo().settings(), _core.PyEsmpo().settings()
    e.add_argument("--horizon", type=float, default=None, help="MPO prediction horizon T_p, s "
                   f"(default {mpo['horizon']:g} for mpo, {esmpo['horizon']:g} for esmpo)")
    e.add_argument("--terms", type=int, default=None, help="MPO Kautz functions per dual input N "
                   f"(default {mpo['terms']} for mpo, {esmpo['terms']} for esmpo)")
    e.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="estimator setting in SI units (rad, rad/s, m/s^2, m/s, s), repeatable, e.g. "
                   "--set tilt_noise=0.03 --set gyro_bias=false")
    e.add_argument("--mag-cal", metavar="FILE", default=None,
                   help="magnetometer calibration JSON from `mpo-ahrs calibrate` (harmonic: corrects the heading; "
                   "ellipsoid or vector: corrects the field)")
    e.add_argument("--chunk", type=int, default=1_000_000, help="samples per chunk (default 1e6)")
    e.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    e.add_argument("-o", "--output", required=True, help="output estimate (.csv or .h5)")
    e.set_defaults(func=_cmd_estimate)

    v = sub.add_parser("evaluate", help="score an estimate against its reference (the paper's tables)",
                       description="Mean and standard deviation of the absolute roll, pitch and yaw errors "
                       "(degrees, yaw wrapped to ±180) of an estimate file against the reference it carries.")
    v.add_argument("estimate", help="output of `mpo-ahrs estimate`")
    v.add_argument("--skip", type=float, default=0.0, help="ignore the first SKIP seconds (default 0)")
    v.add_argument("--json", action="store_true", help="print JSON instead of the table")
    v.set_defaults(func=_cmd_evaluate)

    # Subcommands that live with their feature: each module adds its own parser.
    import importlib

    for name in PLUGIN_MODULES:
        try:
            module = importlib.import_module(name, __package__)
        except ModuleNotFoundError as e:
            if e.name != f"{__package__}{name}":
                raise
            continue
        module.register_cli(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except LogError as e:
        print(f"mpo-ahrs: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
