"""The core's measurement models through the bindings (numpy in, numpy out), against independent
computations: scipy rotations for the tilt, numpy's cross product for the kinematic
acceleration; and the shape errors. The magnetic heading is checked in test_calibrate."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mpo_ahrs import _core
from mpo_ahrs.calibrate import magnetic_heading
from mpo_ahrs.rotations import tilt_from_accel

FIELD_NED = np.array([26.4, 2.7, 39.9])


def attitudes(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.4, 1.4, n), rng.uniform(-1.2, 1.2, n)])


def test_tilt_of_rotated_gravity_is_the_attitude():
    ypr = attitudes(5000, 1)
    rot = Rotation.from_euler("ZYX", ypr)  # body to NED, Z-Y-X
    f = -rot.inv().apply([0.0, 0.0, 9.81])  # gravity alone in the body, FRD
    roll, pitch = tilt_from_accel(f)
    np.testing.assert_allclose(roll, ypr[:, 2], atol=1e-12)
    np.testing.assert_allclose(pitch, ypr[:, 1], atol=1e-12)
    # Leading axes and scalar angles broadcast like numpy (the heading itself: test_calibrate).
    assert tilt_from_accel(f.reshape(50, 100, 3))[0].shape == (50, 100)
    assert magnetic_heading(rot.inv().apply(FIELD_NED)[:3], 0.0, 0.0).shape == (3,)


def test_kinematic_acceleration_is_the_transport_term_plus_the_along_track_one():
    rng = np.random.default_rng(2)
    w, v, a_t = rng.normal(size=(1000, 3)), rng.normal(scale=10, size=(1000, 3)), rng.normal(size=1000)
    expected = np.cross(w, v) + v * (a_t / np.linalg.norm(v, axis=1))[:, None]
    np.testing.assert_allclose(_core.kinematic_accel(w, v, a_t), expected, atol=1e-12)
    # At rest there is no direction to accelerate along.
    np.testing.assert_array_equal(_core.kinematic_accel(w[:1], np.zeros((1, 3)), a_t[:1]), [[0.0, 0.0, 0.0]])


def test_shapes_are_checked():
    with pytest.raises(ValueError, match=r"m must have shape \(n, 3\)"):
        _core.magnetic_heading(np.zeros((4, 2)), np.zeros(4), np.zeros(4))
    with pytest.raises(ValueError, match="roll has 3 samples, expected 4"):
        _core.magnetic_heading(np.zeros((4, 3)), np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="along_track has 2 samples, expected 4"):
        _core.kinematic_accel(np.zeros((4, 3)), np.zeros((4, 3)), np.zeros(2))
