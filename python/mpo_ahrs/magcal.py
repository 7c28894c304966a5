"""Magnetometer calibration artefacts: fit, save, load and apply.

Two kinds, both computed by the Rust core (``mpo_ahrs._core``):

* :class:`HarmonicCalibration` -- the paper's swinging method (8)-(15): coefficients
  ``[A, B, C, D, E]`` (rad) of the heading error as a function of the tilt-compensated magnetic
  heading; :meth:`HarmonicCalibration.apply` maps magnetic heading to calibrated heading (rad).
* :class:`EllipsoidCalibration` -- hard-iron offset ``b`` (uT) and symmetric soft-iron correction
  ``W`` of the raw field, ``h = W (m - b)`` with ``|h|`` the field strength;
  :meth:`EllipsoidCalibration.apply` maps raw body-frame field samples to calibrated ones (uT).
* :class:`VectorCalibration` -- attitude-aided: ``m = S (C_n^b m_n) + b`` fitted by linear least
  squares against the expected body-frame field of a known attitude (``fit_vector``, numpy). It is
  an :class:`EllipsoidCalibration` (same ``apply``) with a general ``S``; it is determined on data
  that hardly tilt (a car), where the attitude-independent ellipsoid fit must refuse.
* :class:`LevelCalibration` -- attitude independent again, for a vehicle that hardly tilts
  (``fit_ellipsoid_level``, numpy): the horizontal field traces an ellipse as the heading turns,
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


def _norm_stats(m: np.ndarray, strength: float) -> dict[str, float]:
    """Field-norm figures (percent of ``strength``) in the convention of the ellipsoid fit."""
    rel = np.linalg.norm(m, axis=1) / strength
    return {"rms_pct": float(100 * np.sqrt(np.mean((rel - 1) ** 2))), "std_pct": float(100 * np.std(rel)),
            "max_pct": float(100 * np.max(np.abs(rel - 1)))}


def _trimmed(solve: Any, residual: Any, n: int, fraction: float, max_iter: int) -> np.ndarray:
    """Samples kept by trimmed least squares: refit (``solve(keep)``) on the ``fraction`` smallest
    residuals (``residual(solution)``, (n,)) until the set no longer changes (concentration steps)."""
    keep = np.ones(n, dtype=bool)
    for _ in range(2 * max_iter):
        r = residual(solve(keep))
        new = r <= np.quantile(r, fraction)
        if np.array_equal(new, keep):
            break
        keep = new
    return keep


def _mad_reject(solve: Any, residual: Any, keep: np.ndarray, k_mad: float,
                max_iter: int) -> tuple[np.ndarray, np.ndarray]:
    """Least squares on ``keep``, then reject residuals above median + ``k_mad`` MAD (of the kept
    samples) and refit until the set is stable. Returns (solution, kept samples)."""
    for _ in range(max_iter):
        sol = solve(keep)
        r = residual(sol)
        med = np.median(r[keep])
        mad = 1.4826 * np.median(np.abs(r[keep] - med))
        new = r <= med + k_mad * max(mad, 1e-9)
        if np.array_equal(new, keep):
            break
        keep = new
    return sol, keep


def _robust_fit(solve: Any, residual: Any, n: int, k_mad: float, max_iter: int, max_outlier_fraction: float,
                what: str, min_inliers: int = 12) -> tuple[Any, np.ndarray]:
    """Robust least squares from two starts, the one with the smaller median residual winning: all
    samples, and a trimmed fit (the best ``1 - max_outlier_fraction`` of the residuals, at least
    half, iterated), each followed by :func:`_mad_reject`. A disturbance held during a steady
    attitude (an aircraft's electrical load in a long turn) is partly absorbed by the fit when all
    samples start it, and its residuals no longer stand out. Raises ``ValueError`` ("``what``
    calibration refused: ...") when more than ``max_outlier_fraction`` of the ``n`` samples (or all
    but fewer than ``min_inliers``) are rejected. Returns (solution, kept samples)."""
    starts = [np.ones(n, dtype=bool), _trimmed(solve, residual, n, max(1.0 - max_outlier_fraction, 0.5), max_iter)]
    fits = [_mad_reject(solve, residual, keep, k_mad, max_iter) for keep in starts]
    sol, keep = min(fits, key=lambda f: float(np.median(residual(f[0]))))
    _check_outliers(keep, max_outlier_fraction, what, min_inliers)
    return sol, keep


def _check_outliers(keep: np.ndarray, max_outlier_fraction: float, what: str, min_inliers: int = 12) -> None:
    """Refuse (``ValueError``) when the kept samples ``keep`` are fewer than ``1 -
    max_outlier_fraction`` of all or fewer than ``min_inliers``."""
    n, n_in = len(keep), int(keep.sum())
    if n_in < (1.0 - max_outlier_fraction) * n or n_in < min_inliers:
        raise ValueError(f"{what} calibration refused: {n - n_in} of {n} samples are outliers "
                         f"(more than {100 * max_outlier_fraction:.0f} %)")


#: Weight of the vertical residual against the field-norm residual in the Gauss-Newton refinement
#: of ``fit_ellipsoid_level`` (see ``_level_gauss_newton``).
VERTICAL_WEIGHT = 1.0

#: Models of ``fit_vector``: unknowns, and which of them are ``b`` and ``S`` (with the number of
#: entries of ``S`` each stands for, for the Frobenius-norm sigma).
VECTOR_MODELS = ("general", "level")


def _level_unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(S, b)`` of the level parametrisation ``x = [S_xx, S_xy, S_xz, S_yy, S_yz, b_x, b_y, b_z]``:
    ``S`` symmetric with ``S_zz = 1``, ``b_z`` the effective vertical offset (see ``_vector_design``)."""
    sxx, sxy, sxz, syy, syz = x[:5]
    return np.array([[sxx, sxy, sxz], [sxy, syy, syz], [sxz, syz, 1.0]]), np.array(x[5:], dtype=float)


def _vector_design(p: np.ndarray, model: str) -> tuple[np.ndarray, np.ndarray, Any, list[int], list[float]]:
    """The linear problem ``m - fixed = A x`` of ``fit_vector``: ``A`` (n, 3, k) per sample and
    axis, ``fixed`` (n, 3), ``unpack(x) -> (S, b)``, the indices of ``b`` in ``x`` and the weights
    of the ``S`` unknowns in the Frobenius norm of ``S``.

    "general": ``S`` any 3x3 (9 unknowns, row-major) and ``b`` (3). "level": ``S`` symmetric with
    ``S_zz`` fixed to 1, unknowns ``[S_xx, S_xy, S_xz, S_yy, S_yz, b_x, b_y, b_z]``: a vehicle that
    hardly tilts sees an almost constant vertical field ``m_D``, so ``b_z`` and ``S_zz`` enter only
    as ``b_z + S_zz m_D`` and only that combination is determined; this model reports it as
    ``b_z`` (the effective vertical offset, ``b_z + (S_zz - 1) m_D``), which is what the heading
    needs, instead of splitting it with a tilt the attitude is not accurate enough to give."""
    n = len(p)
    if model == "general":
        a = np.zeros((n, 3, 12))
        for i in range(3):
            a[:, i, 3 * i:3 * i + 3] = p
            a[:, i, 9 + i] = 1.0

        def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return x[:9].reshape(3, 3), x[9:].copy()

        return a, np.zeros((n, 3)), unpack, [9, 10, 11], [1.0] * 9
    if model == "level":
        a = np.zeros((n, 3, 8))
        px, py, pz = p[:, 0], p[:, 1], p[:, 2]
        a[:, 0, 0], a[:, 0, 1], a[:, 0, 2], a[:, 0, 5] = px, py, pz, 1.0
        a[:, 1, 1], a[:, 1, 3], a[:, 1, 4], a[:, 1, 6] = px, py, pz, 1.0
        a[:, 2, 2], a[:, 2, 4], a[:, 2, 7] = px, py, 1.0
        fixed = np.zeros((n, 3))
        fixed[:, 2] = pz
        return a, fixed, _level_unpack, [5, 6, 7], [1.0, 2.0, 2.0, 1.0, 2.0]
    raise ValueError(f"vector model must be one of {', '.join(VECTOR_MODELS)}, got {model!r}")


def fit_vector(m: np.ndarray, m_expected: np.ndarray, *, t: np.ndarray | None = None, source: str = "",
               reference: str = "", model: str = "general", k_mad: float = 5.0, max_iter: int = 10,
               max_outlier_fraction: float = 0.4, min_spread: float = 0.2, min_vertical_spread_uT: float = 0.1,
               max_sigma_offset_uT: float = 0.5, max_axis_ratio: float = 3.0) -> VectorCalibration:
    """Attitude-aided calibration from raw field samples ``m`` (n, 3) uT and the field expected at
    the same instants in the sensor frame, ``m_expected = C_n^b m_n`` (n, 3) uT.

    Solves ``m = S m_expected + b`` by linear least squares (``model`` "general": 12 unknowns;
    "level": symmetric ``S`` with ``S_zz = 1`` and ``b_z`` the effective vertical offset, for a
    vehicle that hardly tilts, see ``_vector_design``), robustly: samples whose
    vector residual exceeds median + ``k_mad`` MAD are dropped and the fit repeated (passing
    disturbances, a switched load), from two starts (all samples; a trimmed fit keeping the best
    ``1 - max_outlier_fraction``, at least half), keeping the one with the smaller median residual. Refuses (``ValueError``) unless the expected field spreads
    over at least two directions (principal std >= ``min_spread`` times its strength: the vehicle
    turned), for the general model its third spread is at least ``min_vertical_spread_uT`` (some
    tilt), and the predicted 1-sigma of the offset is at most ``max_sigma_offset_uT``; also when ``S`` is not a plausible
    distortion (condition number above ``max_axis_ratio`` or a reflection), for non-finite input, fewer than
    12 samples, or more than ``max_outlier_fraction`` outliers.
    """
    m = np.asarray(m, dtype=float)
    p = np.asarray(m_expected, dtype=float)
    if m.ndim != 2 or m.shape[1] != 3 or p.shape != m.shape:
        raise ValueError(f"field samples and expected field must both have shape (n, 3), got {m.shape}, {p.shape}")
    n = len(m)
    if n < 12:
        raise ValueError(f"vector calibration refused: too few samples: {n} given, at least 12 needed")
    bad = ~(np.all(np.isfinite(m), axis=1) & np.all(np.isfinite(p), axis=1))
    if bad.any():
        raise ValueError(f"vector calibration refused: non-finite value at sample {int(np.argmax(bad))}")
    a, fixed, unpack, b_idx, s_weights = _vector_design(p, model)
    k = a.shape[2]
    strength = float(np.median(np.linalg.norm(p, axis=1)))
    spread = np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov(p.T, bias=True))[::-1], 0.0))
    flat = a.reshape(-1, k)
    cond = float(np.linalg.cond(flat / np.linalg.norm(flat, axis=0)))
    if spread[1] < min_spread * strength:
        raise ValueError(
            f"vector calibration refused: insufficient excitation: the expected field spreads "
            f"{spread[1]:.2f} uT in its second direction, {min_spread * strength:.2f} uT needed (turn through "
            "more headings)")
    if model == "general" and spread[2] < min_vertical_spread_uT:
        raise ValueError(
            f"vector calibration refused: insufficient excitation: the expected field spreads {spread[2]:.3f} uT "
            f"in its third direction, {min_vertical_spread_uT} uT needed (the data must include some tilt; "
            "for a vehicle that hardly tilts use model 'level')")
    y = m - fixed

    # Normal equations over column-scaled unknowns (a few thousand times cheaper than a QR of the
    # 3n x k stacked matrix; the scaled system's condition number is modest, ``cond`` above).
    scale = np.linalg.norm(flat, axis=0)

    def solve(keep: np.ndarray) -> np.ndarray:
        ak = a[keep].reshape(-1, k) / scale
        return np.linalg.solve(ak.T @ ak, ak.T @ y[keep].reshape(-1)) / scale

    def residual(x: np.ndarray) -> np.ndarray:
        return np.linalg.norm(y - a @ x, axis=1)

    sol, keep = _robust_fit(solve, residual, n, k_mad, max_iter, max_outlier_fraction, "vector")
    n_in = int(keep.sum())
    s_mat, b = unpack(sol)
    resid = y[keep] - a[keep] @ sol
    var = float(np.sum(resid**2) / max(3 * n_in - k, 1))  # per-axis residual variance, uT^2
    ak = a[keep].reshape(-1, k)
    cov = np.linalg.inv(ak.T @ ak)
    s_idx = [i for i in range(k) if i not in b_idx]
    sigma_b = float(np.sqrt(var * np.trace(cov[np.ix_(b_idx, b_idx)])))
    sigma_s = float(np.sqrt(var * np.sum(np.array(s_weights) * np.diag(cov)[s_idx])))
    if sigma_b > max_sigma_offset_uT:
        raise ValueError(f"vector calibration refused: the offset is undetermined (predicted 1-sigma "
                         f"{sigma_b:.2f} uT > {max_sigma_offset_uT} uT; condition number {cond:.3g})")
    if np.linalg.det(s_mat) <= 0 or np.linalg.cond(s_mat) > max_axis_ratio:
        raise ValueError(f"vector calibration refused: implausible soft-iron matrix (condition number "
                         f"{np.linalg.cond(s_mat):.3g}, determinant {np.linalg.det(s_mat):.3g})")
    w = np.linalg.inv(s_mat)
    coverage = {"spread_major": float(spread[0] / strength), "spread_minor": float(spread[1] / strength),
                "spread_vertical_uT": float(spread[2]), "cond": cond}
    return VectorCalibration(
        model="vector" if model == "general" else "vector-level", offset=b, soft_iron=s_mat, correction=w,
        field_strength=strength,
        before=_norm_stats(m[keep], strength), after=_norm_stats((m[keep] - b) @ w.T, strength),
        n_inliers=n_in, span=DataSpan.of(source, t, n, coverage), reference=reference,
        residual_rms_uT=float(np.sqrt(np.mean(np.sum(resid**2, axis=1)))),
        conditioning={"spread_uT": spread.tolist(), "cond": cond, "sigma_offset_uT": sigma_b,
                      "sigma_soft_iron": sigma_s},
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


def _horizontal_vertical(field_ned: Any) -> tuple[float, float]:
    """(H, D) uT from an NED field (3,) or an (H, D) pair."""
    f = np.asarray(field_ned, dtype=float).reshape(-1)
    if f.shape == (3,):
        h, d = float(np.hypot(f[0], f[1])), float(f[2])
    elif f.shape == (2,):
        h, d = float(f[0]), float(f[1])
    else:
        raise ValueError(f"the field must be N,E,D or H,D in uT, got {f.shape[0]} values")
    if not (math.isfinite(h) and math.isfinite(d) and h > 0):
        raise ValueError(f"the field's horizontal strength must be positive and finite, got H {h}, D {d}")
    return h, d


def _level_closed_form(m: np.ndarray, h: float, d: float) -> np.ndarray:
    """Level parametrisation ``x`` (see ``_level_unpack``) of samples ``m`` (n, 3) uT of a level
    sensor turning in heading, ``m = S [H u, D] + b`` with ``u`` a unit vector:

    1. ``m_xy`` traces the ellipse ``(m_xy - c)^T Q (m_xy - c) = 1`` with ``c = b_xy + S_xy,z D``
       and ``Q = (H S_2x2)^-2``: an algebraic conic fit (trace normalised, on centred and scaled
       samples), then ``S_2x2 = Q^-1/2 / H``, the symmetric square root (``S`` symmetric fixes
       the rotation an ellipse leaves free);
    2. ``m_z = c_z + p . (m_xy - c)`` with ``p = S_2x2^-1 [S_zx, S_zy]``: a plane fit;
    3. ``b_xy = c - [S_xz, S_yz] D``, ``S_zz = 1`` and the effective ``b_z = c_z - D``.

    Raises ``ValueError`` when the horizontal field does not trace an ellipse."""
    xy = m[:, :2]
    c0 = xy.mean(axis=0)
    s0 = float(np.sqrt(np.mean(np.sum((xy - c0) ** 2, axis=1))))
    u, v = ((xy - c0) / s0).T
    # a u^2 + b uv + (1 - a) v^2 + e u + f v + g = 0
    design = np.column_stack([u * u - v * v, u * v, u, v, np.ones_like(u)])
    a, bb, e, f, g = np.linalg.lstsq(design, -v * v, rcond=None)[0]
    conic = np.array([[a, bb / 2.0], [bb / 2.0, 1.0 - a]])
    centre = np.linalg.solve(conic, -0.5 * np.array([e, f]))
    k = float(centre @ conic @ centre - g)
    eig, vec = np.linalg.eigh(conic / k) if k > 0 else (np.array([-1.0]), None)
    if np.any(eig <= 0):
        raise ValueError("level ellipsoid calibration refused: insufficient heading coverage: the horizontal "
                         "field does not trace an ellipse (turn through more headings)")
    # Q = conic / (k s0^2) in uT; Q^-1/2 = s0 * (conic / k)^-1/2.
    s2 = s0 * (vec @ np.diag(eig ** -0.5) @ vec.T) / h
    c = c0 + s0 * centre
    plane = np.linalg.lstsq(np.column_stack([np.ones(len(m)), xy - c]), m[:, 2], rcond=None)[0]
    s_zxy = s2 @ plane[1:]
    b_xy = c - s_zxy * d
    return np.array([s2[0, 0], s2[0, 1], s_zxy[0], s2[1, 1], s_zxy[1], b_xy[0], b_xy[1], plane[0] - d])


def _level_apply(m: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Calibrated field ``W (m - b)`` (n, 3) uT of the level parametrisation ``x``."""
    s_mat, b = _level_unpack(x)
    # einsum rather than a (n, 3) @ (3, 3) matmul: BLAS threads make that 10 times slower on a busy machine.
    return np.einsum("ij,nj->ni", np.linalg.inv(s_mat), m - b)


def _level_residuals(m: np.ndarray, x: np.ndarray, h: float, d: float,
                     jacobian: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Residuals (uT) of the level parametrisation ``x`` at samples ``m`` (n, 3): the field norm
    ``|W (m - b)| - F`` (F = sqrt(H^2 + D^2); independent of the attitude) and the vertical
    component ``(W (m - b))_z - D`` (zero only at level), and optionally their Jacobians (n, 8).
    With ``W = S^-1`` and ``c = W (m - b)``: ``dc = -W (dS c + db)``, so ``d|c| = -(W c)^T (dS c +
    db) / |c|`` and ``dc_z = -W_z (dS c + db)``, ``dS`` one of the symmetric unit perturbations."""
    cal = _level_apply(m, x)
    norm = np.linalg.norm(cal, axis=1)
    r_norm, r_z = norm - math.hypot(h, d), cal[:, 2] - d
    if not jacobian:
        return r_norm, r_z, None, None
    c0, c1, c2 = cal.T

    def along(g: np.ndarray) -> np.ndarray:
        # -g^T dS c for dS = E_xx, E_xy + E_yx, E_xz + E_zx, E_yy, E_yz + E_zy, then -g^T db.
        g0, g1, g2 = g.T
        return -np.column_stack([g0 * c0, g0 * c1 + g1 * c0, g0 * c2 + g2 * c0, g1 * c1, g1 * c2 + g2 * c1,
                                 g0, g1, g2])

    w = np.linalg.inv(_level_unpack(x)[0])
    return r_norm, r_z, along(np.einsum("ij,ni->nj", w, cal)) / norm[:, None], along(np.broadcast_to(w[2], cal.shape))


def _level_gauss_newton(m: np.ndarray, x0: np.ndarray, h: float, d: float, vertical_weight: float,
                        max_iter: int = 20) -> np.ndarray:
    """Gauss-Newton on the stacked residuals of ``_level_residuals``, the vertical one weighted by
    ``vertical_weight``, from ``x0``. The norm residual holds for tilted samples too (the tilt
    moves a sample along the ellipsoid), but on level data it leaves three directions free (every
    ellipsoid through the level ellipse fits it): the weak vertical residual fixes them."""
    x = np.array(x0, dtype=float)
    for _ in range(max_iter):
        r_n, r_z, j_n, j_z = _level_residuals(m, x, h, d, jacobian=True)
        # Normal equations (8 x 8; the unknowns are all of order 1 or 10 uT, well scaled).
        jac = np.vstack([j_n, vertical_weight * j_z])
        res = np.concatenate([r_n, vertical_weight * r_z])
        step = np.linalg.solve(jac.T @ jac, -jac.T @ res)
        x += step
        if np.linalg.norm(step) < 1e-10 * (1.0 + np.linalg.norm(x)):
            break
    return x


def fit_ellipsoid_level(m: np.ndarray, field_ned: Any, *, t: np.ndarray | None = None, source: str = "",
                        refine: bool = True, vertical_weight: float = VERTICAL_WEIGHT, k_mad: float = 5.0,
                        max_iter: int = 10, max_outlier_fraction: float = 0.4, min_spread: float = 0.2,
                        min_sectors: int = 8, max_gap_deg: float = 90.0, min_sector_weight: float = 3.0,
                        max_axis_ratio: float = 3.0, max_rms_pct: float = 10.0,
                        max_tilt_deg: float = 10.0) -> LevelCalibration:
    """Attitude-independent hard/soft-iron calibration of a vehicle that hardly tilts (a car), from
    raw field samples ``m`` (n, 3) uT (sensor frame FRD) and the Earth field ``field_ned``: N, E,
    D (uT, e.g. the world model at the drive's position and date) or the pair (H, D) of its
    horizontal and down strengths. No attitude is used.

    The model ``m = S [H cos psi, -H sin psi, D] + b`` of a level sensor at magnetic heading psi,
    ``S`` symmetric, is fitted in closed form (``_level_closed_form``: an ellipse in the horizontal
    components, a plane for the vertical one), robustly (two starts and MAD rejection as in
    :func:`fit_vector`, on the level residual ``((|h_xy| - H)^2 + (h_z - D)^2)^1/2``), then, with
    ``refine``, by Gauss-Newton (``_level_gauss_newton``) on the field-norm residual, which the
    tilt of the samples does not disturb, plus the vertical residual weighted by
    ``vertical_weight``, with MAD rejection again. Only ``b_z + (S_zz - 1) D`` is determined: ``S_zz``
    is fixed to 1 and ``b_z`` is that effective vertical offset (as the "level" vector model).

    Refuses (``ValueError``) fewer than 12 samples, non-finite input (naming the sample), a
    horizontal field that does not turn (minor principal std of ``m_xy`` below ``min_spread`` H:
    a straight drive, a stuck sensor) or does not trace an ellipse, calibrated headings covering
    fewer than ``min_sectors`` of 12 sectors or leaving an empty arc above ``max_gap_deg``, an
    implausible ``S`` (condition number above ``max_axis_ratio``, or a reflection), more than
    ``max_outlier_fraction`` outliers, and a calibrated field norm still scattering by more than
    ``max_rms_pct`` % RMS (the samples do not lie on an ellipsoid), and a vehicle that tilts by
    more than about ``max_tilt_deg`` (``asin(|h_z - D| / H)`` at the 90th percentile over the
    samples whose field norm is as good as the inliers'; ``h_z - D`` is about ``H sin(tilt)
    cos(heading)``: an aircraft banking in its turns is no level vehicle, a car on an 8 % grade is).
    Fitness: the field-norm figures before/after (percent of ``sqrt(H^2 + D^2)``) over the
    inliers; the span's coverage holds the occupied sectors, the largest empty arc, the principal
    spreads of ``m_xy`` over H and that tilt."""
    h, d = _horizontal_vertical(field_ned)
    strength = math.hypot(h, d)
    m = np.asarray(m, dtype=float)
    if m.ndim != 2 or m.shape[1] != 3:
        raise ValueError(f"field samples must have shape (n, 3), got {m.shape}")
    n = len(m)
    what = "level ellipsoid calibration refused"
    if n < 12:
        raise ValueError(f"{what}: too few samples: {n} given, at least 12 needed")
    bad = ~np.all(np.isfinite(m), axis=1)
    if bad.any():
        raise ValueError(f"{what}: non-finite value at sample {int(np.argmax(bad))}")
    spread = np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov(m[:, :2].T, bias=True))[::-1], 0.0))
    if spread[1] < min_spread * h:
        raise ValueError(f"{what}: insufficient heading coverage: the horizontal field spreads {spread[1]:.2f} uT "
                         f"in its second direction, {min_spread * h:.2f} uT needed (turn through more headings)")

    def level_residual(x: np.ndarray) -> np.ndarray:
        cal = _level_apply(m, x)
        return np.hypot(np.linalg.norm(cal[:, :2], axis=1) - h, cal[:, 2] - d)

    x, keep = _robust_fit(lambda k: _level_closed_form(m[k], h, d), level_residual, n, k_mad, max_iter,
                          max_outlier_fraction, "level ellipsoid")
    refinement = "closed form"
    if refine:
        x0 = x

        def stacked(x: np.ndarray) -> np.ndarray:
            r_n, r_z = _level_residuals(m, x, h, d)[:2]
            return np.hypot(r_n, vertical_weight * r_z)

        x, keep = _mad_reject(lambda k: _level_gauss_newton(m[k], x0, h, d, vertical_weight), stacked, keep,
                              k_mad, max_iter)
        refinement = "gauss-newton"
        _check_outliers(keep, max_outlier_fraction, "level ellipsoid")
    n_in = int(keep.sum())
    s_mat, b = _level_unpack(x)
    if np.linalg.det(s_mat) <= 0 or np.linalg.cond(s_mat) > max_axis_ratio:
        raise ValueError(f"{what}: implausible soft-iron matrix (condition number {np.linalg.cond(s_mat):.3g}, "
                         f"determinant {np.linalg.det(s_mat):.3g})")
    w = np.linalg.inv(s_mat)
    cal = _level_apply(m[keep], x)
    sectors, gap = _core.heading_coverage(np.arctan2(-cal[:, 1], cal[:, 0]), min_sector_weight)
    if sectors < min_sectors or gap > max_gap_deg:
        raise ValueError(f"{what}: insufficient heading coverage: {sectors} of 12 sectors, largest empty arc "
                         f"{gap:.0f} deg (at least {min_sectors} sectors and at most {max_gap_deg:.0f} deg needed)")
    coverage = {"sectors": float(sectors), "max_gap_deg": gap, "spread_major": float(spread[0] / h),
                "spread_minor": float(spread[1] / h)}
    after = _norm_stats(cal, strength)
    if not after["rms_pct"] <= max_rms_pct:
        raise ValueError(f"{what}: the samples do not lie on an ellipsoid: calibrated norm scatters by "
                         f"{after['rms_pct']:.3g} % of the strength (RMS over the inliers), limit {max_rms_pct:g} %")
    # Over all samples whose field norm is as consistent as the inliers' (the norm does not depend
    # on the attitude): the rejection drops a banked aircraft's turns, but their norm is fine.
    r_n, r_z = _level_residuals(m, x, h, d)[:2]
    consistent = np.abs(r_n) <= np.max(np.abs(r_n[keep]))
    r_z90 = float(np.quantile(np.abs(r_z[consistent]), 0.9))
    tilt_deg = math.degrees(math.asin(min(1.0, r_z90 / h)))
    if tilt_deg > max_tilt_deg:
        raise ValueError(f"{what}: the vehicle tilts too much for the level model: the vertical field departs "
                         f"from D by up to {r_z90:.2f} uT (90th percentile), about {tilt_deg:.1f} deg of tilt "
                         f"(limit {max_tilt_deg:g} deg; use the 3-D ellipsoid or the vector calibration)")
    coverage["tilt_p90_deg"] = tilt_deg
    return LevelCalibration(
        model="level", offset=b, soft_iron=s_mat, correction=w, field_strength=strength,
        before=_norm_stats(m[keep], strength), after=after, n_inliers=n_in,
        span=DataSpan.of(source, t, n, coverage), horizontal_uT=h, down_uT=d, refinement=refinement,
        residual_rms_uT=float(np.sqrt(np.mean(r_n[keep] ** 2))))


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
