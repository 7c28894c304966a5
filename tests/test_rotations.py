"""Rotation conversions against scipy's independent implementation and closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mpo_ahrs import rotations as R

RNG = np.random.default_rng(7)
N = 500


def random_euler(n: int = N) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (RNG.uniform(-np.pi, np.pi, n), RNG.uniform(-1.5, 1.5, n), RNG.uniform(-np.pi, np.pi, n))


def to_scipy(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.roll(q, -1, axis=-1))  # scipy is scalar-last


def test_euler_to_dcm_is_zyx_intrinsic_like_scipy():
    roll, pitch, yaw = random_euler()
    expected = Rotation.from_euler("ZYX", np.c_[yaw, pitch, roll]).as_matrix()
    np.testing.assert_allclose(R.euler_to_dcm(roll, pitch, yaw), expected, atol=1e-12)


def test_euler_to_dcm_matches_system_md_closed_form_entry():
    # the paper's (3): C[0,1] = sφ sθ cψ − cφ sψ, C[2,0] = −sθ.
    c = R.euler_to_dcm(0.3, -0.4, 2.0)
    assert c[0, 1] == pytest.approx(np.sin(0.3) * np.sin(-0.4) * np.cos(2.0) - np.cos(0.3) * np.sin(2.0))
    assert c[2, 0] == pytest.approx(-np.sin(-0.4))


def test_euler_quat_dcm_agree_and_round_trip():
    roll, pitch, yaw = random_euler()
    q = R.euler_to_quat(roll, pitch, yaw)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(R.quat_to_dcm(q), R.euler_to_dcm(roll, pitch, yaw), atol=1e-12)
    np.testing.assert_allclose(R.quat_to_dcm(q), to_scipy(q).as_matrix(), atol=1e-12)
    r2, p2, y2 = R.quat_to_euler(q)
    np.testing.assert_allclose(R.wrap_pi(r2 - roll), 0, atol=1e-9)
    np.testing.assert_allclose(p2, pitch, atol=1e-9)
    np.testing.assert_allclose(R.wrap_pi(y2 - yaw), 0, atol=1e-9)


def test_dcm_to_quat_round_trip_including_half_turns():
    q = R.quat_normalize(RNG.normal(size=(N, 4)))
    # 180° rotations (w = 0) about the axes and random axes are where naive formulas fail.
    half = np.c_[np.zeros(4), np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]]) / np.sqrt([1, 1, 1, 2])[:, None]]
    q = np.vstack([q, half])
    back = R.dcm_to_quat(R.quat_to_dcm(q))
    # q and −q are one rotation: compare up to sign.
    err = np.minimum(np.linalg.norm(back - q, axis=1), np.linalg.norm(back + q, axis=1))
    assert err.max() < 1e-12


def test_multiply_composes_rotations_and_conj_inverts():
    p = R.quat_normalize(RNG.normal(size=(N, 4)))
    q = R.quat_normalize(RNG.normal(size=(N, 4)))
    np.testing.assert_allclose(R.quat_to_dcm(R.quat_multiply(p, q)),
                               R.quat_to_dcm(p) @ R.quat_to_dcm(q), atol=1e-12)
    np.testing.assert_allclose(R.quat_multiply(q, R.quat_conj(q)), np.tile([1.0, 0, 0, 0], (N, 1)), atol=1e-12)


def test_quat_rotate_matches_scipy_apply():
    q = R.quat_normalize(RNG.normal(size=(N, 4)))
    v = RNG.normal(size=(N, 3))
    np.testing.assert_allclose(R.quat_rotate(q, v), to_scipy(q).apply(v), atol=1e-12)


def test_tilt_from_accel_inverts_gravity_model():
    roll, pitch, yaw = random_euler()
    g = 9.81
    # f_b = C_n^b (a − g_n) at rest, with g_n = (0, 0, +g) in NED.
    f = np.einsum("nji,j->ni", R.euler_to_dcm(roll, pitch, yaw), np.array([0, 0, -g]))
    r2, p2 = R.tilt_from_accel(f)
    np.testing.assert_allclose(R.wrap_pi(r2 - roll), 0, atol=1e-9)
    np.testing.assert_allclose(p2, pitch, atol=1e-9)


def test_enu_to_ned_swaps_east_north_and_flips_vertical():
    np.testing.assert_allclose(R.quat_to_dcm(R.Q_NED_FROM_ENU), [[0, 1, 0], [1, 0, 0], [0, 0, -1]], atol=1e-15)
    q_enu = R.quat_normalize(RNG.normal(size=(N, 4)))
    v_b = RNG.normal(size=(N, 3))
    v_enu = R.quat_rotate(q_enu, v_b)
    v_ned = R.quat_rotate(R.enu_to_ned_quat(q_enu), v_b)
    np.testing.assert_allclose(v_ned, np.c_[v_enu[:, 1], v_enu[:, 0], -v_enu[:, 2]], atol=1e-12)


def test_wrap_pi_half_open_interval():
    np.testing.assert_allclose(R.wrap_pi([np.pi, -np.pi, 3 * np.pi, 0.5 - 2 * np.pi]), [np.pi, np.pi, np.pi, 0.5])
