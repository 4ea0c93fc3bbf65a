"""Coverage-guided fuzz target (atheris) for the decode path: bytes -> frames -> pipeline -> estimates.

Each input is a short session: a profile, then frames built from the fuzzer's bytes (one of our IDs or an
alias, extended flag, remote/FD/error flags, any length up to 64, any payload, a timestamp that moves by a
fuzzed amount, jumps included) fed to ``Pipeline.on_message`` with a ``now_s`` (error frames through the bus
adapter), with timer slots served at ``next_deadline`` in between; or a line for the candump / GVRET log
parsers. The target fails on any exception and on a non-finite slope, sigma or grade. Run it with
``tests/fuzz/run`` (bounded time); :func:`one_input` is also called by ``test_fuzz_decode_smoke.py`` on
seeded inputs without atheris.
"""

from __future__ import annotations

import math
import sys

import can

from slope_daemon.canio.bus import bus_event
from slope_daemon.canio.logs import _parse_candump, _parse_gvret
from slope_daemon.config import Config, load_config
from slope_daemon.estimation.factory import make_estimator
from slope_daemon.pipeline.core import Pipeline, build_pipeline
from slope_daemon.records import Estimate

PROFILES = ("default", "paper", "paper-fixed")
IDS = (0x130, 0x1A4, 0x130, 0x1A4, 0x3F0, 0x040, 0x100)
LENGTHS = (8, 8, 8, 0, 1, 2, 3, 4, 5, 6, 7, 12, 16, 20, 24, 32, 48, 64)
MOVES_S = (0.001, 0.01, 0.0, -0.05, -0.3, 0.5, -0.5, 3600.0, -3600.0, 120.0, math.nan, math.inf)
_PIPELINES: dict[str, Pipeline] = {}
_CONFIGS: dict[str, Config] = {}


class Provider:
    """The subset of ``atheris.FuzzedDataProvider`` the target uses, on plain bytes (no atheris needed)."""

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 0

    def byte(self) -> int:
        if self.pos >= len(self.data):
            return 0
        self.pos += 1
        return self.data[self.pos - 1]

    def take(self, n: int) -> bytes:
        out = self.data[self.pos:self.pos + n]
        self.pos += len(out)
        return out.ljust(n, b"\0")

    def left(self) -> int:
        return len(self.data) - self.pos


def _pipeline(profile: str) -> Pipeline:
    """A fresh pipeline and estimator on a decoder resolved once (the DBC is parsed once per profile)."""
    if profile not in _PIPELINES:
        _CONFIGS[profile] = load_config(None, overrides={"filter": {"profile": profile}})
        _PIPELINES[profile] = build_pipeline(_CONFIGS[profile])
    cfg, base = _CONFIGS[profile], _PIPELINES[profile]
    return Pipeline(base.decoder, make_estimator(cfg.filter, cfg.calibration), base.output_period_s)


def _check(e: Estimate | None) -> None:
    if e is None:
        return
    if not (math.isfinite(e.slope_rad) and math.isfinite(e.sigma_rad) and math.isfinite(e.grade_pct)):
        raise AssertionError(f"non-finite output {e}")


def _frames(fdp: Provider) -> None:
    p = _pipeline(PROFILES[fdp.byte() % 3])
    t = 1.765e9
    now = t
    while fdp.left() > 0:
        head = fdp.byte()
        move = MOVES_S[fdp.byte() % len(MOVES_S)]
        t = t + move if math.isfinite(move) else t
        stamp = t if math.isfinite(move) else move
        now = max(now, t) if math.isfinite(t) else now
        if p.next_deadline() <= now:  # as the service: one timer slot at the present, missed ones skipped
            _check(p.on_timer(now).estimate)
        n = LENGTHS[fdp.byte() % len(LENGTHS)]
        fid = IDS[head % len(IDS)]
        msg = can.Message(timestamp=stamp, arbitration_id=fid, is_extended_id=bool(head & 0x08),
                          is_remote_frame=bool(head & 0x10), is_fd=bool(head & 0x20),
                          is_error_frame=bool(head & 0x40) and not head & 0x80, data=fdp.take(n), check=False)
        if msg.is_error_frame:  # as the service: through the bus adapter
            p.on_bus_event(bus_event(msg))
        else:
            _check(p.on_message(msg, now + (fdp.byte() % 4) * 0.1).estimate)


def _lines(fdp: Provider) -> None:
    text = fdp.take(fdp.left()).decode("utf-8", errors="replace")
    for line in text.splitlines():
        for parse in (_parse_candump, _parse_gvret):
            msg = parse(line)
            if msg is not None and not 0 <= len(msg.data) <= 64:
                raise AssertionError(f"{parse.__name__} gave {len(msg.data)} bytes from {line!r}")


def one_input(data: bytes) -> None:
    fdp = Provider(data)
    if fdp.byte() & 1:
        _frames(fdp)
    else:
        _lines(fdp)


def main() -> None:
    import atheris  # type: ignore[import-untyped,import-not-found,unused-ignore]

    atheris.instrument_all()  # coverage feedback from everything imported (slope_daemon, python-can, numpy)
    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
