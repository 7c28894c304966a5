"""``mpo-ahrs bench road``: the figures by which the estimators are judged on a real road, measured
on simulated car and flight runs with every estimator uncalibrated.

For each seed and scenario (car, flight):

* **road**: the run with the "road" impairments (``mpo_ahrs.sim.IMPAIRMENTS``); mean absolute
  roll, pitch and yaw errors after the first ``SKIP_S`` seconds; and the largest absolute roll and
  pitch error from the start of each GPS speed glitch or position jump to ``GLITCH_WINDOW_S``
  after its end (the excursion a GPS glitch causes);
* **outages** (car): the road run with the GPS withheld for ``OUTAGE_S`` every ``OUTAGE_EVERY_S``
  from ``OUTAGE_FIRST_S`` on; the mean absolute yaw error over the withheld spans;
* **rate**: the nominal distorted run (no impairments, uncalibrated magnetometer) at 100, 250
  and 1000 Hz; mean absolute errors after ``SKIP_S``. Its 100 Hz run also gives the ratio of the
  MPO's to the EKF's error per axis.

Targets (printed next to the figures): yaw <= 1.5 deg (car) and <= 2.5 deg (flight) on the road
runs; glitch excursion <= 2 deg; car yaw over the outages <= 3 deg; MPO <= 1.5 x EKF per axis; at
250 and 1000 Hz within 1.2 x (or 0.1 deg) of the 100 Hz figure. Report held-out seeds (1000 on),
tune on 0-99.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["run_road", "register_road", "TARGETS"]

ESTIMATORS = ("ekf", "mpo", "eskf", "esmpo")
ANGLES = ("roll", "pitch", "yaw")
SCENARIOS = ("car", "flight")
RATES = (100.0, 250.0, 1000.0)
SKIP_S = 120.0
GLITCH_WINDOW_S = 30.0
OUTAGE_FIRST_S, OUTAGE_EVERY_S, OUTAGE_S = 180.0, 120.0, 30.0
#: Acceptance targets (deg, or ratios).
TARGETS = {"road_yaw": {"car": 1.5, "flight": 2.5}, "glitch": 2.0, "outage_yaw": 3.0, "mpo_over_ekf": 1.5,
           "rate_ratio": 1.2, "rate_slack_deg": 0.1}


def _errors(log, name: str):
    from ..estimate import estimate
    from ..evaluate import attitude_errors

    _, res = estimate(log, name)
    return attitude_errors(res.t, res.quat, log["ref"].t, log["ref"].data, skip_s=SKIP_S)


def _means(err) -> list[float]:
    return [float(np.mean(np.abs(err.angle(a)))) for a in ANGLES]


def _road_job(scenario: str, seed: int, duration: float | None) -> dict[str, Any]:
    from ..sim import simulate

    log = simulate(scenario, seed, duration_s=duration, impairments="road")
    out: dict[str, Any] = {"job": "road", "scenario": scenario, "seed": seed, "mean": {}, "glitch": {}}
    events = log.meta["gps_events"]
    for name in ESTIMATORS:
        err = _errors(log, name)
        out["mean"][name] = _means(err)
        windows = [(err.t >= e["start_s"]) & (err.t <= e["end_s"] + GLITCH_WINDOW_S) for e in events]
        inside = np.any(windows, axis=0) if windows else np.zeros(len(err.t), dtype=bool)
        out["glitch"][name] = (max(float(np.max(np.abs(err.roll[inside]))), float(np.max(np.abs(err.pitch[inside]))))
                               if inside.any() else None)
    return out


def outage_spans(duration: float) -> list[tuple[float, float]]:
    """(start, length) s of the withheld GPS spans of the outage runs."""
    starts = np.arange(OUTAGE_FIRST_S, duration - OUTAGE_S, OUTAGE_EVERY_S)
    return [(float(s), OUTAGE_S) for s in starts]


def _outage_job(scenario: str, seed: int, duration: float | None) -> dict[str, Any]:
    from ..sim import SCENARIOS, simulate

    spans = outage_spans(duration or SCENARIOS[scenario].default_duration_s)
    if not spans:
        raise ValueError(f"a {duration} s run is too short for GPS outages from {OUTAGE_FIRST_S:g} s on")
    log = simulate(scenario, seed, duration_s=duration, impairments="road", gps_outages=spans)
    out: dict[str, Any] = {"job": "outage", "scenario": scenario, "seed": seed, "yaw": {}}
    for name in ESTIMATORS:
        err = _errors(log, name)
        inside = np.any([(err.t >= a) & (err.t < a + n) for a, n in spans], axis=0)
        out["yaw"][name] = float(np.mean(np.abs(err.yaw[inside])))
    return out


def _rate_job(scenario: str, seed: int, duration: float | None, rate: float) -> dict[str, Any]:
    from ..sim import simulate

    log = simulate(scenario, seed, duration_s=duration, rate_hz=rate)
    return {"job": "rate", "scenario": scenario, "seed": seed, "rate": rate,
            "mean": {name: _means(_errors(log, name)) for name in ESTIMATORS}}


def _run(job: tuple) -> dict[str, Any]:
    kind, *args = job
    t0 = time.perf_counter()
    out = {"road": _road_job, "outage": _outage_job, "rate": _rate_job}[kind](*args)
    out["wall_s"] = time.perf_counter() - t0
    return out


def _seed_mean(rows: list[dict[str, Any]], key: str, name: str) -> np.ndarray:
    return np.mean([r[key][name] for r in rows], axis=0)


def summarise(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Seed means (and worst seeds) of every figure, per scenario and estimator."""
    s: dict[str, Any] = {"road": {}, "glitch": {}, "outage_yaw": {}, "mpo_over_ekf": {}, "rate": {}}
    for sc in SCENARIOS:
        road = [r for r in results if r["job"] == "road" and r["scenario"] == sc]
        if road:
            s["road"][sc] = {n: {"mean": _seed_mean(road, "mean", n).tolist(),
                                 "worst_yaw": max(r["mean"][n][2] for r in road)} for n in ESTIMATORS}
            s["glitch"][sc] = {}
            for n in ESTIMATORS:
                per_seed = [r["glitch"][n] for r in road if r["glitch"][n] is not None]
                s["glitch"][sc][n] = ({"worst": max(per_seed), "median": float(np.median(per_seed))}
                                      if per_seed else None)
        outage = [r for r in results if r["job"] == "outage" and r["scenario"] == sc]
        if outage:
            s["outage_yaw"][sc] = {n: {"mean": float(np.mean([r["yaw"][n] for r in outage])),
                                       "worst": max(r["yaw"][n] for r in outage)} for n in ESTIMATORS}
        rate = [r for r in results if r["job"] == "rate" and r["scenario"] == sc]
        rates = sorted({r["rate"] for r in rate})
        if rate:
            s["rate"][sc] = {n: {f"{hz:g}": _seed_mean([r for r in rate if r["rate"] == hz], "mean", n).tolist()
                                 for hz in rates} for n in ESTIMATORS}
            base = [r for r in rate if r["rate"] == RATES[0]]
            if base:
                ratio = _seed_mean(base, "mean", "mpo") / _seed_mean(base, "mean", "ekf")
                s["mpo_over_ekf"][sc] = ratio.tolist()
    s["seeds"] = sorted({r["seed"] for r in results})
    return s


def _ok(passed: bool) -> str:
    return "ok" if passed else "MISS"


def format_summary(s: dict[str, Any]) -> str:
    """The figures as Markdown tables, each with its target and whether it is met."""
    seeds = s["seeds"]
    lines = [f"Seeds {seeds[0]}-{seeds[-1]} ({len(seeds)}), no prior calibration; mean over seeds of each run's "
             f"mean absolute error (deg) after the first {SKIP_S:g} s."]
    if s["road"]:
        lines += ["", "## Road impairments: mean abs error (deg), worst seed's yaw; glitch excursion: the largest "
                  f"roll or pitch error from a GPS glitch or jump to {GLITCH_WINDOW_S:g} s after it (deg), median "
                  "seed and worst seed", "",
                  "| scenario | estimator | roll | pitch | yaw | worst yaw | yaw target | glitch median | "
                  "glitch worst | glitch target |", "|---|---|---|---|---|---|---|---|---|---|"]
        for sc, rows in s["road"].items():
            target = TARGETS["road_yaw"][sc]
            for n, r in rows.items():
                g = s["glitch"][sc][n]
                gtxt = "n/a | n/a" if g is None else f"{g['median']:.2f} | {g['worst']:.2f} {_ok(g['worst'] <= TARGETS['glitch'])}"
                lines.append(f"| {sc} | {n} | {r['mean'][0]:.2f} | {r['mean'][1]:.2f} | {r['mean'][2]:.2f} | "
                             f"{r['worst_yaw']:.2f} | {target:g} {_ok(r['mean'][2] <= target)} | {gtxt} | "
                             f"{TARGETS['glitch']:g} |")
    if s["outage_yaw"]:
        lines += ["", f"## GPS withheld {OUTAGE_S:g} s every {OUTAGE_EVERY_S:g} s (road impairments): yaw over the "
                  "outages (deg)", "", "| scenario | estimator | mean | worst seed | target |", "|---|---|---|---|---|"]
        for sc, rows in s["outage_yaw"].items():
            for n, r in rows.items():
                lines.append(f"| {sc} | {n} | {r['mean']:.2f} | {r['worst']:.2f} | {TARGETS['outage_yaw']:g} "
                             f"{_ok(r['mean'] <= TARGETS['outage_yaw'])} |")
    if s["mpo_over_ekf"]:
        lines += ["", "## Uncalibrated distorted magnetometer (no impairments, 100 Hz): MPO / EKF per axis", "",
                  "| scenario | roll | pitch | yaw | target |", "|---|---|---|---|---|"]
        for sc, ratio in s["mpo_over_ekf"].items():
            ok = all(x <= TARGETS["mpo_over_ekf"] for x in ratio)
            lines.append(f"| {sc} | " + " | ".join(f"{x:.2f}" for x in ratio)
                         + f" | {TARGETS['mpo_over_ekf']:g} {_ok(ok)} |")
    if s["rate"]:
        lines += ["", "## Sample rate (distorted, uncalibrated, no impairments): mean abs error roll / pitch / yaw "
                  "(deg)", ""]
        for sc, rows in s["rate"].items():
            rates = list(next(iter(rows.values())))
            lines += [f"| {sc} | " + " | ".join(f"{hz} Hz" for hz in rates) + " | within 1.2x or 0.1 deg |",
                      "|---|" + "---|" * (len(rates) + 1)]
            for n, by_rate in rows.items():
                base = np.array(by_rate[rates[0]])
                ok = all(np.all(np.array(v) <= np.maximum(TARGETS["rate_ratio"] * base, base + TARGETS["rate_slack_deg"]))
                         for v in by_rate.values())
                lines.append(f"| {n} | " + " | ".join(" / ".join(f"{x:.2f}" for x in v) for v in by_rate.values())
                             + f" | {_ok(ok)} |")
            lines.append("")
    return "\n".join(lines)


PARTS = ("road", "outage", "rate")


def run_road(seeds: list[int], out: str | Path, jobs: int = 2, duration_s: float | None = None,
             rates: tuple[float, ...] = RATES, progress: bool = True, parts: tuple[str, ...] = PARTS) -> dict[str, Any]:
    """Run the jobs of ``parts`` over ``seeds`` on ``jobs`` processes; write ``road.json`` and
    ``road.md`` into ``out`` and return the summary."""
    from tqdm import tqdm

    work: list[tuple] = []
    for seed in seeds:
        for sc in SCENARIOS:
            if "road" in parts:
                work.append(("road", sc, seed, duration_s))
            if "rate" in parts:
                work += [("rate", sc, seed, duration_s, hz) for hz in rates]
        if "outage" in parts:
            work.append(("outage", "car", seed, duration_s))
    # Longest first, so that the pool ends together.
    work.sort(key=lambda j: -(j[4] if j[0] == "rate" else 150.0))
    with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
        results = list(tqdm(pool.map(_run, work), total=len(work), desc="bench road", disable=not progress))
    return write_summary(results, out, duration_s)


def write_summary(results: list[dict[str, Any]], out: str | Path, duration_s: float | None = None) -> dict[str, Any]:
    """Summarise runs (of one or several invocations), write ``road.json`` and ``road.md``."""
    summary = summarise(results)
    summary["wall_s"] = float(sum(r["wall_s"] for r in results))
    summary["duration_s"] = duration_s
    text = format_summary(summary)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "road.json").write_text(json.dumps({"summary": summary, "runs": results}, indent=1))
    (out / "road.md").write_text(text + "\n")
    print(text)
    print(f"\nwrote {out}/road.md and road.json ({summary['wall_s']:.0f} s of worker time)")
    return summary


def _cmd(a: argparse.Namespace) -> int:
    if a.merge:
        runs = [r for path in a.merge for r in json.loads(Path(path).read_text())["runs"]]
        write_summary(runs, a.out)
        return 0
    lo, _, hi = a.seeds.partition(":")
    seeds = list(range(int(lo), int(hi))) if hi else [int(lo)]
    if a.quick:
        seeds, rates, duration = seeds[:3], (RATES[0], RATES[-1]), a.duration or 400.0
    else:
        rates, duration = RATES, a.duration
    run_road(seeds, a.out, jobs=a.jobs, duration_s=duration, rates=rates, progress=not a.quiet, parts=tuple(a.parts))
    return 0


def register_road(sub: Any) -> None:
    """Add ``mpo-ahrs bench road``."""
    r = sub.add_parser("road", help="the estimators on simulated runs as hard as a real road (acceptance figures)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("--seeds", default="1000:1020", help="seeds as START:STOP (default 1000:1020, held out; tune "
                   "on 0:100) or one seed")
    r.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    r.add_argument("--duration", type=float, default=None, help="shorten every run to this many seconds")
    r.add_argument("--quick", action="store_true", help="the first 3 seeds, 400 s runs, 100 and 1000 Hz only "
                   "(a few minutes)")
    r.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS),
                   help="road: road impairments (and glitch excursions); outage: car with GPS withheld; rate: 100, "
                   "250, 1000 Hz without impairments, with the MPO/EKF ratio (default all)")
    r.add_argument("--merge", nargs="+", metavar="JSON", default=None,
                   help="run nothing: summarise the runs of these road.json files together (e.g. parts or seed "
                   "ranges run apart) into --out")
    r.add_argument("--out", default="out/bench-road", help="output folder (default out/bench-road)")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd)
