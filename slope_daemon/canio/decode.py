"""CAN frame -> SI sample: the first step of the pipeline.

Messages and signals are resolved once at start-up; per frame we only extract bits. A frame that cannot
give a trustworthy sample is *dropped and counted by reason*, never raised: remote frame, wrong length (or
too short for its signals), validity flag set, signal-not-available raw value, implausible physical value.

A frame is judged by its length, never by its FD flag (:meth:`Route.fits`): the payload layout is the same
in a classic and a CAN FD frame, and the DBC's flag is unreliable (files shared between a maker's classic
and FD platforms mark every message ``VFrameFormat`` = FD; opendbc's FD files mark none). A frame of the
message's length decodes. So does one on the other side of 8 bytes from its message (a classic frame of a
longer FD message; an FD frame longer than an up-to-8-byte message, padded) when it holds every byte the
message's signals use, read from its first byte as the DBC lays them out; one that does not is "too short
for its signals". Any other length is "wrong dlc". A frame decoded in the other format than the message's
(FD: marked FD in the DBC, or longer than 8 bytes) is counted, for ``check`` to mention.

A multiplexed signal (DBC ``m<k>``) is in a frame only when the frame's multiplexer has value k (read once
per frame); a frame of another value carries none of that input's samples. :meth:`Decoder.samples` is the
one path from a frame to its samples: the pipeline, ``check``, the calibration's input and the benchmark all
go through it. Bit extraction is written here (``int.from_bytes`` plus shift and mask, both byte orders,
signed) because cantools' general decoder costs several microseconds a frame; tests check it against
cantools and against an independent bit-by-bit decoder.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from math import isfinite

import can
from cantools.database.can import Message, Signal

from slope_daemon.canio.dbc import VehicleDbc, find_signal, multiplexer_values
from slope_daemon.config import Config, InputConfig
from slope_daemon.errors import ConfigError, SignalError
from slope_daemon.records import Kind
from slope_daemon.units import accel_factor, speed_factor

CLASSIC_MAX_BYTES = 8  # the longest classic CAN payload; a CAN FD frame carries up to 64


@dataclass(frozen=True, slots=True)
class BitField:
    """Where a signal's raw value sits in the payload, and how to make it physical (raw * scale + offset)."""

    name: str
    shift: int  # right shift of the payload integer (in the field's byte order)
    mask: int
    big_endian: bool
    signed: bool
    length: int
    scale: float
    offset: float
    min_bytes: int  # payload bytes needed to contain the field

    @classmethod
    def from_signal(cls, sig: Signal, frame_bytes: int) -> BitField:
        n = sig.length
        if sig.byte_order == "little_endian":
            shift = sig.start
            last_bit = sig.start + n - 1
            min_bytes = last_bit // 8 + 1
        else:  # Motorola: start is the MSB in DBC sawtooth numbering
            msb_linear = (sig.start // 8) * 8 + (7 - sig.start % 8)
            shift = frame_bytes * 8 - (msb_linear + n)
            min_bytes = (msb_linear + n - 1) // 8 + 1
        if shift < 0:
            raise ValueError(f"signal {sig.name} does not fit in {frame_bytes} bytes")
        return cls(sig.name, shift, (1 << n) - 1, sig.byte_order != "little_endian", bool(sig.is_signed), n,
                   float(sig.scale), float(sig.offset), min_bytes)

    def raw(self, data: bytes | bytearray) -> int:
        word = int.from_bytes(data, "big" if self.big_endian else "little")
        value = (word >> self.shift) & self.mask
        if self.signed and value >> (self.length - 1):
            value -= self.mask + 1
        return value

    def is_sna(self, raw: int) -> bool:
        """Signal-not-available patterns: all bits set; the extreme raw values of a signed or offset field."""
        if self.signed:
            top = self.mask >> 1
            return raw == top or raw == -top - 1
        return raw == self.mask or (raw == 0 and self.offset != 0.0)


def _field(sig: Signal, msg: Message, where: str) -> BitField:
    """The signal's BitField; a signal that the DBC puts beyond the message's length is a config error."""
    try:
        field = BitField.from_signal(sig, msg.length)
    except ValueError:
        field = None
    if field is None or field.min_bytes > msg.length:
        raise SignalError(f"{where}: {sig.name} does not fit in the {msg.length}-byte message {msg.name} "
                          "(a broken DBC)")
    return field


class InputDecoder:
    """Decodes one configured input (one or more averaged signals of one message) to SI units."""

    def __init__(self, kind: Kind, cfg: InputConfig, msg: Message, where: str,
                 dbc_cycle_s: float | None) -> None:
        self.kind = kind
        self.message = msg
        sigs = [find_signal(msg, name, f"{where} signal") for name in cfg.signal_names]
        for s in sigs:
            if s.is_float:
                raise ConfigError(f"{where} signal: {s.name} is an IEEE float signal, not supported")
        self.fields = tuple(_field(s, msg, f"{where} signal") for s in sigs)
        unit = cfg.unit if cfg.unit is not None else (sigs[0].unit or "")
        unit_where = f"{where} unit" if cfg.unit is not None else f"{where} (DBC unit of {sigs[0].name})"
        factor = speed_factor if kind is Kind.SPEED else accel_factor
        to_si = factor(unit, where=unit_where)
        for s in sigs[1:] if cfg.unit is None else ():  # one factor converts the mean of all the signals
            if factor(s.unit or "", where=f"{where} (DBC unit of {s.name})") != to_si:
                raise ConfigError(f"{where} signals: {sigs[0].name} is in {unit!r} but {s.name} in "
                                  f"{s.unit!r}; pick signals of one unit")
        self.gain = to_si * cfg.scale  # physical DBC value -> SI value
        self.valid_field = (_field(find_signal(msg, cfg.valid.signal, f"{where} valid.signal"), msg,
                                   f"{where} valid.signal") if cfg.valid else None)
        self.valid_equals = cfg.valid.equals if cfg.valid else 0
        self.multiplexers = self._multiplexers(sigs, cfg, msg, where)
        # raw values may be written as bit patterns (0x800 for a 12-bit signed field) or signed (-2048)
        self.invalid_raw = frozenset(cfg.invalid_values) | frozenset(
            v - (f.mask + 1) for f in self.fields if f.signed
            for v in cfg.invalid_values if f.mask >> 1 < v <= f.mask)
        self.sna = cfg.sna
        self.lo = -math.inf if cfg.min is None else cfg.min
        self.hi = math.inf if cfg.max is None else cfg.max
        # a multiplexed input comes in some of its message's frames: the DBC cycle time is not its period
        dbc_s = None if self.multiplexers else dbc_cycle_s
        self.dbc_period_s = cfg.period_ms / 1000.0 if cfg.period_ms is not None else dbc_s
        self.unit = unit
        self.drops: Counter[str] = Counter()  # this input's own drops (its signals); a frame's: Route.drops
        self.value = math.nan  # SI value in the latest frame of the message (see Decoder.samples)

    @staticmethod
    def _multiplexers(sigs: Sequence[Signal], cfg: InputConfig, msg: Message,
                      where: str) -> tuple[tuple[BitField, frozenset[int]], ...]:
        """The multiplexer fields and values under which all of the input's signals (validity flag included)
        are in a frame; a :class:`SignalError` when no frame has them all."""
        named = [(s, f"{where} signal") for s in sigs]
        if cfg.valid is not None:
            flag_where = f"{where} valid.signal"
            named.append((find_signal(msg, cfg.valid.signal, flag_where), flag_where))
        values: dict[str, frozenset[int]] = {}
        for sig, sig_where in named:
            for mux, ids in multiplexer_values(sig, msg, sig_where).items():
                before = values.get(mux, ids)
                values[mux] = before & ids
                if not values[mux]:
                    names = ", ".join(s.name for s, _ in named)
                    raise SignalError(f"{where} signal: {names} are never in one frame of {msg.name} "
                                      f"(multiplexer {mux} values {sorted(before)} and {sorted(ids)})")
        return tuple((_field(find_signal(msg, mux, where), msg, f"{where} multiplexer"), ids)
                     for mux, ids in sorted(values.items()))

    def decode(self, data: bytes | bytearray) -> float:
        """SI value of the input in a frame that passed the frame checks, or NaN (with
        ``drops[reason] += 1``) when it gives none."""
        vf = self.valid_field
        if vf is not None and vf.raw(data) != self.valid_equals:
            self.drops["flagged invalid"] += 1
            return math.nan
        total = 0.0
        count = 0
        for f in self.fields:
            raw = f.raw(data)
            if (self.sna and f.is_sna(raw)) or raw in self.invalid_raw:
                continue
            total += raw * f.scale + f.offset
            count += 1
        if count == 0:
            self.drops["not available"] += 1
            return math.nan
        value = total / count * self.gain
        if not self.lo <= value <= self.hi:  # NaN fails this too
            self.drops["implausible"] += 1
            return math.nan
        return value


class Route:
    """One input message: the inputs it carries, the frame checks they share, its frame-level drops, and the
    frames it decoded in the other format (:attr:`other_format`) or at another length (:attr:`lengths`)."""

    __slots__ = ("_selectors", "drops", "inputs", "is_fd", "length", "lengths", "min_bytes", "mux_fields",
                 "other_format")

    def __init__(self, inputs: Sequence[InputDecoder]) -> None:
        msg = inputs[0].message
        self.inputs = tuple(inputs)
        self.length: int = msg.length
        self.is_fd = bool(msg.is_fd) or msg.length > CLASSIC_MAX_BYTES  # the message's format
        self.drops: Counter[str] = Counter()  # drops of whole frames (each input of the message misses it)
        self.other_format = 0  # frames decoded whose FD flag is not the message's format
        self.lengths: Counter[int] = Counter()  # frames decoded at another length than the message's, by it
        # the multiplexer fields of the inputs' signals, each read once per frame (none: the usual case)
        self.mux_fields = tuple(dict.fromkeys(f for dec in inputs for f, _ids in dec.multiplexers))
        self._selectors = tuple((dec, tuple((self.mux_fields.index(f), ids) for f, ids in dec.multiplexers))
                                for dec in inputs)
        fields = [*self.mux_fields, *(f for dec in inputs for f in dec.fields),
                  *(dec.valid_field for dec in inputs if dec.valid_field is not None)]
        self.min_bytes = max(f.min_bytes for f in fields)  # the payload bytes the message's signals use

    def fits(self, length: int) -> bool:
        """A frame of ``length`` bytes (not the message's) holds the signals where the DBC puts them: it is on
        the other side of 8 bytes from the message (the other platform's frame) and long enough."""
        return ((length <= CLASSIC_MAX_BYTES) != (self.length <= CLASSIC_MAX_BYTES)
                and length >= self.min_bytes)

    def misfit(self, length: int) -> str:
        """The drop reason of a frame of ``length`` bytes that :meth:`fits` refused."""
        across = (length <= CLASSIC_MAX_BYTES) != (self.length <= CLASSIC_MAX_BYTES)
        return "too short for its signals" if across else "wrong dlc"

    def resized(self, data: bytes | bytearray) -> bytes | bytearray:
        """A payload that :meth:`fits`, cut or zero-padded to the message's length (the padding is in no
        field: the fields' shifts are the message length's)."""
        self.lengths[len(data)] += 1
        if len(data) > self.length:
            return data[:self.length]
        return bytes(data) + bytes(self.length - len(data))

    def present(self, data: bytes | bytearray) -> tuple[InputDecoder, ...]:
        """The inputs whose signals are in this frame, by its multiplexer values."""
        raws = [f.raw(data) for f in self.mux_fields]
        return tuple(dec for dec, needs in self._selectors if all(raws[i] in ids for i, ids in needs))


class Decoder:
    """The one path from CAN frames to samples (:meth:`samples`), routed by (arbitration id, extended flag)
    to the input decoders of that message."""

    def __init__(self, inputs: Sequence[InputDecoder]) -> None:
        self.inputs = tuple(inputs)
        grouped: dict[tuple[int, bool], list[InputDecoder]] = {}
        for dec in inputs:
            m = dec.message
            grouped.setdefault((m.frame_id, bool(m.is_extended_frame)), []).append(dec)
        self._routes = {key: Route(v) for key, v in grouped.items()}
        self._route_of = {id(dec): route for route in self._routes.values() for dec in route.inputs}

    @property
    def keys(self) -> list[tuple[int, bool]]:
        """(arbitration id, is_extended) of every input message, for the bus filters."""
        return list(self._routes)

    def samples(self, msg: can.Message) -> tuple[InputDecoder, ...] | None:
        """The samples ``msg`` carries. None when it carries none of ours: an error frame, another message,
        a frame of our message whose multiplexer values select none of our signals, or a non-finite
        timestamp (counted ``bad timestamp``). Otherwise the inputs of its message, each
        with its ``value`` from this frame: SI, or NaN when the frame gives none (a failed frame check,
        counted once in its :class:`Route`'s drops: remote, wrong length or too short for its signals; or
        a signal's problem, counted in the input's drops). The FD flag is not checked (module docstring)."""
        if msg.is_error_frame:
            return None
        route = self._routes.get((msg.arbitration_id, msg.is_extended_id))
        if route is None:
            return None
        if not isfinite(msg.timestamp):
            route.drops["bad timestamp"] += 1
            return None
        data: bytes | bytearray = msg.data
        inputs = route.inputs
        size = len(data)
        if msg.is_remote_frame:
            reason = "remote frame"
        elif size != route.length and not route.fits(size):
            reason = route.misfit(size)
        else:
            if size != route.length:
                data = route.resized(data)
            if msg.is_fd != route.is_fd:
                route.other_format += 1
            if route.mux_fields:
                inputs = route.present(data)
                if not inputs:
                    return None
            for dec in inputs:
                dec.value = dec.decode(data)
            return inputs
        route.drops[reason] += 1
        for dec in inputs:
            dec.value = math.nan
        return inputs

    @property
    def drops(self) -> Counter[str]:
        """Every drop so far by reason: a whole frame's once, a signal's once per input."""
        total: Counter[str] = Counter()
        for route in self._routes.values():
            total.update(route.drops)
        for dec in self.inputs:
            total.update(dec.drops)
        return total

    def route(self, dec: InputDecoder) -> Route:
        """The route of ``dec``'s message (its frame checks and counts, shared with the message's other
        inputs)."""
        return self._route_of[id(dec)]

    def input_drops(self, dec: InputDecoder) -> Counter[str]:
        """The drops of one input: the whole frames of its message that were dropped, and its own."""
        out = Counter(self._route_of[id(dec)].drops)
        out.update(dec.drops)
        return out

    def period_s(self, kind: Kind) -> float | None:
        """Expected period of ``kind`` from the config or the DBC cycle time (None: learn it)."""
        for dec in self.inputs:
            if dec.kind is kind:
                return dec.dbc_period_s
        return None


def build_decoder(cfg: Config, vehicle: VehicleDbc) -> Decoder:
    """Resolve the configured inputs in the vehicle DBC once; errors name the config key."""
    decoders = []
    cycles: dict[int, float | None] = {}  # each message's DBC cycle time, read (and warned about) once
    for kind, inp, table in ((Kind.SPEED, cfg.speed, "speed"), (Kind.ACCEL, cfg.accel, "accel")):
        where = f"{cfg.source_of(table)}: [{table}]"
        msg = vehicle.find_message(inp.message, f"{where} message")
        if inp.period_ms is None and id(msg) not in cycles:
            cycles[id(msg)] = vehicle.cycle_time_s(msg)
        decoders.append(InputDecoder(kind, inp, msg, where, cycles.get(id(msg))))
    return Decoder(decoders)
