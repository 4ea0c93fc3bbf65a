"""The calibration's inputs: CAN frames decoded as the daemon decodes them (:class:`Samples`), then put on
the fit grid, integrated, smoothed and masked (:class:`FitData`, :func:`prepare`), optionally with a
reference grade (the road term known, :class:`Grade`) or a there-and-back drive's road profile as extra
unknowns (:func:`with_road`)."""

from __future__ import annotations

import dataclasses
import functools
import math
from array import array
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
from numpy.typing import NDArray

from slope_daemon.calibration.signal import FloatArray, erode, gaussian, highpass, resample
from slope_daemon.canio.dbc import VehicleDbc, load_vehicle
from slope_daemon.canio.decode import build_decoder
from slope_daemon.canio.logs import ReadStats, read_log, require_frames
from slope_daemon.config import Config
from slope_daemon.errors import CalibrationError
from slope_daemon.pipeline.segments import ClockSegments
from slope_daemon.records import Kind
from slope_daemon.units import G_MPS2

GRID_DT_S = 0.01  # fit grid, s
SMOOTH_SIGMA_S = 0.06  # Gaussian smoothing of both sides, s
V_MIN_MPS = 1.0  # below this the wheel-speed dropout makes dv/dt unreliable
DROPOUT_MARGIN_S = 1.0  # ... and this long around it
STANDSTILL_MARGIN_S = 2.0  # standstill samples count from this long after stopping until this before moving
MIN_FIT_S = 30.0  # fitted samples needed, s
HP_CORNER_HZ = 0.5  # velocity-domain whitening: below this the integrated accelerometer noise dominates
HP_SETTLE_S = 6.0
ROAD_KNOT_M = 25.0  # there-and-back: the road profile's resolution, m
TURN_MARGIN_M = 30.0  # ... and the part around the turn left out, m
MIN_KNOT_SAMPLES = 50  # a road knot needs this many fitted samples near it
REF_GAP_S = 1.0  # a reference grade is interpolated between known rows at most this far apart


@dataclass(frozen=True)
class Grade:
    """A reference road grade on the log's clock: times (s, ascending) and slope (rad, NaN where unknown)."""

    t_s: FloatArray
    slope_rad: FloatArray

    def on(self, t: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
        """The slope at times ``t`` (linear between known rows, 0 elsewhere) and where it is known: between
        two known rows at most :data:`REF_GAP_S` apart (the unknown rows of the reference split it)."""
        rows = np.flatnonzero(np.isfinite(self.slope_rad))
        if rows.size < 2:
            return np.zeros(len(t)), np.zeros(len(t), dtype=bool)
        tk, sk = self.t_s[rows], self.slope_rad[rows]
        j = np.clip(np.searchsorted(tk, t), 1, tk.size - 1) - 1  # the interval tk[j] .. tk[j + 1]
        adjacent = np.diff(rows) == 1  # no unknown row inside the interval
        ok = adjacent[j] & (tk[j + 1] - tk[j] <= REF_GAP_S) & (t >= tk[0]) & (t <= tk[-1])
        return np.where(ok, np.interp(t, tk, sk), 0.0), ok


@dataclass(frozen=True)
class Samples:
    """The inputs as the daemon decodes them (SI, after the config's unit and scale, before calibration),
    each in time order within its segment of the log's clock (:mod:`slope_daemon.pipeline.segments`):
    ``seg_speed``/``seg_accel`` say which (ascending; None: all in one segment)."""

    t_speed_s: FloatArray
    speed_mps: FloatArray
    t_accel_s: FloatArray
    accel_mps2: FloatArray
    frames: int
    drops: Counter[str]
    seg_speed: NDArray[np.int64] | None = None
    seg_accel: NDArray[np.int64] | None = None
    segment_count: int = 1

    def _bounds(self, seg: NDArray[np.int64] | None, n: int) -> NDArray[np.int64]:
        """Index where each segment starts, and the end (``segment_count + 1`` values)."""
        if seg is None:
            return np.array([0, *([n] * self.segment_count)], dtype=np.int64)
        return np.searchsorted(seg, np.arange(self.segment_count + 1)).astype(np.int64)

    def segment(self, k: int) -> Samples:
        """Segment ``k``'s samples alone (``frames`` and ``drops`` stay the whole log's)."""
        bs = self._bounds(self.seg_speed, len(self.t_speed_s))
        ba = self._bounds(self.seg_accel, len(self.t_accel_s))
        vs, va = slice(bs[k], bs[k + 1]), slice(ba[k], ba[k + 1])
        return Samples(self.t_speed_s[vs], self.speed_mps[vs], self.t_accel_s[va], self.accel_mps2[va],
                       self.frames, self.drops)

    def overlaps_s(self) -> FloatArray:
        """Per segment, how long both inputs have samples together (0 when one has fewer than 2), s."""
        bs = self._bounds(self.seg_speed, len(self.t_speed_s))
        ba = self._bounds(self.seg_accel, len(self.t_accel_s))
        ok = (np.diff(bs) >= 2) & (np.diff(ba) >= 2)
        out = np.zeros(self.segment_count)
        if not ok.any():
            return out
        k = np.flatnonzero(ok)
        t0 = np.maximum(self.t_speed_s[bs[k]], self.t_accel_s[ba[k]])
        t1 = np.minimum(self.t_speed_s[bs[k + 1] - 1], self.t_accel_s[ba[k + 1] - 1])
        out[k] = np.maximum(t1 - t0, 0.0)
        return out

    def longest_index(self) -> int:
        """The segment where both inputs overlap longest (the first of equals)."""
        return int(np.argmax(self.overlaps_s()))

    def longest(self) -> Samples:
        """:meth:`longest_index`'s samples: what ``calibrate`` and ``tune`` work on."""
        return self.segment(self.longest_index())


def decode_frames(cfg: Config, frames: Iterable[can.Message], vehicle: VehicleDbc | None = None) -> Samples:
    """Decode ``frames`` exactly as the pipeline does (the decoder's one sample path: same routing, frame
    checks, validity, SNA and plausibility rules, drops counted by reason). Samples are cut into the
    segments of the log's clock (:class:`.segments.ClockSegments`, every frame's time in the log's order)
    and returned in time order within each."""
    if vehicle is None:
        vehicle = load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message])
    decoder = build_decoder(cfg, vehicle)
    out: dict[Kind, tuple[array[float], array[float], array[int]]] = {
        kind: (array("d"), array("d"), array("q")) for kind in (Kind.SPEED, Kind.ACCEL)}
    clock = ClockSegments()
    n = 0
    for msg in frames:
        n += 1
        t = float(msg.timestamp)
        k = clock.see(t)
        routed = decoder.samples(msg)
        if routed is None:
            continue
        for dec in routed:
            if dec.value == dec.value and math.isfinite(t):  # not NaN, and a time that can be ordered
                ts, vs, ks = out[dec.kind]
                ts.append(t)
                vs.append(dec.value)
                ks.append(k)

    def arrays(kind: Kind) -> tuple[FloatArray, FloatArray, NDArray[np.int64]]:
        t_arr, v_arr = np.asarray(out[kind][0], dtype=np.float64), np.asarray(out[kind][1], dtype=np.float64)
        k_arr = np.asarray(out[kind][2], dtype=np.int64)
        order = np.lexsort((t_arr, k_arr))  # by segment, then time (stable)
        return t_arr[order], v_arr[order], k_arr[order]

    (ts_, vs_, ks_), (ta_, va_, ka_) = arrays(Kind.SPEED), arrays(Kind.ACCEL)
    return Samples(ts_, vs_, ta_, va_, n, decoder.drops, ks_, ka_, max(clock.index + 1, 1))


def decode_log(cfg: Config, log_path: Path, channel: str | None) -> Samples:
    """:func:`decode_frames` on a log file read by the daemon's tolerant reader; :class:`LogError` when it
    has no readable frame."""
    read = ReadStats()
    samples = decode_frames(cfg, read_log(log_path, read, channel))
    require_frames(read, log_path, channel)
    return samples


@dataclass(frozen=True)
class FitData:
    """The inputs on the fit grid. Velocity domain: ``v`` (speed) and ``Y`` (the accelerometer integrated
    per segment without holes, ``seg``); acceleration domain: ``y`` (smoothed accelerometer) and ``u``
    (smoothed dv/dt), for the fit quality and the flatness test."""

    t_s: FloatArray
    v: FloatArray
    Y: FloatArray
    seg: NDArray[np.int64]
    tr: FloatArray  # the time ramp (for the offset), high-passed like v and Y
    y: FloatArray
    u: FloatArray
    use: NDArray[np.bool_]  # samples in the fit
    still: NDArray[np.bool_]  # ... of which standstill
    dist: FloatArray  # distance travelled (reported speed integrated), m
    ref_int: FloatArray | None = None  # reference grade: integral of g sin(slope), high-passed like Y ...
    ref_acc: FloatArray | None = None  # ... and g sin(slope) smoothed like y (0 where unknown), m/s^2
    extra: FloatArray | None = None  # more fitted columns (all rows), each with a coefficient of its own
    road: FloatArray | None = None  # there-and-back: road columns (integrated, high-passed; fitted rows)
    road_q: FloatArray | None = None  # ... their orthonormal basis (projected out of every solve)
    road_acc: FloatArray | None = None  # ... and in the acceleration domain (sign * hat basis, all rows)
    # the pitch mode's input when it is not Y: with a reference's road taken off Y, still the whole
    # accelerometer (the body pitches with the load transfer of a + g sin(slope), :meth:`.model.h_a`)
    Y_pitch: FloatArray | None = None

    @property
    def pitch_input(self) -> FloatArray:
        """What drives the pitch mode in the velocity domain: the integrated specific force."""
        return self.Y if self.Y_pitch is None else self.Y_pitch


def prepare(samples: Samples, grade: Grade | None = None) -> FitData:
    """Resample both inputs to the fit grid, integrate and smooth them, and choose the samples to fit: of a
    log whose clock steps or pauses, the longest segment (:meth:`Samples.longest`), so the grid is as long
    as that stretch of driving, never the span of the timestamps. With a reference ``grade``, only where it
    is known, and its road term as ``ref_int``/``ref_acc``.

    The grid is cut into pieces (``seg``) at the start of every stretch without holes (of the accelerometer
    or the reference): the integral and the high-pass restart there, and the first :data:`HP_SETTLE_S` of
    each piece is not fitted."""
    where = (f" in the longest of its {samples.segment_count} clock segments" if samples.segment_count > 1
             else "")
    samples = samples.longest()
    if len(samples.t_speed_s) < 2 or len(samples.t_accel_s) < 2:
        raise CalibrationError(f"too short: fewer than 2 speed or accelerometer samples{where}")
    t0 = max(samples.t_speed_s[0], samples.t_accel_s[0])
    t1 = min(samples.t_speed_s[-1], samples.t_accel_s[-1])
    if t1 - t0 < MIN_FIT_S:
        raise CalibrationError(f"too short: {max(t1 - t0, 0.0):.1f} s with both inputs{where}, "
                               f"need {MIN_FIT_S:.0f} s")
    t = t0 + np.arange(int((t1 - t0) / GRID_DT_S) + 1) * GRID_DT_S
    a, ok_a = resample(t, samples.t_accel_s, samples.accel_mps2)
    v, ok_v = resample(t, samples.t_speed_s, samples.speed_mps)
    slope, ok_r = grade.on(t) if grade is not None else (np.zeros(len(t)), np.ones(len(t), dtype=bool))
    whole = ok_a & ok_r
    seg = np.cumsum(np.concatenate(([0], (whole[1:] & ~whole[:-1]).astype(np.int64))))
    g, dg = gaussian(SMOOTH_SIGMA_S, GRID_DT_S), gaussian(SMOOTH_SIGMA_S, GRID_DT_S, derivative=True)

    def integral(x: FloatArray, ok: NDArray[np.bool_]) -> FloatArray:  # per piece, holes counted as 0
        out = np.empty_like(x)
        for k in np.unique(seg):
            sel = seg == k
            out[sel] = np.cumsum(np.where(ok[sel], x[sel], 0.0)) * GRID_DT_S
        return out

    Y = integral(a, ok_a)  # Y = integral of a_meas dt
    y = np.convolve(a, g, mode="same")  # G * a_meas
    u = np.convolve(v, dg, mode="same")  # G' * v = G * dv/dt
    half = len(g) // 2
    ok = erode(ok_a & ok_v & ok_r, half)
    ok[:half] = ok[len(ok) - half:] = False
    moving = erode(v >= V_MIN_MPS, round(DROPOUT_MARGIN_S / GRID_DT_S))
    still = erode(v <= 0.0, round(STANDSTILL_MARGIN_S / GRID_DT_S))
    settled = np.ones(len(t), dtype=bool)
    for k in np.unique(seg):  # the high-pass's start transient
        first = int(np.argmax(seg == k))
        settled[first: first + round(HP_SETTLE_S / GRID_DT_S)] = False
    hp = functools.partial(highpass, seg=seg, corner_hz=HP_CORNER_HZ, dt_s=GRID_DT_S)
    dist = np.cumsum(np.maximum(v, 0.0)) * GRID_DT_S
    ref_int = ref_acc = None
    if grade is not None:
        road = G_MPS2 * np.sin(slope)
        ref_int, ref_acc = hp(integral(road, ok_r)), np.convolve(road, g, mode="same")
    return FitData(t, hp(v), hp(Y), seg, hp(t - t0), y, u, ok & settled & (moving | still), ok & still, dist,
                   ref_int, ref_acc)


def with_road(data: FitData) -> FitData:
    """Add the road of a there-and-back drive as unknowns: the slope at position ``p`` (from the start, hat
    functions every :data:`ROAD_KNOT_M`) is seen as ``+slope(p)`` going out and ``-slope(p)`` coming back,
    the turn being half the distance; the turn itself (+-:data:`TURN_MARGIN_M`) is left out."""
    half = 0.5 * float(data.dist[-1])
    out = data.dist <= half
    pos = np.where(out, data.dist, 2.0 * half - data.dist)
    knots = np.linspace(0.0, half, max(2, round(half / ROAD_KNOT_M) + 1))
    step = knots[1] - knots[0]
    hats = np.clip(1.0 - np.abs(pos[:, None] - knots[None, :]) / step, 0.0, None)
    acc = hats * np.where(out, 1.0, -1.0)[:, None]
    use = data.use & (np.abs(data.dist - half) > TURN_MARGIN_M)
    acc = acc[:, np.sum(hats[use] > 0.5, axis=0) >= MIN_KNOT_SAMPLES]  # knots the fitted samples pin
    cols = np.column_stack([highpass(np.cumsum(acc[:, j]) * GRID_DT_S, data.seg, HP_CORNER_HZ, GRID_DT_S)
                            for j in range(acc.shape[1])])[use]
    q, _ = np.linalg.qr(cols)
    return dataclasses.replace(data, use=use, road=cols, road_q=q, road_acc=acc)


def looks_there_and_back(data: FitData) -> bool:
    """A stop within :data:`TURN_MARGIN_M` of half the distance (where a there-and-back drive turns)."""
    near = np.abs(data.dist - 0.5 * float(data.dist[-1])) <= TURN_MARGIN_M
    return bool(np.any(data.still & near))
