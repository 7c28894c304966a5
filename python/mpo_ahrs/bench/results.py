"""Results files of the benchmark commands, and the documentation's tables built from them.

``mpo-ahrs paper``, ``mpo-ahrs bench broad --json FILE`` and ``mpo-ahrs bench speed --json FILE``
write their figures with a ``format`` (which command), a ``format_version`` and a ``provenance``
(the command line, the date and the machine). The files the documentation shows are committed
under ``docs/results/``; the docs hook renders the results pages' tables from them with
``render``, so that no figure is copied by hand. A file that is malformed (a key missing, a figure
not a finite number), of another format version, or older than the code it describes (an
algorithm the command runs today is missing from it) is refused with a ``ResultsError`` naming the
file and what is wrong.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import shlex
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..log import LogError

__all__ = ["FORMAT_VERSION", "FORMATS", "ResultsError", "provenance", "load", "render", "broad_value",
           "speed_value", "paper_value", "MARKER", "BROAD_MARKER", "SPEED_MARKER", "PAPER_MARKER"]

#: The version of the results files' layout; a file of another version is refused as stale.
FORMAT_VERSION = 1
#: ``format`` of each command's results file.
FORMATS = {"paper": "mpo-ahrs paper", "broad": "mpo-ahrs bench broad", "speed": "mpo-ahrs bench speed"}
#: A results table in a page: ``<!-- results: TABLE FILE[:ALG,ALG...] ... -->``.
MARKER = r"<!--\s*results:\s*([\w-]+)((?:\s+[\w.-]+(?::[\w,-]+)?)+)\s*-->"
#: One BROAD figure in a page's text: ``<!-- broad: FILE ALG CONFIG DIM METRIC [GROUP] -->``
#: (``broad-cv.json eskf cv 9D total``: the mean over all trials, 3 decimals).
BROAD_MARKER = r"<!--\s*broad:\s*([\w.-]+)\s+([\w-]+)\s+(\w+)\s+(9D|6D)\s+(\w+)(?:\s+(\w+))?\s*-->"
#: One speed figure: ``<!-- speed: FILE ALG DIM ratio|msps -->`` (the ratio to the fastest peer, or
#: millions of samples per second of CPU time, 2 decimals).
SPEED_MARKER = r"<!--\s*speed:\s*([\w.-]+)\s+([\w-]+)\s+(9D|6D)\s+(ratio|msps)\s*-->"
#: One figure of the paper reproduction: ``<!-- paper: FILE car|flight ekf|mpo mean|spread|std
#: roll|pitch|yaw -->`` (the MPO with T_p = 2 s, N = 5; as the tables print it), or ``<!-- paper: FILE
#: car|flight heading uncalibrated|harmonic -->`` (the magnetic heading RMS, 1 decimal).
PAPER_MARKER = (r"<!--\s*paper:\s*([\w.-]+)\s+(car|flight)\s+(?:(ekf|mpo)\s+(mean|spread|std)\s+(roll|pitch|yaw)"
                r"|heading\s+(uncalibrated|harmonic))\s*-->")


class ResultsError(LogError):
    """A results file that cannot be shown: the message names the file and what is wrong."""


def provenance(argv: Sequence[str] | None, names: Sequence[str] = (), caller: str = "") -> dict[str, Any]:
    """The ``provenance`` of a results file: the command line (``argv`` after ``mpo-ahrs``; None
    when ``caller`` was called from Python), the UTC date and the machine (with the versions of
    the algorithms ``names``)."""
    from .speed import machine_info

    return {"command": shlex.join(["mpo-ahrs", *argv]) if argv is not None else f"{caller} (called from Python)",
            "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": machine_info(names)}


# ------------------------------------------------------------------------------------- checks

def _get(doc: Any, path: str, key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if not isinstance(doc, Mapping) or key not in doc:
        raise ResultsError(f"{path}: {where}: no {key!r}")
    value = doc[key]
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ResultsError(f"{path}: {where}.{key}: {value!r} is not a finite number")
    elif not isinstance(value, kind):
        raise ResultsError(f"{path}: {where}.{key}: expected {getattr(kind, '__name__', kind)}, "
                           f"got {type(value).__name__}")
    return value


def load(path: str | Path, kind: str) -> dict[str, Any]:
    """The results file ``path`` of the command ``kind`` ("paper", "broad", "speed"), checked.

    Raises:
        ResultsError: The file is unreadable, not of that command, of another format version
            (regenerate it with the command it names), or lacks a figure the tables show.
    """
    p = str(path)
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise ResultsError(f"{p}: cannot read a results file: {e}") from e
    if not isinstance(doc, dict) or doc.get("format") != FORMATS[kind]:
        raise ResultsError(f"{p}: not a results file of `{FORMATS[kind]}` (its 'format' is "
                           f"{doc.get('format') if isinstance(doc, dict) else None!r})")
    prov = _get(doc, p, "provenance", dict, "the file")
    command = _get(prov, p, "command", str, "provenance")
    if doc.get("format_version") != FORMAT_VERSION:
        raise ResultsError(f"{p}: stale: format version {doc.get('format_version')!r}, this code reads "
                           f"{FORMAT_VERSION}; regenerate it with `{command}`")
    _get(prov, p, "date", str, "provenance")
    _get(prov, p, "machine", dict, "provenance")
    _CHECKS[kind](doc, p)
    return doc


def _check_speed(doc: Mapping[str, Any], p: str) -> None:
    results = _get(doc, p, "results", dict, "the file")
    for case, r in results.items():
        for key in ("samples", "samples_per_s_cpu", "samples_per_s_wall"):
            _get(r, p, key, float, f"results[{case!r}]")


def _check_broad(doc: Mapping[str, Any], p: str) -> None:
    for i, run in enumerate(_get(doc, p, "runs", list, "the file")):
        where = f"runs[{i}]"
        for key, kind in (("algorithm", str), ("label", str), ("causal", bool), ("dim", str), ("config", str),
                          ("params", dict), ("groups", dict)):
            _get(run, p, key, kind, where)
        # The figure each dimension is judged on; the tables check the others they show.
        _fig(run, "all_trials", "total" if run["dim"] == "9D" else "inclination", p)


def _fig(run: Mapping[str, Any], group: str, metric: str, p: str) -> float:
    """The mean ``metric`` RMSE of a run over ``group``'s trials (deg), checked."""
    where = f"the {run['config']} run of {run['algorithm']} {run['dim']}"
    g = _get(_get(run, p, "groups", dict, where), p, group, dict, f"{where}: groups")
    return float(_get(g, p, metric, float, f"{where}: groups.{group}"))


def _check_paper(doc: Mapping[str, Any], p: str) -> None:
    tables = _get(doc, p, "tables", dict, "the file")
    for scenario in ("car", "flight"):
        t = _get(tables, p, scenario, dict, "tables")
        for label, row in _get(t, p, "rows", dict, f"tables.{scenario}").items():
            for key in ("mean", "spread"):
                # [[mean |error| per angle], [std of |error| per angle]], averaged (or spread) over seeds
                stats = _get(row, p, key, list, f"tables.{scenario}.rows[{label!r}]")
                if len(stats) != 2 or any(not isinstance(x, list) or len(x) != 3 for x in stats):
                    raise ResultsError(f"{p}: tables.{scenario}.rows[{label!r}].{key}: expected 2 rows of 3 angles")
                for x in stats[0] + stats[1]:
                    _get({"value": x}, p, "value", float, f"tables.{scenario}.rows[{label!r}].{key}")
        rms = _get(t, p, "heading_rms_eval_deg", dict, f"tables.{scenario}")
        _get(rms, p, "uncalibrated", float, f"tables.{scenario}.heading_rms_eval_deg")
    for i, v in enumerate(_get(doc, p, "verdicts", list, "the file")):
        for key in ("claim", "rule", "verdict", "evidence", "decided_by"):
            _get(v, p, key, str, f"verdicts[{i}]")


_CHECKS = {"speed": _check_speed, "broad": _check_broad, "paper": _check_paper}


# ------------------------------------------------------------------------------------- tables

def _provenance_note(docs: Sequence[tuple[str, Mapping[str, Any]]]) -> str:
    """One line per file: the command, when and where it ran, and a transcription's note."""
    lines = []
    for name, doc in docs:
        prov = doc["provenance"]
        m = prov["machine"]
        load_avg = m.get("load_average")
        where = ", ".join(x for x in (
            m.get("cpu") and f"CPU \"{m['cpu']}\"",
            m.get("logical_cpus") and f"{m['logical_cpus']} logical CPUs",
            load_avg and f"load average {load_avg[0]:.1f}",
            m.get("python") and f"Python {m['python']}",
            m.get("numpy") and f"numpy {m['numpy']}") if x)
        where += f"; {m['note']}" if m.get("note") else ""
        note = f" {prov['transcribed']}" if prov.get("transcribed") else ""
        lines.append(f"*From [`results/{name}`](results/{name}): `{prov['command']}`, {prov['date']}"
                     f"{'; ' + where if where else ''}.{note}*")
    return "\n\n".join(lines)


def _f(v: float, digits: int = 3) -> str:
    return f"{v:.{digits}f}"


def _pick(docs: Mapping[str, Mapping[str, Any]], sources: Sequence[tuple[str, list[str]]], config: str,
          path: str) -> list[tuple[str, str, dict[str, Mapping[str, Any]]]]:
    """(file, algorithm, {dim: run}) of each algorithm of ``sources`` in order, runs of ``config``."""
    out = []
    for name, algs in sources:
        for alg in algs:
            runs = {r["dim"]: r for r in docs[name]["runs"] if r["algorithm"] == alg and r["config"] == config}
            missing = [d for d in ("9D", "6D") if d not in runs]
            if missing:
                raise ResultsError(f"{path}: results/{name} has no {config!r} run of {alg} {' '.join(missing)}")
            out.append((name, alg, runs))
    return out


def _quick(doc: Mapping[str, Any]) -> bool:
    return "--quick" in shlex.split(doc["provenance"]["command"])


def broad_cv_table(docs: Mapping[str, Mapping[str, Any]], sources: Sequence[tuple[str, list[str]]],
                   path: str) -> str:
    """Cross-validated and default figures of each algorithm (9D total, heading, inclination, the
    undisturbed and disturbed groups' 9D total, 6D inclination; RMSE in degrees); the best
    cross-validated causal figure of 9D total and of 6D inclination in bold."""
    cv = _pick(docs, sources, "cv", path)
    default = {(n, a): runs for n, a, runs in _pick(docs, sources, "default", path)}
    best = {dim: min(_fig(runs[dim], "all_trials", k, path) for _, _, runs in cv if runs[dim]["causal"])
            for dim, k in (("9D", "total"), ("6D", "inclination"))}
    rows = ["| algorithm | parameters | 9D total | 9D heading | 9D inclination | undist | dist | 6D inclination |",
            "|---|---|---|---|---|---|---|---|"]
    for name, alg, runs in cv:
        for config, dims in (("cv", runs), ("default", default[(name, alg)])):
            nine, six = dims["9D"], dims["6D"]
            cells = [_fig(nine, "all_trials", "total", path), _fig(nine, "all_trials", "heading", path),
                     _fig(nine, "all_trials", "inclination", path), _fig(nine, "undisturbed", "total", path),
                     _fig(nine, "disturbed", "total", path), _fig(six, "all_trials", "inclination", path)]
            text = [_f(v) for v in cells]
            if config == "cv" and nine["causal"]:
                for i, dim in ((0, "9D"), (5, "6D")):
                    if cells[i] == best[dim]:
                        text[i] = f"**{text[i]}**"
            label = "default" if config == "default" else (
                "CV (reduced search)" if _quick(docs[name]) and alg in _OURS else "CV")
            rows.append(f"| {nine['label']} | {label} | " + " | ".join(text) + " |")
    return "\n".join(rows)


def _params(dims: Mapping[str, Mapping[str, Any]]) -> str:
    def one(p: Mapping[str, Any]) -> str:
        return ", ".join(f"`{k}` {v:g}" if isinstance(v, float) else f"`{k}` {v}" for k, v in p.items()) \
            or "defaults"

    nine, six = one(dims["9D"]["params"]), one(dims["6D"]["params"])
    return f"{nine} (both)" if nine == six and nine != "defaults" else f"{nine}; {six}"


def broad_in_sample_table(docs: Mapping[str, Mapping[str, Any]], sources: Sequence[tuple[str, list[str]]],
                          path: str) -> str:
    """The in-sample TAGP of each (file, algorithm): the search that found it, 9D total, 6D
    inclination (RMSE, degrees) and the parameters (9D; 6D)."""
    rows = ["| algorithm | TAGP in-sample search | 9D total | 6D inclination | parameters (9D; 6D) |",
            "|---|---|---|---|---|"]
    for name, alg, dims in _pick(docs, sources, "tagp", path):
        cmd = shlex.split(docs[name]["provenance"]["command"])
        if alg not in _OURS:
            search = "grid"
        elif "--cv" not in cmd:
            search = "stored optimum (`--tagp`)"
        else:
            search = "the reduced CV search on all trials" if "--quick" in cmd else "the CV search on all trials"
        rows.append(f"| {dims['9D']['label']} | {search} | {_f(_fig(dims['9D'], 'all_trials', 'total', path))} | "
                    f"{_f(_fig(dims['6D'], 'all_trials', 'inclination', path))} | {_params(dims)} |")
    return "\n".join(rows)


def speed_table(doc: Mapping[str, Any], path: str, name: str) -> str:
    """``bench speed``'s table; refused when an algorithm the command runs today is missing."""
    from . import algorithms
    from .report import format_speed_markdown

    dims = sorted({case.split()[-1] for case in doc["results"]}, reverse=True)
    missing = [f"{a} {d}" for a in algorithms.ALGORITHMS for d in dims if f"{a} {d}" not in doc["results"]]
    if missing:
        raise ResultsError(f"{path}: results/{name} is stale: it has no {', '.join(missing)}; regenerate it with "
                           f"`{doc['provenance']['command']}`")
    return format_speed_markdown(doc["results"])


_ANGLES = ("roll", "pitch", "yaw")


def paper_table(doc: Mapping[str, Any], scenario: str) -> str:
    """Table 3 (car) or Tables 2 and 4 (flight): our mean absolute error ± its spread over seeds
    and our standard deviation beside the paper's figures, degrees."""
    t = doc["tables"][scenario]
    title = "Table 3, car" if scenario == "car" else "Tables 2 and 4, flight"
    rows = [f"| {title} | roll mean | roll std | pitch mean | pitch std | yaw mean | yaw std |",
            "|---|---|---|---|---|---|---|"]
    for label, row in t["rows"].items():
        (mean, std), (spread, _) = row["mean"], row["spread"]
        rows.append(f"| ours {_run_label(label)} | " + " | ".join(
            f"{_sig(mean[i])} ± {_same_digits(spread[i], _sig(mean[i]))} | {_sig(std[i])}" for i in range(3)) + " |")
        paper = doc.get("paper", {}).get(scenario, {}).get(label)
        if paper:
            rows.append(f"| paper {_run_label(label)} | " + " | ".join(f"{paper[0][i]} | {paper[1][i]}"
                                                                     for i in range(3)) + " |")
    return "\n".join(rows)


def _run_label(label: str) -> str:
    return label.replace("Tp=", "T_p=")


def _sig(v: float) -> str:
    """Three decimals below 1, three significant figures above."""
    return f"{v:.3g}" if abs(v) >= 1 else f"{v:.3f}"


def _same_digits(v: float, like: str) -> str:
    """``v`` with as many decimals as the number ``like`` shows."""
    return f"{v:.{len(like.partition('.')[2])}f}"


def heading_table(doc: Mapping[str, Any]) -> str:
    """The magnetic heading RMS on the evaluation drives, uncalibrated and with the harmonic
    calibration, per test (degrees, mean over seeds)."""
    rows = ["| test | uncalibrated | harmonic calibration | seeds |", "|---|---|---|---|"]
    for scenario in ("car", "flight"):
        t = doc["tables"][scenario]
        h = t["heading_rms_eval_deg"]
        seeds = t.get("seeds") or []
        rows.append(f"| {scenario} | {h['uncalibrated']:.1f}° | "
                    f"{'—' if h.get('harmonic') is None else format(h['harmonic'], '.1f') + '°'} | "
                    f"{f'{min(seeds)}-{max(seeds)}' if seeds else '—'} |")
    return "\n".join(rows)


def claims_table(doc: Mapping[str, Any]) -> str:
    """The verdict on each of the paper's claims, the rule that decided it and the figures."""
    rows = ["| claim | rule | verdict | decided by |", "|---|---|---|---|"]
    for v in doc["verdicts"]:
        cells = [v["claim"], v["rule"], f"{v['verdict']}: {v['evidence']}", v["decided_by"]]
        rows.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(rows)


_OURS = ("ekf", "mpo", "eskf", "esmpo")
_KIND_OF_TABLE = {"broad-cv": "broad", "broad-in-sample": "broad", "speed": "speed", "paper-car": "paper",
                  "paper-flight": "paper", "paper-heading": "paper", "paper-claims": "paper"}


def render(table: str, args: str, results_dir: str | Path, page: str, noted: set[str] | None = None) -> str:
    """The Markdown of the results table ``table`` from the files ``args`` names (``FILE`` or
    ``FILE:ALG,ALG``, relative to ``results_dir``), followed by where each file comes from (once
    per page: the files in ``noted`` are not described again, and are added to it).

    Raises:
        ResultsError: An unknown table, or a file that ``load`` or the table refuses.
    """
    if table not in _KIND_OF_TABLE:
        raise ResultsError(f"{page}: unknown results table {table!r}; known: {', '.join(_KIND_OF_TABLE)}")
    kind = _KIND_OF_TABLE[table]
    sources = [(f, algs.split(",") if algs else []) for f, _, algs in (a.partition(":") for a in args.split())]
    docs = {name: load(Path(results_dir) / name, kind) for name, _ in sources}
    if table == "broad-cv":
        body = broad_cv_table(docs, sources, page)
    elif table == "broad-in-sample":
        body = broad_in_sample_table(docs, sources, page)
    elif table == "speed":
        body = speed_table(docs[sources[0][0]], page, sources[0][0])
    elif table == "paper-claims":
        body = claims_table(docs[sources[0][0]])
    elif table == "paper-heading":
        body = heading_table(docs[sources[0][0]])
    else:
        body = paper_table(docs[sources[0][0]], table.split("-")[1])
    new = [(name, doc) for name, doc in docs.items() if noted is None or name not in noted]
    if noted is not None:
        noted.update(docs)
    return body + ("\n\n" + _provenance_note(new) if new else "")


def broad_value(file: str, algorithm: str, config: str, dim: str, metric: str, group: str | None,
                results_dir: str | Path, page: str) -> str:
    """One figure of a ``bench broad`` results file, as the tables print it (3 decimals): the mean
    ``metric`` RMSE over ``group``'s trials (default all) of the ``config`` run of ``algorithm``."""
    doc = load(Path(results_dir) / file, "broad")
    runs = [r for r in doc["runs"] if (r["algorithm"], r["config"], r["dim"]) == (algorithm, config, dim)]
    if not runs:
        raise ResultsError(f"{page}: results/{file} has no {config!r} run of {algorithm} {dim}")
    return _f(_fig(runs[0], group or "all_trials", metric, page))


def speed_value(file: str, algorithm: str, dim: str, what: str, results_dir: str | Path, page: str) -> str:
    """One figure of a ``bench speed`` results file, 2 decimals: ``ratio`` to the fastest peer, or
    ``msps``, millions of samples per second of CPU time."""
    doc = load(Path(results_dir) / file, "speed")
    case = doc["results"].get(f"{algorithm} {dim}")
    if case is None:
        raise ResultsError(f"{page}: results/{file} has no case {algorithm} {dim}")
    if what == "ratio":
        return f"{_get(case, page, 'ratio_to_fastest_peer', float, f'results[{algorithm} {dim}]'):.2f}"
    return f"{case['samples_per_s_cpu'] / 1e6:.2f}"


def paper_value(file: str, scenario: str, estimator: str | None, stat: str | None, angle: str | None,
                heading: str | None, results_dir: str | Path, page: str) -> str:
    """One figure of ``paper.json`` (see ``PAPER_MARKER``), degrees, as the tables print it."""
    t = load(Path(results_dir) / file, "paper")["tables"][scenario]
    if heading is not None:
        value = t["heading_rms_eval_deg"].get(heading)
        if value is None:
            raise ResultsError(f"{page}: results/{file}: no {heading} heading RMS for the {scenario} test")
        return f"{value:.1f}"
    row = t["rows"]["EKF" if estimator == "ekf" else "MPO Tp=2 N=5"]
    i = _ANGLES.index(angle or "")
    if stat == "spread":
        return _same_digits(row["spread"][0][i], _sig(row["mean"][0][i]))
    return _sig(row["mean"][1 if stat == "std" else 0][i])
