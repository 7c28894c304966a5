"""Type stubs of the compiled core ``mpo_ahrs._core`` (Rust, PyO3).

The public estimator classes are ``mpo_ahrs.Ekf``, ``Mpo``, ``Eskf`` and ``Esmpo``, which wrap
the ``Py*`` classes here and accept any real dtype, memory order or sequence; these take
C-contiguous float64 arrays only. Units SI; angles rad.
"""

from typing import Any, Literal, TypedDict

import numpy as np
from numpy.typing import NDArray

_F64 = NDArray[np.float64]

class BatchOutput(TypedDict):
    quat: _F64  # (n, 4) body-to-NED, scalar first
    euler: _F64  # (n, 3) roll, pitch, yaw rad; roll and yaw in (-pi, pi]
    gyro_bias: _F64  # (n, 3) rad/s
    sigma: _F64  # (n, 3) rad
    flags: NDArray[np.uint32]  # (n,)

class SampleOutput(TypedDict):
    quat: NDArray[np.float64]
    euler: NDArray[np.float64]
    gyro_bias: NDArray[np.float64]
    sigma: NDArray[np.float64]
    flags: int

#: Status flag bits by name.
FLAGS: dict[str, int]
#: Vehicle kinds the core has presets for.
VEHICLES: list[str]
#: Other names of vehicle kinds: alias -> its name in VEHICLES ("flight" -> "aircraft").
VEHICLE_ALIASES: dict[str, str]

class LevelFieldState(TypedDict):
    field: list[float]  # earth's horizontal field, north and east (magnetometer unit)
    offset: list[float]  # horizontal hard iron, forward and right (magnetometer unit)

class HardIronState(TypedDict, total=False):
    stage: Literal["collecting", "published"]
    samples: int
    turns: float
    sectors: int
    largest_gap_deg: float
    relative_sigma: float
    offset: list[float]  # body x, y, z, uT (once published)
    sigma: list[float]
    norm: float
    vertical: float
    rms: float

class CalibrationState(TypedDict):
    trust: Literal["unproven", "trusted", "distrusted"]
    disagreement_rms: float | None  # rad
    online: bool
    stage: Literal["off", "collecting", "level", "harmonic"]
    published: bool
    fixes: int
    turns: float
    sectors: int
    sectors_total: int
    largest_gap_deg: float
    level_field: LevelFieldState | None
    harmonic: list[float] | None  # [A, B, C, D, E] rad
    field_to_scatter: float | None
    min_field_to_scatter: float
    hard_iron: HardIronState | None

class EstimatorState:
    """An estimator's whole state (``state()``), opaque; only ``set_state`` reads it."""

class _CoreEstimator:
    def __init__(self, **settings: Any) -> None: ...
    @staticmethod
    def setting_names() -> list[str]: ...
    def settings(self) -> dict[str, Any]: ...
    def process(
        self,
        t_imu: _F64,
        imu: _F64,
        t_mag: _F64 | None = None,
        mag: _F64 | None = None,
        t_gps: _F64 | None = None,
        gps: _F64 | None = None,
    ) -> BatchOutput: ...
    def update_imu(self, t: float, gyro: list[float] | tuple[float, ...], accel: list[float] | tuple[float, ...]) -> None: ...
    def update_mag(self, t: float, mag: list[float] | tuple[float, ...]) -> None: ...
    def update_gps(self, t: float, lla: list[float] | tuple[float, ...], vel_ned: list[float] | tuple[float, ...]) -> None: ...
    def output(self) -> SampleOutput: ...
    def stats(self) -> dict[str, int]: ...
    def reset(self) -> None: ...
    def set_heading(self, yaw: float) -> None: ...
    def state(self) -> EstimatorState: ...
    def set_state(self, state: EstimatorState) -> None: ...
    def calibration(self) -> CalibrationState: ...

class PyEkf(_CoreEstimator):
    """Euler-angle extended Kalman filter."""

class PyMpo(_CoreEstimator):
    """Kautz-basis Model Predictive Observer on the EKF's state and measurements."""

class PyEskf(_CoreEstimator):
    """Error-state (multiplicative quaternion) Kalman filter."""

class PyEsmpo(_CoreEstimator):
    """Error-state Model Predictive Observer."""

def eskf_smooth(
    eskf: PyEskf,
    t_imu: _F64,
    imu: _F64,
    t_mag: _F64 | None = None,
    mag: _F64 | None = None,
    t_gps: _F64 | None = None,
    gps: _F64 | None = None,
    segment: int = 0,
) -> BatchOutput: ...

# ------------------------------------------------------------------ magnetometer calibration

class CoverageError(ValueError):
    """An ellipsoid fit refused because the samples cover too little of the sphere."""

def harmonic_fit(
    psi_hat: _F64,
    psi_ref: _F64,
    *,
    min_sectors: int | None = None,
    max_gap_deg: float | None = None,
    max_cond: float | None = None,
    min_sector_weight: float | None = None,
) -> dict[str, Any]: ...
def heading_coverage(psi: _F64, min_sector_weight: float) -> tuple[int, float]: ...
def harmonic_correction(coefficients: _F64, psi_hat: _F64) -> _F64: ...
def harmonic_apply(coefficients: _F64, psi_hat: _F64) -> _F64: ...

class HarmonicRls:
    """Recursive least-squares harmonic calibration with forgetting."""

    def __init__(
        self,
        *,
        lam: float | None = None,
        ridge: float | None = None,
        converged_sigma: float | None = None,
        min_sectors: int | None = None,
        max_gap_deg: float | None = None,
        max_cond: float | None = None,
        min_sector_weight: float | None = None,
    ) -> None: ...
    def update(self, psi_hat: float, psi_ref: float) -> Literal["non_finite", "insufficient_excitation", "updating", "converged"]: ...
    def update_many(self, psi_hat: _F64, psi_ref: _F64) -> list[str]: ...
    @property
    def coefficients(self) -> _F64 | None: ...
    @property
    def status(self) -> str: ...
    @property
    def excitation(self) -> dict[str, Any]: ...
    @property
    def correction_sigma(self) -> float | None: ...
    @property
    def updates(self) -> int: ...
    @property
    def effective_samples(self) -> float: ...
    @property
    def rms_residual(self) -> float | None: ...
    @property
    def config(self) -> dict[str, Any]: ...
    def apply(self, psi_hat: float) -> float | None: ...

def ellipsoid_fit(
    m: _F64,
    model: str = "sym",
    robust: bool = True,
    *,
    refine: bool = True,
    expected_strength: float | None = None,
    k_mad: float | None = None,
    min_sigma: float | None = None,
    max_robust_iter: int | None = None,
    min_spread: float | None = None,
    min_coverage: float | None = None,
    max_rms_pct: float | None = None,
    max_cond: float | None = None,
    max_axis_ratio: float | None = None,
) -> dict[str, Any]: ...
def ellipsoid_choose_model(m: _F64) -> str: ...
def ellipsoid_spread_ratio(m: _F64) -> float: ...
def vector_fit(
    m: _F64,
    expected: _F64,
    *,
    model: str = "general",
    k_mad: float | None = None,
    max_iter: int | None = None,
    max_outlier_fraction: float | None = None,
    min_spread: float | None = None,
    min_vertical_spread_uT: float | None = None,
    max_sigma_offset_uT: float | None = None,
    max_axis_ratio: float | None = None,
) -> dict[str, Any]: ...
def ellipsoid_level_fit(
    m: _F64,
    field: _F64,
    *,
    refine: bool = True,
    vertical_weight: float | None = None,
    k_mad: float | None = None,
    max_iter: int | None = None,
    max_outlier_fraction: float | None = None,
    min_spread: float | None = None,
    min_sectors: int | None = None,
    max_gap_deg: float | None = None,
    min_sector_weight: float | None = None,
    max_axis_ratio: float | None = None,
    max_rms_pct: float | None = None,
    max_tilt_deg: float | None = None,
) -> dict[str, Any]: ...
def magnetic_heading(m: _F64, roll: _F64, pitch: _F64) -> _F64: ...
def tilt_from_accel(f: _F64) -> tuple[_F64, _F64]: ...
def kinematic_accel(omega: _F64, v_b: _F64, along_track: _F64) -> _F64: ...
def wrap_pi(a: _F64) -> _F64: ...

# ------------------------------------------------------------------------- MPC / Kautz theory

def kautz_network(poles_real: list[float], pairs: list[tuple[float, float]]) -> tuple[_F64, _F64]: ...
def care(a: _F64, b: _F64, q: _F64, r: _F64) -> tuple[_F64, _F64, _F64, _F64]: ...
def mpc_gain(
    a: _F64,
    b: _F64,
    q: _F64,
    r: _F64,
    horizon: float,
    terms: int,
    alpha: float = 0.0,
    poles: list[tuple[float, float]] | None = None,
) -> _F64: ...
def observer_gain(f: _F64, h: _F64, q: _F64, r: _F64, horizon: float, terms: int, alpha: float = 0.0) -> _F64: ...
def vehicle_preset(vehicle: str, estimator: str, harmonic: bool = False) -> dict[str, object]: ...
def vehicle_kind(vehicle: str) -> dict[str, object]: ...
