"""The algorithms the BROAD benchmark runs: ours (the Rust core's batch ``process``) and the peers
installed as optional packages, each through its fastest API and with its documented defaults.

``run(name, trial, nine_d, params)`` returns the estimate as sensor-to-NED quaternions (n, 4),
whatever the library's own convention (each algorithm's ``runner`` returns the library's own
output, its ``to_ned`` converts it, see ``conventions``; the speed benchmark times the runner
alone), and a dict of extra per-trial figures (the MPOs' gain counts). ``params`` override the defaults; the
keys are each library's own parameter names, in its own units (listed per algorithm).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import importlib.util
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..log import G0
from .conventions import from_enu, from_ned, from_nwu
from .trials import Trial

__all__ = ["Algorithm", "ALGORITHMS", "OURS", "PEERS", "run", "available", "missing_package", "version",
           "canonical_params", "defaults"]

#: What BROAD tells the estimators about the "vehicle": hand-held, no GPS.
BROAD_META = {"vehicle": "unknown", "gps_course_is_heading": False, "format": "broad"}

Output = tuple[np.ndarray, dict[str, float]]


@dataclass(frozen=True)
class Algorithm:
    """One benchmarked algorithm.

    ``package``: the import name of the peer library (None for ours); ``dist``: its distribution
    name for the version; ``causal``: False for offline smoothing (reported apart); ``params``:
    what the tunable parameters mean, with units; ``runner(trial, nine_d, params)``: the
    library's own quaternions and extra figures; ``to_ned``: their conversion to sensor-to-NED.
    """

    name: str
    label: str
    package: str | None
    dist: str | None
    causal: bool
    params: str
    runner: Callable[[Trial, bool, Mapping[str, Any]], Output]
    default_params: Callable[[bool], dict[str, Any]]
    to_ned: Callable[[np.ndarray], np.ndarray]

    @property
    def ours(self) -> bool:
        return self.package is None


def _gyr_acc(tr: Trial) -> tuple[np.ndarray, np.ndarray]:
    return np.ascontiguousarray(tr.imu[:, :3]), np.ascontiguousarray(tr.imu[:, 3:])


def _ours(name: str, smooth: bool = False) -> Callable[[Trial, bool, Mapping[str, Any]], Output]:
    """Our estimator ``name``'s runner; with ``smooth``, the ESKF's offline smoother."""

    def run_ours(tr: Trial, nine_d: bool, params: Mapping[str, Any]) -> Output:
        from ..estimate import make_estimator

        # The trials are the benchmark's own data, read by its reader: the core alone is measured.
        est = make_estimator(name, BROAD_META, params, check_units=False)
        call = est.smooth if smooth else est.process
        out = call(tr.t, tr.imu, tr.t, tr.mag) if nine_d else call(tr.t, tr.imu)
        extra: dict[str, float] = {}
        if hasattr(est, "stats"):  # the MPOs count their gain recomputations
            extra = {k: float(v) for k, v in est.stats().items() if k.startswith("gains_")}
        return out["quat"], extra

    return run_ours


@functools.cache
def _ours_defaults(name: str) -> dict[str, Any]:
    from ..estimate import make_estimator

    return dict(make_estimator(name, BROAD_META, check_units=False).settings())


def _vqf(tr: Trial, nine_d: bool, params: Mapping[str, Any]) -> Output:
    import vqf

    gyr, acc = _gyr_acc(tr)
    f = vqf.VQF(1.0 / tr.rate, **params)
    out = f.updateBatch(gyr, acc, np.ascontiguousarray(tr.mag)) if nine_d else f.updateBatch(gyr, acc)
    return out["quat9D" if nine_d else "quat6D"], {}


def _vqf_offline(tr: Trial, nine_d: bool, params: Mapping[str, Any]) -> Output:
    import vqf

    gyr, acc = _gyr_acc(tr)
    out = vqf.offlineVQF(gyr, acc, np.ascontiguousarray(tr.mag) if nine_d else None, 1.0 / tr.rate,
                         dict(params) or None)
    return out["quat9D" if nine_d else "quat6D"], {}


def _fusion(tr: Trial, nine_d: bool, params: Mapping[str, Any]) -> Output:
    import imufusion

    # Fusion's units: gyroscope deg/s, accelerometer g (magnetometer any unit).
    gyr = np.degrees(tr.imu[:, :3])
    acc = tr.imu[:, 3:] / G0
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(imufusion.AhrsSettings(sample_rate=tr.rate, **params))
    q = np.empty((len(gyr), 4))
    if nine_d:
        for i in range(len(gyr)):  # no batch API: one call per sample
            ahrs.update(gyr[i], acc[i], tr.mag[i])
            q[i] = ahrs.get_quaternion()
    else:
        for i in range(len(gyr)):
            ahrs.update_no_magnetometer(gyr[i], acc[i])
            q[i] = ahrs.get_quaternion()
    return q, {}


def _madgwick(tr: Trial, nine_d: bool, params: Mapping[str, Any]) -> Output:
    from ahrs.filters import Madgwick

    gyr, acc = _gyr_acc(tr)
    f = Madgwick(gyr=gyr, acc=acc, mag=tr.mag if nine_d else None, frequency=tr.rate, **params)
    return f.Q, {}


def _mahony(tr: Trial, nine_d: bool, params: Mapping[str, Any]) -> Output:
    from ahrs.filters import Mahony

    gyr, acc = _gyr_acc(tr)
    f = Mahony(gyr=gyr, acc=acc, mag=tr.mag if nine_d else None, frequency=tr.rate, **params)
    return f.Q, {}


def _ahrs_ekf(tr: Trial, nine_d: bool, params: Mapping[str, Any]) -> Output:
    from ahrs.filters import EKF

    gyr, acc = _gyr_acc(tr)
    # In its NED frame this EKF's gravity reference is +z, so it expects the accelerometer to read
    # +g downward at rest: the negated specific force.
    f = EKF(gyr=gyr, acc=-acc, mag=tr.mag if nine_d else None, frequency=tr.rate, frame="NED", **params)
    return f.Q, {}


def _const(d: dict[str, Any]) -> Callable[[bool], dict[str, Any]]:
    return lambda nine_d: dict(d)


OURS = ("ekf", "mpo", "eskf", "esmpo")
_OURS_LABELS = {"ekf": "ours EKF (Euler)", "mpo": "ours MPO (Euler)", "eskf": "ours ESKF", "esmpo": "ours ESMPO"}
_OURS_PARAMS = "the core's settings (SI: rad, rad/s, m/s^2, s); see `mpo-ahrs estimate --help`"

ALGORITHMS: dict[str, Algorithm] = {
    **{n: Algorithm(n, _OURS_LABELS[n], None, None, True, _OURS_PARAMS,
                    _ours(n), functools.partial(lambda n, nine_d: _ours_defaults(n), n), from_ned) for n in OURS},
    "eskf-smooth": Algorithm("eskf-smooth", "ours ESKF smoother (non-causal)", None, None, False,
                             "the ESKF's settings; " + _OURS_PARAMS, _ours("eskf", smooth=True),
                             lambda nine_d: _ours_defaults("eskf"), from_ned),
    "vqf": Algorithm("vqf", "VQF", "vqf", "vqf", True, "tauAcc, tauMag: time constants (s)",
                     _vqf, _const({"tauAcc": 3.0, "tauMag": 9.0}), from_enu),
    "vqf-offline": Algorithm("vqf-offline", "offline VQF (non-causal)", "vqf", "vqf", False,
                             "tauAcc, tauMag: time constants (s)", _vqf_offline,
                             _const({"tauAcc": 3.0, "tauMag": 9.0}), from_enu),
    "fusion": Algorithm("fusion", "x-io Fusion", "imufusion", "imufusion", True,
                        "gain (1), acceleration_rejection, magnetic_rejection (deg), rejection_timeout (samples)",
                        _fusion, _const({"gain": 0.5}), from_nwu),
    "madgwick": Algorithm("madgwick", "ahrs Madgwick", "ahrs", "AHRS", True, "gain (beta, rad/s)", _madgwick,
                          lambda nine_d: {"gain": 0.041 if nine_d else 0.033}, from_nwu),
    "mahony": Algorithm("mahony", "ahrs Mahony", "ahrs", "AHRS", True,
                        "k_P (1/s), k_I (1/s^2): proportional and integral gains", _mahony,
                        _const({"k_P": 1.0, "k_I": 0.3}), from_enu),
    "ahrs-ekf": Algorithm("ahrs-ekf", "ahrs EKF", "ahrs", "AHRS", True,
                          "var_gyr, var_acc, var_mag: noise variances of the normalised vectors", _ahrs_ekf,
                          _const({"var_gyr": 0.3**2, "var_acc": 0.5**2, "var_mag": 0.8**2}), from_ned),
}
PEERS = tuple(n for n, a in ALGORITHMS.items() if not a.ours)


def run(name: str, trial: Trial, nine_d: bool, params: Mapping[str, Any] | None = None) -> Output:
    """Run algorithm ``name`` over a whole trial (9D with the magnetometer, 6D without)."""
    alg = ALGORITHMS[name]
    q, extra = alg.runner(trial, nine_d, params or {})
    return alg.to_ned(q), extra


def available(name: str) -> bool:
    """Whether the algorithm's package can be imported (ours always can)."""
    pkg = ALGORITHMS[name].package
    return pkg is None or importlib.util.find_spec(pkg) is not None


def missing_package(name: str) -> str | None:
    """None when ``name`` can run, else the message to print instead."""
    if available(name):
        return None
    alg = ALGORITHMS[name]
    return f"skipping {name}: the optional package {alg.dist!r} is not installed (pip install {alg.dist})"


def defaults(name: str, nine_d: bool) -> dict[str, Any]:
    """The algorithm's documented defaults of its tunable parameters."""
    return ALGORITHMS[name].default_params(nine_d)


def canonical_params(name: str, nine_d: bool, params: Mapping[str, Any]) -> dict[str, Any]:
    """``params`` without the entries equal to the defaults, keys sorted: one cache key per
    distinct configuration (a grid point at the defaults is the default run)."""
    d = defaults(name, nine_d)
    return {k: params[k] for k in sorted(params) if k not in d or d[k] != params[k]}


@functools.cache
def version(name: str) -> str:
    """The version of what computes ``name``: the peer's package version, or for ours a digest
    of the compiled core and of the Python package's sources (the settings it adds, such as the
    vehicle settings of ``estimate``): a rebuild or an edit invalidates cached results."""
    alg = ALGORITHMS[name]
    if alg.dist is not None:
        return importlib.metadata.version(alg.dist)
    return f"core-{_ours_digest()}"


#: The benchmark's modules that schedule, search and report but never change a run's result:
#: left out of our version, so that editing them keeps the cached runs.
NOT_IN_RESULTS = ("bench/cli.py", "bench/cv.py", "bench/report.py", "bench/results.py", "bench/speed.py",
                  "bench/tagp.py")


@functools.lru_cache(maxsize=1)
def _ours_digest() -> str:
    from .. import _core

    return code_digest(Path(_core.__file__), Path(__file__).resolve().parents[1], NOT_IN_RESULTS)


def code_digest(core: Path, package: Path, exclude: tuple[str, ...] = ()) -> str:
    """Digest of the compiled core ``core`` and of every ``.py`` file under ``package`` (with
    their relative paths) but those in ``exclude`` (relative paths, ``/``-separated)."""
    h = hashlib.sha256(core.read_bytes())
    for source in sorted(package.rglob("*.py")):
        rel = source.relative_to(package).as_posix()
        if rel in exclude:
            continue
        h.update(rel.encode())
        h.update(source.read_bytes())
    return h.hexdigest()[:16]
