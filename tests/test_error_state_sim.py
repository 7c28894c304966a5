"""The error-state estimators on the simulated car and flight with their default settings
(issue 7): both stay near the truth. The ESMPO used to diverge on the flight, where the GPS
acceleration alone carries the tilt: its joint, regularised split of that vector into three
axes gave the tilt axes the variance of the unobserved direction along the specific force."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mpo_ahrs.estimate import estimate
from mpo_ahrs.sim import simulate


def _euler_errors_deg(t: np.ndarray, q: np.ndarray, t_ref: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Roll/pitch/yaw differences (deg) of the estimate from the reference at the estimate's
    times, by scipy (ZYX Euler angles of body-to-NED, scalar-last quaternions)."""
    qr = np.array([np.interp(t, t_ref, q_ref[:, k]) for k in range(4)]).T
    e = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler("ZYX", degrees=True)[:, ::-1]
    r = Rotation.from_quat(qr[:, [1, 2, 3, 0]]).as_euler("ZYX", degrees=True)[:, ::-1]
    return (e - r + 180.0) % 360.0 - 180.0


@pytest.fixture(scope="module", params=["car", "flight"])
def scenario_log(request):
    return simulate(request.param, 1001, distortion=False)


@pytest.mark.parametrize("name", ["eskf", "esmpo"])
def test_error_state_estimators_stay_near_the_truth(scenario_log, name):
    _, res = estimate(scenario_log, name)
    ref = scenario_log["ref"]
    d = np.abs(_euler_errors_deg(res.t, res.quat, ref.t, ref.data))
    mean = d.mean(axis=0)
    assert mean[0] < 1.0 and mean[1] < 1.0, f"{name} {scenario_log.meta['scenario']}: mean abs {mean}"
    # No excursion anywhere after the first minute: divergence shows as tens of degrees.
    assert d[res.t > 60.0, :2].max() < 10.0, f"{name}: max {d[res.t > 60.0, :2].max(axis=0)}"


@pytest.fixture(scope="module")
def flight_log():
    return simulate("flight", 1001, distortion=False, duration_s=400.0)


@pytest.mark.parametrize("name, yaw_bound", [("eskf", 2.0), ("esmpo", 5.0)])
def test_aircraft_without_magnetometer_gets_its_heading_from_gps(flight_log, name, yaw_bound):
    """An aircraft's GPS course is its track, not its heading: without a magnetometer the track
    must still start the heading (within the crab angle) so that the GPS acceleration can refine
    it. The filters used to wait for a course that is a heading, i.e. for ever on an aircraft: no
    heading and no GPS update for the whole flight (UMN Thor: 89-108° yaw error)."""
    from mpo_ahrs import _core

    _, res = estimate(flight_log, name, settings={"use_mag": False})
    uninitialised = (res.flags & _core.FLAGS["HEADING_UNINITIALISED"]) != 0
    assert not uninitialised[res.t > 60.0].any(), f"{name}: heading still unset after the first minute"
    assert np.count_nonzero(res.flags & _core.FLAGS["GPS_ACCEL_USED"]) > 300
    ref = flight_log["ref"]
    d = np.abs(_euler_errors_deg(res.t, res.quat, ref.t, ref.data))[res.t > 120.0]
    mean = d.mean(axis=0)
    assert mean[0] < 1.0 and mean[1] < 1.0 and mean[2] < yaw_bound, f"{name}: mean abs {mean}"
    assert d[:, 2].max() < 10.0, f"{name}: max yaw error {d[:, 2].max()}"
