"""Magnetometer calibration artefacts: fit, save, load and apply (SYSTEM.md section 5).

Two kinds, both computed by the Rust core (``mpo_ahrs._core``):

* :class:`HarmonicCalibration` -- the paper's swinging method (8)-(15): coefficients
  ``[A, B, C, D, E]`` (rad) of the heading error as a function of the tilt-compensated magnetic
  heading; :meth:`HarmonicCalibration.apply` maps magnetic heading to calibrated heading (rad).
* :class:`EllipsoidCalibration` -- hard-iron offset ``b`` (uT) and symmetric soft-iron correction
  ``W`` of the raw field, ``h = W (m - b)`` with ``|h|`` the field strength;
  :meth:`EllipsoidCalibration.apply` maps raw body-frame field samples to calibrated ones (uT).

A calibration is saved as a JSON artefact holding the kind, the model, its fitness figures and the
data span it came from (:class:`DataSpan`: source, time range, sample count, coverage), so that
``estimate --mag-cal FILE`` can apply it to another drive. :func:`load_calibration` reads either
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
    "HarmonicRls",
    "fit_harmonic",
    "fit_ellipsoid",
    "load_calibration",
]

#: Identifies the artefact format; ``FORMAT_VERSION`` changes when the layout does.
FORMAT = "mpo-ahrs-magcal"
FORMAT_VERSION = 1

#: The online (recursive least squares) harmonic calibration of the core, re-exported.
HarmonicRls = _core.HarmonicRls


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
    passed.
    """

    coefficients: np.ndarray
    rms_residual: float
    rms_before: float
    limits: dict[str, float]
    span: DataSpan

    kind: ClassVar[str] = "harmonic"

    def __post_init__(self) -> None:
        self.coefficients = _check_finite("HarmonicCalibration", "coefficients", self.coefficients, (5,))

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
            {"coefficients_rad": self.coefficients.tolist(), "terms": ["1", "sin", "cos", "sin2", "cos2"]},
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
            return cls(coef, float(fit["rms_residual_rad"]), float(fit["rms_before_rad"]),
                       dict(fit["limits"]), doc["span"])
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

    def __post_init__(self) -> None:
        name = "EllipsoidCalibration"
        self.offset = _check_finite(name, "offset", self.offset, (3,))
        self.soft_iron = _check_finite(name, "soft_iron", self.soft_iron, (3, 3))
        self.correction = _check_finite(name, "correction", self.correction, (3, 3))
        if self.model not in ("eye", "diag", "sym"):
            raise CalibrationError(f"{name}: unknown model {self.model!r}")
        if not (math.isfinite(self.field_strength) and self.field_strength > 0):
            raise CalibrationError(f"{name}: field strength {self.field_strength} is not positive")

    def apply(self, m: np.ndarray) -> np.ndarray:
        """Calibrated field (n, 3) uT from raw samples ``m`` (n, 3) or (3,) uT, sensor frame."""
        m = np.asarray(m, dtype=float)
        return (m - self.offset) @ self.correction.T

    def to_json(self, path: str | Path) -> None:
        _write(
            path,
            self.kind,
            {
                "model": self.model,
                "offset_uT": self.offset.tolist(),
                "soft_iron": self.soft_iron.tolist(),
                "correction": self.correction.tolist(),
                "field_strength_uT": self.field_strength,
            },
            {"norm_before_pct": self.before, "norm_after_pct": self.after, "n_inliers": self.n_inliers},
            self.span,
        )

    @classmethod
    def from_json(cls, path: str | Path) -> "EllipsoidCalibration":
        doc = _read(path, cls.kind)
        p = str(path)
        mdl, fit = doc["model"], doc["fitness"]
        try:
            return cls(
                model=str(mdl["model"]),
                offset=_check_finite(p, "model.offset_uT", mdl["offset_uT"], (3,)),
                soft_iron=_check_finite(p, "model.soft_iron", mdl["soft_iron"], (3, 3)),
                correction=_check_finite(p, "model.correction", mdl["correction"], (3, 3)),
                field_strength=float(mdl["field_strength_uT"]),
                before=dict(fit["norm_before_pct"]),
                after=dict(fit["norm_after_pct"]),
                n_inliers=int(fit["n_inliers"]),
                span=doc["span"],
            )
        except KeyError as e:
            raise CalibrationError(f"{p}: missing field {e}") from None
        except CalibrationError as e:
            raise CalibrationError(f"{p}: {e}") from None


def fit_harmonic(psi_hat: np.ndarray, psi_ref: np.ndarray, *, t: np.ndarray | None = None,
                 source: str = "", **limits: float) -> HarmonicCalibration:
    """Batch harmonic calibration from magnetic headings ``psi_hat`` and reference headings
    ``psi_ref`` (rad, paired). ``t`` (s) records the time range; ``limits`` override the excitation
    test (``min_sectors``, ``max_gap_deg``, ``max_cond``, ``min_sector_weight``). Raises
    ``ValueError`` explaining a refusal (insufficient excitation, non-finite input...)."""
    h = np.ascontiguousarray(psi_hat, dtype=float).reshape(-1)
    r = np.ascontiguousarray(psi_ref, dtype=float).reshape(-1)
    res = _core.harmonic_fit(h, r, **limits)
    span = DataSpan.of(source, t, len(h), res["excitation"])
    return HarmonicCalibration(res["coefficients"], res["rms_residual"], res["rms_before"],
                               res["limits"], span)


def fit_ellipsoid(m: np.ndarray, model: str = "sym", robust: bool = True, *,
                  t: np.ndarray | None = None, source: str = "", **options: Any) -> EllipsoidCalibration:
    """Ellipsoid calibration from raw field samples ``m`` (n, 3) uT. ``model``: ``"sym"``,
    ``"diag"``, ``"eye"`` or ``"auto"``; ``options`` are passed to the core (``expected_strength``
    in uT, ``refine``, ``k_mad``, ``max_axis_ratio``...). Raises ``ValueError`` explaining a refusal
    (planar data, too few samples, not an ellipsoid...)."""
    arr = np.ascontiguousarray(m, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"field samples must have shape (n, 3), got {arr.shape}")
    res = _core.ellipsoid_fit(arr, model, robust, **options)
    span = DataSpan.of(source, t, len(arr), {"spread_ratio": res["spread_ratio"], "coverage": res["coverage"]})
    return EllipsoidCalibration(res["model"], res["offset"], res["soft_iron"], res["correction"],
                                res["field_strength"], res["before"], res["after"],
                                res["n_inliers"], span)


_KINDS: dict[str, type[HarmonicCalibration] | type[EllipsoidCalibration]] = {
    HarmonicCalibration.kind: HarmonicCalibration,
    EllipsoidCalibration.kind: EllipsoidCalibration,
}


def load_calibration(path: str | Path) -> HarmonicCalibration | EllipsoidCalibration:
    """Read a calibration artefact of either kind."""
    kind = _read(path)["kind"]
    if kind not in _KINDS:
        raise CalibrationError(f"{path}: unknown calibration kind {kind!r} (known: {', '.join(_KINDS)})")
    return _KINDS[kind].from_json(path)
