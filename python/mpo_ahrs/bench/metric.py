"""The BROAD benchmark's official metric (Laidig et al. 2021; ``shared/README.md``).

Error quaternion in the earth frame ``q_err = q_est ⊗ conj(q_ref)``; total error ``2 acos|w|``,
heading error ``2 atan|z/w|`` (the part of the error about the vertical), inclination error
``2 acos sqrt(w² + z²)`` (the rest); the RMSE over a trial's scored samples (movement and a valid
reference); a group's figure is the mean of its trials' RMSEs. Both quaternions must share the
earth frame (here NED); heading and inclination are the same in any earth frame with a vertical z.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from ..rotations import quat_conj, quat_multiply

__all__ = ["KINDS", "errors_deg", "trial_rmse", "group_table", "objective"]

#: The three errors, in the order the tables print them.
KINDS = ("total", "heading", "inclination")


def errors_deg(q_est: np.ndarray, q_ref: np.ndarray) -> dict[str, np.ndarray]:
    """Total, heading and inclination errors (deg) of sensor-to-earth quaternions (n, 4)."""
    e = quat_multiply(q_est, quat_conj(q_ref))
    w, z = np.abs(e[:, 0]), e[:, 3]
    return {
        "total": 2.0 * np.degrees(np.arccos(np.clip(w, 0.0, 1.0))),
        "heading": 2.0 * np.degrees(np.arctan2(np.abs(z), w)),
        "inclination": 2.0 * np.degrees(np.arccos(np.clip(np.sqrt(w * w + z * z), 0.0, 1.0))),
    }


def trial_rmse(q_est: np.ndarray, q_ref: np.ndarray, scored: np.ndarray) -> dict[str, float]:
    """RMSE (deg) of each error over the scored samples; NaN estimates give NaN (a failure)."""
    err = errors_deg(q_est[scored], q_ref[scored])
    return {k: float(np.sqrt(np.mean(err[k] ** 2))) for k in KINDS}


def group_table(per_trial: Mapping[str, Mapping[str, float]], groups: Mapping[str, Sequence[str]],
                kinds: Sequence[str] = KINDS) -> dict[str, dict[str, float | int | str]]:
    """Per group: the mean of its trials' RMSEs for each kind, the trial count, and the worst trial
    by the first kind. Groups none of whose trials are in ``per_trial`` are left out."""
    out: dict[str, dict[str, float | int | str]] = {}
    for g, names in groups.items():
        names = [n for n in names if n in per_trial]
        if not names:
            continue
        row: dict[str, float | int | str] = {k: float(np.mean([per_trial[n][k] for n in names])) for k in kinds}
        worst = max(names, key=lambda n: _finite_or_inf(per_trial[n][kinds[0]]))
        row.update(trials=len(names), worst_trial=worst, worst=float(per_trial[worst][kinds[0]]))
        out[g] = row
    return out


def _finite_or_inf(v: float) -> float:
    return v if math.isfinite(v) else math.inf


def objective(per_trial: Mapping[str, Mapping[str, float]], nine_d: bool) -> float:
    """The TAGP criterion: mean total RMSE over the trials (9D) or mean inclination RMSE (6D);
    infinite when any trial failed (NaN), so that a failing setting never wins."""
    key = "total" if nine_d else "inclination"
    v = float(np.mean([r[key] for r in per_trial.values()]))
    return v if math.isfinite(v) else math.inf
