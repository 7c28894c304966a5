"""BROAD accuracy of the error-state estimators, tuned as the benchmark prescribes (TAGP: the one
parameter set minimising the mean total RMSE over all trials), next to VQF.

    python bench/broad_tagp.py [--data ../shared/data/broad] [--estimators eskf,esmpo] [--quick]
                               [--json out.json] [--no-vqf]

Metric (``shared/README.md``): the error quaternion in the earth frame ``q_err = q_est ⊗ conj(q_ref)``;
total error ``2 acos|w|``, heading ``2 atan|z/w|``, inclination ``2 acos sqrt(w² + z²)``; the RMSE
over the movement samples with a valid reference per trial; a group's figure is the mean of its
trials' RMSEs. Our quaternions and the reader's reference are both body-to-NED, so ``q_err`` is
formed in NED; VQF's sensor-to-ENU output is converted to NED first (heading and inclination do not
depend on the choice, the conversion only keeps the product consistent). 9D uses the
magnetometer and scores all three errors; 6D runs without it and scores inclination only.

The grid (``GRIDS``) is searched coordinate-wise: one setting at a time over its values, the
others at their best so far, for ``--rounds`` passes; every candidate is one full run over all
trials with ``process`` (the Rust batch path), so a pass costs a few seconds per value.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mpo_ahrs import _core
from mpo_ahrs.readers.broad import list_broad_trials, read_broad_trial
from mpo_ahrs.rotations import enu_to_ned_quat, quat_conj, quat_multiply

ROOT = Path(__file__).resolve().parents[1]
DEG = math.pi / 180.0


@dataclass
class Trial:
    """The arrays of one BROAD trial that the benchmark needs."""

    name: str
    groups: list[str]
    rate: float
    t: np.ndarray  # (n,) s
    imu: np.ndarray  # (n, 6) gyro rad/s, specific force m/s^2
    mag: np.ndarray  # (n, 3) uT
    ref: np.ndarray  # (n, 4) body-to-NED, NaN where invalid
    scored: np.ndarray  # (n,) bool: movement and a valid reference


def load_trials(folder: Path) -> list[Trial]:
    out = []
    for p in list_broad_trials(folder):
        tr = read_broad_trial(p)
        imu, mag = tr.log["imu"], tr.log["mag"]
        ref = np.full((len(imu.t), 4), np.nan)
        ref[tr.ref_valid] = tr.log["ref"].data
        out.append(Trial(tr.name, tr.groups, tr.sampling_rate, np.ascontiguousarray(imu.t),
                         np.ascontiguousarray(imu.data), np.ascontiguousarray(mag.data), ref,
                         tr.movement & tr.ref_valid))
    return out


def errors_deg(q_est: np.ndarray, q_ref: np.ndarray) -> dict[str, np.ndarray]:
    """Total, heading and inclination errors (deg) of body-to-earth quaternions in one earth
    frame, by the benchmark's definitions."""
    e = quat_multiply(q_est, quat_conj(q_ref))
    w, z = np.abs(e[:, 0]), e[:, 3]
    return {
        "total": 2.0 * np.degrees(np.arccos(np.clip(w, 0.0, 1.0))),
        "heading": 2.0 * np.degrees(np.arctan(np.abs(z) / np.maximum(w, 1e-300))),
        "inclination": 2.0 * np.degrees(np.arccos(np.clip(np.sqrt(w * w + z * z), 0.0, 1.0))),
    }


def trial_rmse(tr: Trial, q_est: np.ndarray) -> dict[str, float]:
    err = errors_deg(q_est[tr.scored], tr.ref[tr.scored])
    return {k: float(np.sqrt(np.mean(v * v))) for k, v in err.items()}


def group_table(trials: list[Trial], per_trial: Mapping[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    """Mean of the trials' RMSEs per group (groups from ``trials.json``), plus the worst trial."""
    groups: dict[str, list[str]] = {}
    for tr in trials:
        for g in tr.groups or ["all_trials"]:
            groups.setdefault(g, []).append(tr.name)
    table = {g: {k: float(np.mean([per_trial[n][k] for n in names])) for k in ("total", "heading", "inclination")}
             for g, names in groups.items()}
    for g, names in groups.items():
        table[g]["trials"] = len(names)
    worst = max(per_trial, key=lambda n: per_trial[n]["total"])
    table["all_trials"]["worst_total"] = per_trial[worst]["total"]
    table["all_trials"]["worst_trial"] = worst  # type: ignore[assignment]
    return table


Runner = Callable[[Trial, bool], np.ndarray]


def ours(name: str, settings: Mapping[str, Any]) -> Runner:
    cls = {"eskf": _core.PyEskf, "esmpo": _core.PyEsmpo}[name]

    def run(tr: Trial, nine_d: bool) -> np.ndarray:
        est = cls(**settings)
        out = est.process(tr.t, tr.imu, tr.t, tr.mag) if nine_d else est.process(tr.t, tr.imu)
        return out["quat"]

    return run


def vqf_online(tr: Trial, nine_d: bool) -> np.ndarray:
    import vqf

    gyr, acc = np.ascontiguousarray(tr.imu[:, :3]), np.ascontiguousarray(tr.imu[:, 3:])
    out = vqf.VQF(1.0 / tr.rate).updateBatch(gyr, acc, np.ascontiguousarray(tr.mag)) if nine_d \
        else vqf.VQF(1.0 / tr.rate).updateBatch(gyr, acc)
    return enu_to_ned_quat(out["quat9D" if nine_d else "quat6D"])


def evaluate(trials: list[Trial], run: Runner, nine_d: bool) -> dict[str, dict[str, float]]:
    return {tr.name: trial_rmse(tr, run(tr, nine_d)) for tr in trials}


def objective(per_trial: Mapping[str, dict[str, float]], nine_d: bool) -> float:
    """The TAGP criterion: mean total RMSE (9D) or mean inclination RMSE (6D)."""
    key = "total" if nine_d else "inclination"
    v = float(np.mean([r[key] for r in per_trial.values()]))
    return v if math.isfinite(v) else math.inf


#: Settings and the values the coordinate search tries (SI units: rad, rad/s, m/s^2, s).
GRIDS: dict[str, dict[str, list[Any]]] = {
    "common": {
        "gyro_noise": [0.0005, 0.001, 0.002, 0.005, 0.01],
        "tilt_noise": [0.02, 0.04, 0.08, 0.15, 0.3],
        "heading_noise": [0.05, 0.1, 0.2, 0.4, 0.8],
        "bias_walk": [1e-7, 1e-6, 1e-5, 3e-5, 1e-4],
        "accel_soft": [0.5, 1.0, 2.0, 4.0],
        "accel_reject": [1.5, 3.0, 6.0, 12.0],
        "mag_norm_tol": [0.06, 0.1, 0.2, 0.3, 0.5],
        "mag_dip_tol": [0.03, 0.06, 0.1, 0.2],
        "mag_accept_time": [2.0, 5.0, 10.0, 30.0],
        "rest_gyro": [0.02, 0.05, 0.1],
        "rest_bias_noise": [0.001, 0.003, 0.01, 0.03, 0.1],
        "accel_lp_tau": [0.5, 1.5, 3.0, 6.0],
        "mag_undisturbed_time": [0.2, 0.5, 1.5],
        "mag_new_min_gyro": [0.1, 0.35, 1.0],
    },
    "esmpo": {"horizon": [5.0, 20.0, 60.0, 200.0], "terms": [2, 4, 6], "q_scale": [0.3, 1.0, 3.0, 10.0],
              "rest_tau": [0.5, 2.0, 8.0]},
}
#: Settings that only matter with the magnetometer (skipped in the 6D search).
MAG_ONLY = {"heading_noise", "mag_norm_tol", "mag_dip_tol", "mag_accept_time", "mag_undisturbed_time",
            "mag_new_min_gyro"}


def coordinate_search(trials: list[Trial], name: str, nine_d: bool, rounds: int,
                      start: Mapping[str, Any], log: Callable[[str], None]) -> tuple[dict[str, Any], float, int]:
    grid = dict(GRIDS["common"])
    if name == "esmpo":
        grid.update(GRIDS["esmpo"])
    if not nine_d:
        grid = {k: v for k, v in grid.items() if k not in MAG_ONLY}
    best = dict(start)
    cache: dict[str, float] = {}

    def score(s: Mapping[str, Any]) -> float:
        key = json.dumps(s, sort_keys=True)
        if key not in cache:
            try:
                cache[key] = objective(evaluate(trials, ours(name, s), nine_d), nine_d)
            except ValueError as e:  # an invalid combination (e.g. accel_soft > accel_reject)
                log(f"    skipped {s}: {e}")
                cache[key] = math.inf
        return cache[key]

    best_v = score(best)
    for r in range(rounds):
        changed = False
        for k, values in grid.items():
            for v in values:
                cand = {**best, k: v}
                sv = score(cand)
                if sv < best_v - 1e-6:
                    best, best_v, changed = cand, sv, True
            log(f"  {name} {'9D' if nine_d else '6D'} round {r + 1} {k} = {best.get(k, 'default')}: {best_v:.3f}°")
        if not changed:
            break
    return best, best_v, len(cache)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "broad")
    ap.add_argument("--estimators", default="eskf,esmpo")
    ap.add_argument("--rounds", type=int, default=2, help="passes of the coordinate search")
    ap.add_argument("--no-search", action="store_true", help="evaluate the start settings only")
    ap.add_argument("--start", type=json.loads, default={}, help="JSON dict of start settings")
    ap.add_argument("--start-6d", type=json.loads, default=None,
                    help="JSON dict of start settings for 6D (default: --start)")
    ap.add_argument("--no-vqf", action="store_true")
    ap.add_argument("--every-step-check", action="store_true",
                    help="also run the ESMPO with a gain recomputation at every sample on all trials and count failures")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    trials = load_trials(args.data)
    print(f"{len(trials)} trials, {sum(len(t.t) for t in trials)} samples")
    results: dict[str, Any] = {}
    t0 = time.time()
    if not args.no_vqf:
        nine = evaluate(trials, vqf_online, True)
        six = evaluate(trials, vqf_online, False)
        results["vqf"] = {"settings": "defaults", "9D": group_table(trials, nine), "6D": group_table(trials, six),
                          "9D_trials": nine}
        print(f"VQF ({time.time() - t0:.0f} s)")
    for name in [s for s in args.estimators.split(",") if s]:
        res: dict[str, Any] = {}
        for nine_d in (True, False):
            dim = "9D" if nine_d else "6D"
            start = args.start if nine_d or args.start_6d is None else args.start_6d
            if args.no_search:
                best, n_eval = dict(start), 1
            else:
                best, _, n_eval = coordinate_search(trials, name, nine_d, args.rounds, start, print)
            per = evaluate(trials, ours(name, best), nine_d)
            res[dim] = group_table(trials, per)
            res[f"{dim}_settings"] = best
            if nine_d:  # one parameter set for everything: the 9D optimum without magnetometer
                res["6D_with_9D_settings"] = group_table(trials, evaluate(trials, ours(name, best), False))
            res[f"{dim}_evaluations"] = n_eval
            res[f"{dim}_trials"] = per
            if name == "esmpo":
                res[f"{dim}_gains"] = gain_counts(trials, best, nine_d)
                if args.every_step_check:
                    res[f"{dim}_gains_every_step"] = gain_counts(trials, {**best, "gain_policy": "every-step"}, nine_d)
                print(f"esmpo {dim} gains: {res[f'{dim}_gains']} {res.get(f'{dim}_gains_every_step', '')}")
        results[name] = res
    print_tables(results)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


def gain_counts(trials: list[Trial], settings: Mapping[str, Any], nine_d: bool) -> dict[str, int]:
    """Gain recomputations and failures of the error-state MPO over all trials."""
    total = {"gains_computed": 0, "gains_failed": 0}
    for tr in trials:
        est = _core.PyEsmpo(**settings)
        est.process(tr.t, tr.imu, tr.t, tr.mag) if nine_d else est.process(tr.t, tr.imu)
        for k in total:
            total[k] += int(est.stats()[k])
    return total


def print_tables(results: Mapping[str, Any]) -> None:
    groups = list(next(iter(results.values()))["9D"])
    print(f"\n{'group':20s} " + " ".join(f"{a:>22s}" for a in results))
    print(f"{'':20s} " + " ".join(f"{'9D tot/head/incl  6D':>22s}" for _ in results))
    for g in groups:
        cells = []
        for r in results.values():
            a, b = r["9D"][g], r["6D"][g]
            cells.append(f"{a['total']:5.2f}/{a['heading']:5.2f}/{a['inclination']:4.2f} {b['inclination']:4.2f}")
        print(f"{g:20s} " + " ".join(f"{c:>22s}" for c in cells))
    for name, r in results.items():
        a = r["9D"]["all_trials"]
        print(f"{name}: worst 9D trial {a['worst_trial']} {a['worst_total']:.2f}°")
        if "6D_with_9D_settings" in r:
            print(f"{name}: 6D inclination with the 9D settings {r['6D_with_9D_settings']['all_trials']['inclination']:.3f}°")


if __name__ == "__main__":
    main()
