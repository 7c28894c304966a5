"""BROAD benchmark trials (Laidig et al. 2021), HDF5 and MATLAB (v5 or v7.3) files.

Each trial holds ``imu_gyr`` (rad/s), ``imu_acc`` (m/s^2), ``imu_mag`` (µT), ``opt_quat``
(w, x, y, z, sensor-to-earth with an ENU earth frame, NaN where markers were lost), ``opt_pos``
(m), ``movement`` (bool) and ``sampling_rate`` (Hz). The body frame is the IMU's own frame: its
accelerometer reads specific force (+g on whichever axis points up at rest), which is the
project's convention ``f = C_n^b (a − g)`` whatever the body axes, so only the earth frame of the
reference is converted, ENU -> NED: ``q_ned = q_(NED<-ENU) ⊗ q_enu``. Heading and inclination
errors are the same in either earth frame, so the benchmark's metrics are unchanged.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..log import SensorLog
from ..rotations import enu_to_ned_quat
from ._common import add_stream, check_file, fail, guarded
from ._matfile import check_mat5

__all__ = ["BroadTrial", "read_broad_trial", "read_broad", "list_broad_trials"]

_ARRAYS = {"imu_gyr": 3, "imu_acc": 3, "imu_mag": 3, "opt_quat": 4, "opt_pos": 3, "movement": 1}
_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"


@dataclass
class BroadTrial:
    """One BROAD trial in the project's conventions.

    ``log`` has ``imu`` and ``mag`` at every sample (t = index / sampling_rate, s) and ``ref``
    (body-to-NED) at the samples where the optical reference is valid. ``movement`` and
    ``ref_valid`` are boolean masks aligned with the IMU samples; ``opt_pos`` (n, 3) in metres,
    NaN where invalid. ``groups`` and ``description`` come from ``trials.json`` when found.
    """

    name: str
    log: SensorLog
    movement: np.ndarray
    ref_valid: np.ndarray
    opt_pos: np.ndarray
    sampling_rate: float
    groups: list[str] = field(default_factory=list)
    description: str = ""


def _load_hdf5(p: Path, matlab: bool) -> dict[str, np.ndarray | float]:
    import h5py

    out: dict[str, np.ndarray | float] = {}
    with h5py.File(p, "r") as f:
        for k in _ARRAYS:
            if k in f:
                a = np.asarray(f[k][()])
                # MATLAB v7.3 stores column-major: an n x 3 MATLAB array reads as 3 x n.
                out[k] = a.T if matlab else a
        if "sampling_rate" in f.attrs:
            out["sampling_rate"] = float(np.asarray(f.attrs["sampling_rate"]).reshape(-1)[0])
        elif "sampling_rate" in f:
            out["sampling_rate"] = float(np.asarray(f["sampling_rate"][()]).reshape(-1)[0])
    return out


def _load_mat5(p: Path) -> dict[str, np.ndarray | float]:
    import scipy.io

    mat = scipy.io.loadmat(io.BytesIO(check_mat5(p)), variable_names=list(_ARRAYS) + ["sampling_rate"])
    out: dict[str, np.ndarray | float] = {k: np.asarray(mat[k]) for k in _ARRAYS if k in mat}
    if "sampling_rate" in mat:
        out["sampling_rate"] = float(np.asarray(mat["sampling_rate"]).reshape(-1)[0])
    return out


def _load(p: Path) -> dict[str, np.ndarray | float]:
    with open(p, "rb") as f:
        head = f.read(520)
    if head.startswith(_HDF5_MAGIC):
        return _load_hdf5(p, matlab=False)
    if head[512:520] == _HDF5_MAGIC:
        return _load_hdf5(p, matlab=True)
    if head.startswith(b"MATLAB 5.0 MAT-file"):
        return _load_mat5(p)
    raise fail(p, "neither HDF5 nor a MATLAB MAT file")


def _shaped(p: Path, raw: dict, name: str, n: int | None) -> np.ndarray:
    if name not in raw:
        raise fail(p, f"BROAD trial lacks {name!r} (has: {', '.join(sorted(raw)) or 'nothing'})")
    a = np.asarray(raw[name])
    ncol = _ARRAYS[name]
    a = a.reshape(-1) if ncol == 1 else a
    if ncol > 1 and (a.ndim != 2 or a.shape[1] != ncol):
        if a.ndim == 2 and a.shape[0] == ncol:  # stored transposed
            a = a.T
        else:
            raise fail(p, f"{name!r} has shape {a.shape}, expected (n, {ncol})")
    if n is not None and len(a) != n:
        raise fail(p, f"{name!r} has {len(a)} samples, imu_gyr has {n}")
    return a


def _trial_info(name: str, trials_json: Path | None) -> tuple[list[str], str]:
    if trials_json is None or not trials_json.is_file():
        return [], ""
    info = json.loads(trials_json.read_text()).get("trials", {}).get(name, {})
    return list(info.get("groups", [])), str(info.get("description", ""))


@guarded("BROAD trial")
def read_broad_trial(path: str | Path, *, trials_json: str | Path | None = None) -> BroadTrial:
    """Read one BROAD trial file (``.hdf5`` or ``.mat``). ``trials_json`` defaults to the
    ``trials.json`` beside the file, for the trial's groups and description."""
    p = check_file(path)
    raw = _load(p)
    gyr = _shaped(p, raw, "imu_gyr", None).astype(np.float64)
    n = len(gyr)
    acc, mag = (_shaped(p, raw, k, n).astype(np.float64) for k in ("imu_acc", "imu_mag"))
    quat = _shaped(p, raw, "opt_quat", n).astype(np.float64)
    pos = _shaped(p, raw, "opt_pos", n).astype(np.float64)
    movement = _shaped(p, raw, "movement", n).astype(bool)
    rate = raw.get("sampling_rate")
    if rate is None or not np.isfinite(rate) or rate <= 0:
        raise fail(p, f"missing or invalid sampling_rate ({rate!r})")
    t = np.arange(n) / rate
    valid = np.all(np.isfinite(quat), axis=1)
    norm = np.linalg.norm(np.where(valid[:, None], quat, 1.0), axis=1)
    if np.any(np.abs(norm[valid] - 1.0) > 1e-3):
        i = int(np.flatnonzero(valid & (np.abs(norm - 1.0) > 1e-3))[0])
        raise fail(p, f"opt_quat sample {i} is not a unit quaternion (norm {norm[i]:.6f})")
    name = p.stem
    tj = Path(trials_json) if trials_json is not None else p.parent / "trials.json"
    groups, description = _trial_info(name, tj)
    log = SensorLog(meta={
        "source": str(p), "format": "broad", "trial": name, "groups": groups,
        "sampling_rate": float(rate), "vehicle": "unknown", "gps_course_is_heading": False,
        "mag_unit": "uT", "reference": "optical motion capture",
        "axes": "body = the IMU's own sensor frame; reference converted ENU -> NED",
    })
    add_stream(log, "imu", t, np.hstack([gyr, acc]), p, "imu_gyr, imu_acc")
    add_stream(log, "mag", t, mag, p, "imu_mag")
    if valid.any():
        add_stream(log, "ref", t[valid], enu_to_ned_quat(quat[valid]), p, "opt_quat (valid samples)")
    return BroadTrial(name=name, log=log, movement=movement, ref_valid=valid, opt_pos=pos,
                      sampling_rate=float(rate), groups=groups, description=description)


def read_broad(path: str | Path, *, trials_json: str | Path | None = None) -> SensorLog:
    """The ``SensorLog`` of one BROAD trial (see ``read_broad_trial``)."""
    return read_broad_trial(path, trials_json=trials_json).log


def list_broad_trials(folder: str | Path) -> list[Path]:
    """The BROAD trial files present in ``folder``, sorted by name, one per trial (HDF5 preferred
    over MAT when both exist). With a ``trials.json`` there, only the trials it lists count."""
    d = Path(folder)
    if not d.is_dir():
        raise fail(d, "not a folder")
    known: set[str] | None = None
    tj = d / "trials.json"
    if tj.is_file():
        known = set(json.loads(tj.read_text()).get("trials", {}))
    found: dict[str, Path] = {}
    for ext in (".mat", ".hdf5", ".h5"):  # later extensions win: HDF5 over MAT
        for f in d.glob(f"*{ext}"):
            if known is None or f.stem in known:
                found[f.stem] = f
    return [found[k] for k in sorted(found)]
