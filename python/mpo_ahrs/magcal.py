"""Magnetometer calibration artefacts: fit, save, load and apply.

Four kinds, all fitted by the Rust core (``mpo_ahrs._core``):

* :class:`HarmonicCalibration` -- the paper's swinging method (8)-(15): coefficients
  ``[A, B, C, D, E]`` (rad) of the heading error as a function of the tilt-compensated magnetic
  heading; :meth:`HarmonicCalibration.apply` maps magnetic heading to calibrated heading (rad).
* :class:`EllipsoidCalibration` -- hard-iron offset ``b`` (uT) and symmetric soft-iron correction
  ``W`` of the raw field, ``h = W (m - b)`` with ``|h|`` the field strength;
  :meth:`EllipsoidCalibration.apply` maps raw body-frame field samples to calibrated ones (uT).
* :class:`VectorCalibration` -- attitude-aided: ``m = S (C_n^b m_n) + b`` fitted by linear least
  squares against the expected body-frame field of a known attitude (``fit_vector``). It is
  an :class:`EllipsoidCalibration` (same ``apply``) with a general ``S``; it is determined on data
  that hardly tilt (a car), where the attitude-independent ellipsoid fit must refuse.
* :class:`LevelCalibration` -- attitude independent again, for a vehicle that hardly tilts
  (``fit_ellipsoid_level``): the horizontal field traces an ellipse as the heading turns,
  the vertical one a plane over it; with the world model's horizontal and vertical strengths they
  give a symmetric ``S`` (``S_zz = 1``) and ``b`` with the effective vertical offset, the same
  parametrisation as the "level" vector model. An :class:`EllipsoidCalibration` (same ``apply``).

A calibration is saved as a JSON artefact holding the kind, the model, its fitness figures and the
data span it came from (:class:`DataSpan`: source, time range, sample count, coverage), so that
``estimate --mag-cal FILE`` can apply it to another drive. :func:`load_calibration` reads any
kind.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from . import _core

__all__ = [
    "CalibrationError",
    "DataSpan",
    "HarmonicCalibration",
    "EllipsoidCalibration",
    "VectorCalibration",
    "HarmonicRls",
    "fit_harmonic",
    "fit_ellipsoid",
    "fit_vector",
    "LevelCalibration",
    "fit_ellipsoid_level",
    "load_calibration",
    "CoverageError",
]

#: Identifies the artefact format; ``FORMAT_VERSION`` changes when the layout does.
FORMAT = "mpo-ahrs-magcal"
FORMAT_VERSION = 1

#: The online (recursive least squares) harmonic calibration of the core, re-exported.
HarmonicRls = _core.HarmonicRls
#: The ``ValueError`` of a fit refused because its samples do not spread enough (planar data, too
#: little of the sphere), as opposed to bad or implausible data.
CoverageError = _core.CoverageError


class CalibrationError(ValueError):
    """A calibration artefact that cannot be used; the message names the file and the field."""


@dataclass
class DataSpan:
    """Where a calibration's data came from.

    ``source``: free text (log file, scenario and seed...); ``t_start``/``t_end``: time range of the
    samples used (s, the log's clock; None if unknown); ``n_samples``: samples given to the fit;
    ``coverage``: what the data covered (harmonic: occupied sectors, largest empty arc in degrees,
    condition number; ellipsoid: the spread ratio of the raw field cloud and the coverage of the
    calibrated one, see ``_core.ellipsoid_fit``).
    """

    source: str = ""
    t_start: float | None = None
    t_end: float | None = None
    n_samples: int = 0
    coverage: dict[str, float] = field(default_factory=dict)

    @classmethod
    def of(cls, source: str, t: np.ndarray | None, n: int, coverage: dict[str, float]) -> "DataSpan":
        """Span of ``n`` samples with optional timestamps ``t`` (s)."""
        t_start = t_end = None
        if t is not None:
            t = np.asarray(t, dtype=float).reshape(-1)
            if len(t) != n:
                raise ValueError(f"{len(t)} timestamps for {n} samples")
            if n:
                t_start, t_end = float(np.nanmin(t)), float(np.nanmax(t))
        return cls(source, t_start, t_end, int(n), {k: float(v) for k, v in coverage.items()})


def _check_finite(path: str, name: str, value: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise CalibrationError(f"{path}: field {name!r} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"{path}: field {name!r} has non-finite values")
    return arr


def _write(path: str | Path, kind: str, model: dict[str, Any], fitness: dict[str, Any],
           span: DataSpan) -> None:
    doc = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "kind": kind,
        "model": model,
        "fitness": fitness,
        "span": asdict(span),
    }
    # allow_nan=False: the artefact must be standard JSON; a non-finite figure is a bug upstream.
    Path(path).write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")


def _read(path: str | Path, kind: str | None = None) -> dict[str, Any]:
    p = str(path)
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CalibrationError(f"{p}: cannot read a calibration artefact: {e}") from e
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CalibrationError(f"{p}: not an {FORMAT} artefact (field 'format')")
    if doc.get("version") != FORMAT_VERSION:
        raise CalibrationError(
            f"{p}: artefact version {doc.get('version')!r}, this code reads {FORMAT_VERSION}"
        )
    if kind is not None and doc.get("kind") != kind:
        raise CalibrationError(f"{p}: artefact kind {doc.get('kind')!r}, expected {kind!r}")
    for key in ("model", "fitness", "span"):
        if not isinstance(doc.get(key), dict):
            raise CalibrationError(f"{p}: missing or malformed field {key!r}")
    try:
        doc["span"] = DataSpan(**doc["span"])
    except TypeError as e:
        raise CalibrationError(f"{p}: malformed field 'span': {e}") from e
    return doc


@dataclass
class HarmonicCalibration:
    """Harmonic heading calibration (8)-(15).

    ``coefficients``: ``[A, B, C, D, E]`` (rad); ``rms_residual``/``rms_before``: RMS heading error
    after/before calibration on the fitted data (rad); ``limits``: the excitation limits the fit
    passed; ``offset`` (3,) uT: a body-frame offset subtracted from the raw field before the
    heading (6)-(7) is formed (zero for the paper's method; the centred method removes the hard
    iron first, see ``calibrate.calibrate_harmonic``), so :meth:`apply` takes the heading of
    ``m - offset``.
    """

    coefficients: np.ndarray
    rms_residual: float
    rms_before: float
    limits: dict[str, float]
    span: DataSpan
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    kind: ClassVar[str] = "harmonic"

    def __post_init__(self) -> None:
        self.coefficients = _check_finite("HarmonicCalibration", "coefficients", self.coefficients, (5,))
        self.offset = _check_finite("HarmonicCalibration", "offset", self.offset, (3,))

    def correction(self, psi_hat: np.ndarray | float) -> np.ndarray:
        """Heading correction (8) (rad) at the magnetic heading ``psi_hat`` (rad)."""
        return _core.harmonic_correction(self.coefficients, np.atleast_1d(np.asarray(psi_hat, float)))

    def apply(self, psi_hat: np.ndarray | float) -> np.ndarray:
        """Calibrated heading (15) in [0, 2 pi) (rad) from the magnetic heading ``psi_hat`` (rad)."""
        return _core.harmonic_apply(self.coefficients, np.atleast_1d(np.asarray(psi_hat, float)))

    def to_json(self, path: str | Path) -> None:
        _write(
            path,
            self.kind,
            {"coefficients_rad": self.coefficients.tolist(), "terms": ["1", "sin", "cos", "sin2", "cos2"],
             "offset_uT": self.offset.tolist()},
            {
                "rms_residual_rad": self.rms_residual,
                "rms_before_rad": self.rms_before,
                "limits": self.limits,
            },
            self.span,
        )

    @classmethod
    def from_json(cls, path: str | Path) -> "HarmonicCalibration":
        doc = _read(path, cls.kind)
        p = str(path)
        try:
            coef = _check_finite(p, "model.coefficients_rad", doc["model"]["coefficients_rad"], (5,))
            fit = doc["fitness"]
            # Artefacts written before the centred method have no offset.
            offset = _check_finite(p, "model.offset_uT", doc["model"].get("offset_uT", [0.0, 0.0, 0.0]), (3,))
            return cls(coef, float(fit["rms_residual_rad"]), float(fit["rms_before_rad"]),
                       dict(fit["limits"]), doc["span"], offset)
        except KeyError as e:
            raise CalibrationError(f"{p}: missing field {e}") from None


@dataclass
class EllipsoidCalibration:
    """Ellipsoid (hard/soft iron) calibration: ``h = correction @ (m - offset)``.

    ``model``: ``"eye"``, ``"diag"`` or ``"sym"``; ``offset`` (3,) uT; ``soft_iron`` (3, 3) the
    matrix ``S`` of ``m = S h + b``; ``correction`` (3, 3) ``W = S^-1``, symmetric positive
    definite; ``field_strength`` (uT); ``before``/``after``: ``{rms_pct, std_pct, max_pct}`` of the
    field norm against the strength; ``n_inliers``: samples kept by the outlier test.
    """

    model: str
    offset: np.ndarray
    soft_iron: np.ndarray
    correction: np.ndarray
    field_strength: float
    before: dict[str, float]
    after: dict[str, float]
    n_inliers: int
    span: DataSpan

    kind: ClassVar[str] = "ellipsoid"
    MODELS: ClassVar[tuple[str, ...]] = ("eye", "diag", "sym")

    def __post_init__(self) -> None:
        name = type(self).__name__
        self.offset = _check_finite(name, "offset", self.offset, (3,))
        self.soft_iron = _check_finite(name, "soft_iron", self.soft_iron, (3, 3))
        self.correction = _check_finite(name, "correction", self.correction, (3, 3))
        if self.model not in self.MODELS:
            raise CalibrationError(f"{name}: unknown model {self.model!r}")
        if not (math.isfinite(self.field_strength) and self.field_strength > 0):
            raise CalibrationError(f"{name}: field strength {self.field_strength} is not positive")

    def apply(self, m: np.ndarray) -> np.ndarray:
        """Calibrated field (n, 3) uT from raw samples ``m`` (n, 3) or (3,) uT, sensor frame."""
        m = np.asarray(m, dtype=float)
        return (m - self.offset) @ self.correction.T

    def _model_doc(self) -> dict[str, Any]:
        return {"model": self.model, "offset_uT": self.offset.tolist(), "soft_iron": self.soft_iron.tolist(),
                "correction": self.correction.tolist(), "field_strength_uT": self.field_strength}

    def _fitness_doc(self) -> dict[str, Any]:
        return {"norm_before_pct": self.before, "norm_after_pct": self.after, "n_inliers": self.n_inliers}

    @classmethod
    def _fields(cls, p: str, mdl: dict[str, Any], fit: dict[str, Any]) -> dict[str, Any]:
        """Constructor arguments from an artefact's ``model`` and ``fitness`` sections (file ``p``)."""
        return {
            "model": str(mdl["model"]),
            "offset": _check_finite(p, "model.offset_uT", mdl["offset_uT"], (3,)),
            "soft_iron": _check_finite(p, "model.soft_iron", mdl["soft_iron"], (3, 3)),
            "correction": _check_finite(p, "model.correction", mdl["correction"], (3, 3)),
            "field_strength": float(mdl["field_strength_uT"]),
            "before": dict(fit["norm_before_pct"]),
            "after": dict(fit["norm_after_pct"]),
            "n_inliers": int(fit["n_inliers"]),
        }

    def to_json(self, path: str | Path) -> None:
        _write(path, self.kind, self._model_doc(), self._fitness_doc(), self.span)

    @classmethod
    def from_json(cls, path: str | Path) -> "EllipsoidCalibration":
        doc = _read(path, cls.kind)
        p = str(path)
        try:
            return cls(**cls._fields(p, doc["model"], doc["fitness"]), span=doc["span"])
        except KeyError as e:
            raise CalibrationError(f"{p}: missing field {e}") from None
        except CalibrationError as e:
            raise CalibrationError(f"{p}: {e}") from None


def fit_harmonic(psi_hat: np.ndarray, psi_ref: np.ndarray, *, t: np.ndarray | None = None,
                 source: str = "", offset: np.ndarray | None = None, **limits: float) -> HarmonicCalibration:
    """Batch harmonic calibration from magnetic headings ``psi_hat`` and reference headings
    ``psi_ref`` (rad, paired). ``t`` (s) records the time range; ``offset`` (uT) the field offset
    already removed from the samples ``psi_hat`` came from; ``limits`` override the excitation
    test (``min_sectors``, ``max_gap_deg``, ``max_cond``, ``min_sector_weight``). Raises
    ``ValueError`` explaining a refusal (insufficient excitation, non-finite input...)."""
    h = np.ascontiguousarray(psi_hat, dtype=float).reshape(-1)
    r = np.ascontiguousarray(psi_ref, dtype=float).reshape(-1)
    res = _core.harmonic_fit(h, r, **limits)
    span = DataSpan.of(source, t, len(h), res["excitation"])
    return HarmonicCalibration(res["coefficients"], res["rms_residual"], res["rms_before"],
                               res["limits"], span, np.zeros(3) if offset is None else np.asarray(offset, float))


def fit_ellipsoid(m: np.ndarray, model: str = "sym", robust: bool = True, *,
                  t: np.ndarray | None = None, source: str = "", **options: Any) -> EllipsoidCalibration:
    """Ellipsoid calibration from raw field samples ``m`` (n, 3) uT. ``model``: ``"sym"``,
    ``"diag"``, ``"eye"`` or ``"auto"``; ``options`` are passed to the core (``expected_strength``
    in uT, ``refine``, ``k_mad``, ``max_axis_ratio``...). Raises ``ValueError`` explaining a refusal
    (too few samples, not an ellipsoid...), :data:`CoverageError` for planar data or too little of
    the sphere."""
    arr = np.ascontiguousarray(m, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"field samples must have shape (n, 3), got {arr.shape}")
    res = _core.ellipsoid_fit(arr, model, robust, **options)
    span = DataSpan.of(source, t, len(arr), {"spread_ratio": res["spread_ratio"], "coverage": res["coverage"]})
    return EllipsoidCalibration(res["model"], res["offset"], res["soft_iron"], res["correction"],
                                res["field_strength"], res["before"], res["after"],
                                res["n_inliers"], span)


@dataclass
class VectorCalibration(EllipsoidCalibration):
    """Attitude-aided vector calibration ``m = S (C_n^b m_n) + b``, applied as ``h = W (m - b)``
    with ``W = S^-1`` (general, not necessarily symmetric: it also absorbs a mounting rotation).

    Beyond :class:`EllipsoidCalibration` (``model`` is ``"vector"``): ``reference`` names the
    attitude the expected field came from; ``residual_rms_uT`` the RMS vector residual of the
    inliers; ``conditioning``: ``spread_uT`` (principal standard deviations of the expected field,
    largest first), ``cond`` (condition number of the column-normalised regression matrix),
    ``sigma_offset_uT``/``sigma_soft_iron`` (predicted 1-sigma of ``|b|`` and of the Frobenius norm
    of ``S`` from the residual, white-noise assumption, so optimistic for correlated errors).
    """

    reference: str = ""
    residual_rms_uT: float = 0.0
    conditioning: dict[str, Any] = field(default_factory=dict)

    kind: ClassVar[str] = "vector"
    MODELS: ClassVar[tuple[str, ...]] = ("vector", "vector-level")

    def _model_doc(self) -> dict[str, Any]:
        return {**super()._model_doc(), "reference": self.reference}

    def _fitness_doc(self) -> dict[str, Any]:
        return {**super()._fitness_doc(), "residual_rms_uT": self.residual_rms_uT, "conditioning": self.conditioning}

    @classmethod
    def _fields(cls, p: str, mdl: dict[str, Any], fit: dict[str, Any]) -> dict[str, Any]:
        return {**super()._fields(p, mdl, fit), "reference": str(mdl["reference"]),
                "residual_rms_uT": float(fit["residual_rms_uT"]), "conditioning": dict(fit["conditioning"])}


def fit_vector(m: np.ndarray, m_expected: np.ndarray, *, t: np.ndarray | None = None, source: str = "",
               reference: str = "", model: str = "general", **options: float) -> VectorCalibration:
    """Attitude-aided calibration from raw field samples ``m`` (n, 3) uT and the field expected at
    the same instants in the sensor frame, ``m_expected = C_n^b m_n`` (n, 3) uT, by the core
    (``_core.vector_fit``).

    Solves ``m = S m_expected + b`` by linear least squares (``model`` "general": 12 unknowns;
    "level": symmetric ``S`` with ``S_zz = 1`` and ``b_z`` the effective vertical offset
    ``b_z + (S_zz - 1) m_D``, the part a vehicle that hardly tilts determines), robustly: samples
    whose vector residual exceeds median + ``k_mad`` MAD are dropped and the fit repeated (passing
    disturbances, a switched load), from two starts (all samples; a trimmed fit keeping the best
    ``1 - max_outlier_fraction``, at least half), keeping the one with the smaller median residual.
    Refuses (``ValueError``) unless the expected field spreads over at least two directions
    (principal std >= ``min_spread`` times its strength: the vehicle turned), for the general model
    its third spread is at least ``min_vertical_spread_uT`` (some tilt), and the predicted 1-sigma
    of the offset is at most ``max_sigma_offset_uT``; also when ``S`` is not a plausible distortion
    (condition number above ``max_axis_ratio`` or a reflection), for non-finite input, fewer than
    12 samples, or more than ``max_outlier_fraction`` outliers. ``options`` (those names, and
    ``k_mad``, ``max_iter``) override the core's defaults.
    """
    p = np.ascontiguousarray(m_expected, dtype=float)
    arr = np.ascontiguousarray(m, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3 or p.shape != arr.shape:
        raise ValueError(f"field samples and expected field must both have shape (n, 3), got {arr.shape}, {p.shape}")
    res = _core.vector_fit(arr, p, model=model, **options)
    spread = res["spread"]
    strength = res["field_strength"]
    coverage = {"spread_major": float(spread[0] / strength), "spread_minor": float(spread[1] / strength),
                "spread_vertical_uT": float(spread[2]), "cond": res["cond"]}
    return VectorCalibration(
        model="vector" if model == "general" else "vector-level", offset=res["offset"], soft_iron=res["soft_iron"],
        correction=res["correction"], field_strength=strength, before=res["before"], after=res["after"],
        n_inliers=res["n_inliers"], span=DataSpan.of(source, t, len(arr), coverage), reference=reference,
        residual_rms_uT=res["residual_rms"],
        conditioning={"spread_uT": spread.tolist(), "cond": res["cond"], "sigma_offset_uT": res["sigma_offset"],
                      "sigma_soft_iron": res["sigma_soft_iron"]},
    )


# ------------------------------------------------------------------------------ level ellipsoid


@dataclass
class LevelCalibration(EllipsoidCalibration):
    """Attitude-independent ellipsoid calibration of a vehicle that hardly tilts (model
    ``"level"``), fitted by :func:`fit_ellipsoid_level` against the horizontal and vertical
    strengths ``horizontal_uT`` (H) and ``down_uT`` (D) of the Earth field (world model or given).
    Applied like any :class:`EllipsoidCalibration`, ``h = W (m - b)``.

    Parametrised like the "level" vector model: ``S`` symmetric with ``S_zz = 1`` and ``b_z`` the
    effective vertical offset ``b_z + (S_zz - 1) D``, the only combination of the two a level
    vehicle determines (and exactly what the heading needs). ``refinement``: "closed form" or
    "gauss-newton" (see :func:`fit_ellipsoid_level`); ``residual_rms_uT``: RMS of the field-norm
    residual ``|h| - sqrt(H^2 + D^2)`` of the inliers (uT).
    """

    horizontal_uT: float = 0.0
    down_uT: float = 0.0
    refinement: str = ""
    residual_rms_uT: float = 0.0

    kind: ClassVar[str] = "ellipsoid-level"
    MODELS: ClassVar[tuple[str, ...]] = ("level",)

    def _model_doc(self) -> dict[str, Any]:
        return {**super()._model_doc(), "horizontal_uT": self.horizontal_uT, "down_uT": self.down_uT,
                "refinement": self.refinement}

    def _fitness_doc(self) -> dict[str, Any]:
        return {**super()._fitness_doc(), "residual_rms_uT": self.residual_rms_uT}

    @classmethod
    def _fields(cls, p: str, mdl: dict[str, Any], fit: dict[str, Any]) -> dict[str, Any]:
        return {**super()._fields(p, mdl, fit), "horizontal_uT": float(mdl["horizontal_uT"]),
                "down_uT": float(mdl["down_uT"]), "refinement": str(mdl["refinement"]),
                "residual_rms_uT": float(fit["residual_rms_uT"])}


def fit_ellipsoid_level(m: np.ndarray, field_ned: Any, *, t: np.ndarray | None = None, source: str = "",
                        refine: bool = True, **options: float) -> LevelCalibration:
    """Attitude-independent hard/soft-iron calibration of a vehicle that hardly tilts (a car), from
    raw field samples ``m`` (n, 3) uT (sensor frame FRD) and the Earth field ``field_ned``: N, E,
    D (uT, e.g. the world model at the drive's position and date) or the pair (H, D) of its
    horizontal and down strengths, by the core (``_core.ellipsoid_level_fit``). No attitude is used.

    The model ``m = S [H cos psi, -H sin psi, D] + b`` of a level sensor at magnetic heading psi,
    ``S`` symmetric, is fitted in closed form (an ellipse in the horizontal components, a plane for
    the vertical one), robustly (two starts and MAD rejection as in :func:`fit_vector`, on the
    level residual ``((|h_xy| - H)^2 + (h_z - D)^2)^1/2``), then, with ``refine``, by Gauss-Newton
    on the field-norm residual, which the tilt of the samples does not disturb, plus the vertical
    residual weighted by ``vertical_weight``, with MAD rejection again. Only ``b_z + (S_zz - 1) D``
    is determined: ``S_zz`` is fixed to 1 and ``b_z`` is that effective vertical offset (as the
    "level" vector model).

    Refuses (``ValueError``) fewer than 12 samples, non-finite input (naming the sample), a
    horizontal field that does not turn (minor principal std of ``m_xy`` below ``min_spread`` H:
    a straight drive, a stuck sensor) or does not trace an ellipse, calibrated headings covering
    fewer than ``min_sectors`` of 12 sectors or leaving an empty arc above ``max_gap_deg``, an
    implausible ``S`` (condition number above ``max_axis_ratio``, or a reflection), more than
    ``max_outlier_fraction`` outliers, a calibrated field norm still scattering by more than
    ``max_rms_pct`` % RMS (the samples do not lie on an ellipsoid), and a vehicle that tilts by
    more than about ``max_tilt_deg`` (``asin(|h_z - D| / H)`` at the 90th percentile over the
    samples whose field norm is as good as the inliers'; ``h_z - D`` is about ``H sin(tilt)
    cos(heading)``: an aircraft banking in its turns is no level vehicle, a car on an 8 % grade is).
    ``options`` (those names, and ``vertical_weight``, ``k_mad``, ``max_iter``,
    ``min_sector_weight``) override the core's defaults. Fitness: the field-norm figures
    before/after (percent of ``sqrt(H^2 + D^2)``) over the inliers; the span's coverage holds the
    occupied sectors, the largest empty arc, the principal spreads of ``m_xy`` over H and that tilt."""
    arr = np.ascontiguousarray(m, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"field samples must have shape (n, 3), got {arr.shape}")
    res = _core.ellipsoid_level_fit(arr, np.asarray(field_ned, dtype=float).reshape(-1), refine=refine, **options)
    coverage = {k: float(res[k]) for k in ("sectors", "max_gap_deg", "spread_major", "spread_minor", "tilt_p90_deg")}
    return LevelCalibration(
        model="level", offset=res["offset"], soft_iron=res["soft_iron"], correction=res["correction"],
        field_strength=res["field_strength"], before=res["before"], after=res["after"], n_inliers=res["n_inliers"],
        span=DataSpan.of(source, t, len(arr), coverage), horizontal_uT=res["horizontal"], down_uT=res["down"],
        refinement=res["refinement"], residual_rms_uT=res["residual_rms"])


_KINDS: dict[str, type[HarmonicCalibration] | type[EllipsoidCalibration]] = {
    HarmonicCalibration.kind: HarmonicCalibration,
    EllipsoidCalibration.kind: EllipsoidCalibration,
    VectorCalibration.kind: VectorCalibration,
    LevelCalibration.kind: LevelCalibration,
}


def load_calibration(path: str | Path) -> HarmonicCalibration | EllipsoidCalibration:
    """Read a calibration file of any kind, as written by the calibrations' ``to_json``.

    Args:
        path: The JSON file (``mpo-ahrs calibrate`` writes one).

    Returns:
        The calibration, ready for ``estimate(..., mag_cal=...)`` (a vector calibration is an
        ``EllipsoidCalibration``).

    Raises:
        CalibrationError: The file cannot be read, is not a calibration or is of an unknown kind.
    """
    kind = _read(path)["kind"]
    if kind not in _KINDS:
        raise CalibrationError(f"{path}: unknown calibration kind {kind!r} (known: {', '.join(_KINDS)})")
    return _KINDS[kind].from_json(path)
