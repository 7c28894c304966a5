"""`mpo-ahrs paper` with a reduced seed count and shortened runs, and the report rendered in
headless Chromium (Debian's package, installed by `make test`)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mpo_ahrs.cli import main
from mpo_ahrs.paper import CLAIMS, PAPER, RUNS, caption


@pytest.fixture(scope="module")
def paper_out(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("paper")
    assert main(["paper", "--seeds", "1000:1002", "--duration", "600", "--out", str(out), "--jobs", "2", "-q"]) == 0
    return out


def test_tables_and_figures_written(paper_out: Path) -> None:
    import json

    from mpo_ahrs.bench.results import load

    report = json.loads((paper_out / "paper.json").read_text())
    # The file the results page is built from: checked as the docs hook checks it, with its command line.
    assert load(paper_out / "paper.json", "paper")["provenance"]["command"].startswith(
        "mpo-ahrs paper --seeds 1000:1002 --duration 600")
    for scenario in ("car", "flight"):
        tab = report["tables"][scenario]
        assert tab["seeds"] == [1000, 1001]
        assert set(tab["rows"]) == set(RUNS[scenario])
        for row in tab["rows"].values():
            arr = np.array(row["mean"])
            assert arr.shape == (2, 3) and np.all(np.isfinite(arr)) and np.all(arr >= 0)
    names = {p.name for p in paper_out.rglob("*.png")}
    for n in (6, 7, 8, 9):
        assert any(name.startswith(f"fig{n}_") for name in names), names
    assert any("calibration" in str(p.parent) for p in paper_out.rglob("*.png"))


def test_verdicts_follow_from_the_tables(paper_out: Path) -> None:
    """Each verdict recomputed from the tables in paper.json by its stated rule."""
    import json

    report = json.loads((paper_out / "paper.json").read_text())
    verdicts = {v["claim"]: v for v in report["verdicts"]}
    assert list(verdicts) == [c[1] for c in CLAIMS]
    tab = report["tables"]
    mean = lambda sc, lb: np.array(tab[sc]["rows"][lb]["mean"][0])  # noqa: E731
    lower = all(np.all(mean(sc, "MPO Tp=2 N=5") < mean(sc, "EKF")) for sc in ("car", "flight"))
    assert verdicts[CLAIMS[0][1]]["verdict"] == ("held" if lower else "not held")
    base = mean("flight", "MPO Tp=2 N=5").sum()
    better = all(mean("flight", lb).sum() <= 0.95 * base for lb in ("MPO Tp=2 N=10", "MPO Tp=4 N=5"))
    assert verdicts[CLAIMS[1][1]]["verdict"] == ("held" if better else "not held")
    heading = [tab[sc]["heading_rms_eval_deg"] for sc in ("car", "flight")]
    halved = all(h["harmonic"] <= 0.5 * h["uncalibrated"] for h in heading)
    assert verdicts[CLAIMS[2][1]]["verdict"] == ("held" if halved else "not held")
    assert verdicts[CLAIMS[3][1]]["verdict"] == "not testable"
    # The cost beside the accuracy: ten terms need a larger design than five.
    gain = tab["flight"]["gain_us"]
    assert gain["MPO Tp=2 N=10"] > gain["MPO Tp=2 N=5"] > 0
    assert set(report["settings"]) >= {"car EKF", "flight MPO Tp=2 N=5"}


def test_verdict_rules_on_made_up_tables() -> None:
    """Tables where the paper's claims hold give "held", tables where they fail "not held"."""
    from mpo_ahrs.paper import _verdicts

    def tables(mpo: float, ekf: float, n10: float, cal: float):
        row = lambda m: {"mean": [[m] * 3, [m] * 3], "spread": [[0.0] * 3] * 2, "us_per_sample": 5.0}  # noqa: E731
        heading = {"uncalibrated": 20.0, "harmonic": cal}
        return {"car": {"rows": {"EKF": row(ekf), "MPO Tp=2 N=5": row(mpo)}, "heading_rms_eval_deg": heading},
                "flight": {"rows": {"EKF": row(ekf), "MPO Tp=2 N=5": row(mpo), "MPO Tp=2 N=10": row(n10),
                                    "MPO Tp=4 N=5": row(n10)}, "heading_rms_eval_deg": heading}}

    held = [v["verdict"] for v in _verdicts(tables(mpo=1.0, ekf=1.2, n10=0.9, cal=5.0))]
    assert held == ["held", "held", "held", "not testable"]
    failed = [v["verdict"] for v in _verdicts(tables(mpo=1.0, ekf=0.9, n10=0.99, cal=15.0))]
    assert failed == ["not held", "not held", "not held", "not testable"]


def test_every_figure_has_a_caption(tmp_path: Path) -> None:
    assert "Figure 4, car (vehicle 1000)" in caption(tmp_path / "car_calibration" / "harmonic_error_vs_heading.png", 1000)
    assert "ellipsoid" in caption(tmp_path / "car_calibration" / "ellipsoid-level_field_clouds.png", 1000)
    assert caption(tmp_path / "fig9_car_errors.png", 1001).startswith("Figure 9, car (seed 1001)")
    with pytest.raises(KeyError, match="no caption for figure new_plot.png"):
        caption(tmp_path / "new_plot.png", 1000)


def test_report_renders_in_chromium(paper_out: Path, tmp_path: Path) -> None:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    assert chromium, "headless Chromium is part of the test set-up (make chromium)"
    report = paper_out / "report.html"
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars"]
    dom = subprocess.run([chromium, *flags, "--dump-dom", report.as_uri()], capture_output=True, text=True,
                         timeout=120).stdout
    # Every table and its rows, with the paper's figures next to ours, and every figure inline.
    for scenario in ("car", "flight"):
        assert f"id=\"table-{scenario}\"" in dom
    assert f"{PAPER['car']['EKF'][0][2]:.4f}" in dom
    assert len(re.findall(r"<img[^>]+src=\"data:image/png;base64,", dom)) >= 6
    # A verdict per claim, a real caption per figure (no file names), and no JSON dump: a link to it.
    verdicts = re.search(r"<table id=\"verdicts\">(.*?)</table>", dom, re.S)
    assert verdicts and len(re.findall(r"<tr>", verdicts.group(1))) == 1 + len(CLAIMS)
    assert set(re.findall(r"<td class=\"([\w-]+)\">", verdicts.group(1))) <= {"held", "not-held", "not-testable"}
    captions = re.findall(r"<figcaption>(.*?)</figcaption>", dom, re.S)
    stems = {p.stem for p in paper_out.rglob("*.png")}
    assert len(captions) >= 6 and all(len(c) > 60 and not any(st in c for st in stems) for c in captions), captions
    assert 'href="paper.json"' in dom and "<pre>" not in dom
    shot = tmp_path / "report.png"
    subprocess.run([chromium, *flags, "--window-size=1200,2600", f"--screenshot={shot}", report.as_uri()],
                   capture_output=True, timeout=120, check=True)
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("L"), dtype=float)
    assert img.shape[0] >= 2000 and img.shape[1] >= 1000
    # A rendered page with tables and plots, not a blank or error page: much ink in many rows.
    ink_rows = np.mean(img < 200, axis=1) > 0.01
    assert ink_rows.mean() > 0.3, ink_rows.mean()


def test_vehicle_refused_by_every_harmonic_drive_falls_back_to_the_ellipsoid(monkeypatch) -> None:
    """With limits no drive meets, every harmonic fit is refused: the car is calibrated by the
    attitude-free level ellipsoid, which brings the evaluation drive's magnetic heading close to
    the truth (judged by the reference attitude, independently of the fit)."""
    from mpo_ahrs import paper
    from mpo_ahrs.calibrate import heading_errors
    from mpo_ahrs.sim import simulate

    monkeypatch.setattr(paper, "CAL_LIMITS", {**paper.CAL_LIMITS, "max_cond": 1.0})
    cal, data, cal_log, refusals = paper.calibrate_vehicle("car", 1000, 600.0)
    assert len(refusals) == paper.CAL_ATTEMPTS and all("condition number" in r for r in refusals)
    assert data is None and cal.kind == "ellipsoid-level" and cal_log is not None
    ev = simulate("car", 1000, vehicle_seed=1000, duration_s=600.0)
    rms = lambda c: float(np.degrees(np.sqrt(np.mean(heading_errors(ev, c)[1] ** 2))))  # noqa: E731
    assert rms(cal) < 1.5 < 10.0 < rms(None)


def test_paper_runs_on_the_road_impairments_and_says_so(tmp_path: Path, capsys) -> None:
    import json

    assert main(["paper", "--seeds", "1000", "--duration", "120", "--out", str(tmp_path), "--jobs", "1", "-q",
                 "--impairments", "road"]) == 0
    printed = capsys.readouterr().out
    assert "simulator impairments: road (hard_iron_ratio [1.0, 2.0]" in printed
    assert json.loads((tmp_path / "paper.json").read_text())["impairments"] == "road"
    assert "simulator impairments: road" in (tmp_path / "report.html").read_text()
