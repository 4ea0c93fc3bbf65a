"""decode.py: per-frame bit extraction against an independent bit-by-bit decoder and cantools; drops counted.

The reference decoder below walks the payload one bit at a time, following the DBC definition literally
(Intel: bit ``start + i`` is the i-th bit from the LSB; Motorola: ``start`` is the MSB and the next bit is
one lower in the same byte, or bit 7 of the next byte after bit 0). It shares no code with decode.py.
"""

from __future__ import annotations

import io
import math
import random
import re
import zlib
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import cantools
import pytest
from cantools.database.can import Database, Message, Signal
from cantools.database.conversion import BaseConversion
from cantools.typechecking import ByteOrder, DecodeResultType
from hypothesis import given, settings
from hypothesis import strategies as st

from slope_daemon import resources
from slope_daemon.canio.dbc import load_vehicle
from slope_daemon.canio.decode import BitField, Decoder, InputDecoder, build_decoder
from slope_daemon.canio.logs import ReadStats, read_log
from slope_daemon.config import MAX_INPUT_LIMIT_SI, Config, load_config
from slope_daemon.errors import ConfigError, SignalError, UnitError
from slope_daemon.records import Kind
from slope_daemon.sim import simulate, write_candump
from slope_daemon.tools.replay import run_replay
from slope_daemon.units import G_MPS2

TextSignals = Callable[[Path, str], dict[str, tuple[int, int, bool, bool, float, float]]]

PRESET_DBC = {
    "toyota": "toyota_new_mc_pt_generated.dbc",
    "hyundai": "hyundai_can.dbc",
    "vw": "vw_mqb.dbc",
    "honda": "honda_civic_touring_2016_can_generated.dbc",
    "subaru": "subaru_global_2017_generated.dbc",
    "mazda": "mazda_2017.dbc",
    "hyundai-canfd": "hyundai_canfd.dbc",
}
CANTOOLS_LOADS = {"toyota", "vw", "subaru", "hyundai-canfd"}


def ref_raw(data: bytes, start: int, length: int, motorola: bool, signed: bool) -> int:
    """The raw value, one bit at a time."""
    raw = 0
    if motorola:
        pos = start
        for _ in range(length):
            raw = (raw << 1) | ((data[pos // 8] >> (pos % 8)) & 1)
            pos = pos + 15 if pos % 8 == 0 else pos - 1
    else:
        for i in range(length):
            pos = start + i
            raw |= ((data[pos // 8] >> (pos % 8)) & 1) << i
    if signed and raw & (1 << (length - 1)):
        raw -= 1 << length
    return raw


def _config(dbc_path: Path, speed: dict[str, Any], accel: dict[str, Any], fd: bool = False) -> Config:
    return load_config(None, overrides={"dbc": {"files": [str(dbc_path)]}, "speed": speed, "accel": accel,
                                        "bus": {"fd": fd}})


def _decoder(cfg: Config) -> Decoder:
    return build_decoder(cfg, load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message]))


def test_reference_decoder_on_hand_made_bits() -> None:
    # Intel 12 bits at 0: 0xABC little endian; Motorola 16 bits with MSB at bit 7: bytes 0x12 0x34
    assert ref_raw(bytes([0xBC, 0x0A]), 0, 12, False, False) == 0xABC
    assert ref_raw(bytes([0x12, 0x34]), 7, 16, True, False) == 0x1234
    assert ref_raw(bytes([0x80, 0x00]), 7, 8, True, True) == -128
    assert ref_raw(bytes([0x00, 0x08]), 0, 12, False, True) == -2048
    # Motorola 10 bits with MSB at bit 17 (Toyota ACCEL_X): bits 17,16 of byte 2 then byte 3 bits 7..0
    assert ref_raw(bytes([0, 0, 0b10, 0xFF]), 17, 10, True, False) == 0b1011111111


# --- the small DBC: both byte orders, signed, negative factor, offset, extended id, FD ---------------------


def test_every_small_dbc_signal_matches_reference_and_cantools(small_dbc: Path) -> None:
    db = cantools.database.load_file(str(small_dbc), strict=False)
    assert isinstance(db, Database)
    rng = random.Random(1234)
    for msg in db.messages:
        for sig in msg.signals:
            field = BitField.from_signal(sig, msg.length)
            motorola = sig.byte_order == "big_endian"
            for _ in range(300):
                data = bytes(rng.getrandbits(8) for _ in range(msg.length))
                raw = field.raw(data)
                assert raw == ref_raw(data, sig.start, sig.length, motorola, bool(sig.is_signed)), sig.name
                want = cantools_value(msg, data, sig.name)
                assert physical(field, raw) == pytest.approx(want, rel=1e-9, abs=1e-9), sig.name


def physical(field: BitField, raw: int) -> float:
    """The physical value, as decode.py computes it inline."""
    return raw * field.scale + field.offset


def numbers(signals: DecodeResultType) -> dict[str, int | float]:
    """A plain message's signals decoded with decode_choices=False: numbers only."""
    assert isinstance(signals, dict)  # not a container
    values = {}
    for name, value in signals.items():
        assert isinstance(value, int | float)  # no choice names (decode_choices=False)
        values[name] = value
    return values


def cantools_value(msg: Message, data: bytes, name: str) -> float:
    return float(numbers(msg.decode(data, decode_choices=False, scaling=True, allow_truncated=False))[name])


def test_min_bytes_and_too_short_field(small_dbc: Path) -> None:
    db = cantools.database.load_file(str(small_dbc), strict=False)
    assert isinstance(db, Database)
    speedo = db.get_message_by_name("Speedo")
    assert BitField.from_signal(speedo.get_signal_by_name("SpeedKph"), 8).min_bytes == 2
    assert BitField.from_signal(speedo.get_signal_by_name("WheelB"), 8).min_bytes == 7
    with pytest.raises(ValueError, match="does not fit"):
        BitField.from_signal(speedo.get_signal_by_name("Counter"), 4)  # Motorola field past a 4-byte frame


# --- every preset with its real DBC ------------------------------------------------------------------------


@pytest.mark.parametrize("preset", sorted(PRESET_DBC))
def test_preset_signals_match_reference_decoder(preset: str, dbc_dir: Path,
                                                text_signals: TextSignals) -> None:
    path = dbc_dir / PRESET_DBC[preset]
    cfg = load_config(None, preset=preset, overrides={"dbc": {"files": [str(path)]}})
    dec = _decoder(cfg)
    whole = cantools.database.load_file(str(path), strict=False) if preset in CANTOOLS_LOADS else None
    assert whole is None or isinstance(whole, Database)
    rng = random.Random(zlib.crc32(preset.encode()))
    for inp, inp_cfg in zip(dec.inputs, (cfg.speed, cfg.accel), strict=True):
        defs = text_signals(path, inp.message.name)
        fields = list(inp.fields) + ([inp.valid_field] if inp.valid_field is not None else [])
        assert [f.name for f in inp.fields] == list(inp_cfg.signal_names)
        for _ in range(500):
            data = bytes(rng.getrandbits(8) for _ in range(inp.message.length))
            for f in fields:
                start, length, motorola, signed, scale, offset = defs[f.name]
                raw = ref_raw(data, start, length, motorola, signed)
                assert f.raw(data) == raw, (preset, f.name)
                assert physical(f, raw) == pytest.approx(raw * scale + offset, rel=1e-12, abs=1e-12)
                if whole is not None:
                    want = cantools_value(whole.get_message_by_name(inp.message.name), data, f.name)
                    assert physical(f, raw) == pytest.approx(want, rel=1e-9, abs=1e-9), (preset, f.name)
            assert_decode_matches_reference(inp, data, defs)


def assert_decode_matches_reference(inp: InputDecoder, data: bytes,
                                    defs: dict[str, tuple[int, int, bool, bool, float, float]]) -> None:
    """InputDecoder.decode against the rules written out: validity, SNA extremes, mean, unit, plausibility."""
    inp.drops.clear()
    got = inp.decode(data)
    drops = inp.drops
    if inp.valid_field is not None:
        s = defs[inp.valid_field.name]
        if ref_raw(data, s[0], s[1], s[2], s[3]) != inp.valid_equals:
            assert math.isnan(got) and drops == Counter({"flagged invalid": 1})
            return
    values = []
    for f in inp.fields:
        start, length, motorola, signed, scale, offset = defs[f.name]
        raw = ref_raw(data, start, length, motorola, signed)
        extremes = {-(1 << (length - 1)), (1 << (length - 1)) - 1} if signed else (
            {(1 << length) - 1} | ({0} if offset != 0 else set()))
        if (inp.sna and raw in extremes) or raw in inp.invalid_raw:
            continue
        values.append(raw * scale + offset)
    if not values:
        assert math.isnan(got) and drops == Counter({"not available": 1})
        return
    want = sum(values) / len(values) * inp.gain
    if not inp.lo <= want <= inp.hi:
        assert math.isnan(got) and drops == Counter({"implausible": 1})
        return
    assert got == pytest.approx(want, rel=1e-12, abs=1e-12) and not drops


def test_preset_units_are_converted(dbc_dir: Path) -> None:
    gains = {}
    for preset, name in PRESET_DBC.items():
        cfg = load_config(None, preset=preset, overrides={"dbc": {"files": [str(dbc_dir / name)]}})
        dec = _decoder(cfg)
        gains[preset] = (dec.inputs[0].gain, dec.inputs[1].gain)
        assert dec.inputs[0].kind is Kind.SPEED and dec.inputs[1].kind is Kind.ACCEL
    for preset, (speed_gain, accel_gain) in gains.items():
        assert speed_gain == pytest.approx(1 / 3.6), preset  # every preset speed is km/h or kph
        assert accel_gain == pytest.approx(G_MPS2 if preset == "hyundai-canfd" else 1.0), preset


# --- drops: every reason counted, never raised --------------------------------------------------------------


@pytest.fixture
def inertial(small_dbc: Path) -> Decoder:
    return _decoder(_config(small_dbc, {"message": "Speedo", "signals": ["WheelA", "WheelB"]},
                            {"message": "Inertial", "signal": "AccelLE",
                             "valid": {"signal": "AccelStat", "equals": 0}, "invalid_values": [-2000],
                             "min": -15.0, "max": 15.0}))


def frame(fid: int, data: bytes, *, ext: bool = False, remote: bool = False, fd: bool = False,
          t: float = 1.0) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=fid, is_extended_id=ext, is_remote_frame=remote, is_fd=fd,
                       data=data, dlc=len(data), check=False)


def _inertial_payload(accel_raw: int, stat: int = 0) -> bytes:
    word = (accel_raw & 0xFFF) | (stat << 40)
    return word.to_bytes(8, "little")


def test_valid_sample_decodes(inertial: Decoder) -> None:
    (_speed, accel) = inertial.inputs
    assert accel.decode(_inertial_payload(981)) == pytest.approx(9.81)
    assert accel.decode(_inertial_payload(-150)) == pytest.approx(-1.5)
    assert not inertial.drops


@pytest.mark.parametrize(("raw", "stat", "reason"), [
    (100, 1, "flagged invalid"),
    (100, 3, "flagged invalid"),
    (2047, 0, "not available"),  # signed extremes
    (-2048, 0, "not available"),
    (-2000, 0, "not available"),  # invalid_values
    (1600, 0, "implausible"),  # 16 m/s^2 > max
    (-1600, 0, "implausible"),
])
def test_bad_samples_dropped_and_counted(inertial: Decoder, raw: int, stat: int, reason: str) -> None:
    accel = inertial.inputs[1]
    assert math.isnan(accel.decode(_inertial_payload(raw, stat)))
    assert inertial.drops == Counter({reason: 1})


def test_sna_false_keeps_extreme_values(small_dbc: Path) -> None:
    dec = _decoder(_config(small_dbc, {"message": "Speedo", "signal": "SpeedKph"},
                           {"message": "Inertial", "signal": "AccelLE", "sna": False}))
    assert dec.inputs[1].decode(_inertial_payload(2047)) == pytest.approx(20.47)


def test_wheel_mean_skips_unavailable_wheels(inertial: Decoder) -> None:
    speed = inertial.inputs[0]

    def payload(a: int, b: int) -> bytes:
        return ((a << 32) | (b << 44)).to_bytes(8, "little")

    assert speed.decode(payload(720, 760)) == pytest.approx(37.0 / 3.6)
    assert speed.decode(payload(0xFFF, 760)) == pytest.approx(760 * 0.05 / 3.6)
    assert math.isnan(speed.decode(payload(0xFFF, 0xFFF)))
    assert inertial.drops == Counter({"not available": 1})


@pytest.mark.parametrize(("length", "remote", "is_fd", "reason"), [
    (7, False, False, "wrong dlc"),
    (0, False, False, "wrong dlc"),
    (7, False, True, "wrong dlc"),  # an FD frame up to 8 bytes: the same length rule as a classic one
    (8, True, False, "remote frame"),
    (0, True, False, "remote frame"),
    (12, True, True, "remote frame"),
])
def test_frame_checks(inertial: Decoder, length: int, remote: bool, is_fd: bool, reason: str) -> None:
    routed = inertial.samples(frame(0x101, bytes(length), remote=remote, fd=is_fd))
    assert routed == (inertial.inputs[1],)
    assert math.isnan(routed[0].value)
    assert inertial.drops == Counter({reason: 1})
    assert inertial.samples(frame(0x101, _inertial_payload(981))) == routed
    assert routed[0].value == pytest.approx(9.81)
    assert inertial.drops == Counter({reason: 1})


@pytest.mark.parametrize("length", [8, 12, 16, 64])
def test_an_fd_frame_of_a_classic_message_decodes_from_its_first_bytes(inertial: Decoder,
                                                                       length: int) -> None:
    """Was: every FD frame of a classic message was dropped ("fd frame"). The payload layout is the same; an
    FD frame longer than the 8-byte message (padded to an FD length) holds it in its first 8 bytes."""
    rng = random.Random(length)
    route = inertial.route(inertial.inputs[1])
    for k in range(200):
        good = _inertial_payload(rng.randrange(-1400, 1400), stat=0)
        data = good + rng.randbytes(length - 8)  # whatever the padding holds
        routed = inertial.samples(frame(0x101, data, fd=True))
        assert routed == (inertial.inputs[1],)
        assert routed[0].value == pytest.approx(ref_raw(good, 0, 12, False, True) * 0.01, abs=1e-12)
        assert route.other_format == k + 1
    assert not inertial.drops
    assert route.lengths == (Counter({length: 200}) if length > 8 else Counter())
    inertial.samples(frame(0x101, _inertial_payload(5)))  # a classic frame: the message's own format
    assert route.other_format == 200


def test_a_motorola_signal_in_a_longer_fd_frame(small_dbc: Path) -> None:
    """Motorola fields are read from the payload's end; in a frame longer than the message they must still
    be read at the DBC's bit positions, not shifted by the padding."""
    dec = _decoder(_config(small_dbc, {"message": "Speedo", "signal": "SpeedKph"},
                           {"message": "Inertial", "signal": "AccelBE"}))
    speed, accel = dec.inputs
    rng = random.Random(11)
    for _ in range(300):
        head = rng.randbytes(8)
        for fid, dec_in, start, length, signed, scale in ((0x100, speed, 7, 16, False, 0.01 / 3.6),
                                                           (0x101, accel, 23, 10, True, -0.02)):
            routed = dec.samples(frame(fid, head + rng.randbytes(rng.choice([4, 8, 24, 56])), fd=True))
            assert routed == (dec_in,)
            raw = ref_raw(head, start, length, True, signed)
            if math.isnan(dec_in.value):
                assert dec_in.drops  # an SNA pattern or an implausible value, counted
            else:
                assert dec_in.value == pytest.approx(raw * scale, abs=1e-9)


def test_error_frames_other_ids_and_bad_stamps_carry_no_samples(inertial: Decoder) -> None:
    data = _inertial_payload(981)
    error = can.Message(timestamp=1.0, arbitration_id=0x101, is_error_frame=True, data=data)
    assert inertial.samples(error) is None
    assert inertial.samples(frame(0x102, data)) is None
    assert inertial.samples(frame(0x101, data, t=math.nan)) is None
    assert inertial.samples(frame(0x101, data, t=math.inf)) is None
    assert inertial.drops == Counter({"bad timestamp": 2})


def test_a_dropped_frame_counts_once_in_total_and_for_each_input(small_dbc: Path) -> None:
    dec = _decoder(_config(small_dbc, {"message": "FdFrame", "signal": "FdSpeed"},
                           {"message": "FdFrame", "signal": "FdAccel"}, fd=True))
    speed, accel = dec.inputs
    for _ in range(3):
        dec.samples(frame(0x200, bytes(24), fd=True))  # wrong length: both inputs miss it
    accel.value = 0.0
    dec.samples(frame(0x200, bytes(32), fd=True))  # all zero: FdAccel raw 0 is its offset's SNA
    assert math.isnan(accel.value) and speed.value == 0.0
    assert dec.drops == Counter({"wrong dlc": 3, "not available": 1})
    assert dec.input_drops(speed) == Counter({"wrong dlc": 3})
    assert dec.input_drops(accel) == Counter({"wrong dlc": 3, "not available": 1})


def test_a_classic_frame_of_a_long_fd_message_is_decoded_only_when_it_holds_the_signals(
        tmp_path: Path, small_dbc: Path) -> None:
    """Was: a classic frame of an FD message was dropped ("classic frame where fd expected"). A classic frame
    is at most 8 bytes: of a 32-byte message it can hold the signals only if they are in its first 8 bytes;
    when they are not, the reason says so."""
    far = _decoder(_config(small_dbc, {"message": "FdFrame", "signal": "FdSpeed"},
                           {"message": "FdFrame", "signal": "FdAccel"}, fd=True))
    data = bytearray(32)
    data[8:10] = (3600).to_bytes(2, "little")  # FdSpeed 36.00 km/h
    data[25:27] = (32768 + 5000).to_bytes(2, "little")  # FdAccel +0.5 g
    for length in (8, 5):
        routed = far.samples(frame(0x200, bytes(data[:length])))
        assert routed == far.inputs and all(math.isnan(d.value) for d in routed)
    assert far.drops == Counter({"too short for its signals": 2})
    far.samples(frame(0x200, bytes(24), fd=True))  # an FD frame of another FD length: not the message
    assert far.drops["wrong dlc"] == 1
    far.samples(frame(0x200, bytes(data), fd=True))
    assert far.inputs[0].value == pytest.approx(10.0)
    assert far.inputs[1].value == pytest.approx(0.5 * G_MPS2)
    assert sum(far.drops.values()) == 3
    # the same message with its signals in the first 8 bytes (one Motorola): a classic frame carries them
    path = tmp_path / "near.dbc"
    path.write_text(small_dbc.read_text().replace(
        " SG_ FdSpeed : 64|16@1+", " SG_ FdSpeed : 7|16@0+").replace(" SG_ FdAccel : 200|16@1+",
                                                                  " SG_ FdAccel : 40|16@1+"))
    near = _decoder(_config(path, {"message": "FdFrame", "signal": "FdSpeed"},
                            {"message": "FdFrame", "signal": "FdAccel"}))
    route = near.route(near.inputs[0])
    assert route.min_bytes == 7 and route.is_fd  # 32 bytes: an FD message, though the DBC does not mark it
    head = (3600).to_bytes(2, "big") + bytes(3) + (32768 + 5000).to_bytes(2, "little")
    for length in (7, 8):
        routed = near.samples(frame(0x200, head + bytes(length - 7)))
        assert routed is not None and [d.value for d in routed] == [pytest.approx(10.0),
                                                                    pytest.approx(0.5 * G_MPS2)]
    assert near.samples(frame(0x200, head[:6])) is not None
    assert near.drops == Counter({"too short for its signals": 1})
    assert route.other_format == 2 and route.lengths == Counter({7: 1, 8: 1})


def test_extended_ids_route_apart_from_standard(small_dbc: Path) -> None:
    dec = _decoder(_config(small_dbc, {"message": "ExtInertial", "signal": "ExtSpeed"},
                           {"message": 0x18F0A0B0, "signal": "ExtAccel"}))
    assert dec.keys == [(0x18F0A0B0, True)]
    assert dec.samples(frame(0x18F0A0B0, bytes(8), ext=True)) is not None
    assert dec.samples(frame(0x18F0A0B0, bytes(8))) is None
    assert dec.samples(frame(0x0B0, bytes(8))) is None


def test_units_scale_and_negative_factor(small_dbc: Path) -> None:
    def accel(signal: str, **kw: Any) -> InputDecoder:
        return _decoder(_config(small_dbc, {"message": "Speedo", "signal": "SpeedMph"},
                                {"message": "Inertial", "signal": signal, **kw})).inputs[1]

    assert accel("AccelBE").gain == 1.0
    assert accel("AccelG").gain == pytest.approx(G_MPS2)
    assert accel("AccelPct").gain == pytest.approx(G_MPS2 / 100)
    assert accel("AccelLE", scale=-1).gain == -1.0
    assert accel("AccelLE", unit="g", scale=2).gain == pytest.approx(2 * G_MPS2)
    be = accel("AccelBE")  # Motorola, signed, factor -0.02
    rng = random.Random(7)
    for _ in range(200):
        data = rng.randbytes(8)
        raw = ref_raw(data, 23, 10, True, True)
        value = be.decode(data)
        if raw in (-512, 511):
            assert math.isnan(value)
        else:
            assert value == pytest.approx(raw * -0.02, abs=1e-12)
    speed = _decoder(_config(small_dbc, {"message": "Speedo", "signal": "SpeedMph"},
                             {"message": "Inertial", "signal": "AccelLE"})).inputs[0]
    assert speed.gain == pytest.approx(0.44704)


def test_config_errors_name_the_key(small_dbc: Path) -> None:
    with pytest.raises(UnitError) as info:
        _decoder(_config(small_dbc, {"message": "Odd", "signal": "Furlongs"},
                         {"message": "Inertial", "signal": "AccelLE"}))
    assert "[speed] (DBC unit of Furlongs)" in str(info.value) and "furlong/fortnight" in str(info.value)
    ok = _decoder(_config(small_dbc, {"message": "Odd", "signal": "Furlongs", "unit": "m/s"},
                          {"message": "Inertial", "signal": "AccelLE"}))
    assert ok.inputs[0].gain == 1.0
    with pytest.raises(UnitError, match=r"\[accel\] unit: unknown acceleration unit 'rpm'"):
        _decoder(_config(small_dbc, {"message": "Speedo", "signal": "SpeedKph"},
                         {"message": "Inertial", "signal": "AccelLE", "unit": "rpm"}))
    with pytest.raises(UnitError, match="DBC unit of Counter"):  # a unit-less signal without override
        _decoder(_config(small_dbc, {"message": "Speedo", "signal": "Counter"},
                         {"message": "Inertial", "signal": "AccelLE"}))
    with pytest.raises(SignalError, match=r"\[accel\] signal: signal 'Nope' is not in message Inertial"):
        _decoder(_config(small_dbc, {"message": "Speedo", "signal": "SpeedKph"},
                         {"message": "Inertial", "signal": "Nope"}))
    with pytest.raises(SignalError, match=r"\[accel\] valid.signal: signal 'Stat' is not in message"):
        _decoder(_config(small_dbc, {"message": "Speedo", "signal": "SpeedKph"},
                         {"message": "Inertial", "signal": "AccelLE", "valid": {"signal": "Stat"}}))
    with pytest.raises(SignalError, match=r"\[speed\] message: message 'Nope' is not defined in small.dbc"):
        _decoder(_config(small_dbc, {"message": "Nope", "signal": "SpeedKph"},
                         {"message": "Inertial", "signal": "AccelLE"}))


def test_float_signals_are_refused(tmp_path: Path, small_dbc: Path) -> None:
    path = tmp_path / "float.dbc"
    text = small_dbc.read_text().replace(" SG_ AccelLE : 0|12@1-", " SG_ AccelLE : 0|32@1-")
    path.write_text(text + "SIG_VALTYPE_ 257 AccelLE : 1;\n")  # overlaps are fine with strict=False
    with pytest.raises(ConfigError, match="IEEE float signal"):
        _decoder(_config(path, {"message": "Speedo", "signal": "SpeedKph"},
                         {"message": "Inertial", "signal": "AccelLE"}))


def test_periods_from_dbc_or_config(small_dbc: Path) -> None:
    dec = _decoder(_config(small_dbc, {"message": "Speedo", "signal": "SpeedKph"},
                           {"message": "Inertial", "signal": "AccelLE"}))
    assert dec.period_s(Kind.SPEED) == pytest.approx(0.020)
    assert dec.period_s(Kind.ACCEL) == pytest.approx(0.010)
    dec = _decoder(_config(small_dbc, {"message": "Odd", "signal": "Furlongs", "unit": "m/s",
                                       "period_ms": 50},
                           {"message": "Inertial", "signal": "AccelLE", "period_ms": 5}))
    assert dec.period_s(Kind.SPEED) == pytest.approx(0.050)
    assert dec.period_s(Kind.ACCEL) == pytest.approx(0.005)
    dec = _decoder(_config(small_dbc, {"message": "Odd", "signal": "Furlongs", "unit": "m/s"},
                           {"message": "Inertial", "signal": "AccelLE"}))
    assert dec.period_s(Kind.SPEED) is None  # no cycle time anywhere: learnt from the traffic


def test_kona_esp12_flagged_samples_are_dropped(dbc_dir: Path) -> None:
    files = [str(dbc_dir / "hyundai_can.dbc")]
    cfg = load_config(None, preset="hyundai", overrides={"dbc": {"files": files}})
    dec = _decoder(cfg)
    accel = dec.inputs[1]

    def esp12(raw: int, stat: int) -> bytes:
        return ((raw << 13) | (stat << 24)).to_bytes(8, "little")

    assert accel.decode(esp12(1092, 0)) == pytest.approx(0.69)  # the parked Kona
    assert not dec.drops
    for raw in (0x000, 0x7FF):  # -10.23 and +10.24 m/s^2 while the sensor starts
        assert math.isnan(accel.decode(esp12(raw, 1)))
        assert math.isnan(accel.decode(esp12(raw, 0)))  # even without the flag
    assert dec.drops == Counter({"flagged invalid": 2, "not available": 2})


# --- CAN FD flags: a frame is judged by its length (real DBC files) -----------------------------------------

_FRAME_FORMATS = ["StandardCAN", "ExtendedCAN", "reserved", "J1939PG", *["reserved"] * 10, "StandardCAN_FD",
                  "ExtendedCAN_FD"]


def mark_every_message_fd(text: str) -> str:
    """A DBC as a maker shares it between its classic and CAN FD platforms: ``VFrameFormat`` = StandardCAN_FD
    (14) on every message, the layouts unchanged."""
    enum = ",".join(f'"{name}"' for name in _FRAME_FORMATS)
    ids = re.findall(r"^BO_ (\d+) ", text, re.MULTILINE)
    return (text + f'\nBA_DEF_ BO_ "VFrameFormat" ENUM {enum};\n'
            + "".join(f'BA_ "VFrameFormat" BO_ {fid} 14;\n' for fid in ids))


def test_classic_frames_of_a_dbc_that_marks_every_message_fd(tmp_path: Path, dbc_dir: Path,
                                                            logs_dir: Path) -> None:
    """Was: the real Kona EV log's classic frames were all dropped ("classic frame where fd expected") with
    the Hyundai DBC marked FD, so the daemon never had a sample. Now they decode as with the classic file."""
    marked = tmp_path / "hyundai_can_fd_marked.dbc"
    marked.write_text(mark_every_message_fd((dbc_dir / "hyundai_can.dbc").read_text(errors="replace")))
    plain, fd = (_decoder(load_config(None, preset="hyundai", overrides={"dbc": {"files": [str(path)]}}))
                 for path in (dbc_dir / "hyundai_can.dbc", marked))
    assert all(d.message.is_fd for d in fd.inputs) and not any(d.message.is_fd for d in plain.inputs)
    frames = [m for m in read_log(logs_dir / "DERIVED_kona_ev_2019_parked.candump.log", ReadStats(), "can1")
              if not m.is_fd]
    decoded = 0
    for msg in frames:
        want, got = plain.samples(msg), fd.samples(msg)
        assert (want is None) == (got is None)
        if want is not None and got is not None:
            assert [d.value for d in got] == pytest.approx([d.value for d in want], nan_ok=True, abs=0.0)
            decoded += sum(d.value == d.value for d in got)
    assert decoded > 1000 and fd.drops == plain.drops  # the flagged start-up frames, as without the marks
    others = [fd.route(d).other_format for d in fd.inputs]
    assert others[0] > 0 and others[1] > 500 and sum(others) == sum(
        1 for m in frames if (m.arbitration_id, m.is_extended_id) in fd.keys)


def test_hyundai_canfd_frames_decode_whatever_the_bus_setting(dbc_dir: Path) -> None:
    """opendbc's CAN FD file marks no message FD (24- and 32-byte messages): its FD frames decode with
    ``[bus] fd`` false too (a replayed log), and a classic 8-byte frame cannot hold the wheel speeds."""
    files = {"files": [str(dbc_dir / "hyundai_canfd.dbc")]}
    decs = [_decoder(load_config(None, preset="hyundai-canfd", overrides={"dbc": files, "bus": {"fd": fd}}))
            for fd in (True, False)]
    rng = random.Random(5)
    for _ in range(200):
        wheels = [rng.randrange(0, 2400) for _ in range(4)]  # 0 .. 75 km/h in 0.03125 km/h
        data = bytearray(rng.randbytes(24))
        for k, raw in enumerate(wheels):
            word = int.from_bytes(data[8 + 2 * k:10 + 2 * k], "little") & ~0x3FFF | raw
            data[8 + 2 * k:10 + 2 * k] = word.to_bytes(2, "little")
        values = [dec.samples(frame(0xA0, bytes(data), fd=True)) for dec in decs]
        for routed in values:
            assert routed is not None
            assert routed[0].value == pytest.approx(sum(wheels) / 4 * 0.03125 / 3.6)
    for dec in decs:
        assert dec.route(dec.inputs[0]).other_format == 0  # a 24-byte message is an FD message
        dec.samples(frame(0xA0, bytes(8)))
        assert dec.drops == Counter({"too short for its signals": 1})


# --- property: any frame on our ids gives a finite plausible value or a counted drop -----------------------


@settings(derandomize=True, max_examples=300, deadline=None, database=None)
@given(length=st.sampled_from([0, 1, 7, 8, 8, 8, 12, 32, 64]), remote=st.booleans(), is_fd=st.booleans(),
       seed=st.integers(0, 2**32 - 1), ext=st.booleans(), which=st.integers(0, 1))
def test_any_frame_gives_a_plausible_value_or_one_counted_drop(length: int, remote: bool, is_fd: bool,
                                                               seed: int, ext: bool, which: int) -> None:
    cfg = load_config()
    dec = build_decoder(cfg, load_vehicle(cfg.dbc_files, [cfg.speed.message, cfg.accel.message]))
    data = random.Random(seed).randbytes(length)
    routed = dec.samples(frame(dec.keys[which][0], data, ext=ext, remote=remote, fd=is_fd))
    if ext:
        assert routed is None  # an extended id aliasing our 11-bit id is not ours
        return
    assert routed is not None
    if remote or length < 8:  # the example's inputs are 8-byte messages; a longer frame holds them too
        assert all(math.isnan(inp.value) for inp in routed) and dec.drops.total() == 1
        return
    for inp in routed:
        value = inp.value
        assert math.isnan(value) or (math.isfinite(value) and inp.lo <= value <= inp.hi)
        assert inp.drops.total() == math.isnan(value)
    values = [inp.value for inp in routed]
    again = dec.samples(frame(dec.keys[which][0], data[:8], t=2.0))  # the same, as a classic 8-byte frame
    assert again is not None and [inp.value for inp in again] == pytest.approx(values, nan_ok=True)


@pytest.mark.parametrize(("signal", "line"), [
    ("Intel", ' SG_ Intel : 0|16@1+ (1,0) [0|65535] "km/h" GW'),  # bits 0-15 of a 1-byte message
    ("Moto", ' SG_ Moto : 15|16@0+ (1,0) [0|65535] "km/h" GW'),
])
def test_signal_beyond_the_message_length_is_a_signal_error(tmp_path: Path, small_dbc: Path, signal: str,
                                                            line: str) -> None:
    text = small_dbc.read_text().replace(
        "BO_ 513 Odd: 8 ECU", 'BO_ 513 Odd: 1 ECU\n SG_ Small : 0|8@1+ (1,0) [0|255] "m/s^2" GW\n' + line)
    path = tmp_path / "short.dbc"
    path.write_text(text)  # strict=False lets cantools load it
    for speed, valid in (({"message": "Odd", "signal": signal}, None),
                         ({"message": "Speedo", "signal": "SpeedKph"}, {"signal": signal})):
        accel: dict[str, Any] = {"message": "Odd" if valid else "Inertial",
                                 "signal": "Small" if valid else "AccelLE"}
        if valid:
            accel["valid"] = valid
        with pytest.raises(SignalError) as info:
            _decoder(_config(path, speed, accel))
        msg = str(info.value)
        assert f"{signal} does not fit in the 1-byte message Odd" in msg and "\n" not in msg


def test_averaged_signals_must_share_a_unit(small_dbc: Path) -> None:
    accel = {"message": "Inertial", "signal": "AccelLE"}
    with pytest.raises(ConfigError, match=r"\[speed\] signals: SpeedKph is in 'km/h' but SpeedMph in 'mph'"):
        _decoder(_config(small_dbc, {"message": "Speedo", "signals": ["SpeedKph", "SpeedMph"]}, accel))
    same = _decoder(_config(small_dbc, {"message": "Speedo", "signals": ["SpeedKph", "WheelA"]}, accel))
    assert same.inputs[0].gain == pytest.approx(1 / 3.6)  # 'km/h' and 'kph' are one unit


def test_invalid_values_as_bit_patterns_match_signed_fields(tmp_path: Path) -> None:
    """``invalid_values = [0x7FE]`` on a 12-bit signed field means raw -2 as well as the bit pattern."""
    from slope_daemon.canio.dbc import load_vehicle
    from slope_daemon.canio.decode import build_decoder
    from slope_daemon.config import load_config

    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text("[accel]\ninvalid_values = [0xFFE]\n")
    cfg = load_config(cfg_file)
    dec = next(d for d in build_decoder(cfg, load_vehicle(cfg.dbc_files, ["Accelerometer"])).inputs
               if d.message.name == "Accelerometer")
    data = bytearray(8)
    data[0], data[1] = 0xFE, 0x0F  # LongAccel raw 0xFFE = -2 (12-bit signed, Intel), LongAccelValid = 0 ...
    data[5] = 0x01  # ... so set LongAccelValid (bit 40) = 1
    assert math.isnan(dec.decode(bytes(data)))
    assert dec.drops == {"not available": 1}


# --- multiplexed signals: a signal is in the frames of its multiplexer value only ---------------------------

_KPH = 1 / 3.6
# every raw value is a sample (the widest plausibility limits the config takes; the fastest speed signal
# below reaches 910 m/s)
_ANY_VALUE: dict[str, Any] = {"min": -MAX_INPUT_LIMIT_SI, "max": MAX_INPUT_LIMIT_SI, "sna": False}


def _mux_dbc(path: Path, big_endian: bool, values: list[int], cycle_ms: int) -> Path:
    """A DBC built with cantools: message MuxData (0x310) whose 8-bit multiplexer ``Mux`` (byte 0) selects,
    for each of ``values``, a speed (bytes 1-2), an accel (bytes 3-4, signed) and a flag (byte 5); a counter
    (byte 7) is in every frame."""
    order: ByteOrder = "big_endian" if big_endian else "little_endian"

    def at(byte: int, length: int) -> int:  # the DBC start bit of a field from ``byte`` on
        return byte * 8 + 7 if big_endian else byte * 8

    signals = [Signal("Mux", at(0, 8), 8, order, is_multiplexer=True), Signal("Counter", at(7, 8), 8, order)]
    for i, k in enumerate(values):
        signals += [
            Signal(f"Speed{k}", at(1, 16), 16, order, conversion=BaseConversion.factory(scale=0.01 * (i + 1)),
                   unit="km/h", multiplexer_ids=[k], multiplexer_signal="Mux"),
            Signal(f"Accel{k}", at(3, 16), 16, order, is_signed=True,
                   conversion=BaseConversion.factory(scale=0.001, offset=0.01 * i), unit="m/s^2",
                   multiplexer_ids=[k], multiplexer_signal="Mux"),
            Signal(f"Flag{k}", at(5, 8), 8, order, multiplexer_ids=[k], multiplexer_signal="Mux")]
    db = Database(messages=[Message(0x310, "MuxData", 8, signals, cycle_time=cycle_ms)])
    path.write_text(db.as_dbc_string())
    return path


@pytest.mark.parametrize("seed", range(12))
def test_multiplexed_inputs_come_only_from_the_frames_of_their_value(tmp_path: Path, seed: int) -> None:
    rng = random.Random(seed)
    values = rng.sample(range(256), rng.randint(2, 5))
    big_endian = rng.random() < 0.5
    path = _mux_dbc(tmp_path / "mux.dbc", big_endian, values, 10)
    db = cantools.database.load_file(str(path), strict=False)
    assert isinstance(db, Database)
    msg = db.get_message_by_name("MuxData")
    a, b = rng.choice(values), rng.choice(values)  # speed and accel under one value, or two
    speed: dict[str, Any] = {"message": "MuxData", "signal": f"Speed{a}", **_ANY_VALUE}
    if rng.random() < 0.5:
        speed["valid"] = {"signal": f"Flag{a}", "equals": 1}
    dec = _decoder(_config(path, speed, {"message": "MuxData", "signal": f"Accel{b}", **_ANY_VALUE}))
    assert dec.period_s(Kind.SPEED) is None and dec.period_s(Kind.ACCEL) is None  # 10 ms is the frames'
    got: dict[Kind, list[tuple[int, float]]] = {Kind.SPEED: [], Kind.ACCEL: []}
    want: dict[Kind, list[tuple[int, float]]] = {Kind.SPEED: [], Kind.ACCEL: []}
    others = [v for v in range(256) if v not in values]
    for n in range(400):
        k = rng.choice(values)
        data = bytearray(msg.encode({"Mux": k, "Counter": n % 256, f"Speed{k}": rng.randint(0, 65535) * 0.01
                                     * (values.index(k) + 1), f"Accel{k}": rng.randint(-32768, 32767) * 0.001
                                     + 0.01 * values.index(k), f"Flag{k}": rng.randint(0, 1)},
                                    scaling=True, strict=False))
        if rng.random() < 0.2:
            data[0] = rng.choice(others)  # a multiplexer value the DBC does not define: none of ours
        mux = data[0]
        decoded = numbers(msg.decode(bytes(data), decode_choices=False)) if mux in values else {}
        if mux == a and (speed.get("valid") is None or decoded[f"Flag{a}"] == 1):
            want[Kind.SPEED].append((n, decoded[f"Speed{a}"] * _KPH))
        if mux == b:
            want[Kind.ACCEL].append((n, decoded[f"Accel{b}"]))
        routed = dec.samples(frame(0x310, bytes(data), t=n * 0.01))
        assert (routed is None) == (mux not in (a, b))
        for inp in routed or ():
            if inp.value == inp.value:
                got[inp.kind].append((n, inp.value))
    for kind in (Kind.SPEED, Kind.ACCEL):
        assert [n for n, _ in got[kind]] == [n for n, _ in want[kind]] and want[kind], kind
        assert [v for _, v in got[kind]] == pytest.approx([v for _, v in want[kind]], rel=1e-9, abs=1e-9)


def test_nested_multiplexers_select_through_every_level(tmp_path: Path) -> None:
    """Extended multiplexing (SG_MUL_VAL_): Speed is in a frame when Sub is 2 or 3, and Sub is there only
    when Mux is 1."""
    signals = [Signal("Mux", 0, 4, is_multiplexer=True),
               Signal("Sub", 4, 4, is_multiplexer=True, multiplexer_ids=[1], multiplexer_signal="Mux"),
               Signal("Speed", 8, 16, conversion=BaseConversion.factory(scale=0.01), unit="km/h",
                      multiplexer_ids=[2, 3], multiplexer_signal="Sub"),
               Signal("Other", 8, 16, multiplexer_ids=[0], multiplexer_signal="Mux"),
               Signal("Accel", 24, 16, is_signed=True, conversion=BaseConversion.factory(scale=0.001),
                      unit="m/s^2")]
    path = tmp_path / "nested.dbc"
    path.write_text(Database(messages=[Message(0x311, "Nested", 8, signals)]).as_dbc_string())
    db = cantools.database.load_file(str(path), strict=False)
    assert isinstance(db, Database)
    msg = db.get_message_by_name("Nested")
    dec = _decoder(_config(path, {"message": "Nested", "signal": "Speed", **_ANY_VALUE},
                           {"message": "Nested", "signal": "Accel", **_ANY_VALUE}))
    rng = random.Random(7)
    for mux in range(16):
        for sub in range(16):
            data = bytes([mux | sub << 4]) + rng.randbytes(7)
            routed = dec.samples(frame(0x311, data))
            assert routed is not None  # the accel is in every frame
            by_kind = {inp.kind: inp.value for inp in routed}
            defined = bytes([0x31]) + data[1:]  # cantools refuses undefined multiplexer values
            assert by_kind[Kind.ACCEL] == pytest.approx(cantools_value(msg, defined, "Accel"))
            if mux == 1 and sub in (2, 3):
                assert by_kind[Kind.SPEED] == pytest.approx(cantools_value(msg, data, "Speed") * _KPH)
            else:
                assert Kind.SPEED not in by_kind


def test_signals_of_one_input_under_different_multiplexer_values_are_refused(tmp_path: Path) -> None:
    path = _mux_dbc(tmp_path / "mux.dbc", False, [0, 1], 10)
    accel = {"message": "MuxData", "signal": "Accel0"}
    for speed in ({"message": "MuxData", "signals": ["Speed0", "Speed1"]},
                  {"message": "MuxData", "signal": "Speed0", "valid": {"signal": "Flag1", "equals": 1}}):
        with pytest.raises(SignalError) as info:
            _decoder(_config(path, speed, accel))
        msg = str(info.value)
        assert msg.startswith("command line: [speed] signal: ")  # the layer that set [speed]
        assert "are never in one frame of MuxData" in msg
        assert "multiplexer Mux values [0] and [1]" in msg and "\n" not in msg
    # the multiplexer itself and a signal outside the multiplexing are in every frame
    dec = _decoder(_config(path, {"message": "MuxData", "signals": ["Speed1", "Counter"], "unit": "km/h"},
                           {"message": "MuxData", "signal": "Mux", "unit": "m/s^2"}))
    assert dec.samples(frame(0x310, bytes(8))) is not None and dec.period_s(Kind.ACCEL) == pytest.approx(0.01)
    assert [inp.kind for inp in dec.samples(frame(0x310, bytes([1]) + bytes(7))) or ()] == [Kind.SPEED,
                                                                                             Kind.ACCEL]


def test_a_multiplexed_speed_drives_like_a_plain_one(tmp_path: Path) -> None:
    """The example car with a multiplexed WheelSpeeds: page 0 carries VehicleSpeed, page 1 (as many frames)
    engine speed in the same bits. The replay is the plain car's (speed period learned, as the DBC cycle
    time is the frames' and not the speed's), not a mix of both that is never valid."""
    example = resources.dbc_path(resources.EXAMPLE_DBC).read_text()
    counter = ' SG_ WheelSpeedCounter : 59|4@0+ (1,0) [0|15] "" GW'
    plain_text = example.replace('BA_ "GenMsgCycleTime" BO_ 420 20;', "")
    mux_text = plain_text.replace(counter, ' SG_ SpeedPage M : 59|4@0+ (1,0) [0|15] "" GW\n'
                                           ' SG_ EngineSpeed m1 : 7|16@0+ (0.25,0) [0|16383] "rpm" GW')
    mux_text = mux_text.replace(" SG_ VehicleSpeed : ", " SG_ VehicleSpeed m0 : ")
    mux_text = "\n".join(ln for ln in mux_text.splitlines() if "WheelSpeedCounter" not in ln)
    assert mux_text.count(" m0 : ") == 1 and "SpeedPage M" in mux_text
    (plain_dbc := tmp_path / "plain.dbc").write_text(plain_text)
    (mux_dbc := tmp_path / "mux.dbc").write_text(mux_text)
    frames = simulate("uphill", 5).frames[:6000]
    plain_log, mux_log = tmp_path / "plain.log", tmp_path / "mux.log"
    write_candump(frames, plain_log, "can0")
    muxed = []
    for t, fid, data in frames:
        if fid != 0x1A4:
            muxed.append((t, fid, data))
            continue
        page0 = bytearray(data)
        page0[7] &= 0xF0
        page1 = bytearray(page0)
        page1[7] |= 1
        page1[0:2] = (12000 + int(t * 100) % 4000).to_bytes(2, "big")  # 3000 rpm and up
        muxed += [(t, fid, bytes(page0)), (t + 0.005, fid, bytes(page1))]
    write_candump(sorted(muxed, key=lambda f: f[0]), mux_log, "can0")
    csv = {}
    for log, path in ((plain_log, plain_dbc), (mux_log, mux_dbc)):
        out = io.StringIO()
        run_replay(load_config(None, overrides={"dbc": {"files": [str(path)]}}), log, out)
        csv[log] = out.getvalue()
    assert csv[mux_log] == csv[plain_log]
    statuses = Counter(row.split(",")[4] for row in csv[mux_log].splitlines()[1:])
    assert statuses["valid"] > 0.5 * statuses.total(), statuses
