"""Attitude conversions in the project's conventions, vectorised over leading axes (numpy).

Conventions: navigation frame NED, body frame FRD; Z-Y-X Euler angles
(yaw ``psi`` about z, pitch ``theta`` about the new y, roll ``phi`` about the new x), so that
``C_b^n = Rz(psi) Ry(theta) Rx(phi)`` maps body vectors to navigation vectors; quaternions are
Hamilton, scalar first ``(w, x, y, z)``, body-to-navigation: ``v_n = q ⊗ v_b ⊗ q*``.
All angles are in radians. Quaternion arrays have shape ``(..., 4)``, vectors ``(..., 3)``,
direction cosine matrices ``(..., 3, 3)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from . import _core

__all__ = [
    "quat_multiply", "quat_conj", "quat_normalize", "quat_rotate",
    "euler_to_quat", "quat_to_euler", "euler_to_dcm", "quat_to_dcm", "dcm_to_quat",
    "wrap_pi", "tilt_from_accel", "Q_NED_FROM_ENU", "enu_to_ned_quat",
]


def wrap_pi(a: ArrayLike) -> np.ndarray:
    """Wrap angles (rad) to (−π, π], by the core's wrap."""
    a = np.asarray(a, dtype=float)
    return _core.wrap_pi(np.ascontiguousarray(a.reshape(-1))).reshape(a.shape)


def quat_multiply(p: ArrayLike, q: ArrayLike) -> np.ndarray:
    """Hamilton product ``p ⊗ q`` (scalar first); broadcasts over leading axes."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ], axis=-1)


def quat_conj(q: ArrayLike) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    q = np.array(q, dtype=float)
    q[..., 1:] *= -1.0
    return q


def quat_normalize(q: ArrayLike) -> np.ndarray:
    """Unit quaternion with a non-negative scalar part (``q`` and ``−q`` are the same rotation)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_rotate(q: ArrayLike, v: ArrayLike) -> np.ndarray:
    """Rotate body vectors into the navigation frame: ``v_n = C_b^n(q) v_b``."""
    return np.einsum("...ij,...j->...i", quat_to_dcm(q), np.asarray(v, dtype=float))


def euler_to_quat(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> np.ndarray:
    """Z-Y-X Euler angles (rad) to the body-to-NED quaternion ``qz(psi) ⊗ qy(theta) ⊗ qx(phi)``."""
    hr, hp, hy = (0.5 * np.asarray(a, dtype=float) for a in (roll, pitch, yaw))
    cr, sr = np.cos(hr), np.sin(hr)
    cp, sp = np.cos(hp), np.sin(hp)
    cy, sy = np.cos(hy), np.sin(hy)
    return np.stack([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ], axis=-1)


def quat_to_euler(q: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body-to-NED quaternion to Z-Y-X Euler angles ``(roll, pitch, yaw)`` in rad.

    Roll and yaw are in (−π, π], pitch in [−π/2, π/2]. The quaternion need not be normalised.
    """
    c = quat_to_dcm(q)
    roll = np.arctan2(c[..., 2, 1], c[..., 2, 2])
    # Clip: rounding can push |C31| slightly above 1 at ±90° pitch.
    pitch = -np.arcsin(np.clip(c[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(c[..., 1, 0], c[..., 0, 0])
    return wrap_pi(roll), pitch, wrap_pi(yaw)


def euler_to_dcm(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> np.ndarray:
    """``C_b^n = Rz(yaw) Ry(pitch) Rx(roll)``, body to NED."""
    sf, cf = np.sin(roll), np.cos(roll)
    st, ct = np.sin(pitch), np.cos(pitch)
    sp, cp = np.sin(yaw), np.cos(yaw)
    rows = [
        [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
        [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
        [-st, sf * ct, cf * ct],
    ]
    return np.stack([np.stack(np.broadcast_arrays(*r), axis=-1) for r in rows], axis=-2)


def quat_to_dcm(q: ArrayLike) -> np.ndarray:
    """Quaternion (normalised here) to ``C_b^n``, the matrix with ``v_n = C v_b``."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def dcm_to_quat(c: ArrayLike) -> np.ndarray:
    """Rotation matrix ``C_b^n`` to the unit quaternion (scalar part ≥ 0).

    Uses the largest of the four squared components to divide by, so it is accurate for every
    rotation, including 180° ones.
    """
    c = np.asarray(c, dtype=float)
    t = np.stack([
        1 + c[..., 0, 0] + c[..., 1, 1] + c[..., 2, 2],
        1 + c[..., 0, 0] - c[..., 1, 1] - c[..., 2, 2],
        1 - c[..., 0, 0] + c[..., 1, 1] - c[..., 2, 2],
        1 - c[..., 0, 0] - c[..., 1, 1] + c[..., 2, 2],
    ], axis=-1)  # 4 w^2, 4 x^2, 4 y^2, 4 z^2
    k = np.argmax(t, axis=-1)
    s = 2.0 * np.sqrt(np.take_along_axis(t, k[..., None], axis=-1)[..., 0])  # 4 |q_k|
    d21, d02, d10 = c[..., 2, 1] - c[..., 1, 2], c[..., 0, 2] - c[..., 2, 0], c[..., 1, 0] - c[..., 0, 1]
    s21, s02, s10 = c[..., 2, 1] + c[..., 1, 2], c[..., 0, 2] + c[..., 2, 0], c[..., 1, 0] + c[..., 0, 1]
    candidates = np.stack([
        np.stack([s * s / 4, d21, d02, d10], axis=-1),
        np.stack([d21, s * s / 4, s10, s02], axis=-1),
        np.stack([d02, s10, s * s / 4, s21], axis=-1),
        np.stack([d10, s02, s21, s * s / 4], axis=-1),
    ], axis=-2)
    q = np.take_along_axis(candidates, k[..., None, None], axis=-2)[..., 0, :] / s[..., None]
    return quat_normalize(q)


def tilt_from_accel(f: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch (rad) from a body-frame specific force ``f = C_n^b (a − g)`` at rest, by the
    core's measurement model: ``roll = atan2(−f_y, −f_z)``, ``pitch = atan2(f_x, sqrt(f_y² + f_z²))``.

    At rest ``f = −g C_n^b e_down = (g sinθ, −g sinφ cosθ, −g cosφ cosθ)`` in FRD.
    """
    f = np.asarray(f, dtype=float)
    roll, pitch = _core.tilt_from_accel(np.ascontiguousarray(f.reshape(-1, 3)))
    return roll.reshape(f.shape[:-1]), pitch.reshape(f.shape[:-1])


#: The rotation taking ENU coordinates to NED ones (x<->y swapped, z negated): 180° about
#: the horizontal axis halfway between north and east.
Q_NED_FROM_ENU = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])


def enu_to_ned_quat(q_enu: ArrayLike) -> np.ndarray:
    """Body-to-ENU quaternions to body-to-NED ones: ``q_ned = q_(NED<-ENU) ⊗ q_enu``."""
    return quat_normalize(quat_multiply(Q_NED_FROM_ENU, q_enu))
