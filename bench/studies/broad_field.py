"""Why a BROAD trial's heading is wrong: the measured field against the optical reference.

For one trial (default 27, the phone vibration), with the reference attitude ``C`` (sensor to
NED):

* per segment of ``--segment`` s: the scored fraction, the mean gyro rate, the field norm and
  dip, and the *measured declination* ``atan2(m_E, m_N)`` of the field rotated to the earth
  frame, ``m_n = C m``; a filter that trusts the magnetometer has that heading error. Next to it
  the heading error of our ESKF (TAGP start point) and of VQF (defaults);
* the best body-fixed offset ``b`` of ``m = Cᵀ m_n + b`` (least squares over the reference's
  samples, ``m_n`` fitted too), and how well the trial's motion determines it: the principal
  spreads of the expected body-frame field ``Cᵀ m_n``. A spread far below the offset's size means
  that no online estimator can tell the offset from a heading change;
* whether the trial's motion separates the offset from the heading: the same fit over the whole
  trial and over each half, for the trial and for ``--controls``, trials of the same kind of
  motion without a phone. The declination of the fitted field is the heading error that an
  estimator of the offset would be left with (the reference's north is the earth field's);
* two counterfactual ESKF runs: the fitted offset removed from the field (an oracle: it uses the
  reference), and the magnetometer used only outside the scored (moving) samples, i.e. the gyro
  holding the heading through the motion; and on each control trial, the ESKF with its fitted
  offset removed next to the field as measured.

    python bench/studies/broad_field.py [--trial 27] [--controls 10 11 15] [--segment 16] [--data ../shared/data/broad]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from mpo_ahrs.bench import algorithms
from mpo_ahrs.bench.metric import errors_deg, trial_rmse
from mpo_ahrs.bench.tagp import TAGP_START
from mpo_ahrs.bench.trials import Trial, find_trials, load_trial, select_trials
from mpo_ahrs.estimate import make_estimator
from mpo_ahrs.rotations import quat_to_dcm

DATA = Path(os.environ.get("MPO_AHRS_SHARED", Path(__file__).resolve().parents[3] / "shared")) / "data"


def body_offset(tr: Trial, ok: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares ``(m_n, b)`` of ``m = Cᵀ m_n + b`` over the samples ``ok`` (default: the
    valid reference samples), and the principal spreads (uT, descending) of the expected
    body-frame field ``Cᵀ m_n``."""
    if ok is None:
        ok = np.all(np.isfinite(tr.ref), axis=1)
    c_t = np.transpose(quat_to_dcm(tr.ref[ok]), (0, 2, 1))
    a = np.concatenate([c_t, np.broadcast_to(np.eye(3), c_t.shape)], axis=2)
    x, *_ = np.linalg.lstsq(a.reshape(-1, 6), tr.mag[ok].reshape(-1), rcond=None)
    m_body = c_t @ x[:3]
    spread = np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov(m_body.T)), 0.0))[::-1]
    return x[:3], x[3:], spread


def separation_rows(tr: Trial) -> list[str]:
    """Table rows: the fit of [`body_offset`] over the whole trial and over each half of its valid
    reference samples, with the declination of the fitted field (deg) and the offset (uT)."""
    valid = np.flatnonzero(np.all(np.isfinite(tr.ref), axis=1))
    half = len(valid) // 2
    rows = []
    for part, idx in (("whole", valid), ("first half", valid[:half]), ("second half", valid[half:])):
        ok = np.zeros(len(tr.t), dtype=bool)
        ok[idx] = True
        field, offset, _ = body_offset(tr, ok)
        rows.append(f"| {tr.name} | {part} | {np.degrees(np.arctan2(field[1], field[0])):+.2f} | "
                    f"{np.round(offset, 2)} ({np.linalg.norm(offset):.2f}) |")
    return rows


def eskf(tr: Trial, mag: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Our ESKF at its 9D TAGP start point on the trial, magnetometer samples ``keep`` only."""
    est = make_estimator("eskf", algorithms.BROAD_META, TAGP_START[("eskf", "9D")])
    return est.process(tr.t, tr.imu, tr.t[keep], mag[keep])["quat"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trial", default="27", help="trial number or name (default 27)")
    p.add_argument("--controls", nargs="*", default=["10", "11", "15"],
                   help="trials of the same kind of motion to fit the same way (default 10 11 15)")
    p.add_argument("--segment", type=float, default=16.0, help="segment length for the table (s)")
    p.add_argument("--data", default=None, help="BROAD folder (default: shared data)")
    a = p.parse_args(argv)
    folder = a.data or str(DATA / "broad")
    paths = find_trials(folder)
    tr = load_trial(str(select_trials(paths, [a.trial])[0]))
    ok = np.all(np.isfinite(tr.ref), axis=1)
    every = np.ones(len(tr.t), dtype=bool)

    q_ours = eskf(tr, tr.mag, every)
    q_vqf, _ = algorithms.run("vqf", tr, True, {})
    head = {}
    for name, q in (("ours", q_ours), ("vqf", q_vqf)):
        h = np.full(len(tr.t), np.nan)
        h[ok] = errors_deg(q[ok], tr.ref[ok])["heading"]
        head[name] = h
    m_n = np.full((len(tr.t), 3), np.nan)
    m_n[ok] = np.einsum("nij,nj->ni", quat_to_dcm(tr.ref[ok]), tr.mag[ok])
    norm = np.linalg.norm(tr.mag, axis=1)
    dip = np.degrees(np.arctan2(m_n[:, 2], np.hypot(m_n[:, 0], m_n[:, 1])))
    decl = np.degrees(np.arctan2(m_n[:, 1], m_n[:, 0]))
    gyro = np.linalg.norm(tr.imu[:, :3], axis=1)

    print(f"trial {tr.name}: {len(tr.t)} samples at {tr.rate:.1f} Hz, {tr.scored.sum()} scored")
    print("| t (s) | scored | gyro (rad/s) | |m| (uT) | dip (deg) | measured declination (deg) "
          "| heading error ours / VQF (deg) |")
    print("|---|---|---|---|---|---|---|")
    for t0 in np.arange(tr.t[0], tr.t[-1], a.segment):
        s = (tr.t >= t0) & (tr.t < t0 + a.segment) & ok
        if s.sum() < 2:
            continue
        print(f"| {t0 - tr.t[0]:.0f} | {tr.scored[s].mean():.2f} | {gyro[s].mean():.2f} | {norm[s].mean():.2f} | "
              f"{dip[s].mean():.2f} | {decl[s].mean():+.2f} | {head['ours'][s].mean():.2f} / {head['vqf'][s].mean():.2f} |")

    field, offset, spread = body_offset(tr)
    print(f"\nfitted earth field {np.round(field, 2)} uT (|m_n| {np.linalg.norm(field):.2f}); body-fixed offset "
          f"{np.round(offset, 2)} uT (|b| {np.linalg.norm(offset):.2f}); spreads of the expected body-frame field "
          f"{np.round(spread, 2)} uT")
    print("\n| trial | fitted over | declination of the fitted field (deg) | offset b (uT, |b|) |\n|---|---|---|---|")
    controls = [load_trial(str(p)) for p in select_trials(paths, a.controls)] if a.controls else []
    for row in (r for t in [tr, *controls] for r in separation_rows(t)):
        print(row)
    runs = {"ESKF, field as measured": q_ours,
            "ESKF, fitted offset removed (oracle: uses the reference)": eskf(tr, tr.mag - offset, every),
            "ESKF, magnetometer only while not scored (gyro holds the heading)": eskf(tr, tr.mag, ~tr.scored),
            "VQF defaults": q_vqf}
    print("\n| run | total | heading | inclination (RMSE, deg) |\n|---|---|---|---|")
    for name, q in runs.items():
        r = trial_rmse(q, tr.ref, tr.scored)
        print(f"| {name} | {r['total']:.2f} | {r['heading']:.2f} | {r['inclination']:.2f} |")
    for c in controls:
        for name, mag in (("field as measured", c.mag), ("fitted offset removed", c.mag - body_offset(c)[1])):
            r = trial_rmse(eskf(c, mag, np.ones(len(c.t), dtype=bool)), c.ref, c.scored)
            print(f"| {c.name}: ESKF, {name} | {r['total']:.2f} | {r['heading']:.2f} | {r['inclination']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
