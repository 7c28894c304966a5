"""ROS 1 and ROS 2 bag reader (rosbags): ``sensor_msgs/Imu``, ``sensor_msgs/MagneticField``,
``sensor_msgs/NavSatFix`` and a ``geometry_msgs/TwistStamped`` GPS velocity where present.

ROS conventions (REP 103/145): body frame FLU (x forward, y left, z up), world frame ENU, the
IMU's ``orientation`` is sensor-to-world ``(x, y, z, w)``, its accelerometer reads specific force
(+g up at rest), the magnetic field is in tesla, GPS velocity (TwistStamped) is ENU. Conversions:
vectors FLU -> FRD ``(x, −y, −z)``; field T -> µT; velocity ENU -> NED ``(v_y, v_x, −v_z)``;
orientation -> body-to-NED ``q(NED<-ENU) ⊗ q_s^enu ⊗ q(C_b^s)``, kept only where the driver
provides one (``orientation_covariance[0] != −1``). Times: the message header stamp (the
sensor's time), or the bag's record time where the stamp is zero, in seconds; both are ROS time.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..log import SensorLog
from ..rotations import enu_to_ned_quat, quat_normalize
from ._common import add_stream, fail, guarded, remap_axes

__all__ = ["read_rosbag", "ROS1_MAGIC", "is_ros2_bag"]

ROS1_MAGIC = b"#ROSBAG V2.0\n"
_TYPES = {
    "imu": "sensor_msgs/msg/Imu",
    "mag": "sensor_msgs/msg/MagneticField",
    "fix": "sensor_msgs/msg/NavSatFix",
    "vel": "geometry_msgs/msg/TwistStamped",
}
#: Largest time between a fix and the velocity sample paired with it, s.
VEL_PAIR_TOLERANCE_S = 0.5


def is_ros2_bag(path: Path) -> bool:
    """A ROS 2 bag directory (with its ``metadata.yaml``)."""
    return path.is_dir() and (path / "metadata.yaml").is_file()


def _stamp(msg: Any, t_bag_ns: int) -> float:
    st = msg.header.stamp
    ns = int(st.sec) * 1_000_000_000 + int(st.nanosec)
    return (ns if ns > 0 else t_bag_ns) * 1e-9


@guarded("ROS bag")
def read_rosbag(path: str | Path, *, topics: dict[str, str] | None = None) -> SensorLog:
    """Read a ROS 1 ``.bag`` file or a ROS 2 bag directory. ``topics`` picks a topic per role
    (``"imu"``, ``"mag"``, ``"fix"``, ``"vel"``) when the bag has several of one message type."""
    from rosbags.highlevel import AnyReader

    p = Path(path)
    if p.suffix in (".db3", ".mcap") and is_ros2_bag(p.parent):
        p = p.parent  # a ROS 2 bag's storage file: read the bag it belongs to
    if not p.exists():
        raise fail(p, "no such file")
    if p.is_file() and p.stat().st_size == 0:
        raise fail(p, "the file is empty")
    chosen: dict[str, Any] = {}
    with AnyReader([p]) as reader:
        by_type: dict[str, list[Any]] = {}
        for c in reader.connections:
            by_type.setdefault(c.msgtype, []).append(c)
        for role, msgtype in _TYPES.items():
            conns = by_type.get(msgtype, [])
            names = sorted({c.topic for c in conns})
            want = (topics or {}).get(role)
            if want is not None:
                if want not in names:
                    raise fail(p, f"topic {want!r} for {role} is not a {msgtype} topic; those are: {names}")
                names = [want]
            if len(names) > 1:
                raise fail(p, f"several {msgtype} topics: {names}; choose with topics={{{role!r}: ...}}")
            if names:
                chosen[role] = [c for c in conns if c.topic == names[0]]
        if "imu" not in chosen:
            have = ", ".join(sorted(f"{c.topic} ({c.msgtype})" for c in reader.connections)) or "no topics"
            raise fail(p, f"no sensor_msgs/Imu topic; the bag has {have}")
        data: dict[str, list[tuple]] = {role: [] for role in chosen}
        all_conns = [c for conns in chosen.values() for c in conns]
        role_of = {id(c): role for role, conns in chosen.items() for c in conns}
        for conn, t_ns, raw in reader.messages(connections=all_conns):
            msg = reader.deserialize(raw, conn.msgtype)
            role = role_of[id(conn)]
            t = _stamp(msg, t_ns)
            if role == "imu":
                w, a, q = msg.angular_velocity, msg.linear_acceleration, msg.orientation
                data[role].append((t, w.x, w.y, w.z, a.x, a.y, a.z, q.w, q.x, q.y, q.z,
                                   float(msg.orientation_covariance[0])))
            elif role == "mag":
                f = msg.magnetic_field
                data[role].append((t, f.x, f.y, f.z))
            elif role == "fix":
                data[role].append((t, msg.latitude, msg.longitude, msg.altitude, msg.status.status))
            else:
                v = msg.twist.linear
                data[role].append((t, v.x, v.y, v.z))
    log = SensorLog(meta={"source": str(p), "format": "ros_bag", "vehicle": "unknown",
                          "gps_course_is_heading": False, "mag_unit": "uT",
                          "topics": {role: conns[0].topic for role, conns in chosen.items()}})
    if not data["imu"]:
        raise fail(p, f"IMU topic {log.meta['topics']['imu']!r} has no messages")
    imu = np.array(data["imu"], dtype=np.float64)
    # Built in the sensor's FLU frame with NED earth frame, then re-expressed in FRD.
    add_stream(log, "imu", imu[:, 0], imu[:, 1:7], p, log.meta["topics"]["imu"])
    has_q = imu[:, 11] != -1.0  # REP 145: covariance[0] = −1 means "no orientation estimate"
    if has_q.any():
        q = enu_to_ned_quat(quat_normalize(imu[has_q, 7:11]))
        add_stream(log, "ref", imu[has_q, 0], q, p, log.meta["topics"]["imu"] + " orientation")
        log.meta["reference"] = "onboard"
    if data.get("mag"):
        mag = np.array(data["mag"], dtype=np.float64)
        add_stream(log, "mag", mag[:, 0], mag[:, 1:] * 1e6, p, log.meta["topics"]["mag"])
    if data.get("fix"):
        _add_gps(log, p, np.array(data["fix"], dtype=np.float64),
                 np.array(data.get("vel", []), dtype=np.float64).reshape(-1, 4))
    return remap_axes(log, "FLU")


def _add_gps(log: SensorLog, p: Path, fix: np.ndarray, vel: np.ndarray) -> None:
    """GPS samples: fixes (status >= 0) paired with the nearest velocity within the tolerance."""
    fix = fix[fix[:, 4] >= 0]
    if len(fix) == 0 or len(vel) == 0:
        log.meta["gps_note"] = "no fix" if len(fix) == 0 else "no velocity topic: no gps stream"
        return
    tf, tv = fix[:, 0], vel[:, 0]
    k = np.searchsorted(tv, tf)
    lo, hi = np.clip(k - 1, 0, len(tv) - 1), np.clip(k, 0, len(tv) - 1)
    j = np.where(np.abs(tv[lo] - tf) <= np.abs(tv[hi] - tf), lo, hi)
    ok = np.abs(tv[j] - tf) <= VEL_PAIR_TOLERANCE_S
    v = vel[j[ok]]
    data = np.column_stack([fix[ok, 1:4], v[:, 2], v[:, 1], -v[:, 3]])  # ENU -> NED
    if len(data):
        add_stream(log, "gps", fix[ok, 0], data, p, f"{log.meta['topics']['fix']} + {log.meta['topics']['vel']}")
