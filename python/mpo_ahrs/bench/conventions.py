"""Earth-frame conventions of the peer libraries, converted to the project's body-to-NED quaternion.

Every peer is fed the BROAD sensor's own axes (its accelerometer reads specific force, +g on the
axis pointing up at rest) and returns a scalar-first Hamilton quaternion rotating sensor
coordinates into its own earth frame. Only that earth frame differs, so each conversion is one
fixed left multiplication ``q_ned = q_(NED<-X) ⊗ q_X``:

* ENU (x east, y north, z up): ``vqf`` (online and offline) and ``ahrs`` Mahony;
* NWU (x north, y west, z up): ``imufusion`` (its default convention) and ``ahrs`` Madgwick;
* NED: ``ahrs`` EKF with ``frame='NED'`` (fed the negated accelerometer, see ``algorithms``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..rotations import enu_to_ned_quat, quat_multiply, quat_normalize

__all__ = ["from_enu", "from_nwu", "from_ned", "Q_NED_FROM_NWU"]

#: NWU to NED: north stays, west becomes minus east, up becomes minus down: 180° about north.
Q_NED_FROM_NWU = np.array([0.0, 1.0, 0.0, 0.0])


def from_enu(q_enu: ArrayLike) -> np.ndarray:
    """Sensor-to-ENU quaternions (n, 4) to sensor-to-NED."""
    return enu_to_ned_quat(q_enu)


def from_nwu(q_nwu: ArrayLike) -> np.ndarray:
    """Sensor-to-NWU quaternions (n, 4) to sensor-to-NED."""
    return quat_normalize(quat_multiply(Q_NED_FROM_NWU, q_nwu))


def from_ned(q_ned: ArrayLike) -> np.ndarray:
    """Sensor-to-NED quaternions (n, 4), already in the project's frame: only normalised."""
    return quat_normalize(np.asarray(q_ned, dtype=float))
