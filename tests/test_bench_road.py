"""`mpo-ahrs bench road`: the summary's arithmetic on known figures, and one short run end to end."""

from __future__ import annotations

import json

import numpy as np

from mpo_ahrs.bench.road import ESTIMATORS, format_summary, outage_spans, run_road, summarise


def _fake(job, scenario, seed, **kw):
    return {"job": job, "scenario": scenario, "seed": seed, "wall_s": 0.0, **kw}


def test_summary_means_worst_seeds_and_ratios():
    results = []
    for seed, k in ((1, 1.0), (2, 3.0)):
        results.append(_fake("road", "car", seed, mean={n: [0.1 * k, 0.2 * k, k] for n in ESTIMATORS},
                             glitch={n: 0.5 * k for n in ESTIMATORS}))
        results.append(_fake("outage", "car", seed, yaw={n: 2.0 * k for n in ESTIMATORS}))
        for rate, f in ((100.0, 1.0), (1000.0, 1.5)):
            results.append(_fake("rate", "car", seed, rate=rate,
                                 mean={n: [f * k, f * k, f * k * (2.0 if n == "mpo" else 1.0)] for n in ESTIMATORS}))
    s = summarise(results)
    assert s["seeds"] == [1, 2]
    np.testing.assert_allclose(s["road"]["car"]["ekf"]["mean"], [0.2, 0.4, 2.0])
    assert s["road"]["car"]["eskf"]["worst_yaw"] == 3.0
    assert s["glitch"]["car"]["mpo"] == {"worst": 1.5, "median": 1.0}
    assert s["outage_yaw"]["car"]["esmpo"] == {"mean": 4.0, "worst": 6.0}
    np.testing.assert_allclose(s["mpo_over_ekf"]["car"], [1.0, 1.0, 2.0])
    np.testing.assert_allclose(s["rate"]["car"]["ekf"]["1000"], [3.0, 3.0, 3.0])
    text = format_summary(s)
    # Yaw 2.0 > 1.5 misses, the glitch 1.5 <= 2 passes, the outage 4 > 3 misses, the MPO ratio 2 misses,
    # 1.5x the 100 Hz figure misses the rate target.
    assert "| car | ekf | 0.20 | 0.40 | 2.00 | 3.00 | 1.5 MISS | 1.00 | 1.50 ok | 2 |" in text
    assert "| car | esmpo | 4.00 | 6.00 | 3 MISS |" in text
    assert "| car | 1.00 | 1.00 | 2.00 | 1.5 MISS |" in text
    assert "| ekf | 2.00 / 2.00 / 2.00 | 3.00 / 3.00 / 3.00 | MISS |" in text


def test_outage_spans():
    assert outage_spans(1200.0) == [(float(s), 30.0) for s in range(180, 1170, 120)]
    assert outage_spans(200.0) == []


def test_short_run_end_to_end(tmp_path):
    s = run_road([1000], tmp_path, jobs=1, duration_s=250.0, rates=(100.0,), progress=False)
    doc = json.loads((tmp_path / "road.json").read_text())
    assert len(doc["runs"]) == 5  # road car and flight, outage car, rate car and flight at 100 Hz
    for sc in ("car", "flight"):
        for n in ESTIMATORS:
            assert np.all(np.isfinite(s["road"][sc][n]["mean"]))
            assert s["glitch"][sc][n] is None or s["glitch"][sc][n]["worst"] >= s["glitch"][sc][n]["median"] >= 0.0
        assert len(s["mpo_over_ekf"][sc]) == 3
    assert np.isfinite(s["outage_yaw"]["car"]["ekf"]["mean"])
    assert "## Road impairments" in (tmp_path / "road.md").read_text()
