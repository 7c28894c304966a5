"""BROAD trials as the benchmark uses them: arrays, the scored samples and the groups."""

from __future__ import annotations

import functools
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..log import LogError
from ..readers.broad import list_broad_trials, read_broad_trial

__all__ = ["Trial", "load_trial", "find_trials", "select_trials", "describe_trials", "trial_groups"]


@dataclass(frozen=True)
class Trial:
    """The arrays of one BROAD trial that the benchmark needs (the sensor's own axes).

    ``t`` (n,) s; ``imu`` (n, 6) gyro rad/s then specific force m/s^2; ``mag`` (n, 3) µT;
    ``ref`` (n, 4) reference quaternion sensor-to-NED, NaN where the markers were lost;
    ``scored`` (n,) the samples the metric uses: movement and a valid reference.
    """

    name: str
    path: str
    groups: tuple[str, ...]
    rate: float
    t: np.ndarray
    imu: np.ndarray
    mag: np.ndarray
    ref: np.ndarray
    scored: np.ndarray

    @property
    def number(self) -> str:
        """The trial's number, the leading digits of its name (``27`` for ``27_disturbed_...``)."""
        return self.name.split("_", 1)[0]


@functools.lru_cache(maxsize=None)
def load_trial(path: str) -> Trial:
    """One trial file (HDF5 or MAT), cached per process: a sweep's tasks on a worker reuse it."""
    tr = read_broad_trial(path)
    imu, mag = tr.log["imu"], tr.log["mag"]
    ref = np.full((len(imu.t), 4), np.nan)
    ref[tr.ref_valid] = tr.log["ref"].data
    return Trial(tr.name, str(path), tuple(tr.groups), tr.sampling_rate, np.ascontiguousarray(imu.t),
                 np.ascontiguousarray(imu.data), np.ascontiguousarray(mag.data), ref, tr.movement & tr.ref_valid)


def find_trials(folder: str | Path) -> list[Path]:
    """The trial files in ``folder``; a ``LogError`` saying what is there when it holds none."""
    d = Path(folder)
    paths = list_broad_trials(d)
    if not paths:
        present = sorted(p.name for p in d.iterdir())[:8]
        raise LogError(f"{d}: no BROAD trial files (.hdf5, .h5 or .mat"
                       f"{', listed in trials.json' if (d / 'trials.json').is_file() else ''}) in this folder "
                       f"(it has: {', '.join(present) if present else 'nothing'})")
    return paths


def select_trials(paths: Sequence[Path], wanted: Iterable[str] | None) -> list[Path]:
    """The paths whose trial number (``27``) or full name is in ``wanted`` (all when None)."""
    if not wanted:
        return list(paths)
    wanted = list(wanted)
    by_key = {}
    for p in paths:
        by_key[p.stem] = p
        by_key[p.stem.split("_", 1)[0]] = p
        by_key[p.stem.split("_", 1)[0].lstrip("0")] = p
    missing = [w for w in wanted if w not in by_key]
    if missing:
        raise LogError(f"trial(s) {', '.join(missing)} not found; available: "
                       f"{', '.join(p.stem for p in paths)}")
    out: list[Path] = []
    for w in wanted:
        if by_key[w] not in out:
            out.append(by_key[w])
    return out


def trial_groups(trials: Sequence[Trial]) -> dict[str, list[str]]:
    """Group name -> the names of its trials, in ``trials.json`` order where known; every trial
    is in ``all_trials`` even without a ``trials.json``."""
    groups: dict[str, list[str]] = {"all_trials": []}
    for tr in trials:
        for g in ("all_trials", *[g for g in tr.groups if g != "all_trials"]):
            groups.setdefault(g, []).append(tr.name)
    order = _group_order(trials)
    return dict(sorted(groups.items(), key=lambda kv: order.get(kv[0], len(order))))


def _group_order(trials: Sequence[Trial]) -> dict[str, int]:
    if not trials:
        return {}
    tj = Path(trials[0].path).parent / "trials.json"
    if not tj.is_file():
        return {}
    return {g["name"]: i for i, g in enumerate(json.loads(tj.read_text()).get("groups", []))}


def describe_trials(folder: str | Path, trials: Sequence[Trial]) -> str:
    """What was found: trial count and samples, formats, each group's trial count, and the
    trials that ``trials.json`` lists but the folder lacks."""
    n = sum(len(t.t) for t in trials)
    fmts = sorted({Path(t.path).suffix for t in trials})
    lines = [f"{len(trials)} BROAD trials in {folder} ({', '.join(fmts)}), {n} samples, "
             f"{sum(t.rate for t in trials) / len(trials):.1f} Hz mean rate:",
             "  " + " ".join(t.number for t in trials)]
    lines.append("  groups: " + ", ".join(f"{g} ({len(v)})" for g, v in trial_groups(trials).items()))
    tj = Path(folder) / "trials.json"
    if tj.is_file():
        listed = json.loads(tj.read_text()).get("trials", {})
        absent = [k.split("_", 1)[0] for k in listed if k not in {t.name for t in trials}]
        if absent:
            lines.append(f"  trials.json lists {len(listed)} trials; not in the folder (or not selected): "
                         + " ".join(absent))
    return "\n".join(lines)
