"""Quaternion exponential/logarithm and body rates for the simulator (the conversions themselves
come from ``mpo_ahrs.rotations``). Hamilton, scalar first, body-to-navigation; arrays (..., 4) and
(..., 3) broadcast over leading axes.
"""

from __future__ import annotations

import numpy as np

from ..rotations import quat_conj, quat_multiply, quat_to_dcm


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion of a rotation vector (rad): (cos(|v|/2), sin(|v|/2) v/|v|)."""
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x, with its Taylor series where x is tiny (avoids 0/0).
    k = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0), 0.5 - angle**2 / 48.0)
    return np.concatenate((np.cos(half), k * rotvec), axis=-1)


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (rad) of a unit quaternion, taking the short way round (angle <= pi)."""
    q = np.where(q[..., :1] < 0.0, -q, q)
    w = q[..., :1]
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    # 2*atan2(s, w)/s, with its limit 2/w (plus the next term) for tiny s.
    k = np.where(s > 1e-8, 2.0 * np.arctan2(s, w) / np.where(s > 1e-8, s, 1.0), 2.0 / w * (1.0 - s**2 / (3.0 * w**2)))
    return k * v


def body_rates(q: np.ndarray, dt: float) -> np.ndarray:
    """Constant body rates (rad/s, FRD) that rotate q[k] into q[k+1] over dt: shape (n-1, 3).

    Exact by construction: q[k+1] = q[k] ⊗ exp(omega[k] dt).
    """
    return quat_log(quat_multiply(quat_conj(q[:-1]), q[1:])) / dt


def nav_to_body(q: np.ndarray, v_n: np.ndarray) -> np.ndarray:
    """C_n^b v_n for each sample: (n, 3) navigation-frame vectors into the body frame."""
    return np.einsum("nji,nj->ni", quat_to_dcm(q), np.broadcast_to(v_n, (len(q), 3)))
