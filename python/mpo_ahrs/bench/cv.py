"""Cross-validation of the TAGP choice by trial: what the parameter search is worth on a trial
it never saw.

The trials are split into K folds; for each fold the sweep (``tagp.run_sweep``, the same search and
criterion as the in-sample TAGP) chooses one parameter set on the other folds' trials only, and that
set is scored on the fold's own trials. Every trial is held out exactly once, so the cross-validated
figure is the mean over all trials of each trial's RMSE under the set chosen without it. The folds
read one per-trial table of results (``tagp.Evaluator``): a point that several folds try is run once.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..log import LogError
from .metric import objective
from .tagp import Sweep, best_point, run_sweep, scorer

__all__ = ["make_folds", "parse_folds", "cross_validate", "Fold", "CrossValidation"]


def parse_folds(value: str, n_trials: int) -> int:
    """``--cv``'s value: ``loo`` (one fold per trial) or a number of folds from 2 to the trial count."""
    if value.lower() == "loo":
        return n_trials
    try:
        k = int(value)
    except ValueError:
        raise LogError(f"--cv expects a number of folds or 'loo', got {value!r}") from None
    if not 2 <= k <= n_trials:
        raise LogError(f"--cv {k}: the number of folds must be between 2 and the number of trials ({n_trials})")
    return k


def make_folds(groups: Mapping[str, Sequence[str]], k: int) -> list[list[str]]:
    """``k`` folds of the trials of ``groups["all_trials"]``, stratified by group: the trials, in
    the order of the groups they belong to (``groups``' order, which is ``trials.json``'s), go one
    by one to the smallest fold, among those the one holding fewest of the trial's groups' trials so
    far. The fold sizes differ by one at most and each group spreads over the folds as evenly as
    the others let it. Deterministic: no shuffling. ``k`` equal to the trial count is
    leave-one-trial-out."""
    names = list(groups["all_trials"])
    if not 2 <= k <= len(names):
        raise ValueError(f"{k} folds of {len(names)} trials: need 2 to {len(names)}")
    order = {g: i for i, g in enumerate(groups)}
    member = {n: tuple(sorted(order[g] for g, ns in groups.items() if n in ns and g != "all_trials")) for n in names}
    folds: list[list[str]] = [[] for _ in range(k)]
    count: list[dict[int, int]] = [{} for _ in range(k)]
    for n in sorted(names, key=lambda n: (member[n], n)):
        i = min(range(k), key=lambda i: (len(folds[i]), sum(count[i].get(g, 0) for g in member[n]), i))
        folds[i].append(n)
        for g in member[n]:
            count[i][g] = count[i].get(g, 0) + 1
    return [sorted(f) for f in folds]


@dataclass
class Fold:
    """One fold: its held-out trials, the set chosen on the others and its objective there."""

    held_out: list[str]
    params: dict[str, Any]
    train_objective: float


@dataclass
class CrossValidation:
    """Per fold its choice; per trial its held-out result (a ``runner.compute_job`` result under
    its fold's choice); ``value`` the TAGP criterion over the held-out results of all trials."""

    folds: list[Fold]
    held_out: dict[str, dict[str, Any]]
    value: float


def cross_validate(evaluate: Callable[[list[dict[str, Any]], str], list[Mapping[str, Mapping[str, Any]]]],
                   sweep: Sweep, folds: Sequence[Sequence[str]], nine_d: bool, label: str = "",
                   log: Callable[[str], None] = print) -> CrossValidation:
    """Run ``sweep`` once per fold on the other folds' trials and score its choice on the fold.

    ``evaluate(cands, what)`` returns, per candidate, trial name -> its job result over every trial
    (``tagp.Evaluator``); the choice reads the training trials' entries only (``tagp.scorer``).
    """
    trials = [t for f in folds for t in f]
    if len(set(trials)) != len(trials):
        raise ValueError("a trial is in more than one fold")
    out: list[Fold] = []
    held: dict[str, dict[str, Any]] = {}
    for i, fold in enumerate(folds):
        train = [t for t in trials if t not in fold]
        scored = run_sweep(sweep, scorer(evaluate, train, nine_d), f"{label} fold {i + 1}/{len(folds)}", log)
        params, value = best_point(scored)
        out.append(Fold(list(fold), params, value))
        per = evaluate([params], f"fold {i + 1} held out")[0]
        held.update({t: dict(per[t]) for t in fold})
    return CrossValidation(out, held, objective({t: held[t]["rmse"] for t in trials}, nine_d))
