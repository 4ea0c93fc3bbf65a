"""sim.writer: the vectorised packer agrees with cantools byte for byte; log and truth file formats."""

from __future__ import annotations

import random
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from cantools.database.can import Database

from slope_daemon.resources import EXAMPLE_DBC, dbc_path
from slope_daemon.sim import simulate
from slope_daemon.sim.sensors import Frames
from slope_daemon.sim.writer import (
    CHANNEL_MAX_CHARS,
    TRUTH_COLUMNS,
    channel_problem,
    example_db,
    pack,
    to_frames,
    write_candump,
    write_truth,
)


def test_example_dbc_loads_strictly_and_looks_like_a_car() -> None:
    db = cantools.database.load_file(str(dbc_path(EXAMPLE_DBC)), strict=True)
    assert isinstance(db, Database)
    speed, accel = db.get_message_by_name("WheelSpeeds"), db.get_message_by_name("Accelerometer")
    assert (speed.cycle_time, accel.cycle_time) == (20, 10)
    assert 0x3F0 not in {speed.frame_id, accel.frame_id} and max(speed.frame_id, accel.frame_id) < 0x800
    assert speed.get_signal_by_name("VehicleSpeed").unit == "km/h"
    assert accel.get_signal_by_name("LongAccel").unit == "m/s^2"
    assert accel.get_signal_by_name("LongAccel").is_signed
    assert {speed.signals[0].byte_order, accel.signals[0].byte_order} == {"big_endian", "little_endian"}


@pytest.mark.parametrize("message", ["WheelSpeeds", "Accelerometer"])
def test_pack_matches_cantools(message: str) -> None:
    rng = np.random.default_rng(4)
    msg = example_db().get_message_by_name(message)
    n = 400
    values = {}
    for s in msg.signals:
        assert s.minimum is not None and s.maximum is not None  # the example DBC gives each signal a range
        values[s.name] = rng.uniform(s.minimum, s.maximum, n)
    sna = {s.name: rng.random(n) < 0.1
           for s in msg.signals if s.choices and "SNA" in map(str, s.choices.values())}
    data = pack(Frames(message, np.arange(n, dtype=np.float64) * 0.01, values, sna))
    assert data.shape == (n, msg.length)
    for i in range(n):
        raw = {}
        for s in msg.signals:
            if s.name in sna and sna[s.name][i]:
                assert s.choices is not None  # in sna: it has an SNA choice
                raw[s.name] = next(k for k, v in s.choices.items() if str(v) == "SNA")
            else:
                raw[s.name] = round((values[s.name][i] - s.offset) / s.scale)
        assert data[i].tobytes() == msg.encode(raw, scaling=False, strict=False), (message, i)


def test_pack_quantises_and_clips() -> None:
    msg = example_db().get_message_by_name("Accelerometer")
    values = {s.name: np.zeros(3) for s in msg.signals}
    values["LongAccel"] = np.array([0.0149, -99.0, 99.0])
    decoded = []
    for row in pack(Frames("Accelerometer", np.zeros(3), values, {})):
        signals = msg.decode(row.tobytes(), decode_choices=False)
        assert isinstance(signals, dict)  # a plain message, not a container
        decoded.append(signals["LongAccel"])
    assert decoded == pytest.approx([0.01, -20.47, 20.47])  # -20.48 (raw -2048) is reserved for SNA


def test_candump_lines_and_truth_csv(tmp_path: Path) -> None:
    msg = example_db().get_message_by_name("WheelSpeeds")
    values = {s.name: np.full(2, 12.5) for s in msg.signals}
    frames = to_frames([Frames("WheelSpeeds", np.array([0.5, 0.52]), values, {})], 1000.0)
    log = tmp_path / "x.log"
    write_candump(frames, log, "vcan3")
    lines = log.read_text().splitlines()
    assert lines[0].startswith("(1000.500000) vcan3 1A4#04E2")
    msgs = list(can.LogReader(log))
    assert [m.timestamp for m in msgs] == pytest.approx([1000.5, 1000.52])
    assert msgs[0].channel == "vcan3" and not msgs[0].is_extended_id

    truth = tmp_path / "t.csv"
    cols = {c: np.arange(3, dtype=np.float64) for c in reversed(TRUTH_COLUMNS)} | {"extra": np.ones(3)}
    write_truth(cols, truth)
    rows = truth.read_text().splitlines()
    assert rows[0] == ",".join((*TRUTH_COLUMNS, "extra"))
    assert rows[2].split(",")[:2] == ["1.000000", "1.000000"] and rows[2].split(",")[6] == "1"


def test_a_channel_that_is_no_candump_token_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    """Every kind of name a candump line cannot hold: refused by simulate and by the writer, no empty log."""
    rng = random.Random(7)
    frames = [(1.0, 0x130, b"\x00" * 8)]
    bad = ["", " ", "can 0", "cän0", "can0\n", "\t", "x" * (CHANNEL_MAX_CHARS + 1),
           *("".join(rng.choices("ab0", k=3)) + c for c in rng.sample([chr(i) for i in range(0, 0x21)]
                                                                       + ["\x7f", "é", "\u2003"], 8))]
    for name in bad:
        assert channel_problem(name) is not None, repr(name)
        with pytest.raises(ValueError, match="channel"):
            write_candump(frames, tmp_path / "x.log", name)
        with pytest.raises(ValueError, match="channel"):
            simulate("demo", 1, channel=name)
    assert not (tmp_path / "x.log").exists()
    good = "".join(rng.choices([chr(i) for i in range(0x21, 0x7F)], k=CHANNEL_MAX_CHARS))
    assert channel_problem(good) is None
    write_candump(frames, tmp_path / "x.log", good)
    assert (tmp_path / "x.log").read_text().split() == ["(1.000000)", good, "130#0000000000000000"]
