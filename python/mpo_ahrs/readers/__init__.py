"""Readers of foreign log formats, converting to the project's ``SensorLog`` at the boundary.

``read_foreign(path)`` recognises the format from the file's content (magic bytes, variable
names, header line), falling back on the extension only to word its error, and dispatches to the
format's reader; every reader converts units and axes to the project's conventions (body FRD or
the sensor's own frame where the data set defines the body by the sensor, navigation NED, SI,
magnetic field in µT) and raises ``LogError`` naming the file and what is wrong.
"""

from __future__ import annotations

import io
import inspect
from pathlib import Path
from collections.abc import Callable

from ..log import LogError, SensorLog
from ._common import DuplicateSamplesWarning, axis_map, check_file, fail, parser_guard, remap_axes
from ._matfile import check_mat5
from .broad import BroadTrial, list_broad_trials, read_broad, read_broad_trial
from .csvmap import mapping_for, read_mapped_csv
from .dataflash import DATAFLASH_MAGIC, read_dataflash
from .nmea import looks_like_nmea, read_nmea
from .px4 import ULOG_MAGIC, read_ulog
from .ros import ROS1_MAGIC, is_ros2_bag, read_rosbag
from .umn_thor import read_thor
from .xio import XIO_HEADER, read_xio_csv

__all__ = [
    "FORMATS", "detect_format", "read_foreign", "axis_map", "remap_axes", "DuplicateSamplesWarning",
    "read_ulog", "read_dataflash", "read_rosbag", "read_thor", "read_xio_csv", "read_nmea",
    "read_mapped_csv", "read_broad", "read_broad_trial", "BroadTrial", "list_broad_trials",
]

#: Format key -> (description, reader).
FORMATS: dict[str, tuple[str, Callable[..., SensorLog]]] = {
    "px4_ulog": ("PX4 ULog (.ulg)", read_ulog),
    "umn_thor": ("UMN UAV flight data, MATLAB v5 struct flight_data (.mat)", read_thor),
    "xio_csv": ("x-io Technologies sensor CSV (Time (s), Gyroscope X (deg/s), ...)", read_xio_csv),
    "broad": ("BROAD benchmark trial (.hdf5, or MATLAB .mat with imu_gyr, imu_acc, ...)", read_broad),
    "ardupilot_dataflash": ("ArduPilot DataFlash binary log (.bin)", read_dataflash),
    "ros_bag": ("ROS 1 bag (.bag) or ROS 2 bag directory (sensor_msgs Imu, MagneticField, NavSatFix)",
                read_rosbag),
    "nmea": ("NMEA 0183 GPS text (RMC, GGA, VTG sentences)", read_nmea),
    "csv_mapped": ("any delimited text with a mapping file (NAME.mapping.toml/.json beside it, or mapping=)",
                   read_mapped_csv),
}

_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"


def _supported() -> str:
    return "; ".join(f"{k}: {d}" for k, (d, _) in FORMATS.items())


def _hdf5_keys(p: Path) -> set[str]:
    import h5py

    with h5py.File(p, "r") as f:
        return set(f.keys())


def _mat_names(p: Path) -> set[str]:
    import scipy.io

    # check_mat5: scipy crashes on some corrupted files instead of raising.
    return {name for name, _, _ in scipy.io.whosmat(io.BytesIO(check_mat5(p)))}


def detect_format(path: str | Path) -> str:
    """The ``FORMATS`` key of the file's format, from its content; ``LogError`` if unknown."""
    q = Path(path)
    if is_ros2_bag(q) or (q.suffix in (".db3", ".mcap") and is_ros2_bag(q.parent)):
        return "ros_bag"
    p = check_file(path)
    with open(p, "rb") as f:
        head = f.read(1024)
    fmt = None
    with parser_guard(p, "a file of a known format"):
        if head.startswith(ULOG_MAGIC):
            fmt = "px4_ulog"
        elif head.startswith(ROS1_MAGIC):
            fmt = "ros_bag"
        elif head.startswith(DATAFLASH_MAGIC):
            fmt = "ardupilot_dataflash"
        elif head.startswith(_HDF5_MAGIC) or head[512:520] == _HDF5_MAGIC:
            # MATLAB v7.3 files are HDF5 with a 512-byte text preamble.
            if {"imu_gyr", "imu_acc"} <= _hdf5_keys(p):
                fmt = "broad"
        elif head.startswith(b"MATLAB 5.0 MAT-file"):
            names = _mat_names(p)
            fmt = "umn_thor" if "flight_data" in names else "broad" if {"imu_gyr", "imu_acc"} <= names else None
        elif head.lstrip(b"\xef\xbb\xbf").startswith(XIO_HEADER.encode()):
            fmt = "xio_csv"
        elif looks_like_nmea(head):
            fmt = "nmea"
        elif mapping_for(p) is not None:
            fmt = "csv_mapped"
    if fmt is None:
        raise fail(p, f"unknown log format (extension {p.suffix or 'none'!r}); supported: {_supported()}")
    return fmt


def read_foreign(
    path: str | Path, format: str | None = None, *, axes: str | None = None, **options
) -> SensorLog:
    """Read a log in any supported foreign format; ``format`` (a ``FORMATS`` key) skips detection.

    ``axes``: where the IMU is mounted in the vehicle other than the reader assumes, the
    directions in the vehicle of the read log's x, y, z axes (e.g. ``"RBD"``, any of the 24 codes
    of ``axis_map``); the log is then re-expressed in the vehicle's FRD frame. ``options`` go to
    the format's reader (see each ``read_*``); an option the reader does not take raises
    ``TypeError`` listing the ones it does.
    """
    if format is None:
        format = detect_format(path)
    elif format not in FORMATS:
        raise LogError(f"{path}: unknown format {format!r}; supported: {_supported()}")
    reader = FORMATS[format][1]
    accepted = [n for n, prm in inspect.signature(reader).parameters.items()
                if prm.kind is inspect.Parameter.KEYWORD_ONLY]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise TypeError(f"{format} reader: unknown option(s) {unknown}; it accepts {accepted}")
    log = reader(path, **options)
    return log if axes is None else remap_axes(log, axes)
