"""The public Python API: top-level names, version, input conversion, return types, the yaw
convention, streaming against batch, unit checks, and docstrings that cite only what exists."""

from __future__ import annotations

import importlib
import inspect
import math
import pkgutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

import mpo_ahrs
from mpo_ahrs import Ekf, Eskf, Esmpo, LogError, Mpo, stream_order
from mpo_ahrs.sim import simulate

ROOT = Path(__file__).resolve().parents[1]
CLASSES = (Ekf, Mpo, Eskf, Esmpo)


@pytest.fixture(scope="module")
def car():
    return simulate("car", 3, duration_s=90.0)  # turns after 50 s (the gyroscope-magnetometer check)


def _streams(log):
    return dict(t_imu=log["imu"].t, imu=log["imu"].data, t_mag=log["mag"].t, mag=log["mag"].data,
                t_gps=log["gps"].t, gps=log["gps"].data)


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b)


def test_public_names_at_top_level() -> None:
    for name in ("Ekf", "Mpo", "Eskf", "Esmpo", "FLAGS", "read_log", "write_log", "SensorLog", "estimate",
                 "estimate_file", "evaluate_log", "calibrate_harmonic", "calibrate_ellipsoid", "calibrate_vector",
                 "load_calibration", "simulate", "stream_order"):
        assert name in mpo_ahrs.__all__ and getattr(mpo_ahrs, name) is not None, name
    assert mpo_ahrs.Ekf is mpo_ahrs.estimators.Ekf
    with pytest.raises(AttributeError):
        mpo_ahrs.PyEkf  # noqa: B018 - the core's classes are not public
    assert (Path(mpo_ahrs.__file__).parent / "py.typed").is_file()
    # The function, not the module of the same name, even after that module's import.
    importlib.import_module("mpo_ahrs.estimate")
    assert callable(mpo_ahrs.estimate) and mpo_ahrs.estimate.__module__ == "mpo_ahrs.estimate"


def test_version_from_metadata_and_cli() -> None:
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert mpo_ahrs.__version__ == declared
    out = subprocess.run([sys.executable, "-m", "mpo_ahrs.cli", "--version"], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == f"mpo-ahrs {declared}"


def test_stub_lists_every_core_name() -> None:
    """The type stub of the compiled module declares every public name it has, and the
    estimator classes' methods."""
    from mpo_ahrs import _core

    stub = (Path(mpo_ahrs.__file__).parent / "_core.pyi").read_text()
    for name in (n for n in dir(_core) if not n.startswith("_")):
        assert f"def {name}(" in stub or f"class {name}" in stub or f"{name}:" in stub, name
    for method in ("process", "update_imu", "update_mag", "update_gps", "output", "settings", "setting_names",
                   "stats"):
        assert f"def {method}(" in stub, method


@pytest.mark.parametrize("cls", CLASSES)
def test_any_float_dtype_order_and_sequences(car, cls) -> None:
    s = _streams(car)
    n = 2000
    s = {k: v[:n] if k.endswith("imu") else v for k, v in s.items()}
    ref = cls().process(**s)
    # Fortran order and lists: the same values, the same bits out.
    fortran = {k: np.asfortranarray(v) for k, v in s.items()}
    assert not fortran["imu"].flags.c_contiguous
    lists = {k: v.tolist() for k, v in s.items()}
    strided = {k: np.repeat(v, 2, axis=0)[::2] for k, v in s.items()}  # non-contiguous views
    for variant in (fortran, lists, strided):
        out = cls().process(**variant)
        for key in ref:
            assert _same(out[key], ref[key]), key
    # float32: the same as the float32 values given as float64.
    f32 = {k: v.astype(np.float32) for k, v in s.items()}
    out32 = cls().process(**f32)
    out64 = cls().process(**{k: v.astype(np.float64) for k, v in f32.items()})
    assert _same(out32["quat"], out64["quat"])


def test_bad_inputs_are_refused_with_the_argument_named(car) -> None:
    s = _streams(car)
    with pytest.raises(TypeError, match="imu must hold real numbers"):
        Ekf().process(s["t_imu"], s["imu"].astype(complex))
    with pytest.raises(ValueError, match=r"imu must have shape \(n, 6\)"):
        Ekf().process(s["t_imu"], s["imu"][:, :5])
    with pytest.raises(ValueError, match="t_imu has 10 timestamps but imu has 11 rows"):
        Ekf().process(s["t_imu"][:10], s["imu"][:11])
    with pytest.raises(TypeError, match="t_mag and mag together"):
        Ekf().process(s["t_imu"], s["imu"], t_mag=s["t_mag"])
    with pytest.raises(ValueError, match="gyro must be 3 numbers"):
        Ekf().update_imu(0.0, [0.0, 0.0], [0.0, 0.0, 9.8])
    with pytest.raises(TypeError, match="mag must be 3 numbers"):
        Ekf().update_mag(0.0, "abc")


@pytest.mark.parametrize("cls", CLASSES)
def test_streaming_equals_batch_and_output_types(car, cls) -> None:
    """The documented call order (``stream_order``) reproduces ``process`` bit for bit, flags
    included, and ``output()`` returns the same types as one row of ``process``."""
    s = _streams(car)
    n = 3000
    t_imu, imu = s["t_imu"][:n], s["imu"][:n]
    t_mag, mag = s["t_mag"], s["mag"]
    t_gps, gps = s["t_gps"], s["gps"]
    # A GPS fix and a magnetometer sample exactly at IMU timestamps exercise the tie rule.
    assert np.intersect1d(t_gps, t_imu).size and np.intersect1d(t_mag, t_imu).size
    batch = cls().process(t_imu, imu, t_mag, mag, t_gps, gps)
    est = cls()
    rows = []
    for kind, i in stream_order(t_imu, t_mag, t_gps):
        if kind == "imu":
            est.update_imu(t_imu[i], imu[i, :3], imu[i, 3:])
        elif kind == "mag":
            est.update_mag(t_mag[i], mag[i])
        elif kind == "gps":
            est.update_gps(t_gps[i], gps[i, :3], gps[i, 3:])
        else:
            assert i == len(rows)
            rows.append(est.output())
    assert len(rows) == n
    for key in ("quat", "euler", "gyro_bias", "sigma"):
        stacked = np.stack([r[key] for r in rows])
        assert rows[0][key].dtype == batch[key].dtype == np.float64 and rows[0][key].shape == batch[key].shape[1:]
        assert np.array_equal(stacked, batch[key]), key
    assert isinstance(rows[0]["flags"], np.uint32) and batch["flags"].dtype == np.uint32
    assert np.array_equal(np.array([r["flags"] for r in rows]), batch["flags"])
    assert np.any(batch["flags"] & mpo_ahrs.FLAGS["MAG_USED"])


def test_stream_order_ties() -> None:
    order = list(stream_order([1.0, 2.0], [0.5, 1.0, 2.0], [1.0, 3.0]))
    assert order == [("mag", 0), ("imu", 0), ("mag", 1), ("gps", 0), ("output", 0),
                     ("imu", 1), ("mag", 2), ("output", 1), ("gps", 1)]


def test_yaw_in_minus_pi_pi_everywhere(tmp_path) -> None:
    """Yaw (and roll) come out in (−π, π] from process, output and the CLI's output file, on a
    run that heads through every direction."""
    from mpo_ahrs.cli import main
    from mpo_ahrs.io import read_log, write_log

    log = simulate("car", 5, duration_s=240.0, distortion=False)
    est = Ekf(gps_course_is_heading=True, body_velocity="forward")
    out = est.process(**_streams(log))
    yaw = out["euler"][:, 2]
    assert yaw.max() > math.pi - 0.05 and yaw.min() < -math.pi + 0.05  # both ends reached
    assert np.all((yaw > -math.pi) & (yaw <= math.pi))
    one = est.output()["euler"]
    assert -math.pi < one[2] <= math.pi
    write_log(log, tmp_path / "run.h5")
    assert main(["estimate", str(tmp_path / "run.h5"), "-o", str(tmp_path / "est.h5"), "-q"]) == 0
    att = read_log(tmp_path / "est.h5", required=())["att"]
    file_yaw = att.column("est_yaw")
    assert np.all((file_yaw > -math.pi) & (file_yaw <= math.pi)) and file_yaw.max() > 3.0


# ----------------------------------------------------------------------------- unit checks


def _units_cases(log):
    s = _streams(log)
    g = dict(s, imu=np.hstack([s["imu"][:, :3], s["imu"][:, 3:] / 9.80665]))
    deg = dict(s, imu=np.hstack([np.degrees(s["imu"][:, :3]), s["imu"][:, 3:]]))
    gauss = dict(s, mag=s["mag"] / 100.0)
    ms = dict(s, t_imu=s["t_imu"] * 1e3, t_mag=s["t_mag"] * 1e3, t_gps=s["t_gps"] * 1e3)
    e7 = dict(s, gps=np.hstack([s["gps"][:, :2] * 1e7, s["gps"][:, 2:]]))
    return {"accel in g": (g, "looks like g"), "gyro in deg/s": (deg, "deg/s"), "mag in gauss": (gauss, "gauss"),
            "time in ms": (ms, "t|time|deg/s"), "lat/lon x 1e7": (e7, "1e7")}


@pytest.mark.parametrize("case", ["accel in g", "gyro in deg/s", "mag in gauss", "time in ms", "lat/lon x 1e7"])
def test_wrong_units_raise_in_batch(car, case) -> None:
    s, pattern = _units_cases(car)[case]
    with pytest.raises(LogError, match=pattern):
        Ekf().process(**s)


@pytest.mark.parametrize("case", ["accel in g", "gyro in deg/s", "mag in gauss", "time in ms", "lat/lon x 1e7"])
def test_wrong_units_raise_when_streaming(car, case) -> None:
    s, pattern = _units_cases(car)[case]
    est = Eskf()
    with pytest.raises(LogError, match=pattern):
        for kind, i in stream_order(s["t_imu"], s["t_mag"], s["t_gps"]):
            if kind == "imu":
                est.update_imu(s["t_imu"][i], s["imu"][i, :3], s["imu"][i, 3:])
            elif kind == "mag":
                est.update_mag(s["t_mag"][i], s["mag"][i])
            elif kind == "gps":
                est.update_gps(s["t_gps"][i], s["gps"][i, :3], s["gps"][i, 3:])


def test_checks_can_be_switched_off_for_validated_input(car) -> None:
    s = _streams(car)
    g = np.hstack([s["imu"][:, :3], s["imu"][:, 3:] / 9.80665])
    Ekf(check_units=False).process(s["t_imu"], g)  # the caller's choice: no check, no error


# ------------------------------------------------------------------------------- docstrings


def _documented_objects():
    import mpo_ahrs._core as core

    yield "mpo_ahrs._core", core
    for name in dir(core):
        yield f"_core.{name}", getattr(core, name)
    for info in pkgutil.walk_packages(mpo_ahrs.__path__, "mpo_ahrs."):
        module = importlib.import_module(info.name)
        yield info.name, module
        for name, obj in vars(module).items():
            if getattr(obj, "__module__", None) == info.name:
                yield f"{info.name}.{name}", obj
                if inspect.isclass(obj):
                    for attr, member in vars(obj).items():
                        yield f"{info.name}.{name}.{attr}", member


def test_docstrings_and_help_cite_no_missing_file() -> None:
    """Docstrings and the CLI's help cite no file outside the repository (the project's
    specification documents are not part of it)."""
    from mpo_ahrs.cli import build_parser

    bad = [where for where, obj in _documented_objects()
           if any(f in (getattr(obj, "__doc__", None) or "") for f in ("SYSTEM.md", "SCENARIOS.md"))]
    parser = build_parser()
    texts = [parser.format_help()]
    for action in parser._subparsers._group_actions:  # every subcommand's help
        for name, sub in action.choices.items():
            texts.append(sub.format_help())
            for a in sub._actions:
                if hasattr(a, "choices") and isinstance(a.choices, dict):
                    texts += [s.format_help() for s in a.choices.values()]
    bad += [t.splitlines()[0] for t in texts if "SYSTEM.md" in t or "SCENARIOS.md" in t]
    assert not bad
