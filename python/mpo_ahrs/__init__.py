"""mpo-ahrs: GPS-aided attitude and heading estimation (EKF, Kautz-basis MPO and their
all-attitude error-state forms) with a Rust core.

The public API, importable from here:

* estimators: :class:`Ekf`, :class:`Mpo`, :class:`Eskf`, :class:`Esmpo` (batch ``process`` and
  streaming ``update_*``/``output``), :data:`FLAGS`, :func:`stream_order`;
* logs: :func:`read_log`, :func:`write_log`, :class:`SensorLog`, :class:`LogError`,
  :func:`simulate`;
* whole logs: :func:`estimate`, :func:`estimate_file`, :func:`evaluate_log`;
* magnetometer calibration: :func:`calibrate_harmonic`, :func:`calibrate_ellipsoid`,
  :func:`calibrate_vector`, :func:`load_calibration`.

Conventions: SI units, NED navigation frame, FRD body frame, Hamilton scalar-first quaternions
body-to-NED, Z-Y-X Euler angles in rad with roll and yaw in (−π, π].
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

def _version() -> str:
    try:
        return version("mpo-ahrs")
    except PackageNotFoundError:  # a source tree on PYTHONPATH, not installed
        return "0+unknown"


__version__: str = _version()
"""The installed package's version (``mpo-ahrs --version`` prints it); "0+unknown" for a source tree
that is not installed."""

# Imported here, not on first use: the function ``estimate`` must win over the module of the same
# name, which an import of ``mpo_ahrs.estimate`` would otherwise leave as the package's attribute.
from .estimate import EstimateResult, estimate, estimate_file
from .estimators import FLAGS, Ekf, Eskf, Esmpo, Estimator, Mpo, stream_order
from .log import LogError, SensorLog

#: Public name -> module that defines it, imported on first use (so that ``import mpo_ahrs`` does
#: not load the readers, the simulator or the plotting until they are needed).
_EXPORTS: dict[str, str] = {
    "read_log": ".io", "write_log": ".io",
    "simulate": ".sim",
    "evaluate_log": ".evaluate",
    "calibrate_harmonic": ".calibrate", "calibrate_ellipsoid": ".calibrate", "calibrate_vector": ".calibrate",
    "load_calibration": ".magcal",
}

__all__ = ["__version__", "Ekf", "Mpo", "Eskf", "Esmpo", "Estimator", "FLAGS", "stream_order", "estimate",
           "estimate_file", "EstimateResult", "SensorLog", "LogError", *_EXPORTS]

if TYPE_CHECKING:
    from .calibrate import calibrate_ellipsoid, calibrate_harmonic, calibrate_vector
    from .evaluate import evaluate_log
    from .io import read_log, write_log
    from .magcal import load_calibration
    from .sim import simulate


def __getattr__(name: str) -> Any:
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'mpo_ahrs' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
