"""What a calibration fit found (:class:`CalibrationFit`): the fitted car with each parameter's 1-sigma,
the fit's quality and the road's share of its residual, as a report and as a :class:`CalibrationConfig`."""

from __future__ import annotations

import math
from dataclasses import dataclass

from slope_daemon.calibration.solver import DELAY_EDGE_S, DELAY_RANGE_S
from slope_daemon.calibration.uncertainty import SlowResidual
from slope_daemon.config import CalibrationConfig
from slope_daemon.units import G_MPS2

FLAT_LIMIT_MPS2 = 0.03  # a slow residual above this RMS (0.18 deg) is a road slope the fit does not explain
# a calibration whose offset is no better known than an uncalibrated car's (the config's default sigma,
# offsets of 0.05-0.15 m/s^2) is useless: refused
USELESS_OFFSET_SIGMA_MPS2 = CalibrationConfig().accel_offset_sigma_mps2


def _deg(mps2: float) -> float:
    """An accelerometer offset as the slope it reads as, deg."""
    return math.degrees(mps2 / G_MPS2)


def road_scale(road_gain: float, pitch_gain_rad_per_mps2: float) -> float:
    """The scale that takes a road gain ``gamma`` out of an accelerometer reading
    ``(1 + g K) a + (1 + g K + gamma) g sin(grade)``: ``(1 + g K) / (1 + g K + gamma)``. With both inputs and
    the offset multiplied by it, the estimator's model ``(1 + g K H) (a + g sin(grade)) + b`` holds exactly
    (its ``a`` from the speed scaled alike)."""
    lift = 1.0 + G_MPS2 * pitch_gain_rad_per_mps2
    return lift / (lift + road_gain)


@dataclass(frozen=True)
class CalibrationFit:
    """The fitted car, how well the data supports it, and the 1-sigma of each fitted parameter (NaN: not
    fitted)."""

    accel_offset_mps2: float
    accel_offset_sigma_mps2: float  # its 1-sigma: the fit's, or what the road leaves if that is larger
    pitch_gain_rad_per_mps2: float
    pitch_freq_hz: float
    pitch_damping: float
    accel_sign: float
    speed_scale: float
    speed_delay_s: float
    residual_rms_mps2: float
    r2: float
    excitation_mps2: tuple[float, float]  # 1st and 99th percentile of the fitted accelerations
    samples: int
    fit_s: float  # fitted time (moving + standstill), s
    still_s: float
    flat_rms_mps2: float  # RMS of the residual's slow part
    problems: tuple[str, ...]  # why the data cannot support it (empty: it can)
    road_max_deg: float = math.nan  # there-and-back: the steepest fitted road slope (NaN: not fitted)
    fit_offset_sigma_mps2: float = math.nan  # the least-squares 1-sigma alone (residual correlation)
    pitch_gain_sigma: float = math.nan  # rad per m/s^2
    pitch_freq_sigma_hz: float = math.nan
    pitch_damping_sigma: float = math.nan
    speed_delay_sigma_s: float = math.nan
    dynamics: bool = True  # the pitch mode's frequency and damping fitted (False: static pitch kept)
    dynamic_freq_hz: tuple[float, float] = (math.nan, math.nan)  # what the mode's fit gave: f, its sigma
    # reference: the accelerometer's extra gain on g sin(grade), beyond the body's pitch under the load
    # transfer (g K, in the estimator's model; NaN: none)
    road_gain: float = math.nan
    road_gain_sigma: float = math.nan
    road_gain_applied: bool = False  # the gain is written (the inputs' scales divided by 1 + road_gain)
    slow: SlowResidual | None = None  # the slow residual's parts (None: a there-and-back fit)
    mode: str = "flat"  # "flat" (road assumed flat), "reference" (a reference grade), "there-and-back"

    @property
    def accel_scale_factor(self) -> float:
        """What the accelerometer's configured scale is multiplied by when the road gain is applied (else 1):
        :func:`road_scale`."""
        return road_scale(self.road_gain, self.pitch_gain_rad_per_mps2) if self.road_gain_applied else 1.0

    def calibration(self) -> CalibrationConfig:
        k = self.accel_scale_factor
        return CalibrationConfig(
            accel_offset_mps2=round(float(self.accel_offset_mps2 * k), 5),
            accel_offset_sigma_mps2=round(float(self.accel_offset_sigma_mps2 * k), 5),
            pitch_gain_rad_per_mps2=round(float(self.pitch_gain_rad_per_mps2), 7),
            pitch_freq_hz=round(float(self.pitch_freq_hz), 3),
            pitch_damping=round(float(self.pitch_damping), 3),
            accel_sign=float(self.accel_sign), speed_scale=round(float(self.speed_scale * k), 5))

    def _lag_text(self) -> str:
        d = self.speed_delay_s
        where = ("behind the accelerometer" if d >= 0.0 else
                 "(the speed ahead: the accelerometer is the later one)")
        text = f"{1000 * d:+.0f} +- {1000 * self.speed_delay_sigma_s:.0f} ms {where}"
        lo, hi = DELAY_RANGE_S
        if min(d - lo, hi - d) < DELAY_EDGE_S:  # the search does not see beyond its ends, and stops short
            text += (f"; within {1000 * DELAY_EDGE_S:.0f} ms of the end of the searched {1000 * lo:+.0f} .. "
                     f"{1000 * hi:+.0f} ms: the lag may be beyond")
        return text

    def _road_rows(self) -> list[tuple[str, str]]:
        if self.mode == "there-and-back":
            return [("road", f"there-and-back, cancelled (fitted slopes up to {self.road_max_deg:.2f} deg)")]
        slow = self.slow
        what = "the reference's error and the model's" if self.mode == "reference" else "the road"
        rows = [("road", "a reference grade (its term known)" if self.mode == "reference" else
                 "assumed flat; what it does not explain widens the offset's sigma")]
        if slow is not None:
            share = slow.road_mps2**2 / slow.rms_mps2**2 if slow.rms_mps2 > 0.0 else 0.0
            rows.append(("slow residual",
                         f"{slow.rms_mps2:.4f} m/s^2 RMS ({_deg(slow.rms_mps2):.2f} deg) over 4 s: noise "
                         f"{slow.noise_mps2:.4f}, {what} {slow.road_mps2:.4f} ({_deg(slow.road_mps2):.2f} "
                         f"deg, {100 * share:.0f} % of its variance), {slow.stretches:.0f} independent "
                         f"stretches -> +-{slow.offset_sigma_mps2:.4f} m/s^2 in the offset"))
        if self.mode == "reference" and self.road_gain == self.road_gain:
            what = (f"applied: [accel] scale and speed_scale written times {self.accel_scale_factor:.4f}, "
                    "the offset with them" if self.road_gain_applied else
                    "not applied: not determined, or larger than a body's pitch explains")
            rows.append(("road gain", f"{self.road_gain:+.3f} +- {self.road_gain_sigma:.3f} (the "
                                      "accelerometer reads (1 + this) g sin(grade) beyond the body's pitch "
                                      "under the climb's load transfer: a suspension that pitches otherwise "
                                      f"under a climb, or the reference's scale; {what})"))
        return rows

    def format(self) -> str:
        lo, hi = self.excitation_mps2
        off, sig = self.accel_offset_mps2, self.accel_offset_sigma_mps2
        fit_sig = (f"; the fit alone +-{self.fit_offset_sigma_mps2:.4f}"
                   if self.fit_offset_sigma_mps2 == self.fit_offset_sigma_mps2 else "")
        f_dyn, f_sig = self.dynamic_freq_hz
        mode = (f"{self.pitch_freq_hz:.2f} +- {self.pitch_freq_sigma_hz:.2f} Hz, damping "
                f"{self.pitch_damping:.2f} +- {self.pitch_damping_sigma:.2f}" if self.dynamics else
                f"static, the default (the data do not determine a mode: {f_dyn:.2f} +- {f_sig:.2f} Hz)")
        rows = [
            ("accelerometer sign", "reversed (-1)" if self.accel_sign < 0 else "as configured (+1)"),
            ("mounting offset", f"{off:+.4f} +- {sig:.4f} m/s^2 ({_deg(off):+.3f} +- {_deg(sig):.3f} deg of "
                                f"slope, 1 sigma{fit_sig})"),
            ("pitch gain", f"{math.degrees(self.pitch_gain_rad_per_mps2):.3f} +- "
                           f"{math.degrees(self.pitch_gain_sigma):.3f} deg per m/s^2"),
            ("pitch mode", mode),
            ("speed scale", f"{self.speed_scale * self.accel_scale_factor:.4f} (written with the road gain)"
             if self.road_gain_applied else
             f"{self.speed_scale:.4f} (kept: not separable from the pitch gain without a distance reference; "
             "the gain includes the tyre error)"),
            ("speed lag", self._lag_text()),
            ("residual RMS", f"{self.residual_rms_mps2:.4f} m/s^2"),
            ("R^2", f"{self.r2:.5f}"),
            ("excitation", f"{lo:+.2f} .. {hi:+.2f} m/s^2 (1st..99th percentile)"),
            ("samples", f"{self.samples} ({self.fit_s:.0f} s, of which {self.still_s:.0f} s standing)"),
            *self._road_rows(),
        ]
        width = max(len(r[0]) for r in rows)
        return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)
