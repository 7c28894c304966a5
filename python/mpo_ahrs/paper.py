"""``mpo-ahrs paper``: the paper's experiments reproduced on simulated car and flight runs.

For each scenario and seed ``s`` (a vehicle of its own, ``vehicle_seed = s``):

1. a *calibration drive* (seed ``s + 50000``, same vehicle; another drive if the fit refuses
   one whose headings do not determine the model) is flown or driven, and the swinging
   (harmonic) calibration (8)-(15) is fitted on it: against the GPS course in the car, and
   against the simulated reference INS in flight, where the course is the track, not the
   heading; roll and pitch for the tilt compensation come from the levelled accelerometer (car)
   or the reference INS (flight). A vehicle whose three drives are all refused (a hard iron near
   the horizontal field's strength, which five terms cannot represent) is calibrated by the
   attitude-independent ellipsoid instead (the level model in the car), and the tables say so;
2. on the *evaluation drive* (seed ``s``, same vehicle, magnetic distortion on) the EKF and the
   MPO (and, in flight, the MPO at the paper's other horizons and term counts) run with that
   calibration, and are scored against the simulated truth as in Tables 2-4: mean and standard
   deviation of the absolute roll, pitch and yaw errors, yaw wrapped.

Outputs (``--out``): the tables and a verdict on each of the paper's claims (held, not held, not
testable, by the rule ``CLAIMS`` states) in the terminal and in ``paper.json``, Figures 4-9 as PNG,
and a self-contained ``report.html`` with the verdicts, tables and captioned figures.
"""

from __future__ import annotations

import argparse
import base64
import html
import json
import platform
import subprocess
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .figures import save_figure
from .log import LogError

__all__ = ["PAPER", "run_paper", "calibrate_vehicle", "register_cli"]

ANGLES = ("roll", "pitch", "yaw")
CAL_SEED_OFFSET = 50000
CAL_ATTEMPTS = 3
#: A car crosses a 30° heading sector in a second or two of a curve, which a 1 Hz course samples
#: once or twice: one sample makes a sector occupied (the condition-number test still guards
#: the regression).
CAL_LIMITS = {"min_sector_weight": 1.0}
#: The ellipsoid model of a vehicle whose harmonic fits were all refused: a car hardly tilts.
FALLBACK_MODEL = {"car": "level", "flight": "auto"}

#: The paper's Tables 2-4 (degrees): (mean, std) of |error| for roll, pitch, yaw.
PAPER = {
    "flight": {
        "MPO Tp=2 N=5": ((2.1206, 1.1052, 0.1101), (6.0782, 3.4592, 0.1267)),
        "MPO Tp=2 N=10": ((2.0012, 0.8976, 0.0234), (5.1342, 3.0980, 0.0054)),
        "MPO Tp=4 N=5": ((2.2117, 0.9943, 0.1075), (5.8750, 3.2376, 0.1075)),
        "EKF": ((2.2053, 1.4249, 0.3524), (6.3429, 3.4633, 0.6515)),
    },
    "car": {
        "MPO Tp=2 N=5": ((0.3883, 0.1326, 2.0152), (0.3863, 0.1254, 3.2029)),
        "EKF": ((0.5894, 0.1586, 13.6646), (0.5505, 0.1877, 45.4148)),
    },
}

#: Estimator runs per scenario: label -> (estimator, settings).
RUNS = {
    "car": {"EKF": ("ekf", {}), "MPO Tp=2 N=5": ("mpo", {"horizon": 2.0, "terms": 5})},
    "flight": {
        "EKF": ("ekf", {}),
        "MPO Tp=2 N=5": ("mpo", {"horizon": 2.0, "terms": 5}),
        "MPO Tp=2 N=10": ("mpo", {"horizon": 2.0, "terms": 10}),
        "MPO Tp=4 N=5": ("mpo", {"horizon": 4.0, "terms": 5}),
    },
}


@dataclass
class RunResult:
    scenario: str
    seed: int
    calibration: dict[str, Any]
    errors: dict[str, list[list[float]]]  # label -> [mean(3), std(3)]
    cost_us: dict[str, float]
    series: dict[str, Any] | None  # time series for the figures (first seed only)
    settings: dict[str, dict[str, Any]]


def calibrate_vehicle(scenario: str, seed: int, duration: float | None, impairments: str = "none"):
    """The harmonic fit on a calibration drive of the vehicle. A drive whose headings do not
    determine the five coefficients is refused by the fit; as a user would, drive again (up to
    ``CAL_ATTEMPTS`` drives). When every drive is refused, the vehicle is calibrated as a user of
    this library would: by the attitude-independent ellipsoid (``FALLBACK_MODEL``) on the first
    drive it accepts; the five terms cannot represent a hard iron near the horizontal field's
    strength, whose heading error has third and higher harmonics. Returns the calibration (None
    if every fit was refused), its harmonic data (None for the ellipsoid), the calibration drive
    it came from and the refusals."""
    from .calibrate import calibrate_ellipsoid, calibrate_harmonic, harmonic_data
    from .magcal import CalibrationError
    from .sim import simulate

    reference = "gps" if scenario == "car" else "ref"
    roll_pitch = "accel" if scenario == "car" else "ref"
    refusals, drives = [], []
    for attempt in range(CAL_ATTEMPTS):
        cal_seed = seed + CAL_SEED_OFFSET * (attempt + 1)
        cal_log = simulate(scenario, cal_seed, vehicle_seed=seed, duration_s=duration,
                           reference="truth" if scenario == "car" else "ins", impairments=impairments)
        try:
            cal = calibrate_harmonic(cal_log, reference=reference, roll_pitch=roll_pitch, **CAL_LIMITS)
        except (CalibrationError, LogError) as e:
            refusals.append(f"drive seed {cal_seed}: {e}")
            drives.append((cal_seed, cal_log))
            continue
        return cal, harmonic_data(cal_log, reference=reference, roll_pitch=roll_pitch), cal_log, refusals
    for cal_seed, cal_log in drives:
        try:
            return calibrate_ellipsoid(cal_log, model=FALLBACK_MODEL[scenario]), None, cal_log, refusals
        except LogError as e:
            refusals.append(f"drive seed {cal_seed}, ellipsoid: {e}")
    return None, None, None, refusals


def _one(job: tuple[str, int, float | None, bool, str, str]) -> RunResult:
    """Calibrate, estimate and score one (scenario, seed); runs in a worker process."""
    scenario, seed, duration, keep_series, plot_dir, impairments = job
    from .calibrate import heading_errors, plot_field, plot_harmonic
    from .estimate import estimate
    from .evaluate import evaluate_log
    from .sim import simulate

    cal, data, cal_log, refusals = calibrate_vehicle(scenario, seed, duration, impairments)
    log = simulate(scenario, seed, vehicle_seed=seed, duration_s=duration, impairments=impairments)
    _, raw_err = heading_errors(log)
    calibration = {
        "reference": "GPS course" if scenario == "car" else "simulated reference INS",
        "refused_drives": refusals,
        "rms_uncalibrated_eval_deg": float(np.degrees(np.sqrt(np.mean(raw_err**2)))),
    }
    if cal is not None:
        _, cal_err = heading_errors(log, cal)
        calibration.update({"kind": cal.kind,
                            "rms_calibrated_eval_deg": float(np.degrees(np.sqrt(np.mean(cal_err**2))))})
        if data is not None:
            calibration.update({"coefficients": [float(c) for c in cal.coefficients],
                                "rms_fit_deg": float(np.degrees(cal.rms_residual))})
        else:
            calibration.update({"offset_uT": cal.offset.tolist(), "soft_iron": cal.soft_iron.tolist(),
                                "source": cal.span.source})
        if keep_series:
            if data is not None:
                plot_harmonic(data, cal, Path(plot_dir) / f"{scenario}_calibration")
            else:
                plot_field(cal_log["mag"].data, cal, Path(plot_dir) / f"{scenario}_calibration")
    else:
        # No drive determined the model: the vehicle runs uncalibrated, and the table says so.
        calibration["rms_calibrated_eval_deg"] = None
    errors, cost, settings, series = {}, {}, {}, None
    for label, (name, extra) in RUNS[scenario].items():
        t0 = time.perf_counter()
        est_log, res = estimate(log, name, extra, mag_cal=cal)
        cost[label] = 1e6 * (time.perf_counter() - t0) / len(res.t)
        summary, err = evaluate_log(est_log)
        errors[label] = [[summary["errors_deg"][k][s] for k in ANGLES] for s in ("mean", "std")]
        settings[label] = est_log.meta.get("estimator_settings", {})
        if keep_series and label in ("EKF", "MPO Tp=2 N=5"):
            series = series or {"t": err.t[::10].tolist(), "ref": np.degrees(_euler(log["ref"].data[::10])).tolist()}
            # The estimate at its own (IMU) times: a log with logging gaps has fewer than the reference.
            series[label] = {"t": res.t[::10].tolist(), "est": np.degrees(res.euler[::10]).tolist(),
                             "err": np.column_stack([err.roll, err.pitch, err.yaw])[::10].tolist()}
    return RunResult(scenario, seed, calibration, errors, cost, series, settings)


def _euler(q: np.ndarray) -> np.ndarray:
    from .rotations import quat_to_euler

    return np.column_stack(quat_to_euler(q))


def _figures(results: list[RunResult], out: Path) -> list[Path]:
    """Figures 6-9: estimates of EKF and MPO against the reference, and their errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def three_panels(curves, ylabel: str, title: str, path: Path) -> Path:
        """One figure of roll, pitch and yaw panels; ``curves[i]`` lists (t, y, style, label)."""
        fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
        for i, ax in enumerate(axes):
            for t, y, style, label in curves[i]:
                ax.plot(t, y, style, lw=1.2 if style == "k" else 0.8, label=label)
            ax.set_ylabel(ylabel.format(ANGLES[i]))
            ax.grid(alpha=0.3)
        axes[0].legend(loc="upper right", fontsize=8)
        axes[-1].set_xlabel("time (s)")
        fig.suptitle(title)
        return save_figure(fig, path, dpi=90)

    paths = []
    numbers = {"flight": (6, 7), "car": (8, 9)}
    styles = (("EKF", "C0--"), ("MPO Tp=2 N=5", "C3-"))
    for r in results:
        if r.series is None:
            continue
        s = r.series
        t = np.array(s["t"])
        ref = np.array(s["ref"])
        ref[:, 2] = np.mod(ref[:, 2], 360.0)
        est = {label: np.array(s[label]["est"]) for label, _ in styles}
        for e in est.values():
            e[:, 2] = np.mod(e[:, 2], 360.0)
        f_est, f_err = numbers[r.scenario]
        t_est = {label: np.array(s[label]["t"]) for label, _ in styles}
        paths.append(three_panels(
            [[(t, ref[:, i], "k", "reference (truth)")] + [(t_est[lb], est[lb][:, i], st, lb) for lb, st in styles]
             for i in range(3)],
            "{} (deg)", f"Figure {f_est}: {r.scenario} seed {r.seed}, estimated attitude",
            out / f"fig{f_est}_{r.scenario}_attitude.png"))
        paths.append(three_panels(
            [[(t, np.array(s[lb]["err"])[:, i], st.rstrip("-") + "-", lb) for lb, st in styles] for i in range(3)],
            "{} error (deg)", f"Figure {f_err}: {r.scenario} seed {r.seed}, attitude errors (yaw wrapped)",
            out / f"fig{f_err}_{r.scenario}_errors.png"))
    return paths


def _tables(results: list[RunResult]) -> dict[str, Any]:
    """Mean over seeds and spread (std over seeds) of each run's mean and std of |error|."""
    tables: dict[str, Any] = {}
    for scenario in ("flight", "car"):
        rs = [r for r in results if r.scenario == scenario]
        if not rs:
            continue
        rows = {}
        for label in RUNS[scenario]:
            arr = np.array([r.errors[label] for r in rs])  # seeds x 2 x 3
            rows[label] = {"mean": arr.mean(axis=0).tolist(), "spread": arr.std(axis=0).tolist(),
                           "us_per_sample": float(np.median([r.cost_us[label] for r in rs]))}
        raw = [r.calibration["rms_uncalibrated_eval_deg"] for r in rs]
        harmonic = [r.calibration["rms_calibrated_eval_deg"] for r in rs if r.calibration.get("kind") == "harmonic"]
        tables[scenario] = {"seeds": [r.seed for r in rs], "rows": rows,
                            "heading_rms_eval_deg": {"uncalibrated": float(np.mean(raw)),
                                                     "harmonic": float(np.mean(harmonic)) if harmonic else None},
                            "uncalibrated_vehicles": [r.seed for r in rs if r.calibration["rms_calibrated_eval_deg"] is None],
                            # Every harmonic drive refused: calibrated by the ellipsoid instead.
                            "ellipsoid_vehicles": {str(r.seed): [r.calibration["kind"], r.calibration["rms_calibrated_eval_deg"]]
                                                   for r in rs if r.calibration.get("kind") not in (None, "harmonic")}}
    return tables


def _table_rows(scenario: str, tab: dict[str, Any]):
    """Rows of one scenario's table, for the text and the HTML layout alike: (estimator label,
    "mean" or "std", our (value, spread over seeds) per angle in deg, µs per sample, the paper's
    figures per angle or None)."""
    for label, row in tab["rows"].items():
        paper = PAPER[scenario].get(label)
        for j, stat in enumerate(("mean", "std")):
            yield (label, stat, list(zip(row["mean"][j], row["spread"][j])), row["us_per_sample"],
                   paper[j] if paper else None)


def _impairment_lines(impairments: str) -> list[str]:
    """What the report says of the simulator's impairments (nothing for none)."""
    return [] if impairments == "none" else [
        f"simulator impairments: {impairments} ({_describe_impairments(impairments)}), on the calibration and "
        "evaluation drives"]


def _format(tables: dict[str, Any], impairments: str = "none") -> str:
    lines = _impairment_lines(impairments)
    names = {"flight": "Table 2 / Table 4 (flight)", "car": "Table 3 (car)"}
    for scenario, tab in tables.items():
        seeds = tab["seeds"]
        lines.append(f"\n{names[scenario]}: absolute errors (deg), ours = mean over seeds {seeds[0]}-{seeds[-1]} "
                     f"(± spread over seeds) against the simulated truth; paper = real test against a Vitans INS")
        lines.append(f"{'':30s}{'roll φ':>17s}{'pitch θ':>17s}{'yaw ψ':>17s}{'us/sample':>11s}")
        for label, stat, ours, us, paper in _table_rows(scenario, tab):
            lines.append(f"{'ours ' + label + ' ' + stat:30s}" + "".join(f"{m:9.3f} ±{s:6.3f}" for m, s in ours)
                         + f"{us:11.1f}")
            if paper:
                lines.append(f"{'paper ' + label + ' ' + stat:30s}" + "".join(f"{v:17.4f}" for v in paper))
        h = tab["heading_rms_eval_deg"]
        fitted = "n/a" if h["harmonic"] is None else f"{h['harmonic']:.2f}°"
        lines.append(f"magnetic heading RMS on the evaluation drives: uncalibrated {h['uncalibrated']:.2f}°, "
                     f"harmonic calibration {fitted} (companion paper, car: 19.96° → 7.14°)")
        for seed, (kind, rms) in tab["ellipsoid_vehicles"].items():
            lines.append(f"vehicle {seed}: every harmonic drive refused; calibrated by the {kind} fit "
                         f"(magnetic heading RMS {rms:.2f}° on the evaluation drive)")
        if tab["uncalibrated_vehicles"]:
            lines.append(f"vehicles whose calibration drives were all refused, harmonic and ellipsoid (run "
                         f"uncalibrated): {tab['uncalibrated_vehicles']}")
    return "\n".join(lines)


def _describe_impairments(name: str) -> str:
    from .sim import IMPAIRMENTS

    return ", ".join(f"{k} {v}" for k, v in IMPAIRMENTS[name].to_meta().items())


#: The paper's claims the report judges: the rule that decides each, and where to see it.
CLAIMS = (
    ("mpo_beats_ekf", "The MPO is more accurate than the EKF (Tables 2 and 3).",
     "held if the MPO (T_p = 2 s, N = 5) has a smaller mean |error| than the EKF in every angle of both tests",
     "Tables 2-3; Figures 7 and 9"),
    ("more_terms_more_accurate", "More Kautz terms and a longer horizon make the MPO more accurate (Table 4).",
     "held if N = 10 and T_p = 4 s each lower the flight MPO's summed mean |error| by at least "
     "5 % against T_p = 2 s, N = 5",
     "Table 2/4 (flight); the cost of one gain computation"),
    ("harmonic_calibration_helps", "The swinging (harmonic) calibration removes most of the magnetic heading error.",
     "held if the calibration at least halves the magnetic heading RMS on the evaluation drives of both tests",
     "Figures 4-5; the heading RMS under each table"),
    ("absolute_figures", "The absolute errors of Tables 2-4, measured on real drives and flights against a "
     "Vitans INS.", "the paper's recordings are not public, so its figures cannot be recomputed", "—"),
)
#: Relative reduction of the summed mean |error| that counts as "more accurate" for Table 4's claim.
TABLE4_MIN_GAIN = 0.05


def _gain_us(repeats: int = 20) -> dict[str, float]:
    """The cost (µs, fastest of ``repeats``) of one MPO gain computation for each flight setting of
    Table 4, on an AHRS-sized design (three angles and three gyro biases, three angle measurements)
    weighted by the core's default noise model: the paper's "higher computational cost", measured
    where it arises rather than through whole runs on a shared machine."""
    from . import _core

    s = _core.PyMpo().settings()
    f = np.zeros((6, 6))
    f[:3, 3:] = -np.eye(3)
    h = np.hstack([np.eye(3), np.zeros((3, 3))])
    q = _core.vehicle_preset("aircraft", "mpo")["q_scale"] * np.diag([s["gyro_noise"] ** 2] * 3 + [s["bias_walk"] ** 2] * 3)
    r = np.diag([s["tilt_noise"] ** 2] * 2 + [s["heading_noise"] ** 2])
    cost = {}
    for label, (_, design) in RUNS["flight"].items():
        if label == "EKF":
            continue
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            _core.observer_gain(f, h, q, r, design["horizon"], design["terms"], s["alpha"])
            times.append(time.perf_counter() - t0)
        cost[label] = 1e6 * min(times)
    return cost


def _verdicts(tables: dict[str, Any]) -> list[dict[str, str]]:
    """One verdict per entry of ``CLAIMS`` (held, not held, not testable), decided by its rule on this
    run's tables, with the figures that decided it."""
    def means(scenario: str, label: str) -> list[float]:
        return tables[scenario]["rows"][label]["mean"][0]

    def angles(v: list[float]) -> str:
        return " / ".join(f"{x:.3f}" for x in v)

    found: dict[str, tuple[str, str]] = {}
    scenarios = [sc for sc in ("car", "flight") if sc in tables]
    if scenarios:
        lower = all(m < e for sc in scenarios for m, e in zip(means(sc, "MPO Tp=2 N=5"), means(sc, "EKF")))
        found["mpo_beats_ekf"] = ("held" if lower else "not held", "; ".join(
            f"{sc}: MPO {angles(means(sc, 'MPO Tp=2 N=5'))}°, EKF {angles(means(sc, 'EKF'))}° (roll / pitch / yaw)"
            for sc in scenarios))
        heading = [tables[sc]["heading_rms_eval_deg"] for sc in scenarios]
        if all(h["harmonic"] is not None for h in heading):
            halved = all(h["harmonic"] <= 0.5 * h["uncalibrated"] for h in heading)
            found["harmonic_calibration_helps"] = ("held" if halved else "not held", "; ".join(
                f"{sc}: {h['uncalibrated']:.1f}° uncalibrated, {h['harmonic']:.1f}° calibrated"
                for sc, h in zip(scenarios, heading)))
    if "flight" in tables:
        base = sum(means("flight", "MPO Tp=2 N=5"))
        others = ("MPO Tp=2 N=10", "MPO Tp=4 N=5")
        gain = {lb: 1.0 - sum(means("flight", lb)) / base for lb in others}
        found["more_terms_more_accurate"] = (
            "held" if all(g >= TABLE4_MIN_GAIN for g in gain.values()) else "not held",
            f"summed mean |error| {base:.3f}° at T_p = 2 s, N = 5; "
            + ", ".join(f"{lb[4:]}: {sum(means('flight', lb)):.3f}° ({-100 * g:+.1f} %)" for lb, g in gain.items()))
        cost = tables["flight"].get("gain_us")
        if cost:
            found["more_terms_more_accurate"] = (found["more_terms_more_accurate"][0],
                                                 found["more_terms_more_accurate"][1] + "; one gain computation: "
                                                 + ", ".join(f"{lb[4:]} {us:.0f} µs" for lb, us in cost.items()))
    verdicts = []
    for key, claim, rule, figures in CLAIMS:
        verdict, evidence = found.get(key, ("not testable", "this run does not include the test it needs"))
        if key == "absolute_figures":
            verdict, evidence = "not testable", "simulated runs stand in for the paper's tests"
        verdicts.append({"claim": claim, "verdict": verdict, "rule": rule, "evidence": evidence, "decided_by": figures})
    return verdicts


def _format_verdicts(verdicts: list[dict[str, str]]) -> str:
    lines = ["The paper's claims:"]
    for v in verdicts:
        lines.append(f"  [{v['verdict']}] {v['claim']} ({v['evidence']})")
    return "\n".join(lines)


#: Captions of the report's figures by file name: what the figure shows and which of the paper's
#: figures it reproduces. ``{scenario}`` and ``{seed}`` are filled in.
CAPTIONS = {
    "harmonic_error_vs_heading": "Figure 4, {scenario} (vehicle {seed}): magnetic heading error against the "
                                 "measured heading on the calibration drive, before and after the harmonic "
                                 "(swinging) calibration, with the fitted five-term model (8).",
    "harmonic_error_vs_time": "Figure 5, {scenario} (vehicle {seed}): magnetic heading error over the calibration "
                              "drive, before and after the calibration.",
    "harmonic_residual_vs_pitch": "Figure 5, {scenario} (vehicle {seed}): heading error left by the calibration "
                                  "against pitch, the tilt dependence a heading-only model cannot represent.",
    "field_clouds": "{scenario} (vehicle {seed}): every harmonic calibration drive was refused, so the field is "
                    "calibrated by the attitude-free ellipsoid fit; raw and calibrated field against the "
                    "sphere of the Earth field's strength.",
    "fig6_flight_attitude": "Figure 6, flight (seed {seed}): roll, pitch and yaw of the EKF and the MPO "
                            "(T_p = 2 s, N = 5) against the simulated truth; yaw in [0°, 360°).",
    "fig7_flight_errors": "Figure 7, flight (seed {seed}): attitude errors of the EKF and the MPO against the "
                          "truth, yaw wrapped to (−180°, 180°].",
    "fig8_car_attitude": "Figure 8, car (seed {seed}): roll, pitch and yaw of the EKF and the MPO "
                         "(T_p = 2 s, N = 5) against the simulated truth; yaw in [0°, 360°).",
    "fig9_car_errors": "Figure 9, car (seed {seed}): attitude errors of the EKF and the MPO against the truth, "
                       "yaw wrapped to (−180°, 180°].",
}


def caption(path: Path, seed: int) -> str:
    """The caption of one of the report's figures; a figure without one is an error, so that no raw file
    name reaches the report."""
    stem = path.stem
    key = "field_clouds" if stem.endswith("_field_clouds") else stem
    if key not in CAPTIONS:
        raise KeyError(f"paper report: no caption for figure {path.name}")
    scenario = path.parent.name.removesuffix("_calibration") if path.parent.name.endswith("_calibration") else ""
    return CAPTIONS[key].format(scenario=scenario, seed=seed)


def _versions() -> dict[str, str]:
    import numpy
    import scipy

    from . import _core

    v = {"python": platform.python_version(), "numpy": numpy.__version__, "scipy": scipy.__version__,
         "machine": platform.platform(), "core": getattr(_core, "__file__", "")}
    try:
        v["git"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                  cwd=Path(__file__).parent, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        v["git"] = "unknown"
    return v


def _html(tables: dict[str, Any], figures: list[Path], verdicts: list[dict[str, str]], versions: dict[str, str],
          seed: int, impairments: str = "none") -> str:
    def img(p: Path) -> str:
        data = base64.b64encode(p.read_bytes()).decode()
        text = html.escape(caption(p, seed))
        return f'<figure><img alt="{text}" src="data:image/png;base64,{data}"><figcaption>{text}</figcaption></figure>'

    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>mpo-ahrs: paper reproduction</title>",
             "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse;margin:1em 0}"
             "td,th{border:1px solid #999;padding:3px 8px;text-align:right}th{background:#eee}img{max-width:100%}"
             "#verdicts td,#verdicts th{text-align:left}.held{background:#dfd}.not-held{background:#fdd}.not-testable{background:#eee}"
             "figcaption{font-size:90%;margin-bottom:1.5em}</style></head><body>",
             "<h1>Reproduction of Vosoughi, Keighobadi, Faraji (2017) on simulated runs</h1>",
             "<p>Ours: mean over seeds (± spread over seeds) of each run's mean and standard deviation of the absolute "
             "errors against the simulated truth. Paper: real car and flight tests against a Vitans INS.</p>",
             *(f"<p>{html.escape(line)}.</p>" for line in _impairment_lines(impairments)),
             "<h2>The paper's claims</h2><table id='verdicts'><tr><th>claim</th><th>verdict</th><th>rule</th>"
             "<th>this run</th><th>decided by</th></tr>"]
    for v in verdicts:
        parts.append(f"<tr><td>{html.escape(v['claim'])}</td><td class='{v['verdict'].replace(' ', '-')}'>"
                     f"{html.escape(v['verdict'])}</td><td>{html.escape(v['rule'])}</td>"
                     f"<td>{html.escape(v['evidence'])}</td><td>{html.escape(v['decided_by'])}</td></tr>")
    parts.append("</table>")
    for scenario, tab in tables.items():
        title = "Tables 2 and 4: flight test" if scenario == "flight" else "Table 3: car test"
        parts.append(f"<h2>{title}</h2><table class='results' id='table-{scenario}'><tr><th>estimator</th><th>statistic</th>"
                     "<th>roll φ (deg)</th><th>pitch θ (deg)</th><th>yaw ψ (deg)</th><th>µs/sample</th></tr>")
        for label, stat, ours, us, paper in _table_rows(scenario, tab):
            cells = "".join(f"<td>{m:.3f} ± {s:.3f}</td>" for m, s in ours)
            parts.append(f"<tr><td>ours {html.escape(label)}</td><td>{stat} |error|</td>{cells}<td>{us:.1f}</td></tr>")
            if paper:
                parts.append(f"<tr><td>paper {html.escape(label)}</td><td>{stat} |error|</td>"
                             + "".join(f"<td>{v:.4f}</td>" for v in paper) + "<td></td></tr>")
        parts.append("</table>")
        h = tab["heading_rms_eval_deg"]
        fitted = "n/a" if h["harmonic"] is None else f"{h['harmonic']:.2f}°"
        notes = [f"Magnetic heading RMS on the evaluation drives: uncalibrated {h['uncalibrated']:.2f}°, with the "
                 f"harmonic calibration {fitted} (companion paper, car: 19.96° → 7.14°)."]
        notes += [f"Vehicle {sd}: every harmonic calibration drive was refused; calibrated by the {kind} fit "
                  f"(magnetic heading RMS {rms:.2f}° on the evaluation drive)." for sd, (kind, rms) in tab["ellipsoid_vehicles"].items()]
        if tab["uncalibrated_vehicles"]:
            notes.append(f"Vehicles run uncalibrated (every calibration refused): {tab['uncalibrated_vehicles']}.")
        parts.extend(f"<p>{html.escape(n)}</p>" for n in notes)
    parts.append("<h2>Figures</h2>")
    parts.extend(img(p) for p in figures)
    parts.append("<h2>Settings and versions</h2><p>Every estimator's settings, each vehicle's calibration and the "
                 "figures above as numbers are in <a href='paper.json'>paper.json</a> beside this report.</p>"
                 "<table id='versions'>" + "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>"
                                                    for k, v in versions.items()) + "</table></body></html>")
    return "\n".join(parts)


def run_paper(seeds: list[int], out: str | Path, jobs: int = 2, duration_s: float | None = None,
              progress: bool = True, impairments: str = "none", argv: list[str] | None = None) -> dict[str, Any]:
    """Run the reproduction and write tables, figures and the report into ``out``. ``impairments``
    names a set of ``mpo_ahrs.sim.IMPAIRMENTS`` the simulated drives get (default none); ``argv``,
    the command line that asked for it, goes into ``paper.json``'s provenance."""
    from .bench.results import FORMAT_VERSION, FORMATS, provenance
    from .sim import IMPAIRMENTS

    from tqdm import tqdm

    if not seeds:
        raise LogError("paper: give at least one seed")
    if impairments not in IMPAIRMENTS:
        raise LogError(f"paper: unknown impairment set {impairments!r}; known: {', '.join(IMPAIRMENTS)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    work = [(sc, s, duration_s, s == seeds[0], str(out), impairments) for sc in ("car", "flight") for s in seeds]
    results: list[RunResult] = []
    with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
        for r in tqdm(pool.map(_one, work), total=len(work), desc="paper", disable=not progress):
            results.append(r)
    tables = _tables(results)
    if "flight" in tables:
        tables["flight"]["gain_us"] = _gain_us()
    verdicts = _verdicts(tables)
    text = _format(tables, impairments) + "\n" + _format_verdicts(verdicts)
    figures = sorted(out.glob("*_calibration/*.png")) + _figures(results, out)
    settings = {f"{r.scenario} {k}": v for r in results if r.series is not None for k, v in r.settings.items()}
    report = {"format": FORMATS["paper"], "format_version": FORMAT_VERSION,
              "provenance": provenance(argv, caller="mpo_ahrs.paper.run_paper"), "verdicts": verdicts, "tables": tables,
              "calibration": {f"{r.scenario} {r.seed}": r.calibration for r in results},
              "settings": settings, "paper": PAPER, "impairments": impairments, "versions": _versions()}
    (out / "paper.json").write_text(json.dumps(report, indent=1, default=float))
    (out / "report.html").write_text(_html(tables, figures, verdicts, report["versions"], seeds[0], impairments))
    print(text)
    print(f"\nwrote {out}/report.html, paper.json and {len(figures)} figures")
    return report


def _cmd(a: argparse.Namespace) -> int:
    lo, _, hi = a.seeds.partition(":")
    seeds = list(range(int(lo), int(hi))) if hi else [int(lo)]
    run_paper(seeds, a.out, jobs=a.jobs, duration_s=a.duration, progress=not a.quiet, impairments=a.impairments,
              argv=getattr(a, "argv", None))
    return 0


def register_cli(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "paper", help="reproduce the paper's Tables 2-4 and Figures 4-9 on simulated car and flight runs",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", default="1000:1008", help="seeds as START:STOP (default 1000:1008) or one seed")
    p.add_argument("--out", default="out/paper", help="output folder (default out/paper)")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--duration", type=float, default=None, help="shorten every run to this many seconds (tests)")
    from .sim import IMPAIRMENTS

    p.add_argument("--impairments", choices=list(IMPAIRMENTS), default="none",
                   help="simulator impairments of every drive (road: hard iron up to twice the horizontal field, "
                   "field anomalies along the road, position-only GPS with glitches and jumps, latency, IMU "
                   "logging gaps; docs/simulator.md) (default none: the paper's scenarios as they are)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd)
