"""Cross-validation of the TAGP choice (`bench broad --cv`): folds, choices and scores computed by
hand on small tables, the held-out trial's independence from its own fold's choice, and the CLI
against direct runs."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mpo_ahrs.bench.cv import cross_validate, make_folds, parse_folds
from mpo_ahrs.bench.runner import Executor, Job
from mpo_ahrs.bench.tagp import Sweep, sweep_for
from mpo_ahrs.bench.trials import find_trials, select_trials
from mpo_ahrs.cli import main
from mpo_ahrs.log import LogError

SHARED = Path(os.environ.get("MPO_AHRS_SHARED", Path(__file__).resolve().parents[2] / "shared"))
BROAD = SHARED / "data" / "broad"
QUIET = {"log": lambda s: None}


def _table_evaluator(table: dict[str, dict[str, float]], key: str = "p"):
    """An evaluator over a fixed table: point ``params[key]`` -> trial -> total RMSE (inclination
    the total / 10), as the job results a real evaluator returns."""
    def evaluate(cands: list[dict[str, Any]], what: str = "") -> list[dict[str, dict[str, Any]]]:
        return [{t: {"trial": t, "rmse": {"total": v, "heading": v, "inclination": v / 10}}
                 for t, v in table[c[key]].items()} for c in cands]

    return evaluate


#: Total RMSE (deg) of three points on four trials: B is best on average, A wins without t4.
TABLE = {"A": {"t1": 1.0, "t2": 1.0, "t3": 1.0, "t4": 5.0},
         "B": {"t1": 2.0, "t2": 2.0, "t3": 2.0, "t4": 0.5},
         "C": {"t1": 3.0, "t2": 0.2, "t3": 3.0, "t4": 3.0}}


def test_leave_one_out_by_hand() -> None:
    """Holding out t1: A 7/3, B 4.5/3, C 6.2/3 on t2-t4, so B, scored 2 on t1; likewise B for t2
    (A 7/3, B 1.5, C 3) and t3 (A 7/3, B 1.5, C 6.2/3); holding out t4: A 1, B 2, C 6.2/3, so A,
    scored 5. Cross-validated mean (2 + 2 + 2 + 5) / 4 = 2.75, against B's in-sample 1.625."""
    sweep = Sweep("grid", {"p": ["A", "B", "C"]}, {})
    res = cross_validate(_table_evaluator(TABLE), sweep, [["t1"], ["t2"], ["t3"], ["t4"]], True, **QUIET)
    assert [f.params["p"] for f in res.folds] == ["B", "B", "B", "A"]
    assert [f.train_objective for f in res.folds] == pytest.approx([1.5, 1.5, 1.5, 1.0])
    assert {t: r["rmse"]["total"] for t, r in res.held_out.items()} == {"t1": 2.0, "t2": 2.0, "t3": 2.0, "t4": 5.0}
    assert res.value == pytest.approx(2.75)
    # 6D is judged on inclination (a tenth of the total here): the same choices, a tenth of the score.
    res6 = cross_validate(_table_evaluator(TABLE), sweep, [["t1"], ["t2"], ["t3"], ["t4"]], False, **QUIET)
    assert [f.params["p"] for f in res6.folds] == ["B", "B", "B", "A"] and res6.value == pytest.approx(0.275)
    # Two folds {t1, t3} and {t2, t4}: on t2, t4 A 3, B 1.25, C 1.6 -> B, held-out mean 2 on t1, t3;
    # on t1, t3 A 1, B 2, C 3 -> A, held-out 1 and 5 on t2, t4. Mean (2 + 2 + 1 + 5) / 4 = 2.5.
    two = cross_validate(_table_evaluator(TABLE), sweep, [["t1", "t3"], ["t2", "t4"]], True, **QUIET)
    assert [f.params["p"] for f in two.folds] == ["B", "A"] and two.value == pytest.approx(2.5)


def _smooth_evaluator(optima: dict[str, tuple[float, float]]):
    """Trial t's total RMSE at (x, y) is 1 + (x − x_t)² + (y − y_t)²: each trial has its own optimum."""
    def evaluate(cands: list[dict[str, Any]], what: str = "") -> list[dict[str, dict[str, Any]]]:
        out = []
        for c in cands:
            x, y = c.get("x", 0.0), c.get("y", 0.0)
            out.append({t: {"trial": t, "rmse": {"total": 1 + (x - a) ** 2 + (y - b) ** 2, "heading": 0.0,
                                                 "inclination": 0.0}} for t, (a, b) in optima.items()})
        return out

    return evaluate


def test_held_out_trial_never_influences_its_fold() -> None:
    """Per fold, a coordinate search and a grid over a table whose held-out entries are rewritten
    to favour another point choose exactly as before; the held-out score follows the rewrite."""
    optima = {"t1": (0.0, 0.0), "t2": (1.0, 0.0), "t3": (1.0, 1.0), "t4": (3.0, -1.0), "t5": (0.0, 2.0)}
    axes = {"x": [-1.0, 0.0, 1.0, 2.0, 3.0], "y": [-1.0, 0.0, 1.0, 2.0]}
    folds = [[t] for t in optima]
    for sweep in (Sweep("coordinate", axes, {}, rounds=2), Sweep("grid", axes, {})):
        base = cross_validate(_smooth_evaluator(optima), sweep, folds, True, **QUIET)
        chosen = {f.held_out[0]: (f.params.get("x", 0.0), f.params.get("y", 0.0)) for f in base.folds}
        assert len(set(chosen.values())) > 1  # the folds disagree: the held-out trial matters to the others
        for t in optima:
            # The held-out trial now has its optimum at the point the fold's training trials like least.
            far = max(((x, y) for x in axes["x"] for y in axes["y"]),
                      key=lambda p: sum((p[0] - a) ** 2 + (p[1] - b) ** 2 for u, (a, b) in optima.items() if u != t))
            moved = cross_validate(_smooth_evaluator({**optima, t: far}), sweep, folds, True, **QUIET)
            fold = next(f for f in moved.folds if f.held_out == [t])
            assert (fold.params.get("x", 0.0), fold.params.get("y", 0.0)) == chosen[t], (sweep.mode, t)
            x, y = chosen[t]
            assert moved.held_out[t]["rmse"]["total"] == pytest.approx(1 + (x - far[0]) ** 2 + (y - far[1]) ** 2)


def _shared_groups() -> dict[str, list[str]]:
    """The shared trials' groups from trials.json, in its order, as ``trials.trial_groups`` gives them."""
    listed = json.loads((BROAD / "trials.json").read_text())
    names = [p.stem for p in find_trials(BROAD)]
    groups = {g["name"]: [n for n in names if g["name"] in listed["trials"][n]["groups"]] for g in listed["groups"]}
    return {g: v for g, v in groups.items() if v}


def test_folds_are_stratified_by_group() -> None:
    groups = _shared_groups()
    names = groups["all_trials"]
    assert len(names) == 22
    for k in range(2, 12):
        folds = make_folds(groups, k)
        assert sorted(t for f in folds for t in f) == sorted(names)
        assert max(map(len, folds)) - min(map(len, folds)) <= 1
        for g, members in groups.items():
            # Undisturbed and disturbed trials as even as the fold sizes allow; the crossed groups
            # (motion, speed, breaks) within two.
            counts = [sum(t in members for t in f) for f in folds]
            assert max(counts) - min(counts) <= (1 if g in ("undisturbed", "disturbed") else 2), (k, g, counts)
    # Two folds: every group split as evenly as its size allows.
    for members in groups.values():
        counts = [sum(t in members for t in f) for f in make_folds(groups, 2)]
        assert abs(counts[0] - counts[1]) <= 1
    assert make_folds(groups, 22) == [[n] for n in sorted(names)]
    assert make_folds(groups, 5) == make_folds(groups, 5)  # deterministic
    assert parse_folds("loo", 22) == 22 and parse_folds("LOO", 3) == 3 and parse_folds("5", 22) == 5
    for bad, msg in (("1", "between 2 and"), ("23", "between 2 and"), ("five", "number of folds or 'loo'")):
        with pytest.raises(LogError, match=msg):
            parse_folds(bad, 22)


def test_cli_cv_matches_direct_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`bench broad --cv loo` on three trials: each fold's VQF choice is the grid point of least mean
    over the other two trials, computed here from direct runs of every point, and each trial's CV
    figure is its RMSE under its fold's choice; the report labels CV and in-sample TAGP."""
    out = tmp_path / "r.json"
    rc = main(["bench", "broad", str(BROAD), "--trials", "2", "24", "27", "--algorithms", "vqf", "--cv", "loo",
               "--quick", "--workers", "0", "--cache", str(tmp_path / "c"), "--json", str(out),
               "--markdown", str(tmp_path / "r.md")])
    assert rc == 0
    text = capsys.readouterr().out
    assert "VQF CV LOO" in text and "VQF TAGP in-sample" in text and "sets chosen on the training folds" in text
    rep = json.loads(out.read_text())
    runs = {(r["dim"], r["config"]): r for r in rep["runs"]}
    paths = select_trials(find_trials(BROAD), ["2", "24", "27"])
    ex = Executor(cache_dir=None, workers=0, progress=False)
    for dim, nine_d, kind in (("9D", True, "total"), ("6D", False, "inclination")):
        points = sweep_for("vqf", nine_d, quick=True, from_defaults=True).points()
        rmse = {i: {r["trial"]: r["rmse"][kind] for r in ex.run([Job.make("vqf", nine_d, pt, p) for p in paths])}
                for i, pt in enumerate(points)}
        cv = runs[(dim, "cv")]
        assert [f["held_out"] for f in cv["folds"]] == [[p.stem] for p in paths]
        held = []
        for f in cv["folds"]:
            (t,) = f["held_out"]
            best = min(rmse, key=lambda i: np.mean([v for u, v in rmse[i].items() if u != t]))
            want = Job.make("vqf", nine_d, points[best], paths[0]).param_dict()
            assert f["params"] == want, (dim, t)
            assert cv["per_trial"][t][kind] == pytest.approx(rmse[best][t], abs=1e-12)
            held.append(rmse[best][t])
        assert cv["objective"] == pytest.approx(np.mean(held)) == pytest.approx(cv["groups"]["all_trials"][kind])
        in_sample = min(np.mean(list(v.values())) for v in rmse.values())
        assert runs[(dim, "tagp")]["objective"] == pytest.approx(in_sample)
        assert cv["objective"] >= in_sample - 1e-12  # a choice made without the trial cannot beat the best with it
    md = (tmp_path / "r.md").read_text()
    assert "| VQF CV LOO |" in md and "| VQF TAGP in-sample |" in md and "Sets chosen per fold" in md
    assert main(["bench", "broad", str(BROAD), "--trials", "2", "24", "--algorithms", "vqf", "--cv", "3",
                 "--workers", "0", "--no-cache"]) == 2
    assert "--cv 3: the number of folds must be between 2 and the number of trials (2)" in capsys.readouterr().err
