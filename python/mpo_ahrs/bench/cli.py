"""``mpo-ahrs bench broad FOLDER`` and ``mpo-ahrs bench speed``."""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..log import LogError
from . import algorithms
from .metric import errors_deg, group_table
from .report import (format_groups, format_markdown, format_speed, format_speed_markdown, format_summary,
                     format_tagp, plot_groups, plot_trial_errors, run_name, write_csv, write_json, write_speed_csv)
from .results import FORMAT_VERSION, FORMATS, provenance
from .runner import Executor, Job, default_cache_dir
from .speed import STREAM_SAMPLES, machine_info, measure, speed_table
from .cv import cross_validate, make_folds, parse_folds
from .tagp import Evaluator, Sweep, search, sweep_for
from .trials import describe_trials, find_trials, load_trial, select_trials, trial_groups

__all__ = ["register_cli", "run_broad", "make_run"]

_DIMS = {"9D": True, "6D": False}


def make_run(ex: Executor, alg: str, nine_d: bool, params: Mapping[str, Any], paths: Sequence[Path],
             groups: Mapping[str, Sequence[str]], config: str, results: Sequence[Mapping[str, Any]] | None = None
             ) -> dict[str, Any]:
    """One run's report entry (see ``report``) from its jobs' results (computed or cached)."""
    if results is None:
        results = ex.run([Job.make(alg, nine_d, params, p) for p in paths], desc=f"{alg} {config}")
    a = algorithms.ALGORITHMS[alg]
    params = algorithms.canonical_params(alg, nine_d, params)  # what differs from the defaults
    per = {r["trial"]: r["rmse"] for r in results}
    kinds = ("total", "heading", "inclination") if nine_d else ("inclination", "total", "heading")
    extra: dict[str, float] = {}
    for r in results:
        for k, v in r["extra"].items():
            extra[k] = extra.get(k, 0.0) + v
    return {"algorithm": alg, "label": a.label, "causal": a.causal, "dim": "9D" if nine_d else "6D",
            "config": config, "params": dict(params), "per_trial": per, "groups": group_table(per, groups, kinds),
            "errors": {r["trial"]: r["error"] for r in results if r["error"]}, "extra": extra,
            "cpu_s": float(sum(r["cpu_s"] for r in results)), "samples": int(sum(r["samples"] for r in results))}


def _rows(evaluate: Evaluator, params: Mapping[str, Any], paths: Sequence[Path]) -> list[dict[str, Any]]:
    """The job results of ``params`` on ``paths`` from the evaluator's table."""
    per = evaluate([dict(params)])[0]
    return [per[p.stem] for p in paths]


def _cv_run(ex: Executor, evaluate: Evaluator, sweep: Sweep, folds: Sequence[Sequence[str]], paths: Sequence[Path],
            groups: Mapping[str, Sequence[str]], log: Callable[[str], None]) -> dict[str, Any]:
    """The cross-validated run of ``evaluate``'s algorithm: each trial scored under the set its
    fold's training trials chose (``cv.cross_validate``), with the folds' choices."""
    alg, nine_d = evaluate.algorithm, evaluate.nine_d
    dim = "9D" if nine_d else "6D"
    res = cross_validate(evaluate, sweep, folds, nine_d, f"{alg} {dim}", log=lambda s: None)
    run = make_run(ex, alg, nine_d, {}, paths, groups, "cv", [res.held_out[p.stem] for p in paths])
    run["params"] = {}  # one set per fold: see "folds"
    run.update(objective=res.value, loo=all(len(f) == 1 for f in folds),
               folds=[{"held_out": f.held_out, "params": algorithms.canonical_params(alg, nine_d, f.params),
                       "train_objective": f.train_objective} for f in res.folds])
    for i, f in enumerate(run["folds"]):
        log(f"  {alg} {dim} fold {i + 1}/{len(folds)} (held out {' '.join(t.split('_', 1)[0] for t in f['held_out'])}):"
            f" {f['train_objective']:.3f}° on the others with {f['params'] or 'the defaults'}")
    return run


def _overrides(items: Sequence[str], names: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``ALG.KEY=VALUE`` items grouped per algorithm (values parsed as JSON where they can be)."""
    from ..cli import _parse_settings

    out: dict[str, dict[str, Any]] = {}
    for key, value in _parse_settings(items).items():
        alg, sep, setting = key.partition(".")
        if not sep or not setting or alg not in algorithms.ALGORITHMS:
            raise LogError(f"--set expects ALG.KEY=VALUE with ALG one of {', '.join(algorithms.ALGORITHMS)}; "
                           f"got {key!r}")
        if alg not in names:
            raise LogError(f"--set {key}: {alg} is not among the algorithms run")
        out.setdefault(alg, {})[setting] = value
    return out


def _algorithms(wanted: Sequence[str]) -> tuple[list[str], list[str]]:
    names, skipped = [], []
    for n in wanted:
        msg = algorithms.missing_package(n)
        if msg:
            skipped.append(msg)
        else:
            names.append(n)
    return names, skipped


def run_broad(a: argparse.Namespace) -> dict[str, Any]:
    """The ``bench broad`` command's work; returns the report (also printed and written)."""
    t0 = time.perf_counter()
    paths = select_trials(find_trials(a.folder), a.trials)
    trials = [load_trial(str(p)) for p in paths]
    print(describe_trials(a.folder, trials))
    groups = trial_groups(trials)
    names, skipped = _algorithms(a.algorithms)
    for msg in skipped:
        print(msg)
    if not names:
        raise LogError("none of the selected algorithms can run (their packages are missing)")
    overrides = _overrides(a.set, names)
    folds = make_folds(groups, parse_folds(a.cv, len(paths))) if a.cv else None
    dims = [_DIMS[d] for d in a.dims]
    cache = None if a.no_cache else Path(a.cache)
    runs: list[dict[str, Any]] = []
    with Executor(cache_dir=cache, workers=a.workers, scheduler=a.scheduler, progress=not a.quiet) as ex:
        print(f"running on {ex.describe()}; cache: {cache or 'off'}")
        jobs = {(n, d): [Job.make(n, d, {}, p) for p in paths] for n in names for d in dims}
        flat = ex.run([j for js in jobs.values() for j in js], desc="defaults")
        it = iter(flat)
        for (n, d), js in jobs.items():
            runs.append(make_run(ex, n, d, {}, paths, groups, "default", [next(it) for _ in js]))
        for n, params in overrides.items():
            for d in dims:
                runs.append(make_run(ex, n, d, params, paths, groups, "set"))
        if a.tagp or folds:
            log = (lambda s: None) if a.quiet else print
            for n in names:
                for d in dims:
                    sweep = sweep_for(n, d, a.quick, from_defaults=bool(folds))
                    evaluate = Evaluator(ex, n, d, paths)
                    sr = search(evaluate, n, d, paths, sweep, log=log)
                    run = make_run(ex, n, d, sr.params, paths, groups, "tagp", _rows(evaluate, sr.params, paths))
                    run.update(objective=sr.value, evaluated=len(sr.history),
                               history=[{"params": p, "objective": v} for p, v in sr.history])
                    runs.append(run)
                    if folds:
                        runs.append(_cv_run(ex, evaluate, sweep, folds, paths, groups, log))
        computed, cached = ex.computed, ex.cached
        executor = ex.describe()
    report = {"format": FORMATS["broad"], "format_version": FORMAT_VERSION,
              "provenance": provenance(getattr(a, "argv", None), names, "mpo_ahrs.bench.cli.run_broad"),
              "folder": str(a.folder),
              "trials": [{"name": t.name, "groups": list(t.groups), "samples": len(t.t), "rate_hz": t.rate,
                          "scored": int(t.scored.sum()), "file": t.path} for t in trials],
              "groups": groups, "folds": folds, "runs": runs, "skipped": skipped, "executor": executor,
              "jobs": {"computed": computed, "cached": cached}, "wall_s": time.perf_counter() - t0,
              "versions": {n: algorithms.version(n) for n in names},
              "metric": "mean over trials of the per-trial RMSE over movement samples with a valid reference (deg)"}
    _print(report)
    if a.trial is not None:
        report["trial_plot"] = str(_trial_plot(a, runs, paths))
    if a.plots:
        Path(a.plots).mkdir(parents=True, exist_ok=True)
        report["group_plot"] = str(plot_groups(Path(a.plots) / "broad_groups.png", runs))
        print(f"wrote {report['group_plot']}")
    _write_outputs(a, report, lambda f: write_csv(f, runs), lambda: format_markdown(runs))
    return report


def _write_outputs(a: argparse.Namespace, doc: Mapping[str, Any], csv: Callable[[str], None],
                   markdown: Callable[[], str]) -> None:
    """Writes the ``--json``, ``--csv`` and ``--markdown`` files asked for, saying so."""
    if a.json:
        write_json(a.json, doc)
        print(f"wrote {a.json}")
    if a.csv:
        csv(a.csv)
        print(f"wrote {a.csv}")
    if a.markdown:
        Path(a.markdown).write_text(markdown() + "\n")
        print(f"wrote {a.markdown}")


def _print(report: Mapping[str, Any]) -> None:
    runs = report["runs"]
    print()
    print(format_summary(runs))
    for dim, kind in (("9D", "total"), ("9D", "heading"), ("6D", "inclination")):
        table = format_groups(runs, dim, kind)
        if table:
            print()
            print(table)
    tagp = format_tagp(runs)
    if tagp:
        print()
        print(tagp)
    for r in runs:
        if r["extra"]:
            print(f"{run_name(r)} {r['dim']}: " + ", ".join(f"{k} {v:.0f}" for k, v in r["extra"].items()))
        for t, e in r["errors"].items():
            print(f"{run_name(r)} {r['dim']} failed on {t}: {e}")
    j = report["jobs"]
    print(f"\n{j['computed']} runs computed, {j['cached']} from the cache, {report['wall_s']:.0f} s")


def _trial_plot(a: argparse.Namespace, runs: Sequence[Mapping[str, Any]], paths: Sequence[Path]) -> Path:
    (p,) = select_trials(paths, [a.trial])
    tr = load_trial(str(p))
    series: dict[str, dict[str, Any]] = {}
    for r in runs:
        q, _ = algorithms.run(r["algorithm"], tr, r["dim"] == "9D", r["params"])
        valid = np.all(np.isfinite(tr.ref), axis=1)
        err = {k: np.full(len(tr.t), np.nan) for k in ("total", "heading", "inclination")}
        for k, v in errors_deg(q[valid], tr.ref[valid]).items():
            err[k][valid] = v
        series[f"{run_name(r)} {r['dim']}"] = {"dim": r["dim"], **err}
    Path(a.plots).mkdir(parents=True, exist_ok=True)
    out = plot_trial_errors(Path(a.plots) / f"broad_trial_{tr.number}.png", tr.name, tr.t, tr.scored, series)
    print(f"wrote {out}")
    return out


def _cmd_broad(a: argparse.Namespace) -> int:
    if a.trial is not None and not a.plots:
        raise LogError("--trial needs --plots DIR (where the error-over-time plot goes)")
    if a.workers < 0:
        raise LogError("--workers must be 0 (no Dask) or more")
    run_broad(a)
    return 0


def _cmd_speed(a: argparse.Namespace) -> int:
    if a.samples < 1000 or a.reps < 1 or a.stream_samples < 0:
        raise LogError("--samples must be at least 1000, --reps at least 1 and --stream-samples at least 0")
    names, skipped = _algorithms(a.algorithms)
    for msg in skipped:
        print(msg)
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {a.cpu})
    try:
        info = machine_info(names)
        table = speed_table(measure(names, [_DIMS[d] for d in a.dims], a.samples, a.reps,
                                    None if a.quiet else print, a.stream_samples))
    finally:
        os.sched_setaffinity(0, before)  # a caller in the same process (tests) keeps its cores
    print(f"synthetic {a.samples} samples at 100 Hz, median of {a.reps} interleaved repetitions, CPU time, "
          f"pinned to core {a.cpu}")
    for k, v in info.items():
        print(f"  {k}: {v}")
    print(format_speed(table))
    doc = {"format": FORMATS["speed"], "format_version": FORMAT_VERSION,
           "provenance": {**provenance(getattr(a, "argv", None), names, "mpo_ahrs.bench.cli speed"), "machine": info},
           "machine": info, "samples": a.samples, "reps": a.reps, "results": table, "skipped": skipped}
    _write_outputs(a, doc, lambda f: write_speed_csv(f, table), lambda: format_speed_markdown(table))
    return 0


def register_cli(subparsers: Any) -> None:
    """Add ``mpo-ahrs bench broad FOLDER ...``, ``mpo-ahrs bench speed ...`` and ``mpo-ahrs bench road``."""
    b = subparsers.add_parser("bench", help="benchmarks: BROAD accuracy against the peer libraries, and speed",
                              description="Benchmarks against the AHRS libraries users would otherwise pick.")
    sub = b.add_subparsers(dest="bench_command", required=True)
    from .road import register_road

    register_road(sub)
    all_algs = list(algorithms.ALGORITHMS)
    alg_help = ("algorithms to run (default: all). Ours: " + ", ".join(algorithms.OURS) + " (Euler-angle EKF/MPO, "
                "error-state ESKF/ESMPO), eskf-smooth (the ESKF's offline smoother, non-causal, reported apart); peers, skipped with a message when their package is missing: vqf (VQF "
                "online), vqf-offline (offlineVQF, non-causal, reported apart), fusion (x-io Fusion, imufusion), "
                "madgwick, mahony, ahrs-ekf (the ahrs package)")

    r = sub.add_parser(
        "broad", help="accuracy on the BROAD trials (official metric, per trial and group), with optional TAGP",
        description="Run ours and the peer libraries on the BROAD benchmark's trials (HDF5 or MAT files in "
        "FOLDER, groups from its trials.json), 9D (with magnetometer) and 6D (without), each with its "
        "documented defaults, and score them with the benchmark's metric: per trial the RMSE (degrees) of the "
        "total, heading and inclination errors over the movement samples with a valid optical reference; per "
        "group the mean of its trials' RMSEs. 6D is judged on inclination. With --tagp, also the one parameter "
        "set per algorithm and dimension minimising the mean total RMSE (9D) or inclination RMSE (6D) over the "
        "given trials, swept on Dask; every run is cached so an interrupted sweep resumes.")
    r.add_argument("folder", type=Path, help="folder with BROAD trial files (.hdf5/.h5/.mat) and trials.json")
    r.add_argument("--algorithms", nargs="+", default=all_algs, choices=all_algs, metavar="ALG", help=alg_help)
    r.add_argument("--dims", nargs="+", default=["9D", "6D"], choices=["9D", "6D"],
                   help="9D: gyro, accelerometer and magnetometer; 6D: without the magnetometer (default both)")
    r.add_argument("--trials", nargs="+", metavar="N", default=None,
                   help="only these trials, by number (27) or full name (default: every trial in FOLDER)")
    r.add_argument("--set", action="append", default=[], metavar="ALG.KEY=VALUE",
                   help="also run ALG with this parameter changed from its defaults, reported as 'set' (repeatable; "
                   "ours in SI units, peers in their own, e.g. --set esmpo.gain_policy=every-step --set vqf.tauAcc=2)")
    r.add_argument("--tagp", action="store_true",
                   help="also run the TAGP parameter sweep of every selected algorithm (peers: every point of a "
                   "small grid; ours: a coordinate search from the stored optimum); about 20 min on 2 cores for all")
    r.add_argument("--cv", metavar="K", default=None,
                   help="cross-validate the TAGP choice: K folds by trial (stratified by the trials.json groups), "
                   "or 'loo' (leave one trial out; also K = the number of trials). Per fold the sweep chooses one "
                   "parameter set on the other folds' trials and is scored on the fold's own; reported as 'CV', "
                   "next to the defaults and the in-sample TAGP of the same sweep (ours: a coordinate search from "
                   "the defaults, since the stored optimum was fitted on the shared trials). Implies "
                   "--tagp; the folds reuse its runs")
    r.add_argument("--quick", action="store_true",
                   help="with --tagp: reduced grids (ours: the stored TAGP settings only), a few minutes; with --cv: "
                   "reduced grids, ours over the noise levels and the accelerometer gate only")
    r.add_argument("--workers", type=int, default=2,
                   help="local Dask worker processes, one thread each (default 2; 0: run in this process, no Dask)")
    r.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="use the existing Dask cluster at ADDRESS (e.g. tcp://10.0.0.5:8786) instead of a local one; "
                   "its workers must import mpo_ahrs and read FOLDER at the same path")
    r.add_argument("--cache", metavar="DIR", default=str(default_cache_dir()),
                   help="one JSON result per (algorithm, 9D/6D, parameters, trial, library version) (default "
                   "%(default)s)")
    r.add_argument("--no-cache", action="store_true", help="compute everything, store nothing")
    r.add_argument("--json", metavar="FILE", help="write the whole report (per trial, per group, TAGP history) as JSON")
    r.add_argument("--csv", metavar="FILE", help="write one row per (run, group) and per (run, trial) as CSV (deg)")
    r.add_argument("--markdown", metavar="FILE", help="write the summary and per-group tables (deg) as Markdown")
    r.add_argument("--plots", metavar="DIR",
                   help="write DIR/broad_groups.png: bar chart of the RMSE (deg) per group and algorithm")
    r.add_argument("--trial", metavar="N", default=None,
                   help="with --plots: also DIR/broad_trial_N.png, every run's error (deg) over time (s) on trial N")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bars or search log")
    r.set_defaults(func=_cmd_broad)

    s = sub.add_parser(
        "speed", help="samples per second per core of every algorithm through its fastest API",
        description="Throughput on one core, all algorithms in one run on the same synthetic arrays (100 Hz, "
        "hand-held-like motion): ours through the batch `process`, VQF through updateBatch and offlineVQF, Fusion "
        "through its per-sample update loop (it has no batch API), the ahrs filters through their array "
        "constructors (pure Python: they get the first 10^4-2*10^5 samples only); beside them, ours and VQF fed one "
        "sample per call from Python (<name>-stream cases). Reported: median CPU time over "
        "interleaved repetitions as samples/s, wall-clock beside, and the ratio to the fastest peer.")
    s.add_argument("--algorithms", nargs="+", default=all_algs, choices=all_algs, metavar="ALG", help=alg_help)
    s.add_argument("--dims", nargs="+", default=["9D", "6D"], choices=["9D", "6D"],
                   help="9D: with the magnetometer; 6D: without (default both)")
    s.add_argument("--samples", type=int, default=1_000_000,
                   help="synthetic samples per case (default 10^6; at most 2*10^5 for Fusion, 2*10^4 for ahrs "
                   "Madgwick and Mahony, 10^4 for the ahrs EKF)")
    s.add_argument("--stream-samples", type=int, default=STREAM_SAMPLES,
                   help="samples of the streaming cases (<name>-stream: ours and VQF fed one sample per call from "
                   "Python, through update_imu/update_mag/output and VQF's update; default %(default)s, 0: none)")
    s.add_argument("--reps", type=int, default=5, help="repetitions per case, median reported (default 5)")
    s.add_argument("--cpu", type=int, default=0, help="core to pin the process to (default 0)")
    s.add_argument("--json", metavar="FILE", help="write the results and the machine description as JSON")
    s.add_argument("--csv", metavar="FILE", help="write one row per case as CSV")
    s.add_argument("--markdown", metavar="FILE", help="write the table as Markdown")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    s.set_defaults(func=_cmd_speed)
