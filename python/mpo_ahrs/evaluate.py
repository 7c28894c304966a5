"""Scoring an estimate against a reference attitude, the way the paper does (Tables 2-4):
mean and standard deviation of the absolute roll, pitch and yaw errors, yaw wrapped to
(−180°, 180°], so that a 0°/360° crossing is not an error.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .log import LogError, SensorLog
from .rotations import quat_multiply, quat_conj, quat_to_euler, wrap_pi

__all__ = ["AttitudeErrors", "attitude_errors", "interpolate_quat", "paper_table", "evaluate_log", "format_table",
           "calibration_recovery"]

ANGLES = ("roll", "pitch", "yaw")


@dataclass
class AttitudeErrors:
    """Errors (degrees) at the reference timestamps ``t`` (s): Euler-angle differences wrapped
    to (−180, 180] and the total rotation angle of ``q_est ⊗ conj(q_ref)``."""

    t: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    total: np.ndarray

    def angle(self, name: str) -> np.ndarray:
        return getattr(self, name)


def interpolate_quat(t: np.ndarray, q: np.ndarray, t_new: np.ndarray) -> np.ndarray:
    """Normalised linear interpolation of unit quaternions ``q`` (n, 4) at ``t`` (s) to ``t_new``
    (signs aligned first), adequate for the small rotations between the samples of attitude logs;
    times outside ``t`` take the first or last quaternion."""
    q = np.array(q, dtype=float)
    # Flip signs so consecutive quaternions lie in the same hemisphere.
    flips = np.cumsum(np.r_[0, np.einsum("ij,ij->i", q[1:], q[:-1]) < 0]) % 2 == 1
    q[flips] *= -1.0
    idx = np.clip(np.searchsorted(t, t_new, side="right") - 1, 0, len(t) - 2)
    span = t[idx + 1] - t[idx]
    w = np.clip((t_new - t[idx]) / np.where(span > 0, span, 1.0), 0.0, 1.0)[:, None]
    out = (1.0 - w) * q[idx] + w * q[idx + 1]
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def attitude_errors(
    t_est: np.ndarray, q_est: np.ndarray, t_ref: np.ndarray, q_ref: np.ndarray, skip_s: float = 0.0
) -> AttitudeErrors:
    """Errors of the estimate against the reference, at the reference times that the estimate
    covers (after ``skip_s`` seconds from the estimate's start). Both quaternion sets are
    body-to-NED."""
    if len(t_est) < 2 or len(t_ref) == 0:
        raise LogError("evaluation needs an estimate with at least two samples and a reference")
    keep = (t_ref >= t_est[0] + skip_s) & (t_ref <= t_est[-1])
    if not np.any(keep):
        raise LogError(
            f"the reference ({t_ref[0]:.3f}-{t_ref[-1]:.3f} s) does not overlap the estimate "
            f"({t_est[0]:.3f}-{t_est[-1]:.3f} s) after skipping {skip_s} s"
        )
    t = t_ref[keep]
    qr = q_ref[keep]
    same_times = len(t_est) == len(t_ref) and np.array_equal(t_est, t_ref)
    qe = q_est[keep] if same_times else interpolate_quat(t_est, q_est, t)
    er = np.column_stack(quat_to_euler(qe))
    rr = np.column_stack(quat_to_euler(qr))
    d = np.degrees(wrap_pi(er - rr))
    qd = quat_multiply(qe, quat_conj(qr))
    total = np.degrees(2.0 * np.arctan2(np.linalg.norm(qd[:, 1:], axis=1), np.abs(qd[:, 0])))
    return AttitudeErrors(t, d[:, 0], d[:, 1], d[:, 2], total)


def paper_table(err: AttitudeErrors) -> dict[str, dict[str, float]]:
    """Mean and standard deviation of the absolute errors per angle (degrees), plus RMS."""
    out: dict[str, dict[str, float]] = {}
    for name in ANGLES:
        a = np.abs(err.angle(name))
        out[name] = {"mean": float(a.mean()), "std": float(a.std()), "rms": float(np.sqrt(np.mean(a * a)))}
    return out


def evaluate_log(log: SensorLog, skip_s: float = 0.0) -> tuple[dict[str, Any], AttitudeErrors]:
    """Score the estimate of a log against its reference attitude.

    Args:
        log: A log with an ``est`` stream (an estimator's output, e.g. from ``estimate``) and a
            ``ref`` stream.
        skip_s: Seconds at the start left out (the estimator's convergence).

    Returns:
        A summary and the errors at every reference sample. The summary's ``errors_deg`` holds
        the mean, standard deviation and RMS of the absolute roll, pitch and yaw errors in
        degrees (yaw wrapped), beside ``samples`` and ``max_abs_yaw_error_deg``.

    Raises:
        LogError: The log has no estimate or no reference.
    """
    if "est" not in log:
        raise LogError(f"{log.meta.get('source', 'the log')}: no estimate (run `mpo-ahrs estimate` first)")
    if "ref" not in log:
        raise LogError(f"{log.meta.get('source', 'the log')}: no reference attitude to evaluate against")
    est, ref = log["est"], log["ref"]
    err = attitude_errors(est.t, est.data[:, :4], ref.t, ref.data, skip_s=skip_s)
    table = paper_table(err)
    summary = {
        "estimator": log.meta.get("estimator"),
        "samples": int(len(err.t)),
        "skip_s": skip_s,
        "errors_deg": table,
        "max_abs_yaw_error_deg": float(np.max(np.abs(err.yaw))),
    }
    return summary, err


def format_table(rows: dict[str, dict[str, dict[str, float]]], title: str = "") -> str:
    """The paper's table layout: one row per (estimator, statistic), columns roll/pitch/yaw."""
    lines = [title] if title else []
    lines.append(f"{'':28s}{'roll φ':>10s}{'pitch θ':>10s}{'yaw ψ':>10s}")
    for name, table in rows.items():
        for stat, label in (("mean", "mean abs error"), ("std", "std of abs error")):
            vals = "".join(f"{table[a][stat]:10.4f}" for a in ANGLES)
            lines.append(f"{name + ' ' + label:28s}{vals}")
    return "\n".join(lines)


def calibration_recovery(cal: Any, log: SensorLog) -> dict[str, float]:
    """Errors of a field calibration's hard and soft iron (``cal.offset``, ``cal.soft_iron``) against
    the simulated ones of ``log.meta``, relative to their size: ``hard_rel`` |b_fit - b| / |b|,
    ``hard_h_rel`` the same of the horizontal part, ``soft_rel`` ||S_fit - S|| / ||S|| and
    ``soft_rel_dev`` relative to ||S - I|| (Frobenius). For the
    level models (``cal.model`` "vector-level" or "level") the targets are what they determine:
    ``S`` with ``S_zz = 1`` and ``b_z`` the effective vertical offset ``b_z + (S_zz - 1) m_D``
    (``m_D`` the simulator's field)."""
    s, b = np.array(log.meta["soft_iron"]), np.array(log.meta["hard_iron_uT"])
    s_t, b_t = s.copy(), b.copy()
    if cal.model in ("vector-level", "level"):
        b_t[2] += (s[2, 2] - 1.0) * float(log.meta["earth_field_ned_uT"][2])
        s_t[2, 2] = 1.0
    return {"hard_rel": float(np.linalg.norm(cal.offset - b_t) / np.linalg.norm(b)),
            "hard_h_rel": float(np.linalg.norm(cal.offset[:2] - b_t[:2]) / np.linalg.norm(b)),
            "soft_rel": float(np.linalg.norm(cal.soft_iron - s_t) / np.linalg.norm(s)),
            "soft_rel_dev": float(np.linalg.norm(cal.soft_iron - s_t) / np.linalg.norm(s - np.eye(3)))}
