"""The benchmark commands' results files and the results pages' tables built from them: the commands
write files the renderer accepts (with the command line, date and machine), the tables show the files'
figures, and a malformed or stale file is refused with a message naming it."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from mpo_ahrs.bench.results import FORMAT_VERSION, ResultsError, broad_value, load, render, speed_value
from mpo_ahrs.cli import main

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
BROAD = ROOT / ".." / "shared" / "data" / "broad"


def _rows(markdown: str) -> list[list[str]]:
    """The cells of the first Markdown table's body rows (bold marks removed)."""
    lines = [ln for ln in markdown.splitlines() if ln.startswith("|")][2:]
    return [[c.strip().replace("**", "") for c in ln.strip("|").split(" | ")] for ln in lines]


def test_broad_tables_show_the_files_figures() -> None:
    """Each row of the CV table is the file's cv and default runs of that algorithm, to 3 decimals."""
    cv, quick = (json.loads((RESULTS / f).read_text()) for f in ("broad-cv.json", "broad-cv-quick.json"))
    md = render("broad-cv", "broad-cv.json:eskf broad-cv-quick.json:esmpo broad-cv.json:vqf", RESULTS, "page.md")
    rows = _rows(md)
    expected = []
    for doc, alg in ((cv, "eskf"), (quick, "esmpo"), (cv, "vqf")):
        for config in ("cv", "default"):
            nine = next(r for r in doc["runs"] if (r["algorithm"], r["config"], r["dim"]) == (alg, config, "9D"))
            six = next(r for r in doc["runs"] if (r["algorithm"], r["config"], r["dim"]) == (alg, config, "6D"))
            g = nine["groups"]
            figures = [g["all_trials"]["total"], g["all_trials"]["heading"], g["all_trials"]["inclination"],
                       g["undisturbed"]["total"], g["disturbed"]["total"], six["groups"]["all_trials"]["inclination"]]
            expected.append([nine["label"]] + [f"{v:.3f}" for v in figures])
    assert [[r[0]] + r[2:] for r in rows] == expected
    assert [r[1] for r in rows] == ["CV", "default", "CV (reduced search)", "default", "CV", "default"]
    # The best cross-validated causal 9D total is in bold, and only that one in its column.
    best = min(float(r[2]) for r, cfg in zip(rows, ["CV", "d"] * 3) if cfg == "CV")
    assert md.count(f"**{best:.3f}**") == 1
    assert f"`{cv['provenance']['command']}`" in md
    assert broad_value("broad-cv.json", "eskf", "tagp", "9D", "total", None, RESULTS, "p") == \
        f"{next(r for r in cv['runs'] if (r['algorithm'], r['config'], r['dim']) == ('eskf', 'tagp', '9D'))['groups']['all_trials']['total']:.3f}"


def test_speed_table_shows_the_files_figures() -> None:
    doc = json.loads((RESULTS / "speed.json").read_text())
    rows = _rows(render("speed", "speed.json", RESULTS, "page.md"))
    assert [r[0] for r in rows] == list(doc["results"])
    for row, r in zip(rows, doc["results"].values()):
        assert row[1:] == [str(r["samples"]), f"{r['samples_per_s_cpu'] / 1e6:.4f}",
                           f"{r['samples_per_s_wall'] / 1e6:.4f}", f"{r['ratio_to_fastest_peer']:.3f}"]
    assert speed_value("speed.json", "ekf", "9D", "ratio", RESULTS, "p") == \
        f"{doc['results']['ekf 9D']['ratio_to_fastest_peer']:.2f}"


def test_paper_tables_show_the_files_figures() -> None:
    doc = json.loads((RESULTS / "paper.json").read_text())
    for scenario in ("car", "flight"):
        rows = [r for r in _rows(render(f"paper-{scenario}", "paper.json", RESULTS, "page.md"))
                if r[0].startswith("ours")]
        table = doc["tables"][scenario]["rows"]
        assert len(rows) == len(table)
        for row, (label, r) in zip(rows, table.items()):
            assert row[0] == "ours " + label.replace("Tp=", "T_p=")
            for i in range(3):
                shown = re.findall(r"[\d.]+", row[1 + 2 * i] + " " + row[2 + 2 * i])
                for text, value in zip(shown, (r["mean"][0][i], r["spread"][0][i], r["mean"][1][i]), strict=True):
                    digits = len(text.partition(".")[2])  # a rounding of the file's figure to the digits shown
                    assert abs(float(text) - value) <= 0.5 * 10.0 ** -digits + 1e-12, (label, text, value)
    claims = _rows(render("paper-claims", "paper.json", RESULTS, "page.md"))
    assert [c[2].split(":")[0] for c in claims] == [v["verdict"] for v in doc["verdicts"]]


def _write(tmp_path: Path, name: str, doc: dict) -> Path:
    (tmp_path / name).write_text(json.dumps(doc))
    return tmp_path / name


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.pop("provenance"), r"broad-cv.json: the file: no 'provenance'"),
    (lambda d: d["provenance"].pop("date"), r"broad-cv.json: provenance: no 'date'"),
    (lambda d: d.update(format="mpo-ahrs bench speed"), r"not a results file of `mpo-ahrs bench broad`"),
    (lambda d: d["runs"][0]["groups"]["all_trials"].update(total=float("nan")), r"total: nan is not a finite number"),
    (lambda d: d["runs"][0]["groups"]["all_trials"].update(total="2.0"), r"total: '2.0' is not a finite number"),
    (lambda d: d["runs"][0].pop("label"), r"runs\[0\]: no 'label'"),
    (lambda d: d.update(format_version=FORMAT_VERSION - 1),
     r"broad-cv.json: stale: format version 0.*regenerate it with `mpo-ahrs bench broad"),
])
def test_malformed_or_stale_broad_file_is_refused(tmp_path: Path, edit, message: str) -> None:
    doc = json.loads((RESULTS / "broad-cv.json").read_text())
    edit(doc)
    _write(tmp_path, "broad-cv.json", doc)
    with pytest.raises(ResultsError, match=message):
        render("broad-cv", "broad-cv.json:eskf", tmp_path, "page.md")


def test_table_asks_for_what_the_file_lacks(tmp_path: Path) -> None:
    doc = json.loads((RESULTS / "broad-cv.json").read_text())
    doc["runs"] = [r for r in doc["runs"] if not (r["algorithm"] == "vqf" and r["config"] == "cv" and r["dim"] == "6D")]
    _write(tmp_path, "broad-cv.json", doc)
    with pytest.raises(ResultsError, match=r"page.md: results/broad-cv.json has no 'cv' run of vqf 6D"):
        render("broad-cv", "broad-cv.json:vqf", tmp_path, "page.md")
    doc = json.loads((RESULTS / "broad-cv.json").read_text())
    for r in doc["runs"]:
        r["groups"].pop("disturbed", None)
    _write(tmp_path, "broad-cv.json", doc)
    with pytest.raises(ResultsError, match=r"the cv run of eskf 9D: groups: no 'disturbed'"):
        render("broad-cv", "broad-cv.json:eskf", tmp_path, "page.md")
    with pytest.raises(ResultsError, match="unknown results table 'broad-all'"):
        render("broad-all", "broad-cv.json", tmp_path, "page.md")


def test_speed_file_missing_an_algorithm_is_stale(tmp_path: Path) -> None:
    """An algorithm the command runs today but the file lacks: the run predates it."""
    doc = json.loads((RESULTS / "speed.json").read_text())
    del doc["results"]["esmpo 6D"]
    _write(tmp_path, "speed.json", doc)
    command = re.escape(doc["provenance"]["command"])
    with pytest.raises(ResultsError, match=rf"speed.json is stale: it has no esmpo 6D; regenerate it with `{command}`"):
        render("speed", "speed.json", tmp_path, "page.md")


def test_commands_write_files_the_renderer_reads(tmp_path: Path) -> None:
    """``bench speed`` and ``bench broad`` with ``--json`` record their command line, date and machine."""
    speed = tmp_path / "speed.json"
    argv = ["bench", "speed", "--algorithms", "ekf", "--dims", "9D", "--samples", "1000", "--reps", "1", "-q",
            "--json", str(speed)]
    assert main(argv) == 0
    doc = load(speed, "speed")
    assert doc["provenance"]["command"] == "mpo-ahrs " + " ".join(argv)
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d UTC", doc["provenance"]["date"])
    assert doc["provenance"]["machine"]["logical_cpus"] >= 1
    broad = tmp_path / "broad.json"
    argv = ["bench", "broad", str(BROAD), "--trials", "2", "--algorithms", "eskf", "--workers", "0", "--no-cache",
            "-q", "--json", str(broad)]
    assert main(argv) == 0
    doc = load(broad, "broad")
    assert doc["provenance"]["command"] == "mpo-ahrs " + " ".join(argv)
    assert {(r["dim"], r["config"]) for r in doc["runs"]} == {("9D", "default"), ("6D", "default")}


def test_readme_headline_table_agrees_with_the_results_files() -> None:
    """The README's one table of figures is written by hand: each cell must be the results files' figure
    rounded to the digits the cell shows."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    header = re.search(r"^\| \| ours ESKF \|.*$", readme, re.M).group(0)
    columns = {"ours ESKF": ("broad-cv.json", "eskf"), "ours ESMPO": ("broad-cv.json", "esmpo"),
               "ours EKF": ("broad-cv.json", "ekf"), "VQF": ("broad-cv.json", "vqf"),
               "x-io Fusion": ("broad-cv.json", "fusion"), "offline VQF (non-causal)": ("broad-cv.json", "vqf-offline")}
    names = [c.strip() for c in header.strip("|").split("|")][1:]
    assert names == list(columns)
    docs = {f: json.loads((RESULTS / f).read_text()) for f in ("broad-cv.json", "broad-cv-quick.json", "broad-defaults.json")}
    speed = json.loads((RESULTS / "speed.json").read_text())["results"]

    def broad(f: str, alg: str, config: str, dim: str, metric: str) -> float:
        run = next(r for r in docs[f]["runs"] if (r["algorithm"], r["config"], r["dim"]) == (alg, config, dim))
        return run["groups"]["all_trials"][metric]

    rows = {
        "9D mean total RMSE, cross-validated (deg)": lambda f, a: broad(f, a, "cv", "9D", "total"),
        # Our defaults are this version's (a run after the cross-validation); the peers' are unchanged.
        "9D, defaults (deg)": lambda f, a: broad("broad-defaults.json" if a in ("eskf", "esmpo", "ekf") else f, a,
                                                 "default", "9D", "total"),
        "6D inclination RMSE, cross-validated (deg)": lambda f, a: broad(f, a, "cv", "6D", "inclination"),
        "M samples/s, 9D": lambda f, a: speed[f"{a} 9D"]["samples_per_s_cpu"] / 1e6,
    }
    for label, figure in rows.items():
        line = re.search(rf"^\| {re.escape(label)} \|.*$", readme, re.M)
        assert line, label
        cells = [c.strip() for c in line.group(0).strip("|").split("|")][1:]
        for cell, (f, alg) in zip(cells, columns.values(), strict=True):
            shown = re.match(r"\**([\d.]+)", cell).group(1)
            digits = len(shown.split(".")[1]) if "." in shown else 0
            # A rounding of the figure (the files' 3 decimals leave a tie such as 2.025 either way).
            assert abs(float(shown) - figure(f, alg)) <= 0.5 * 10.0 ** -digits + 1e-9, (label, alg, cell)


def test_two_broad_runs_agree_where_they_overlap() -> None:
    """broad-cv.json and broad-peers.json are two runs (the peers' from the benchmark's cache of an earlier
    version): where both hold a figure they agree to 3 decimals, with the same parameters."""
    cv = load(RESULTS / "broad-cv.json", "broad")
    transcribed = {(r["algorithm"], r["config"], r["dim"]): r for r in cv["runs"]}
    real = load(RESULTS / "broad-peers.json", "broad")
    assert "transcribed" not in real["provenance"] and "transcribed" not in cv["provenance"]
    compared = 0
    for run in real["runs"]:
        t = transcribed[(run["algorithm"], run["config"], run["dim"])]
        assert t["params"] == run["params"]
        for group, metrics in t["groups"].items():
            for metric, value in metrics.items():
                if not isinstance(value, float):
                    continue
                assert abs(run["groups"][group][metric] - value) <= 5e-4 + 1e-12, (run["algorithm"], group, metric)
                compared += 1
    # Three peers, three configurations; per 9D run at least the total, per 6D run the inclination.
    assert compared >= 3 * 3 * 2


def test_docs_hook_refuses_a_marker_it_does_not_understand() -> None:
    import importlib.util

    from mkdocs.exceptions import PluginError

    spec = importlib.util.spec_from_file_location("docs_reference_hook", ROOT / "docs" / "hooks" / "reference.py")
    hook = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hook)
    page = "EKF yaw <!-- paper: paper.json car ekf mean yaw --> and <!-- speed: speed.json ekf 9D ratio -->."
    assert re.fullmatch(r"EKF yaw 0\.\d{3} and \d\.\d\d\.", hook.results_tables(page, "p.md"))
    with pytest.raises(PluginError, match=r"p.md: a results marker that is not understood: "
                                          r"<!-- paper: paper.json car ekf average yaw -->"):
        hook.results_tables("<!-- paper: paper.json car ekf average yaw -->", "p.md")
