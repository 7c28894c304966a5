"""Input validation of sensor logs: pass a log through unchanged or raise a ``LogError``.

Nothing is dropped, reordered or repaired here. Every message names the source (file), the stream,
the sample index and, when a ``locate`` callback is given, the place in the file (``"line 1234"``),
plus the column, what was found, what was expected and how to fix it.

Checks (all vectorised, a few passes over each stream):

* required streams present and non-empty (``imu`` by default);
* timestamps and data finite (no NaN/inf);
* timestamps strictly increasing per stream (within a log and across chunk boundaries);
* a clock in the unit it claims: an IMU, magnetometer or GPS stream whose median interval makes a
  rate no such sensor has (outside ``SENSOR_RATE_HZ``) is a clock in another unit (milliseconds
  read as seconds, or the reverse), and every stream must overlap the IMU's time span (streams on
  different clocks need a declared offset);
* no gap larger than ``max(10 x median interval, 1 s)`` in a stream whose median interval is below
  1 s, unless ``max_gap_s`` says which gaps to accept (e.g. GPS outages);
* magnitudes that betray wrong units: accelerometer (m/s^2, not g), gyroscope (rad/s, not deg/s),
  magnetometer (uT, not gauss or nT), GPS latitude/longitude ranges and velocity, unit quaternions;
* the gyroscope's scale against the magnetometer's rotation (deg/s read as rad/s even where the
  rates stay below a gyroscope's range, as in a car).

``validate_log`` checks one whole log; ``ChunkValidator`` checks a log delivered in consecutive
time-ordered chunks (as ``mpo_ahrs.io.iter_chunks`` yields them) and carries the state that lets it
catch timestamps going backwards or jumping between chunks.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .log import G0, STREAMS, LogError, SensorLog, Stream

__all__ = ["validate_log", "ChunkValidator", "Locate", "G0", "RAD_PER_DEG"]

#: ``locate(stream_kind, sample_index) -> "line 1234"``: where a sample sits in its file.
Locate = Callable[[str, int], str]

RAD_PER_DEG = np.pi / 180.0

# Gap rule: a gap is an error above max(GAP_FACTOR x median interval, GAP_FLOOR_S), and only checked
# in streams faster than 1 Hz (a 1 Hz GPS legitimately skips fixes).
GAP_FACTOR = 10.0
GAP_FLOOR_S = 1.0
# Accelerometer: over any stretch of a real log the median specific-force norm is near 1 g; the band
# is wide so that long manoeuvres, vibration and aerobatics pass.
ACCEL_NORM_RANGE = (4.0, 20.0)
ACCEL_LOOKS_LIKE_G = (0.5, 2.0)
# Gyroscope: 2000 deg/s is the largest full-scale range of common MEMS gyroscopes.
GYRO_MAX_RAD_S = 35.0
# Magnetometer: Earth's field is 25-65 uT; the band leaves room for disturbances and scale errors.
MAG_NORM_RANGE_UT = (1.0, 1000.0)
MAG_LOOKS_LIKE_GAUSS = (0.15, 0.7)
MAG_LOOKS_LIKE_NT = (5e3, 1e5)
# Gyroscope against magnetometer: over windows of about GYRO_MAG_WINDOW_S the body-frame field turns
# by minus the rotation the gyroscope integrates; the least-squares scale of that rotation is 1 for
# rad/s (within the sensors' scale errors) and 1/57.3 for deg/s read as rad/s. Windows count only if
# the gyroscope reports a rotation well above its noise (GYRO_MAG_MIN_ROTATION, rad) and the field
# turns little (GYRO_MAG_MAX_TURN, rad: the small-rotation model); the verdict needs
# GYRO_MAG_MIN_WINDOWS of them and a scale outside GYRO_SCALE_RANGE by three standard errors.
GYRO_MAG_WINDOW_S = 0.2
GYRO_MAG_MIN_ROTATION = 0.02
GYRO_MAG_MAX_TURN = 0.3
GYRO_MAG_MIN_WINDOWS = 20
GYRO_SCALE_RANGE = (0.1, 10.0)
# Sample rates of real sensors (Hz): a median interval outside 1/SENSOR_RATE_HZ is a clock in another
# unit (ms read as s makes a 100 Hz IMU 0.1 Hz, a 1 Hz GPS one fix in 17 minutes).
SENSOR_RATE_HZ = {"imu": (2.0, 100_000.0), "mag": (2.0, 100_000.0), "gps": (0.02, 100.0)}
CLOCK_UNITS = {"ms": 1e-3, "us": 1e-6, "ns": 1e-9}
# GPS: ground vehicles and small aircraft stay far below 400 m/s.
GPS_SPEED_MAX = 400.0
QUAT_NORM_TOL = 1e-3


@dataclass
class _StreamState:
    """What a validator remembers about a stream between chunks."""

    count: int = 0  # samples seen so far: the global index of the next chunk's first sample
    first_t: float = np.nan
    last_t: float = np.nan
    last_where: str = ""
    ref_intervals: int = 0  # number of intervals behind ``median_dt`` (the largest chunk so far)
    median_dt: float = np.nan


class ChunkValidator:
    """Validate a log chunk by chunk, including the boundaries between chunks.

    ``check(chunk, locate)`` validates one chunk; sample indices in messages and passed to
    ``locate`` are global (counted from the start of the log). ``finish()`` checks what can only be
    known at the end (required streams non-empty). Chunks must be consecutive pieces of one log.

    ``max_gap_s``: ``None`` applies the default gap rule; a number is the largest gap accepted in
    every stream (``math.inf`` accepts any gap).
    """

    def __init__(
        self,
        source: str = "<memory>",
        *,
        max_gap_s: float | None = None,
        required: Sequence[str] = ("imu",),
    ) -> None:
        self.source = source
        self.max_gap_s = max_gap_s
        self.required = tuple(required)
        self._state: dict[str, _StreamState] = {}
        # Where each stream's time column is, as the reader names it (meta "time_columns").
        self.time_columns: dict[str, str] = {}

    def check(self, chunk: SensorLog, locate: Locate | None = None) -> SensorLog:
        """Validate ``chunk``; return it unchanged or raise ``LogError`` listing every problem."""
        problems: list[str] = []
        self.time_columns.update(chunk.meta.get("time_columns", {}))
        for kind in self.required:
            if kind not in chunk:
                problems.append(
                    f"{self.source}: required stream {kind!r} is missing (streams present: "
                    f"{', '.join(chunk.streams) or 'none'}); a log needs an {kind!r} stream "
                    f"with columns {', '.join(n for n, _ in STREAMS[kind])} (a file without one, e.g. "
                    f"an estimator's output, is read in Python with read_log(path, required=()))"
                )
        checks = {}
        for kind, stream in chunk.streams.items():
            state = self._state.setdefault(kind, _StreamState())
            checks[kind] = check = _Check(self, stream, state, locate)
            problems += check.run()
        if not problems and "imu" in checks and "mag" in chunk:
            problems += checks["imu"].gyro_against_mag(chunk["mag"])
        for kind, check in checks.items():
            n = len(check.s)
            if n and check.state.count == 0:
                check.state.first_t = float(check.s.t[0])
            if n:
                check.state.last_t = float(check.s.t[-1])
                check.state.last_where = check.where(n - 1)
            check.state.count += n
        _raise(self.source, problems)
        return chunk

    def finish(self) -> None:
        """Raise if a required stream had no sample at all, or a stream is on another clock."""
        problems = [
            f"{self.source}: required stream {kind!r} has no samples; a log needs at least one "
            f"{kind!r} sample (a file without one is read in Python with read_log(path, required=()))"
            for kind in self.required
            if kind in self._state and self._state[kind].count == 0
        ]
        imu = self._state.get("imu")
        if imu is not None and imu.count:
            for kind, state in self._state.items():
                if kind in ("imu", "est") or not state.count:
                    continue
                if state.first_t > imu.last_t or state.last_t < imu.first_t:
                    problems.append(
                        f"{self.source}: stream {kind!r} (column {self.time_column(kind)!r}) spans "
                        f"t = {state.first_t:.3f} to {state.last_t:.3f} s and the IMU "
                        f"(column {self.time_column('imu')!r}) {imu.first_t:.3f} to "
                        f"{imu.last_t:.3f} s: they do not overlap, so the two are on different "
                        f"clocks or in different units; declare the unit of each time column "
                        f"and the offset between the clocks (a mapping's time_unit, time_offset)"
                    )
        _raise(self.source, problems)

    def time_column(self, kind: str) -> str:
        return self.time_columns.get(kind, "time")


def validate_log(
    log: SensorLog,
    source: str = "<memory>",
    locate: Locate | None = None,
    *,
    max_gap_s: float | None = None,
    required: Sequence[str] = ("imu",),
) -> SensorLog:
    """Validate a whole log; return it unchanged (the same object) or raise ``LogError``.

    ``source`` names the file in messages; ``locate(kind, i)`` gives the file location of sample
    ``i`` of stream ``kind`` (e.g. ``"line 1234"``). ``max_gap_s``: see ``ChunkValidator``.
    ``required``: stream kinds that must be present and non-empty.
    """
    validator = ChunkValidator(source, max_gap_s=max_gap_s, required=required)
    validator.check(log, locate)
    validator.finish()
    return log


def _row_norms(a: np.ndarray) -> np.ndarray:
    """Euclidean norm of each row (faster than np.linalg.norm(axis=1) on strided columns)."""
    return np.sqrt(np.einsum("ij,ij->i", a, a))


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _raise(source: str, problems: list[str]) -> None:
    if len(problems) == 1:
        raise LogError(problems[0])
    if problems:
        raise LogError(
            f"{source}: {len(problems)} problems:\n" + "\n".join(f"- {p}" for p in problems)
        )


class _Check:
    """The checks of one stream of one chunk; ``run()`` returns the problem messages."""

    def __init__(
        self, owner: ChunkValidator, stream: Stream, state: _StreamState, locate: Locate | None
    ) -> None:
        self.owner = owner
        self.s = stream
        self.state = state
        self.locate = locate

    def where(self, i: int) -> str:
        """``"sample 12 (line 14)"`` for the chunk-local index ``i``."""
        g = self.state.count + int(i)
        return f"sample {g} ({self.locate(self.s.kind, g)})" if self.locate else f"sample {g}"

    def at(self, i: int, column: str) -> str:
        if column == "time":
            column = self.owner.time_column(self.s.kind)
        return f"{self.owner.source}: stream {self.s.kind!r} {self.where(i)}, column {column!r}"

    def run(self) -> list[str]:
        if len(self.s) == 0:
            return []
        problems = self.finite()
        if not np.isfinite(self.s.t).all():
            return problems  # time checks are meaningless on NaN timestamps
        problems += self.increasing() + self.gaps() + self.clock()
        if problems:
            return problems  # magnitude checks on broken data would only add noise
        magnitude = {
            "imu": self.imu,
            "mag": self.mag,
            "gps": self.gps,
            "ref": self.quat,
            "est": self.quat,
            "att": lambda: [],  # angles, sigmas and flags: any finite value
        }[self.s.kind]
        return magnitude()

    def finite(self) -> list[str]:
        if np.isfinite(self.s.t).all() and np.isfinite(self.s.data).all():
            return []
        problems = []
        for name, values in [("time", self.s.t)] + list(zip(self.s.columns, self.s.data.T)):
            bad = np.flatnonzero(~np.isfinite(values))
            if len(bad):
                problems.append(
                    f"{self.at(bad[0], name)}: value {float(values[bad[0]])!r} "
                    f"({_count(len(bad), 'non-finite value')} "
                    f"in this column); logs must hold finite numbers only: drop the invalid "
                    f"samples of that stream (each stream has its own timestamps) before writing"
                )
        return problems

    def increasing(self) -> list[str]:
        t = self.s.t
        problems = []
        if not np.isnan(self.state.last_t) and t[0] <= self.state.last_t:
            problems.append(self._not_after(0, self.state.last_where, self.state.last_t))
        bad = np.flatnonzero(np.diff(t) <= 0)
        if len(bad):
            i = int(bad[0]) + 1
            problems.append(self._not_after(i, self.where(i - 1), float(t[i - 1]), count=len(bad)))
        return problems

    def _not_after(self, i: int, prev_where: str, prev_t: float, count: int = 1) -> str:
        t = float(self.s.t[i])
        what = "duplicates" if t == prev_t else "goes back before"
        more = f" ({count} such steps in this stream)" if count > 1 else ""
        return (
            f"{self.at(i, 'time')}: t = {t!r} s {what} {prev_where} (t = {prev_t!r} s){more}; "
            f"timestamps must be strictly increasing per stream: fix the clock or the merge that "
            f"produced the file (this reader never reorders or drops samples)"
        )

    def gaps(self) -> list[str]:
        t = self.s.t
        dt = np.diff(t)
        if len(dt) > self.state.ref_intervals:
            self.state.ref_intervals = len(dt)
            self.state.median_dt = float(np.median(dt))
        if not np.isnan(self.state.last_t):  # the interval across the chunk boundary
            dt = np.concatenate(([t[0] - self.state.last_t], dt))
        median = self.state.median_dt
        if self.owner.max_gap_s is not None:
            limit = float(self.owner.max_gap_s)
        elif median < 1.0:
            limit = max(GAP_FACTOR * median, GAP_FLOOR_S)
        else:
            return []
        big = np.flatnonzero(dt > limit)
        if not len(big):
            return []
        # Index of the sample after the gap, chunk-local; -1 would be the previous chunk's last.
        shift = 0 if np.isnan(self.state.last_t) else 1
        i = int(big[0]) + 1 - shift
        prev_where = self.where(i - 1) if i > 0 else self.state.last_where
        rule = (
            f"the accepted maximum max_gap_s = {limit!r} s"
            if self.owner.max_gap_s is not None
            else f"max({GAP_FACTOR:g} x the median interval {median:.6g} s, {GAP_FLOOR_S:g} s) "
            f"= {limit:.6g} s"
        )
        return [
            f"{self.at(i, 'time')}: gap of {dt[big[0]]:.6g} s after {prev_where} "
            f"({_count(len(big), 'such gap')} in this stream) exceeds {rule}; if the gaps are "
            f"genuine (e.g. a GPS outage or a logging gap), accept them: max_gap_s=<largest gap, in s> "
            f"(math.inf accepts any gap; command line: --max-gap S of estimate, compare and evaluate); an estimator "
            f"restarts its attitude after an IMU gap above max_imu_gap (default 1 s; command line: "
            f"--max-imu-gap S)"
        ]

    def clock(self) -> list[str]:
        """A sensor's rate far outside any real one's: the clock is in another unit."""
        median = self.state.median_dt
        if self.s.kind not in SENSOR_RATE_HZ or self.state.ref_intervals < 2 or not median > 0.0:
            return []
        lo, hi = SENSOR_RATE_HZ[self.s.kind]
        if 1.0 / hi <= median <= 1.0 / lo:
            return []
        if median > 1.0 / lo:
            fits = [u for u, f in CLOCK_UNITS.items() if 1.0 / hi <= median * f <= 1.0 / lo]
            hint = (
                f"the clock looks like {fits[0]} read as seconds ({1.0 / (median * CLOCK_UNITS[fits[0]]):.4g} "
                f"Hz if so): declare its unit (a CSV header 'time [{fits[0]}]', a mapping's "
                f'time_unit = "{fits[0]}")'
                if fits
                else "check the time column's unit"
            )
        else:
            hint = (
                "the clock looks like seconds declared as a smaller unit: check the time "
                "column's unit"
            )
        return [
            f"{self.at(0, 'time')}: median interval {median:.6g} s ({1.0 / median:.4g} Hz) over "
            f"{self.state.ref_intervals} intervals, no {self.s.kind} runs at that rate (expected "
            f"{lo:g} Hz to {hi:g} Hz); {hint}"
        ]

    def imu(self) -> list[str]:
        problems = []
        accel_norm = _row_norms(self.s.data[:, 3:6])
        median = float(np.median(accel_norm))
        lo, hi = ACCEL_NORM_RANGE
        if not lo <= median <= hi:
            i = int(np.argmin(np.abs(accel_norm - median)))
            if ACCEL_LOOKS_LIKE_G[0] <= median <= ACCEL_LOOKS_LIKE_G[1]:
                hint = (
                    f"this looks like g: convert to m/s^2 (x {G0}), e.g. write the CSV header as "
                    f"'accel_x [g]' to have the reader convert"
                )
            else:
                hint = "check the accelerometer's unit and scale factor (expected m/s^2)"
            problems.append(
                f"{self.at(i, 'accel_x..accel_z')}: median specific-force norm over "
                f"{len(accel_norm)} samples is {median:.6g} (this sample: {accel_norm[i]:.6g}); "
                f"expected between {lo:g} and {hi:g} m/s^2 (about {G0} near rest); {hint}"
            )
        gyro = self.s.data[:, 0:3]
        if max(gyro.max(), -gyro.min()) > GYRO_MAX_RAD_S:  # two reductions, no temporary array
            i, c = divmod(int(np.argmax(np.abs(gyro))), 3)
            peak = abs(float(gyro[i, c]))
            if peak * RAD_PER_DEG <= GYRO_MAX_RAD_S:
                hint = (
                    f"this looks like deg/s ({peak * RAD_PER_DEG:.4g} rad/s if converted): convert "
                    f"to rad/s, e.g. write the CSV header as 'gyro_x [deg/s]' to have the reader "
                    "convert"
                )
            else:
                hint = "check the gyroscope's unit and scale factor (expected rad/s)"
            problems.append(
                f"{self.at(i, self.s.columns[c])}: |rate| = {peak:.6g}, above {GYRO_MAX_RAD_S:g} "
                f"rad/s (2000 deg/s, the largest common MEMS range); {hint}"
            )
        return problems

    def gyro_against_mag(self, mag: Stream) -> list[str]:
        """The gyroscope's scale against the rotation of the magnetometer's field (this stream
        being the IMU): ``dm = -k (theta x m) + theta x c`` over each window, ``theta`` the
        integrated gyro, ``c`` an unknown hard-iron offset (times ``k``), ``k`` 1 for rad/s."""
        t, gyro = self.s.t, self.s.data[:, 0:3]
        tm, m = mag.t, mag.data
        if len(t) < 2 or len(tm) < 2:
            return []
        # Window ends: the magnetometer samples at a grid of GYRO_MAG_WINDOW_S, where both streams are.
        grid = np.arange(max(t[0], tm[0]), min(t[-1], tm[-1]), GYRO_MAG_WINDOW_S)
        ends = np.unique(np.searchsorted(tm, grid))
        # np.arange may overshoot its end by a rounding error, past the last magnetometer sample.
        ends = ends[ends < len(tm)]
        ends = ends[tm[ends] <= t[-1]]
        # Integrated gyro (each reading the mean rate over the interval that ends at it), at the ends.
        cum = np.vstack([np.zeros(3), np.cumsum(gyro[1:] * np.diff(t)[:, None], axis=0)])
        at = np.column_stack([np.interp(tm[ends], t, cum[:, k]) for k in range(3)])
        theta = at[1:] - at[:-1]
        i0, i1 = ends[:-1], ends[1:]
        m0, m1 = m[i0], m[i1]
        cos_turn = np.einsum("ij,ij->i", m0, m1) / np.maximum(_row_norms(m0) * _row_norms(m1), 1e-300)
        use = (_row_norms(theta) > GYRO_MAG_MIN_ROTATION) & (cos_turn > np.cos(GYRO_MAG_MAX_TURN))
        if np.count_nonzero(use) < GYRO_MAG_MIN_WINDOWS:
            return []
        theta, m_mid, dm = theta[use], 0.5 * (m0[use] + m1[use]), (m1 - m0)[use]
        # Rows of the least-squares system, three per window: [-(theta x m), [theta x]] (k, c).
        a = np.zeros((len(theta), 3, 4))
        a[:, :, 0] = -np.cross(theta, m_mid)
        tx, ty, tz = theta.T
        a[:, 0, 2], a[:, 0, 3] = -tz, ty
        a[:, 1, 1], a[:, 1, 3] = tz, -tx
        a[:, 2, 1], a[:, 2, 2] = -ty, tx
        a, b = a.reshape(-1, 4), dm.reshape(-1)
        x, *_ = np.linalg.lstsq(a, b, rcond=None)
        dof = max(len(b) - 4, 1)
        sigma2 = float(np.sum((b - a @ x) ** 2)) / dof
        try:
            se = float(np.sqrt(sigma2 * np.linalg.inv(a.T @ a)[0, 0]))
        except np.linalg.LinAlgError:
            return []
        k = float(x[0])
        lo, hi = GYRO_SCALE_RANGE
        if k - 3.0 * se <= 0.0:
            # No unit error turns the field against the body or not at all: a scale not clearly
            # positive means the field itself moved (spatial anomalies along the path, a nearby
            # magnet), and says nothing about the gyroscope.
            return []
        if k + 3.0 * se < lo:
            hint = (f"this looks like deg/s (the field turns {k:.3g} times the reported rotation; deg/s read "
                    f"as rad/s gives {RAD_PER_DEG:.3g}): convert to rad/s, e.g. write the CSV header as "
                    f"'gyro_x [deg/s]' to have the reader convert")
        elif k - 3.0 * se > hi:
            hint = (f"the field turns {k:.3g} times the reported rotation: check the gyroscope's unit "
                    f"(rad/s labelled deg/s gives {1.0 / RAD_PER_DEG:.3g}) and scale factor")
        else:
            return []
        # Point at the window with the largest reported rotation.
        w = int(np.argmax(_row_norms(theta)))
        i = int(np.clip(np.searchsorted(t, 0.5 * (tm[i0[use][w]] + tm[i1[use][w]])), 0, len(t) - 1))
        return [
            f"{self.at(i, 'gyro_x..gyro_z')}: the gyroscope's rotation does not match the magnetometer's "
            f"over {len(theta)} windows of {GYRO_MAG_WINDOW_S:g} s (scale {k:.4g} ± {se:.2g}, expected 1 "
            f"for rad/s); {hint}"
        ]

    def mag(self) -> list[str]:
        norm = _row_norms(self.s.data)
        median = float(np.median(norm))
        lo, hi = MAG_NORM_RANGE_UT
        if lo <= median <= hi:
            return []
        i = int(np.argmin(np.abs(norm - median)))
        if MAG_LOOKS_LIKE_GAUSS[0] <= median <= MAG_LOOKS_LIKE_GAUSS[1]:
            hint = "this looks like gauss, expected uT (1 G = 100 uT): header unit [gauss] converts"
        elif MAG_LOOKS_LIKE_NT[0] <= median <= MAG_LOOKS_LIKE_NT[1]:
            hint = "this looks like nT, expected uT (1000 nT = 1 uT): header unit [nT] converts"
        else:
            hint = (
                "check the magnetometer's unit (expected uT; Earth's field is 25-65 uT); a field "
                "normalised to 1 must be scaled by the local field strength"
            )
        return [
            f"{self.at(i, 'mag_x..mag_z')}: median field norm over {len(norm)} samples is "
            f"{median:.6g} (this sample: {norm[i]:.6g}); expected between {lo:g} and {hi:g} uT; "
            f"{hint}"
        ]

    def gps(self) -> list[str]:
        problems = []
        lat, lon = self.s.data[:, 0], self.s.data[:, 1]
        for name, values, lo, hi, hi_open in (
            ("lat", lat, -90.0, 90.0, False),
            ("lon", lon, -180.0, 360.0, True),
        ):
            outside = (values < lo) | ((values >= hi) if hi_open else (values > hi))
            bad = np.flatnonzero(outside)
            if len(bad):
                v = float(values[bad[0]])
                hint = (
                    " (this looks like degrees x 1e7, as integer GPS formats store them: "
                    "divide by 1e7)"
                    if abs(v) > 1e6
                    else ""
                )
                interval = f"[{lo:g}, {hi:g}{')' if hi_open else ']'}"
                problems.append(
                    f"{self.at(bad[0], name)}: {v!r} is outside {interval} degrees "
                    f"({_count(len(bad), 'such sample')}){hint}; expected degrees"
                )
        speed = _row_norms(self.s.data[:, 3:6])
        bad = np.flatnonzero(speed >= GPS_SPEED_MAX)
        if len(bad):
            problems.append(
                f"{self.at(bad[0], 'vel_n..vel_d')}: speed {speed[bad[0]]:.6g} "
                f"({_count(len(bad), 'sample')} at or above {GPS_SPEED_MAX:g}); expected m/s: "
                "check for cm/s, mm/s or km/h and convert"
            )
        return problems

    def quat(self) -> list[str]:
        norm = _row_norms(self.s.data[:, 0:4])
        bad = np.flatnonzero(np.abs(norm - 1.0) > QUAT_NORM_TOL)
        if not len(bad):
            return []
        cols = self.s.columns
        return [
            f"{self.at(bad[0], f'{cols[0]}..{cols[3]}')}: quaternion norm {float(norm[bad[0]])!r} "
            f"({_count(len(bad), 'sample')} off); expected unit quaternions "
            f"(|norm - 1| <= {QUAT_NORM_TOL:g}): "
            f"normalise them where they are produced, or check the column order (w, x, y, z)"
        ]
