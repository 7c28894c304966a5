"""Reports of the BROAD benchmark: terminal tables, JSON, CSV and plots.

A *run* is one algorithm in one dimension with one parameter set ("default" or "tagp") over the
trials: a dict with ``algorithm``, ``label``, ``causal``, ``dim``, ``config``, ``params``,
``per_trial`` (trial -> RMSEs, deg), ``groups`` (``metric.group_table``) and ``extra``.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..figures import save_figure
from .metric import KINDS

__all__ = ["format_summary", "format_groups", "format_speed", "format_markdown", "format_speed_markdown",
           "format_tagp", "cv_choices", "write_json", "write_csv", "write_speed_csv",
           "plot_groups", "plot_trial_errors", "run_name"]

#: Short column names of the groups (trials.json's names).
_SHORT = {"all_trials": "all", "undisturbed": "undist", "rotation": "rot", "translation": "transl",
          "combined": "comb", "slow": "slow", "fast": "fast", "no_breaks": "nobrk", "with_breaks": "brk",
          "disturbed": "dist", "tapping": "tap", "vibration": "vibr", "stationary_magnet": "st.mag",
          "attached_magnet": "at.mag", "office_environment": "office", "mixed": "mixed"}


def run_name(run: Mapping[str, Any]) -> str:
    """``VQF default`` / ``ours ESKF CV LOO`` / ``ours ESKF TAGP in-sample``: a TAGP set is always
    fitted on the trials it is scored on, a cross-validated one never."""
    cfg = run["config"]
    if cfg == "tagp":
        return f"{run['label']} TAGP in-sample"
    if cfg == "cv":
        return f"{run['label']} CV {'LOO' if run.get('loo') else str(len(run['folds'])) + '-fold'}"
    return f"{run['label']} {cfg}"


#: The defaults first, then the cross-validated figure, then the in-sample one it is to be read against.
_CONFIG_ORDER = {"default": 0, "cv": 1, "tagp": 2, "set": 3}


def _ordered(runs: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """Per algorithm (in the order first seen) its default, --set and TAGP runs; the non-causal
    ones (offline smoothing) apart at the end."""
    algs = list(dict.fromkeys(r["algorithm"] for r in runs))
    return sorted(runs, key=lambda r: (not r["causal"], algs.index(r["algorithm"]), _CONFIG_ORDER.get(r["config"], 3)))


def _f(v: Any, width: int = 6, digits: int = 2) -> str:
    if v is None:
        return f"{'-':>{width}s}"
    return f"{'fail':>{width}s}" if not math.isfinite(v) else f"{v:{width}.{digits}f}"


def _pairs(runs: Sequence[Mapping[str, Any]]) -> dict[tuple[str, str], dict[str, Mapping[str, Any]]]:
    """(algorithm, config) -> {dim: run}."""
    out: dict[tuple[str, str], dict[str, Mapping[str, Any]]] = {}
    for r in runs:
        out.setdefault((r["algorithm"], r["config"]), {})[r["dim"]] = r
    return out


def _short_params(p: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in p.items()) or "defaults"


def format_summary(runs: Sequence[Mapping[str, Any]]) -> str:
    """All trials: 9D total / heading / inclination and the worst trial, 6D inclination (deg)."""
    w = max([len(run_name(r)) for r in runs] + [10])
    lines = [f"{'all trials, RMSE (deg)':{w}s}  {'9D total':>8s} {'heading':>7s} {'incl':>6s} "
             f"{'worst 9D trial':>18s}  {'6D incl':>7s}"]
    causal_done = False
    for (alg, cfg), dims in _pairs(_ordered(runs)).items():
        any_run = next(iter(dims.values()))
        if not any_run["causal"] and not causal_done:
            lines.append("non-causal (offline smoothing, not comparable with the causal filters):")
            causal_done = True
        a = dims.get("9D", {}).get("groups", {}).get("all_trials")
        b = dims.get("6D", {}).get("groups", {}).get("all_trials")
        worst = f"{a['worst_trial'].split('_', 1)[0]} {_f(a['worst'], 5)}" if a else "-"
        lines.append(f"{run_name(any_run):{w}s}  {_f(a and a['total'], 8, 3)} {_f(a and a['heading'], 7, 3)} "
                     f"{_f(a and a['inclination'], 6, 3)} {worst:>18s}  {_f(b and b['inclination'], 7, 3)}")
    return "\n".join(lines)


def format_groups(runs: Sequence[Mapping[str, Any]], dim: str, kind: str) -> str:
    """One row per run of ``dim``, one column per group: the mean ``kind`` RMSE (deg)."""
    sel = [r for r in _ordered(runs) if r["dim"] == dim]
    if not sel:
        return ""
    groups = list(sel[0]["groups"])
    w = max(len(run_name(r)) for r in sel)
    head = f"{dim} {kind} RMSE per group (deg)"
    lines = [f"{head:{w}s} " + " ".join(f"{_SHORT.get(g, g)[:6]:>6s}" for g in groups),
             f"{'trials':{w}s} " + " ".join(f"{sel[0]['groups'][g]['trials']:6d}" for g in groups)]
    for r in sel:
        lines.append(f"{run_name(r):{w}s} " + " ".join(_f(r["groups"].get(g, {}).get(kind)) for g in groups))
    return "\n".join(lines)


def format_tagp(runs: Sequence[Mapping[str, Any]]) -> str:
    """The parameter sets of the TAGP runs (with the number of points evaluated), of the
    cross-validated runs (per distinct choice, the folds that made it) and of --set runs."""
    lines = []
    for r in _ordered(runs):
        if r["config"] == "set":
            lines.append(f"{r['label']} {r['dim']} set: {_short_params(r['params'])}")
        if r["config"] == "tagp":
            lines.append(f"{r['label']} {r['dim']} TAGP in-sample ({r.get('evaluated', '?')} points, objective "
                         f"{_f(r.get('objective'), 0, 3).strip()}°): {_short_params(r['params'])}")
        if r["config"] == "cv":
            lines.append(f"{r['label']} {r['dim']} {run_name(r)[len(r['label']) + 1:]} (held-out objective "
                         f"{_f(r.get('objective'), 0, 3).strip()}°), sets chosen on the training folds:")
            for params, fold_list in cv_choices(r).items():
                held = " ".join(t.split("_", 1)[0] for f in fold_list for t in f["held_out"])
                train = [f["train_objective"] for f in fold_list]
                lines.append(f"  {len(fold_list)} fold(s), held out {held}: {params} "
                             f"(training objective {min(train):.3f}-{max(train):.3f}°)")
    return "\n".join(lines)


def cv_choices(run: Mapping[str, Any]) -> dict[str, list[Mapping[str, Any]]]:
    """A cross-validated run's folds grouped by the parameter set they chose (most folds first)."""
    out: dict[str, list[Mapping[str, Any]]] = {}
    for f in run["folds"]:
        out.setdefault(_short_params(f["params"]), []).append(f)
    return dict(sorted(out.items(), key=lambda kv: -len(kv[1])))


def format_speed(table: Mapping[str, Mapping[str, Any]]) -> str:
    """Samples per second on one core (CPU time, wall-clock beside) and the ratio to the fastest peer."""
    lines = [f"{'case':18s} {'samples':>9s} {'Msamples/s CPU':>15s} {'(wall)':>8s} {'/ fastest peer':>15s}"]
    for k, r in table.items():
        ratio = r.get("ratio_to_fastest_peer")
        lines.append(f"{k:18s} {r['samples']:9d} {r['samples_per_s_cpu'] / 1e6:15.4f} "
                     f"{r['samples_per_s_wall'] / 1e6:8.4f} {'' if ratio is None else f'{ratio:15.4f}'}")
    peers = sorted({r['fastest_peer'] for r in table.values() if 'fastest_peer' in r})
    if peers:
        lines.append(f"fastest peer: {', '.join(peers)}")
    return "\n".join(lines)


def _md(v: Any, digits: int = 2) -> str:
    return "-" if v is None else ("fail" if not math.isfinite(v) else f"{v:.{digits}f}")


def format_markdown(runs: Sequence[Mapping[str, Any]]) -> str:
    """Markdown tables: all trials (9D total / heading / inclination, worst trial, 6D inclination),
    then the 9D total and the 6D inclination RMSE (deg) per group."""
    out = ["| algorithm | 9D total | heading | inclination | worst 9D trial | 6D inclination | parameters |",
           "|---|---|---|---|---|---|---|"]
    for (_, _), dims in _pairs(_ordered(runs)).items():
        r = next(iter(dims.values()))
        a = dims.get("9D", {}).get("groups", {}).get("all_trials")
        b = dims.get("6D", {}).get("groups", {}).get("all_trials")
        params = "; ".join(f"{d}: {_short_params(x['params'])}" for d, x in dims.items()
                           if x["config"] not in ("default", "cv"))
        if r["config"] == "cv":
            params = "chosen per fold on the other folds (see below)"
        worst = f"{a['worst_trial'].split('_', 1)[0]}: {_md(a['worst'])}" if a else "-"
        out.append(f"| {run_name(r)} | {_md(a and a['total'], 3)} | {_md(a and a['heading'], 3)} | "
                   f"{_md(a and a['inclination'], 3)} | {worst} | {_md(b and b['inclination'], 3)} | "
                   f"{params or 'defaults'} |")
    for dim, kind in (("9D", "total"), ("6D", "inclination")):
        sel = [r for r in _ordered(runs) if r["dim"] == dim]
        if not sel:
            continue
        groups = list(sel[0]["groups"])
        out += ["", f"{dim} {kind} RMSE (deg) per group (trials):", "",
                "| algorithm | " + " | ".join(f"{g} ({sel[0]['groups'][g]['trials']})" for g in groups) + " |",
                "|---|" + "---|" * len(groups)]
        for r in sel:
            out.append(f"| {run_name(r)} | " + " | ".join(_md(r["groups"][g][kind]) for g in groups) + " |")
    cv = [r for r in _ordered(runs) if r["config"] == "cv"]
    if cv:
        out += ["", "Sets chosen per fold, each on the other folds' trials (held-out trials by number):", ""]
        for r in cv:
            out.append(f"- {run_name(r)} {r['dim']}: " + "; ".join(
                f"{len(fs)} fold(s) ({' '.join(t.split('_', 1)[0] for f in fs for t in f['held_out'])}): {params}"
                for params, fs in cv_choices(r).items()))
    return "\n".join(out)


def format_speed_markdown(table: Mapping[str, Mapping[str, Any]]) -> str:
    """The speed table as markdown."""
    out = ["| algorithm | samples | Msamples/s (CPU, one core) | wall-clock | ratio to the fastest peer |",
           "|---|---|---|---|---|"]
    for k, r in table.items():
        ratio = r.get("ratio_to_fastest_peer")
        out.append(f"| {k} | {r['samples']} | {r['samples_per_s_cpu'] / 1e6:.4f} | "
                   f"{r['samples_per_s_wall'] / 1e6:.4f} | {'-' if ratio is None else f'{ratio:.3f}'} |")
    return "\n".join(out)


def _jsonable(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None  # JSON has no NaN: a failed trial is null
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return _jsonable(x.item())
    return x


def write_json(path: str | Path, report: Mapping[str, Any]) -> None:
    """The whole report as JSON (NaN written as null)."""
    Path(path).write_text(json.dumps(_jsonable(report), indent=1))


def write_csv(path: str | Path, runs: Sequence[Mapping[str, Any]]) -> None:
    """One row per (run, group) and per (run, trial): ``scope`` is ``group`` or ``trial``."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["algorithm", "label", "config", "causal", "dim", "scope", "name", "trials", *KINDS, "params"])
        for r in _ordered(runs):
            params = json.dumps(_jsonable(r["params"]), sort_keys=True)
            head = [r["algorithm"], r["label"], r["config"], r["causal"], r["dim"]]
            for g, row in r["groups"].items():
                w.writerow([*head, "group", g, row["trials"], *(f"{row[k]:.4f}" for k in KINDS), params])
            for t, row in r["per_trial"].items():
                w.writerow([*head, "trial", t, 1, *(f"{row[k]:.4f}" for k in KINDS), params])


def write_speed_csv(path: str | Path, table: Mapping[str, Mapping[str, Any]]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["algorithm", "dim", "samples", "cpu_s", "wall_s", "samples_per_s_cpu", "samples_per_s_wall",
                    "ratio_to_fastest_peer", "fastest_peer"])
        for k, r in table.items():
            alg, dim = k.split()
            w.writerow([alg, dim, r["samples"], f"{r['cpu_s']:.6f}", f"{r['wall_s']:.6f}",
                        f"{r['samples_per_s_cpu']:.1f}", f"{r['samples_per_s_wall']:.1f}",
                        "" if r.get("ratio_to_fastest_peer") is None else f"{r['ratio_to_fastest_peer']:.4f}",
                        r.get("fastest_peer", "")])


def plot_groups(path: str | Path, runs: Sequence[Mapping[str, Any]]) -> Path:
    """Bar chart: per group, one bar per run; 9D total RMSE above, 6D inclination RMSE below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(d, k) for d, k in (("9D", "total"), ("6D", "inclination")) if any(r["dim"] == d for r in runs)]
    fig, axes = plt.subplots(len(panels), 1, figsize=(14, 4.2 * len(panels)), squeeze=False)
    for ax, (dim, kind) in zip(axes[:, 0], panels):
        # One colour per algorithm, its default, CV and TAGP bars side by side (CV dotted, TAGP hatched).
        algs = list(dict.fromkeys(r["algorithm"] for r in _ordered(runs)))
        sel = [r for r in _ordered(runs) if r["dim"] == dim]
        groups = list(sel[0]["groups"])
        x = np.arange(len(groups))
        width = 0.85 / len(sel)
        cmap = plt.get_cmap("tab10")
        for i, r in enumerate(sel):
            v = [r["groups"][g][kind] for g in groups]
            ax.bar(x + (i - (len(sel) - 1) / 2) * width, v, width, label=run_name(r),
                   color=cmap(algs.index(r["algorithm"]) % 10),
                   hatch={"tagp": "//", "cv": ".."}.get(r["config"]), edgecolor="white", linewidth=0.3)
        ax.set_xticks(x, [f"{_SHORT.get(g, g)}\n({sel[0]['groups'][g]['trials']})" for g in groups])
        ax.set_ylabel(f"{kind} RMSE (deg)")
        ax.set_yscale("log")
        ax.set_title(f"BROAD, {dim}: mean over the group's trials of the per-trial {kind} RMSE")
        ax.grid(axis="y", which="both", alpha=0.3)
        ax.legend(fontsize=7, ncol=1, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return save_figure(fig, path)


def plot_trial_errors(path: str | Path, trial_name: str, t: np.ndarray, scored: np.ndarray,
                      series: Mapping[str, Mapping[str, np.ndarray]]) -> Path:
    """Error over time (deg) for one trial: ``series`` maps a curve's label to its ``dim`` ("9D"/"6D")
    and errors (``metric.errors_deg``); total error of the 9D runs above, inclination of all below.
    Samples not scored (no movement or no reference) are shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(13, 7.5), sharex=True)
    for name, s in series.items():
        if s["dim"] == "9D":
            a1.plot(t, s["total"], lw=0.8, label=name)
        a2.plot(t, s["inclination"], lw=0.8, label=name)
    for ax in (a1, a2):
        _shade(ax, t, ~scored)
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    a1.set_ylabel("9D total error (deg)")
    a2.set_ylabel("inclination error (deg)")
    a2.set_xlabel("time (s)")
    a1.set_title(f"BROAD trial {trial_name} (grey: not scored)")
    return save_figure(fig, path)


def _shade(ax: Any, t: np.ndarray, mask: np.ndarray) -> None:
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    for a, b in zip(edges[::2], edges[1::2]):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color="0.85", lw=0)
