"""TAGP (trial-agnostic general parameters): the one parameter set per algorithm and dimension
that minimises the mean total RMSE (9D) or the mean inclination RMSE (6D) over the given trials.

Peers have one to three parameters: every combination of a small grid is run (``grid``). Ours
have a dozen: a coordinate search from a start point (``coordinate``): one setting at a time over
its values with the others at their best so far, for ``rounds`` passes or until nothing improves.
The grids are sized so that the default sweep of every algorithm stays in the order of 20 min on
two free cores (the pure-Python ``ahrs`` filters dominate it: two points each, 9D only);
``quick`` shrinks them further (ours: the stored TAGP start point only; ahrs: the defaults).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .metric import objective
from .runner import Executor, Job

__all__ = ["Sweep", "sweep_for", "search", "SearchResult", "TAGP_START", "Evaluator", "scorer", "run_sweep",
           "best_point"]

#: Start points of our error-state estimators: their TAGP optimum on the 22 shared BROAD trials
#: (coordinate search, issue 7). SI units; the noise densities (``tilt_noise``, ``heading_noise``,
#: rad·√s, ``rest_bias_noise``, rad/s·√s) are the per-sample values found then at BROAD's 285.7 Hz
#: times √(1/285.7 s), to two digits.
_ES_COMMON_9D = {"accel_soft": 4.0, "rest_bias_noise": 5.9e-5, "heading_noise": 0.047, "mag_dip_tol": 0.2,
                 "accel_lp_tau": 1.5, "mag_undisturbed_time": 0.5, "accel_reject": 6.0}
_ES_COMMON_6D = {"gyro_noise": 0.0005, "accel_soft": 4.0, "rest_gyro": 0.02, "rest_bias_noise": 0.0018,
                 "bias_walk": 3e-05, "accel_lp_tau": 3.0, "accel_reject": 6.0}
TAGP_START: dict[tuple[str, str], dict[str, Any]] = {
    ("eskf", "9D"): {**_ES_COMMON_9D, "gyro_noise": 0.002, "rest_gyro": 0.02, "tilt_noise": 0.0047,
                     "bias_walk": 3e-05, "mag_norm_tol": 0.2},
    ("eskf", "6D"): {**_ES_COMMON_6D, "tilt_noise": 0.0012},
    ("esmpo", "9D"): {**_ES_COMMON_9D, "gyro_noise": 0.005, "rest_gyro": 0.1, "tilt_noise": 0.0012,
                      "bias_walk": 1e-05, "mag_norm_tol": 0.1, "mag_accept_time": 2.0, "mag_new_min_gyro": 0.1},
    ("esmpo", "6D"): {**_ES_COMMON_6D, "gyro_noise": 0.001, "tilt_noise": 0.0024, "rest_tau": 8.0},
}

#: Values the coordinate search tries for the error-state estimators (SI units; the densities as
#: in ``TAGP_START``).
_ES_AXES: dict[str, list[Any]] = {
    "gyro_noise": [0.0005, 0.001, 0.002, 0.005, 0.01],
    "tilt_noise": [0.0012, 0.0024, 0.0047, 0.0089],
    "heading_noise": [0.012, 0.024, 0.047, 0.089],
    "bias_walk": [1e-6, 1e-5, 3e-5, 1e-4],
    "accel_soft": [1.0, 2.0, 4.0],
    "accel_reject": [3.0, 6.0, 12.0],
    "mag_norm_tol": [0.1, 0.2, 0.3],
    "mag_dip_tol": [0.1, 0.2, 0.3],
    "rest_gyro": [0.02, 0.05, 0.1],
    "rest_bias_noise": [5.9e-5, 5.9e-4, 0.0018],
    "accel_lp_tau": [0.5, 1.5, 3.0],
    "mag_undisturbed_time": [0.5, 1.5],
}
#: The axes of the quick search from the defaults: the noise levels and the accelerometer gate.
_ES_QUICK = ("gyro_noise", "tilt_noise", "heading_noise", "accel_reject")
_ESMPO_AXES = {"horizon": [5.0, 20.0, 60.0], "q_scale": [0.3, 1.0, 3.0], "rest_tau": [2.0, 8.0]}
#: The Euler-angle EKF and MPO (the paper's formulation; no disturbance handling of their own).
_EULER_AXES: dict[str, list[Any]] = {
    "gyro_noise": [0.0003, 0.001, 0.003, 0.01],
    "tilt_noise": [0.00059, 0.0021, 0.0059, 0.018],
    "heading_noise": [0.0059, 0.012, 0.03, 0.059],
    "bias_walk": [1e-6, 1e-5, 1e-4],
    "accel_soft": [0.5, 2.0, 4.0],
    "accel_reject": [2.0, 6.0],
}
_MPO_AXES = {"horizon": [0.5, 2.0, 10.0], "q_scale": [1.0, 10.0, 100.0]}
#: Settings that only matter with the magnetometer: left out of the 6D searches.
MAG_ONLY = {"heading_noise", "mag_norm_tol", "mag_dip_tol", "mag_accept_time", "mag_undisturbed_time",
            "mag_new_min_gyro", "tauMag", "magnetic_rejection", "var_mag"}
#: Fusion's rejection switched on (deg, and the timeout in samples, 5 s at BROAD's 286 Hz).
_FUSION_REJECTION = [{}, {"acceleration_rejection": 10.0, "magnetic_rejection": 10.0, "rejection_timeout": 1430},
                     {"acceleration_rejection": 20.0, "magnetic_rejection": 20.0, "rejection_timeout": 1430}]


@dataclass(frozen=True)
class Sweep:
    """``mode`` "grid": every combination of ``axes``; "coordinate": a coordinate search from
    ``start`` over the values of each axis, ``rounds`` passes. An axis value that is a dict is
    merged into the parameters (several parameters that only make sense together)."""

    mode: str
    axes: Mapping[str, Sequence[Any]]
    start: Mapping[str, Any]
    rounds: int = 1

    def points(self) -> list[dict[str, Any]]:
        """The grid's parameter sets (grid mode)."""
        names = list(self.axes)
        return [_merge(self.start, dict(zip(names, combo))) for combo in itertools.product(*self.axes.values())]


def _merge(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in update.items():
        if isinstance(v, Mapping):
            out.update(v)
        else:
            out[k] = v
    return out


def _no_mag(axes: Mapping[str, Sequence[Any]]) -> dict[str, Sequence[Any]]:
    return {k: v for k, v in axes.items() if k not in MAG_ONLY}


def sweep_for(algorithm: str, nine_d: bool, quick: bool = False, from_defaults: bool = False) -> Sweep:
    """The default (or ``quick``) sweep of an algorithm in 9D or 6D.

    ``from_defaults``: a sweep that nothing fitted to the BROAD trials steers, for cross-validation:
    our error-state estimators' searches start at their defaults instead of the stored optimum
    (which every held-out trial helped choose), one round (``quick``: over ``_ES_QUICK`` only).
    The other sweeps already are such sweeps."""
    dim = "9D" if nine_d else "6D"
    if algorithm == "eskf-smooth":
        # The stored optimum is the causal filter's: the smoother's search starts at the defaults.
        return sweep_for("eskf", nine_d, quick, from_defaults=True)
    if algorithm in ("eskf", "esmpo"):
        axes = {**_ES_AXES, **(_ESMPO_AXES if algorithm == "esmpo" else {})}
        if from_defaults:
            if quick:
                axes = {k: axes[k] for k in _ES_QUICK}
            return Sweep("coordinate", axes if nine_d else _no_mag(axes), {}, rounds=1)
        return Sweep("coordinate", axes if nine_d else _no_mag(axes), TAGP_START[(algorithm, dim)],
                     rounds=0 if quick else 1)
    if algorithm in ("ekf", "mpo"):
        axes = dict(_EULER_AXES)
        if algorithm == "mpo":
            # Its gain recomputations cost ~30x the EKF's time per sample on BROAD: fewer axes.
            axes = {**{k: axes[k] for k in ("tilt_noise", "heading_noise")}, **_MPO_AXES}
        if quick:
            axes = {k: _EULER_AXES[k] for k in ("gyro_noise", "tilt_noise")}
        return Sweep("coordinate", axes if nine_d else _no_mag(axes), {}, rounds=1)
    if algorithm in ("vqf", "vqf-offline"):
        axes = {"tauAcc": [1.0, 2.0, 3.0, 5.0, 8.0], "tauMag": [3.0, 9.0, 20.0, 40.0]}
        if quick:
            axes = {"tauAcc": [1.5, 3.0, 6.0], "tauMag": [9.0, 30.0]}
        return Sweep("grid", axes if nine_d else _no_mag(axes), {})
    if algorithm == "fusion":
        gains = [0.1, 0.25, 0.5, 1.0] if not quick else [0.1, 0.5]
        rej = _FUSION_REJECTION if nine_d else [{}, {"acceleration_rejection": 10.0, "rejection_timeout": 1430}]
        return Sweep("grid", {"gain": gains, "rejection": rej if not quick else rej[:2]}, {})
    # The ahrs filters are pure Python (about 10^4 samples/s): one run over the 22 trials costs
    # several CPU minutes, so their default sweep is the defaults and one point in the direction the
    # disturbed trials favour (less trust in the accelerometer and magnetometer), in 9D only;
    # ``quick`` and 6D keep the defaults.
    alternative = {"madgwick": {"gain": 0.01}, "mahony": {"k_P": 0.3, "k_I": 0.01},
                   "ahrs-ekf": {"var_acc": 5 * 0.5**2, "var_mag": 5 * 0.8**2}}
    if algorithm in alternative:
        return Sweep("grid", {"point": [alternative[algorithm], {}] if nine_d and not quick else [{}]}, {})
    raise KeyError(algorithm)


class Evaluator:
    """Per-trial results of an algorithm's parameter sets over ``paths``: the table a sweep reads.

    Calling it with candidate parameter sets returns, for each, trial name -> the job's result
    (``runner.compute_job``); the sets it has not seen are run on ``ex`` in one batch (through its
    on-disk cache), the others come from memory. A cross-validation's folds and the in-sample search
    share one evaluator, so a point two of them try is run once.
    """

    def __init__(self, ex: Executor, algorithm: str, nine_d: bool, paths: Sequence[Path | str]):
        self.ex, self.algorithm, self.nine_d, self.paths = ex, algorithm, nine_d, list(paths)
        self.table: dict[tuple[tuple[str, Any], ...], dict[str, dict[str, Any]]] = {}

    def key(self, params: Mapping[str, Any]) -> tuple[tuple[str, Any], ...]:
        return Job.make(self.algorithm, self.nine_d, params, self.paths[0]).params

    def __call__(self, cands: Sequence[Mapping[str, Any]], what: str = "") -> list[dict[str, dict[str, Any]]]:
        missing = list(dict.fromkeys(k for k in map(self.key, cands) if k not in self.table))
        if missing:
            jobs = [Job.make(self.algorithm, self.nine_d, dict(k), p) for k in missing for p in self.paths]
            res = iter(self.ex.run(jobs, desc=f"{self.algorithm} {'9D' if self.nine_d else '6D'} {what}"))
            for k in missing:
                self.table[k] = {r["trial"]: r for r in (next(res) for _ in self.paths)}
        return [self.table[self.key(c)] for c in cands]


#: How a sweep scores candidates: their objectives (lower is better), with a label for progress.
Score = Callable[[list[dict[str, Any]], str], list[float]]


def scorer(evaluate: Callable[[list[dict[str, Any]], str], list[Mapping[str, Mapping[str, Any]]]],
           trials: Sequence[str], nine_d: bool) -> Score:
    """The TAGP criterion (``metric.objective``) over ``trials`` only, of ``evaluate``'s results:
    a trial not in ``trials`` is never read."""
    def score(cands: list[dict[str, Any]], what: str) -> list[float]:
        return [objective({t: per[t]["rmse"] for t in trials}, nine_d) for per in evaluate(cands, what)]

    return score


def run_sweep(sweep: Sweep, score: Score, label: str = "", log: Callable[[str], None] = print
              ) -> list[tuple[dict[str, Any], float]]:
    """Every point ``sweep`` scores, as (params, objective) in order; the first minimum is its choice."""
    scored: list[tuple[dict[str, Any], float]] = []

    def run(cands: list[dict[str, Any]], what: str) -> list[float]:
        values = score(cands, what)
        scored.extend(zip(cands, values))
        return values

    if sweep.mode == "grid":
        pts = sweep.points()
        run(pts, f"{len(pts)} points")
    else:
        best = dict(sweep.start)
        best_v = run([best], "start")[0]
        for r in range(sweep.rounds):
            changed = False
            for k, values in sweep.axes.items():
                cands = [_merge(best, {k: v}) for v in values]
                for c, v in zip(cands, run(cands, f"round {r + 1} {k}")):
                    if v < best_v - 1e-6:
                        best, best_v, changed = c, v, True
                log(f"  {label} round {r + 1}: {k} = {best.get(k, 'default')} -> {best_v:.3f}°")
            if not changed:
                break
    return scored


def best_point(scored: Sequence[tuple[dict[str, Any], float]]) -> tuple[dict[str, Any], float]:
    """The first point of least objective."""
    return min(scored, key=lambda e: e[1])


@dataclass
class SearchResult:
    """The best parameters found, their objective (deg), their per-trial results, and every
    evaluated point as (params, objective)."""

    params: dict[str, Any]
    value: float
    per_trial: dict[str, dict[str, float]]
    history: list[tuple[dict[str, Any], float]]


def search(ex: Executor | Evaluator, algorithm: str, nine_d: bool, paths: Sequence[Path | str], sweep: Sweep,
           log: Callable[[str], None] = print) -> SearchResult:
    """Run ``sweep`` over the trials ``paths`` on ``ex`` (or through an existing evaluator's
    table) and return the best point."""
    dim = "9D" if nine_d else "6D"
    evaluate = ex if isinstance(ex, Evaluator) else Evaluator(ex, algorithm, nine_d, paths)
    names = [Path(p).stem for p in paths]
    scored = run_sweep(sweep, scorer(evaluate, names, nine_d), f"{algorithm} {dim}", log)
    # One entry per distinct point (a coordinate search tries its current best again).
    history = list({repr(evaluate.key(c)): (c, v) for c, v in scored}.values())
    params, value = best_point(history)
    if not math.isfinite(value):
        log(f"  {algorithm} {dim}: every point of the sweep failed on some trial")
    per = {t: r["rmse"] for t, r in evaluate([params])[0].items() if t in names}
    return SearchResult(params, value, per, history)
