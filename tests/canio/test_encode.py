"""encode.py: struct packing agrees with cantools on the shipped DBC; counter, CRC, saturation, SNA."""

from __future__ import annotations

import math
import random

import cantools
import pytest
from cantools.database.can import Database

from slope_daemon.canio.encode import (
    DEFAULT_FRAME_ID,
    OUTPUT_MESSAGE,
    Encoder,
    FrameChecker,
    crc8_j1850,
    decode_frame,
    load_output_db,
    shipped_dbc_path,
)
from slope_daemon.errors import ConfigError, DbcError
from slope_daemon.records import Estimate, Status


def est(slope_deg: float = 2.0, sigma_deg: float = 0.1, status: Status = Status.VALID) -> Estimate:
    return Estimate(1.0, math.radians(slope_deg), math.radians(sigma_deg), status, 10.0, 0.3)


def test_dbc_loads_strict_with_the_contract_values() -> None:
    db = cantools.database.load_file(str(shipped_dbc_path()), strict=True)
    assert isinstance(db, Database)
    msg = db.get_message_by_name(OUTPUT_MESSAGE)
    assert msg.frame_id == DEFAULT_FRAME_ID == 0x3F0
    assert msg.length == 8
    assert msg.cycle_time == 10
    assert msg.senders == ["SLOPE_GW"]
    choices = msg.get_signal_by_name("SlopeStatus").choices
    assert choices is not None
    assert {int(k): str(v) for k, v in choices.items()} == {s.value: s.word for s in Status}
    comment = msg.get_signal_by_name("SlopeCrc").comment
    assert comment is not None and "0x1D" in comment


def test_crc8_j1850_check_value() -> None:
    assert crc8_j1850(b"123456789") == 0x4B
    assert crc8_j1850(b"") == 0x00  # 0xFF init xor 0xFF out


def test_struct_packing_matches_cantools() -> None:
    rng = random.Random(3)
    enc = Encoder()
    db = load_output_db()
    msg = db.get_message_by_name(OUTPUT_MESSAGE)
    for i in range(500):
        slope = rng.uniform(-30.0, 30.0)
        sigma = rng.uniform(0.0, 5.0)
        status = Status(rng.randrange(5))
        data = enc.pack(est(slope, sigma, status))
        d = msg.decode(data, decode_choices=False)
        assert isinstance(d, dict)  # a plain message, not a container
        assert d["SlopeAngle"] == pytest.approx(slope, abs=0.005 + 1e-9)
        assert d["RoadGrade"] == pytest.approx(100 * math.tan(math.radians(slope)), abs=0.005 + 1e-9)
        assert d["SlopeSigma"] == pytest.approx(sigma, abs=0.01 + 1e-9)
        assert d["SlopeStatus"] == status
        assert d["SlopeCounter"] == i % 16
        assert d["SlopeReserved"] == 0
        assert d["SlopeCrc"] == crc8_j1850(data[:7])
        again = dict(d)
        assert msg.encode(again, scaling=True, strict=False) == data


def test_counter_wraps_and_checker_sees_sequence() -> None:
    enc = Encoder()
    checker = FrameChecker()
    frames = [checker.check(enc.pack(est())) for _ in range(40)]
    assert [f.counter for f in frames[:18]] == [*range(16), 0, 1]
    assert frames[0].lost is None
    assert all(f.lost == 0 and f.crc_ok and f.usable for f in frames[1:])
    enc.pack(est())  # one frame lost
    f = checker.check(enc.pack(est()))
    assert f.lost == 1 and not f.usable and checker.lost_frames == 1
    data = enc.pack(est())
    checker.check(data)
    checker.check(data)
    assert checker.repeated == 1


def test_corrupted_frame_fails_crc() -> None:
    data = bytearray(Encoder().pack(est()))
    data[0] ^= 0x01
    f = FrameChecker().check(bytes(data))
    assert not f.crc_ok and not f.usable


def test_saturation() -> None:
    enc = Encoder()
    f = decode_frame(enc.pack(est(slope_deg=120.0, sigma_deg=50.0)))
    assert f.slope_deg == pytest.approx(90.0) and f.sigma_deg == pytest.approx(5.08)
    f = decode_frame(enc.pack(Estimate(0.0, math.radians(95.0), math.inf, Status.VALID, 0.0, 0.0)))
    assert f.slope_deg == pytest.approx(90.0)
    assert f.grade_pct == pytest.approx(-327.67)  # tan(95 deg) < 0
    assert f.sigma_deg == pytest.approx(5.08)
    f = decode_frame(enc.pack(Estimate(0.0, math.radians(89.99), -1.0, Status.VALID, 0.0, 0.0)))
    assert f.grade_pct == pytest.approx(327.67)
    assert f.sigma_deg == 0.0
    f = decode_frame(enc.pack(Estimate(0.0, -math.radians(300.0), 1e300, Status.DEGRADED, 0.0, 0.0)))
    assert f.slope_deg == pytest.approx(-90.0) and f.sigma_deg == pytest.approx(5.08)
    assert f.status == Status.DEGRADED


@pytest.mark.parametrize("slope,sigma",
                         [(math.nan, 0.01), (math.inf, 0.01), (-math.inf, 0.01), (0.01, math.nan)])
def test_non_finite_never_encoded(slope: float, sigma: float) -> None:
    f = decode_frame(Encoder().pack(Estimate(0.0, slope, sigma, Status.VALID, 0.0, 0.0)))
    assert f.status == Status.FAULT and f.crc_ok
    if not math.isfinite(slope):
        assert math.isnan(f.slope_deg) and math.isnan(f.grade_pct)
    else:
        assert math.isnan(f.sigma_deg) and f.slope_deg == pytest.approx(math.degrees(0.01), abs=0.005)


def test_frame_id_override_and_extended() -> None:
    assert Encoder().encode(est()).arbitration_id == 0x3F0
    m = Encoder(frame_id=0x123).encode(est())
    assert m.arbitration_id == 0x123 and not m.is_extended_id and m.dlc == 8
    m = Encoder(frame_id=0x18FF0010).encode(est())
    assert m.is_extended_id
    with pytest.raises(ConfigError, match="frame_id"):
        Encoder(frame_id=0x2000_0000)


def test_layout_is_checked() -> None:
    db = cantools.database.load_string(
        'BO_ 1008 ROAD_SLOPE: 8 X\n SG_ SlopeAngle : 0|8@1- (0.01,0) [0|1] "" X\n', database_format="dbc")
    assert isinstance(db, Database)
    with pytest.raises(DbcError, match="ROAD_SLOPE"):
        Encoder(db)
    with pytest.raises(DbcError, match="NOPE"):
        Encoder(message="NOPE")


def test_decode_rejects_wrong_length() -> None:
    with pytest.raises(ValueError, match="8 bytes"):
        decode_frame(b"\x00" * 7)
