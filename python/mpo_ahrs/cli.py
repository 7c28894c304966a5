"""The ``mpo-ahrs`` command line: simulate, estimate, evaluate, and the feature subcommands
(calibrate, compare, paper, ...) that their modules register.

Every subcommand explains its options with ``--help``; units are SI unless an option says
otherwise (angles on the command line are in degrees where the name says ``_deg``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from pathlib import Path
from typing import Any, Sequence

from .log import LogError

__all__ = ["main", "build_parser", "add_log_arguments"]

#: Modules that contribute subcommands through a ``register_cli(subparsers)`` function.
PLUGIN_MODULES = (".calibrate", ".realval", ".paper", ".bench")

def add_log_arguments(p: argparse.ArgumentParser, help: str) -> None:
    """The input log of a subcommand: a file, or users' CSV files read through ``--mapping``
    (``a.log``, ``a.mapping``: pass both to ``mpo_ahrs.io.read_log``)."""
    p.add_argument("log", nargs="?", default=None,
                   help=f"{help}; with --mapping, the CSV file of the streams the mapping names no file for")
    p.add_argument("--mapping", metavar="FILE", default=None,
                   help="read CSV files of your own as this mapping (TOML or JSON) describes: columns, units, "
                   "clocks, several files, the sensor's mount (see docs/your-data.md)")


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
    from dataclasses import replace

    from .io import write_log
    from .sim import IMPAIRMENTS, simulate

    impairments = IMPAIRMENTS[a.impairments]
    if a.mag_rate is not None:
        impairments = replace(impairments, mag_rate_hz=a.mag_rate)
    log = simulate(
        a.scenario,
        a.seed,
        vehicle_seed=a.vehicle_seed,
        rate_hz=a.rate,
        duration_s=a.duration,
        distortion=not a.no_distortion,
        ideal=a.ideal,
        reference=a.reference,
        impairments=impairments,
    )
    write_log(log, a.output)
    print(f"wrote {a.output}: {a.scenario} seed {a.seed}, {log.duration():.0f} s, "
          f"{len(log['imu'])} IMU samples, {len(log['gps'])} GPS fixes")
    return 0


def add_gap_options(p: argparse.ArgumentParser, estimator: bool = True) -> None:
    """``--max-gap`` (the reader's) and, with ``estimator``, ``--max-imu-gap`` (the estimators')."""
    p.add_argument("--max-gap", type=float, default=None, metavar="S",
                   help="accept gaps between timestamps up to S seconds in every stream when reading (logging gaps, "
                   "GPS outages; inf accepts any) (default: a gap above max(10 x the median interval, 1 s) in a "
                   "stream faster than 1 Hz is refused)")
    if not estimator:
        return
    p.add_argument("--max-imu-gap", type=float, default=None, metavar="S",
                   help="an IMU interval above S seconds restarts the attitude (levelled again, heading from the next "
                   "magnetometer or course sample), since the motion during it is unknown; below it the gyro rate is "
                   "integrated across the gap (the estimators' max_imu_gap, default 1 s)")


def gap_settings(a: argparse.Namespace) -> dict[str, Any]:
    """The estimator settings of ``add_gap_options``."""
    return {} if a.max_imu_gap is None else {"max_imu_gap": a.max_imu_gap}


def _cmd_estimate(a: argparse.Namespace) -> int:
    from .domain import advice, check_file
    from .estimate import estimate_file

    settings = {**gap_settings(a), **_parse_settings(a.set)}
    estimator = a.estimator or "ekf"
    if estimator in ("mpo", "esmpo"):
        settings.update({k: v for k, v in (("horizon", a.horizon), ("terms", a.terms)) if v is not None})
    elif a.horizon is not None or a.terms is not None:
        raise LogError("--horizon and --terms apply to --estimator mpo and esmpo only")

    if a.smooth:
        return _smooth_file(a, settings)

    details: dict[str, Any] = {}

    def run(name: str) -> dict[str, int]:
        return estimate_file(a.log, a.output, name, settings, chunk_samples=a.chunk, progress=not a.quiet,
                             mag_cal=a.mag_cal, mapping=a.mapping, max_gap_s=a.max_gap, details=details)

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
    if used.get("MAG_INCONSISTENT") and details["calibration"].get("hard_iron") is not None:
        print(f"the magnetometer waited for its hard iron to be learned from the turns and was not used on "
              f"{used['MAG_INCONSISTENT']} samples: the heading came from the GPS and the gyro there")
    elif used.get("MAG_INCONSISTENT"):
        print(f"the magnetometer disagreed with the GPS course and was not used on {used['MAG_INCONSISTENT']} samples: "
              "the heading came from the course and the gyro there (calibrate it, e.g. `mpo-ahrs calibrate harmonic "
              "--centre level`, or set use_mag=false)")
    for line in (heading_note(used, details), calibration_note(details["calibration"]),
                 hard_iron_note(details["calibration"])):
        if line:
            print(line)
    return 0


def _smooth_file(a: argparse.Namespace, settings: dict[str, Any]) -> int:
    """``estimate --smooth``: the ESKF's smoother over the whole log, read into memory."""
    from .estimate import estimate
    from .io import read_log, write_log

    if a.estimator not in (None, "eskf"):
        raise LogError(f"--smooth smooths the eskf; --estimator {a.estimator} cannot be smoothed")
    log = read_log(a.log, mapping=a.mapping, max_gap_s=a.max_gap)
    out, res = estimate(log, "eskf", settings, mag_cal=a.mag_cal, smooth=True)
    write_log(out, a.output)
    used = {k: v for k, v in res.flag_counts().items() if v}
    print(f"wrote {a.output} (eskf, smoothed); status counts: {used}")
    return 0


def heading_note(counts: dict[str, int], details: dict[str, Any]) -> str | None:
    """A line saying that the yaw is relative where no heading source was seen
    (``HEADING_UNINITIALISED``), and why for the log's vehicle kind."""
    from . import _core

    n = counts.get("HEADING_UNINITIALISED", 0)
    # The rows before the filter starts and its first heading sample are no news.
    if n - counts.get("NOT_INITIALISED", 0) <= 0.01 * details["samples"]:
        return None
    kind = _core.vehicle_kind(details["vehicle"])
    why = ("the GPS course gives the heading once the vehicle moves" if kind["heading_without_mag"] else
           f"a {kind['name']} vehicle's heading is observed by a magnetometer alone (its GPS course is not its heading)")
    return (f"the yaw is relative, not a heading, on {n} of {details['samples']} samples (HEADING_UNINITIALISED: no "
            f"heading source yet; {why})")


def calibration_note(cal: dict[str, Any]) -> str | None:
    """One line on the online magnetometer calibration, where it learned from course fixes."""
    if not cal["online"] or not cal["fixes"]:
        return None
    line = (f"online magnetometer calibration: stage {cal['stage']} ({'in use' if cal['published'] else 'not in use'}), "
            f"{cal['fixes']} course fixes, {cal['turns']:.1f} turns, {cal['sectors']} of {cal['sectors_total']} "
            f"heading sectors")
    if cal["level_field"] is not None:
        off = cal["level_field"]["offset"]
        line += f", hard iron {off[0]:.1f}, {off[1]:.1f} (forward, right)"
    if cal["harmonic"] is not None:
        line += ", harmonic [" + ", ".join(f"{math.degrees(c):.2f}" for c in cal["harmonic"]) + "] deg"
    ratio = cal["field_to_scatter"]
    if cal["level_field"] is None and ratio is not None and ratio < cal["min_field_to_scatter"]:
        line += (f"; not published: the field is {ratio:.1f} times the scatter of the samples about it "
                 f"({cal['min_field_to_scatter']:g} needed), too disturbed to give a heading")
    return line


def hard_iron_note(cal: dict[str, Any]) -> str | None:
    """One line on the hard iron learned from the turns, where the vehicle kind learns it."""
    hi = cal.get("hard_iron")
    if hi is None or not hi["samples"]:
        return None
    line = (f"hard iron learned from the turns: stage {hi['stage']}, {hi['turns']:.1f} turns, "
            f"{hi['sectors']} of {cal['sectors_total']} heading sectors")
    if "offset" in hi:
        b, sd = hi["offset"], max(hi["sigma"])
        line += (f", hard iron {b[0]:.1f}, {b[1]:.1f}, {b[2]:.1f} (body x, y, z; sigma {sd:.1f}), field {hi['norm']:.1f} "
                 f"(vertical {hi['vertical']:.1f}, fit RMS {hi['rms']:.1f})")
    return line


def _cmd_evaluate(a: argparse.Namespace) -> int:
    from .evaluate import evaluate_log, format_table
    from .io import read_log

    log = read_log(a.estimate, required=(), max_gap_s=a.max_gap)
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
    from . import __version__

    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="simulate a car or flight test and write the sensor log",
                       description="Simulate the paper's car and flight tests with ADIS16407-class sensors and a "
                       "1 Hz GPS; deterministic per seed. Writes CSV (.csv) or HDF5 (.h5).")
    from .sim import IMPAIRMENTS, SCENARIOS

    s.add_argument("scenario", choices=list(SCENARIOS), help="car: the paper's road test; flight: its flight test; "
                   "multicopter: hovers, turns on the spot and slow translations apart from the heading; "
                   "circles: a car's calibration drive (four circles at 3-5 m/s)")
    s.add_argument("--seed", type=int, default=0, help="trajectory and noise seed (default 0)")
    s.add_argument("--vehicle-seed", type=int, default=None,
                   help="seed of the vehicle's constant errors (magnetic distortion, turn-on biases, scale "
                   "factors, misalignment); default: the same as --seed")
    s.add_argument("--rate", type=float, default=100.0, help="IMU and magnetometer rate, Hz (default 100)")
    s.add_argument("--mag-rate", type=float, default=None, help="the magnetometer's own rate, Hz (default: --rate)")
    s.add_argument("--duration", type=float, default=None,
                   help="run length, s (default: the scenario's, car 1200 s, flight 900 s)")
    s.add_argument("--no-distortion", action="store_true", help="switch the vehicle's magnetic distortion off")
    s.add_argument("--ideal", action="store_true", help="perfect sensors (no noise, bias or distortion)")
    s.add_argument("--reference", choices=["truth", "ins"], default="truth",
                   help="reference attitude: the exact truth, or a reference INS with 0.05-0.1 deg errors")
    s.add_argument("--impairments", choices=list(IMPAIRMENTS), default="none",
                   help="road: a hard iron up to twice the horizontal field, field anomalies along the path, "
                   "position-only GPS (velocity derived from positions) with speed glitches, position jumps and "
                   "0.3 s latency, logging gaps in the IMU stream; see docs/simulator.md (default none)")
    s.add_argument("-o", "--output", required=True, help="output log (.csv or .h5)")
    s.set_defaults(func=_cmd_simulate)

    e = sub.add_parser("estimate", help="estimate roll/pitch/yaw from a log",
                       description="Run an estimator over a log, streaming it in chunks so that memory stays "
                       "bounded; writes the estimate (body-to-NED quaternion and gyro bias in stream 'est'; Euler angles, their "
                       "one-sigma and the status flags in stream 'att') and the log's reference.")
    add_log_arguments(e, "input log (our .csv/.h5, or a supported foreign format)")
    from .estimate import ESTIMATORS

    e.add_argument("--estimator", default=None, choices=list(ESTIMATORS),
                   help="ekf: the Euler-angle EKF; mpo: the Kautz-basis Model Predictive Observer; eskf, esmpo: "
                   "their all-attitude error-state (quaternion) forms with disturbance rejection (default ekf; "
                   "eskf when the log's vehicle is unknown or hand-held and the EKF's pitch goes beyond ±80°, said in "
                   "the output). "
                   "An Euler-angle filter chosen here is kept, with a recommendation when the pitch goes beyond")

    mpo, esmpo = ESTIMATORS["mpo"](check_units=False).settings(), ESTIMATORS["esmpo"](check_units=False).settings()
    e.add_argument("--horizon", type=float, default=None, help="MPO prediction horizon T_p, s "
                   f"(default {mpo['horizon']:g} for mpo, {esmpo['horizon']:g} for esmpo)")
    e.add_argument("--terms", type=int, default=None, help="MPO Kautz functions per dual input N "
                   f"(default {mpo['terms']} for mpo, {esmpo['terms']} for esmpo)")
    e.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="estimator setting in SI units (rad, rad/s, m/s^2, m/s, s; noise densities per "
                   "root second, e.g. tilt_noise in rad*sqrt(s)), repeatable, e.g. "
                   "--set tilt_noise=0.003 --set gyro_bias=false")
    e.add_argument("--mag-cal", metavar="FILE", default=None,
                   help="magnetometer calibration JSON from `mpo-ahrs calibrate` (harmonic: corrects the heading; "
                   "ellipsoid or vector: corrects the field)")
    add_gap_options(e)
    e.add_argument("--smooth", action="store_true",
                   help="post-process: the ESKF's forward-backward (Rauch-Tung-Striebel) smoother, each sample "
                   "estimated from the whole log (non-causal; the log is read into memory, the smoother's own "
                   "memory grows with the square root of its length; see docs/estimators.md)")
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
    add_gap_options(v, estimator=False)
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
    _enable_batches(sub)
    return p


def _enable_batches(sub: Any) -> None:
    """estimate, compare and every calibrate method also run over many logs (``mpo_ahrs.batch``)."""
    from .batch import enable_batch

    for name, parser in sub.choices.items():
        if name in ("estimate", "compare"):
            enable_batch(parser, name)
        elif name == "calibrate":
            for action in parser._subparsers._group_actions:
                for method in action.choices.values():
                    enable_batch(method, "calibrate")


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: Any = None, line: str | None = None) -> None:
    print(f"mpo-ahrs: warning: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv  # a batch over many logs runs the same command line for each
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        try:
            return args.func(args)
        except LogError as e:
            print(f"mpo-ahrs: error: {e}", file=sys.stderr)
            return 2


if __name__ == "__main__":
    sys.exit(main())
