"""Input pre-processing: the paper's first-order low-pass (eq. 5), an O(1) rolling variance (eq. 8), the
measured sample period of an input (:class:`SamplePeriod`), the measured resolution of a quantised input
(:class:`Resolution`) and the body-pitch mode (:class:`PitchModel`).

Both are plain-Python scalar recursions (one float in, one float out): on 3-element state a numpy call costs
more than the arithmetic, and these run once per sample.

:class:`RollingVariance` is the paper's ``D(.)``: the population variance (``np.var``, ``ddof=0``) of the
last ``n`` samples, or of all samples so far while fewer than ``n`` have arrived. It keeps a ring buffer and
updates the mean and the sum of squared deviations with Welford's add/remove recursion, which works on
differences and so does not lose precision to a large common offset (30 m/s of speed with millimetre-per-
second noise). Rounding errors of any recursion still random-walk over millions of samples, so every ``n``
samples the two sums are recomputed exactly from the buffer (two-pass): amortised O(1) per sample, and the
error is bounded for ever.
"""

from __future__ import annotations

import math


class LowPass:
    """First-order low-pass, the paper's eq. 5: ``y_k = alpha * x_k + (1 - alpha) * y_{k-1}``.

    ``alpha`` in (0, 1]; 1 passes the input through. The first sample initialises the output (no start-up
    transient from 0). Non-finite inputs are ignored (the previous output is held).
    """

    __slots__ = ("_started", "alpha", "y")

    def __init__(self, alpha: float) -> None:
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"low-pass alpha must be in (0, 1], got {alpha!r}")
        self.alpha = alpha
        self.y = 0.0
        self._started = False

    def step(self, x: float) -> float:
        """Feed one raw sample, return the filtered value."""
        if not math.isfinite(x):
            return self.y
        if self._started:
            self.y += self.alpha * (x - self.y)  # y_k = alpha*x_k + (1-alpha)*y_{k-1}
        else:
            self.y = x
            self._started = True
        return self.y

    def reset(self) -> None:
        self.y = 0.0
        self._started = False


def samples_in(window_s: float, period_s: float) -> int:
    """A window in seconds as a count of samples of the period ``period_s`` (at least 1)."""
    n = int(window_s / period_s + 0.5)
    return n if n > 1 else 1


class RollingVariance:
    """Population variance of the last ``n`` samples (all samples while fewer than ``n``), O(1) per sample.

    Non-finite samples are ignored. :attr:`var` is 0.0 before two samples have arrived.
    """

    __slots__ = ("_buf", "_head", "_m2", "_since_sync", "count", "mean", "n")

    def __init__(self, n: int) -> None:
        if n < 1:
            raise ValueError(f"rolling-variance window must be >= 1 sample, got {n!r}")
        self.n = n
        self._buf = [0.0] * n
        self.reset()

    def resize(self, n: int) -> None:
        """Make the window ``n`` samples long; a new length empties it (a window in seconds of a stream
        whose measured sample period changed)."""
        if n != self.n:
            if n < 1:
                raise ValueError(f"rolling-variance window must be >= 1 sample, got {n!r}")
            self.n = n
            self._buf = [0.0] * n
            self.reset()

    def reset(self) -> None:
        self.count = 0  # samples in the window, <= n
        self.mean = 0.0  # mean of the window
        self._m2 = 0.0  # sum of squared deviations from the mean
        self._head = 0  # ring-buffer slot of the next sample (= of the oldest one once full)
        self._since_sync = 0

    @property
    def var(self) -> float:
        """The window's population variance (``np.var`` of the window)."""
        return self._m2 / self.count if self.count > 1 else 0.0

    def push(self, x: float) -> float:
        """Add one sample (dropping the oldest once the window is full) and return the variance."""
        if not math.isfinite(x):
            return self.var
        buf = self._buf
        head = self._head
        if self.count < self.n:  # growing window: Welford add
            self.count += 1
            d = x - self.mean
            self.mean += d / self.count
            self._m2 += d * (x - self.mean)
        else:  # full window: replace the oldest sample x_o by x in one step
            x_o = buf[head]
            mean_o = self.mean
            self.mean = mean_o + (x - x_o) / self.n
            self._m2 += (x - x_o) * (x - self.mean + x_o - mean_o)
        buf[head] = x
        head += 1
        self._head = 0 if head == self.n else head
        self._since_sync += 1
        if self._since_sync >= self.n:
            self._resync()
        elif self._m2 < 0.0:  # rounding can push a near-zero sum below 0
            self._m2 = 0.0
        return self.var

    def _resync(self) -> None:
        """Recompute mean and sum of squares exactly (two-pass) from the window: bounds rounding drift."""
        window = self._buf if self.count == self.n else self._buf[: self.count]
        mean = math.fsum(window) / self.count
        self.mean = mean
        self._m2 = math.fsum((v - mean) * (v - mean) for v in window)
        self._since_sync = 0


class SamplePeriod:
    """The measured sample period of one input (s), from blocks of its frames.

    The caller counts frames and hands over, every block, the block's time span and its number of intervals
    (:meth:`push_block`): the block's mean interval needs no per-frame work, and frames stamped in pairs
    (intervals 0 and 2T) still give ``T``. The first block sets :attr:`period_s` (``nominal_s`` until
    then); later ones are averaged over about ``memory`` blocks, each moving it by at most
    ``1/memory`` of half the period, so a block with a hole (lost frames) cannot throw it. A block whose
    span is not positive (time went back) or whose mean interval exceeds ``max_interval_s`` is ignored.
    ``FAR_BLOCKS`` blocks in a row that all differ from it by more than ``FAR`` (the same side) are a new
    rate (another ECU, a replay at another speed, a clock that runs differently): the period starts over
    from the latest block, instead of creeping there by 2 % a block.
    """

    FAR = 0.25
    FAR_BLOCKS = 3
    __slots__ = ("_blocks", "_far", "max_interval_s", "memory", "nominal_s", "period_s")

    def __init__(self, nominal_s: float, max_interval_s: float, memory: int = 25) -> None:
        self.nominal_s = nominal_s
        self.max_interval_s = max_interval_s
        self.memory = memory
        self._blocks = 0
        self._far = 0  # blocks in a row beyond FAR of the period (signed: + longer, - shorter)
        self.period_s = nominal_s

    def push_block(self, span_s: float, intervals: int) -> float:
        """Add a block of ``intervals`` frame intervals spanning ``span_s``; return :attr:`period_s`."""
        mean = span_s / intervals
        if not 0.0 < mean <= self.max_interval_s:
            return self.period_s
        n = self._blocks + 1
        p = self.period_s
        if n > 1:  # a new rate? FAR_BLOCKS blocks in a row beyond FAR, on the same side
            side = 1 if mean > p * (1.0 + self.FAR) else (-1 if mean < p * (1.0 - self.FAR) else 0)
            far = self._far
            self._far = far + side if side and (far == 0 or (far > 0) == (side > 0)) else side
            if abs(self._far) >= self.FAR_BLOCKS:
                n, self._far = 1, 0
        self._blocks = n
        if n == 1:
            self.period_s = mean
        else:
            d = mean - p
            lim = 0.5 * p
            d = lim if d > lim else (-lim if d < -lim else d)  # one odd block moves it little
            self.period_s = p + d / (n if n < self.memory else self.memory)
        return self.period_s

    def reset(self) -> None:
        self._blocks = 0
        self._far = 0
        self.period_s = self.nominal_s


class FramePeriod:
    """An input stream's frames, counted into its :class:`SamplePeriod` (:attr:`period`) per block of
    ``block`` intervals (the first frame only starts a block). A frame with the stamp and the value of the
    one before is the same frame again (a duplicated stream, a logger's echo) and is not counted: it would
    halve the period. Frames stamped in pairs with their own values (USB adapters: intervals 0 and 2T)
    count, and give T. A flagged frame (no value: NaN) always counts: it is a frame of the stream."""

    __slots__ = ("block", "n", "period", "t_block", "t_last", "v_last")

    def __init__(self, period: SamplePeriod, block: int) -> None:
        self.period = period
        self.block = block
        self.t_block: float = math.nan
        self.n: int = block - 1
        self.t_last: float = math.nan
        self.v_last: float = math.nan
        self.reset()

    def frame(self, t_s: float, value: float = math.nan) -> bool:
        """Count a frame at ``t_s``; True when it ended a measured block (``period.period_s`` may move)."""
        if t_s == self.t_last and value == self.v_last:
            return False
        self.t_last, self.v_last = t_s, value
        n = self.n + 1
        if n < self.block:
            self.n = n
            return False
        t_block = self.t_block
        self.t_block = t_s
        self.n = 0
        if t_block != t_block:  # the stream's first frame: it starts the first block
            return False
        self.period.push_block(t_s - t_block, n)
        return True

    def reset(self) -> None:
        """Forget the frames (and the measured period)."""
        self.period.reset()
        self.t_block = math.nan  # start of the current block (NaN: none yet) ...
        self.n = self.block - 1  # ... and its frames since (the first frame starts a block)
        self.t_last = math.nan  # the latest frame counted: its stamp and value
        self.v_last = math.nan


class Resolution:
    """The resolution of a quantised signal, measured on line: the smallest step between two consecutive
    readings (steps under ``tol`` are equal readings). Every reading of a quantised signal lies on its grid,
    so every difference is a whole number of steps, and the smallest one seen is the step once the signal
    has moved by one. :meth:`push` returns the quantisation's variance ``step^2 / 12`` (0 until a step is
    seen, and for a fine or continuous signal about nothing).
    """

    __slots__ = ("_prev", "step", "tol", "var")

    def __init__(self, tol: float = 1e-9) -> None:
        self.tol = tol
        self.step = math.inf
        self.var = 0.0
        self._prev = math.nan

    def push(self, x: float) -> float:
        """Add one (finite) reading; return the quantisation variance."""
        d = x - self._prev
        d = d if d >= 0.0 else -d  # a NaN previous reading (the first one) gives NaN: no step
        self._prev = x
        if self.tol < d < self.step:
            self.step = d
            self.var = d * d / 12.0
        return self.var


PITCH_MAX_DT_S = 0.05  # a longer step is cut to this: a gap cannot make the pitch integration unstable


class PitchModel:
    """Body pitch from longitudinal acceleration: the calibrated suspension model, in radians nose-up.

    ``theta'' + 2*zeta*w*theta' + w^2*theta = w^2 * k * a`` with ``w = 2*pi*freq_hz``: a damped 1-2 Hz mode
    that settles at ``k * a`` (``k`` = ``pitch_gain_rad_per_mps2``). ``freq_hz = 0`` means a static pitch
    ``theta = k * a``.

    :meth:`step` is the ONE discretisation of the mode, used per sample by the estimator and on a grid by
    the calibration and the smoother (:func:`.signal.pitch_mode`): semi-implicit (symplectic) Euler,
    rate first, ``rate += dt (w^2 (k a - theta) - 2 zeta w rate)``, then ``theta += dt rate``, with ``dt``
    clamped to ``[0, PITCH_MAX_DT_S]`` so that a gap cannot make it unstable (stable for ``w dt < 2``;
    ``w dt`` ~ 0.1 for a 1.5 Hz mode at 100 Hz).
    """

    __slots__ = ("_c", "_rate", "_w2", "gain", "omega", "theta", "zeta")

    def __init__(self, gain_rad_per_mps2: float, freq_hz: float, damping: float) -> None:
        self.gain = gain_rad_per_mps2
        self.omega = 2.0 * math.pi * freq_hz
        self.zeta = damping
        self._c = 2.0 * damping * self.omega
        self._w2 = self.omega * self.omega
        self.theta = 0.0  # pitch, rad
        self._rate = 0.0  # pitch rate, rad/s

    def step(self, dt_s: float, accel_mps2: float) -> float:
        """Advance by ``dt_s`` with the vehicle acceleration ``accel_mps2``; return the pitch (rad)."""
        if self.omega <= 0.0:
            self.theta = self.gain * accel_mps2
            return self.theta
        dt = PITCH_MAX_DT_S if dt_s > PITCH_MAX_DT_S else (dt_s if dt_s > 0.0 else 0.0)
        self._rate += dt * (self._w2 * (self.gain * accel_mps2 - self.theta) - self._c * self._rate)
        self.theta += dt * self._rate
        return self.theta

    def reset(self, accel_mps2: float = 0.0) -> None:
        """Settle at the steady pitch of ``accel_mps2``."""
        self.theta = self.gain * accel_mps2
        self._rate = 0.0
