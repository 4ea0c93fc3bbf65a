"""The one reader of reference CSVs (a simulator's truth, a real drive's reference) and of estimate CSVs.

Format: UTF-8 text (a leading BOM is allowed), a header line of column names, one comma-separated row per
sample. A unit in parentheses after a name is ignored (``t_s(boot)`` is ``t_s``). ``t`` (or ``t_s``) is the
time in s on the log's clock and must be a finite number in every row; a reference also needs ``slope_deg``
(deg), or else one grade column (``grade_pct`` or ``*_grade_pct``, %, as a real drive's reference has it),
and may have the simulator's other truth columns (:data:`.sim.writer.TRUTH_COLUMNS`; ``speed_mps`` is used
for the standstill metric): those are numbers, ``nan`` (any case), an empty field or an infinite number
being an unknown value.
A reference's other columns are kept as text, unchecked. Blank lines are skipped.

Refused with a one-line :class:`.LogError` naming the file and line: bytes that are not UTF-8, a NUL byte, a
line over 1 MiB, broken CSV quoting, a row with more or fewer fields than the header, a field that is not a
number, a row without a time, a header without a required column or with a repeated one, no data rows, a
file over :data:`MAX_BYTES`.

Repaired, and counted in :meth:`Reference.summary`: rows out of time order are sorted (stably), and of rows
with the same time only the first in the file is kept. Rows whose ``slope_deg`` is unknown are kept (the
metrics need the regular time grid) and skipped by every metric (:func:`.evaluate.evaluate`).
"""

from __future__ import annotations

import codecs
import csv
import math
import re
from array import array
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from slope_daemon.errors import LogError
from slope_daemon.files import open_stream
from slope_daemon.sim.writer import TRUTH_COLUMNS

FloatArray = NDArray[np.float64]
Table = dict[str, NDArray[np.generic]]

MAX_BYTES = 256 * 2**20  # 2.5 million rows of the simulator's truth: 7 h at 100 Hz
MAX_LINE = 2**20  # bytes (characters) of one line
_CHUNK = 2**20
_UNKNOWN = {"", "nan", "+nan", "-nan"}


def _lines(path: str | Path) -> Iterator[str]:
    """The file's lines (ending in ``\\n``, the last one maybe not), read once in chunks: a FIFO works, memory
    is bounded by a chunk and a line (a longer line is refused), ``/dev/zero`` stops at its first NUL."""
    decoder = codecs.getincrementaldecoder("utf-8-sig")("strict")
    carry, lines, size = "", 0, 0
    try:
        with open_stream(Path(path), "CSV file", LogError) as f:
            while True:
                chunk = f.read(_CHUNK)
                size += len(chunk)
                if size > MAX_BYTES:
                    raise LogError(f"{path}: larger than {MAX_BYTES // 2**20} MiB, too large to evaluate")
                if b"\0" in chunk:
                    line = lines + chunk.count(b"\n", 0, chunk.index(b"\0")) + 1
                    raise LogError(f"{path}: line {line}: a NUL byte; not a text CSV")
                pending = len(decoder.getstate()[0])  # an incomplete character from the chunk before
                try:
                    text = carry + decoder.decode(chunk, final=not chunk)
                except UnicodeDecodeError as e:
                    line = lines + chunk.count(b"\n", 0, max(e.start - pending, 0)) + 1
                    raise LogError(f"{path}: line {line}: bytes that are not UTF-8 text") from e
                *complete, carry = text.split("\n")
                yield from (line + "\n" for line in complete)
                if not chunk:
                    break
                lines += chunk.count(b"\n")
                if len(carry) > MAX_LINE:
                    raise LogError(f"{path}: line {lines + 1}: over {MAX_LINE // 2**10} KiB, not a row")
    except OSError as e:
        raise LogError(f"{path}: cannot read ({e.strerror})") from e
    if carry:
        yield carry


def _number(path: str | Path, line: int, key: str, text: str) -> float:
    word = text.strip()
    if word.lower() in _UNKNOWN:
        return float("nan")
    try:
        return float(word)
    except ValueError:
        raise LogError(f"{path}: line {line}: column {key!r}: {word[:40]!r} is not a number") from None


def _name(field: str) -> str:
    """A header field without spaces and without a unit in parentheses at its end."""
    return re.sub(r"\s*\([^()]*\)$", "", field.strip())


def _reference_number(key: str) -> bool:
    return key in TRUTH_COLUMNS or key.endswith("_grade_pct")


def read_table(path: str | Path, required: tuple[str, ...], text: Collection[str] = (),
               numeric: Callable[[str], bool] | None = None) -> Table:
    """The columns of a CSV in file order: the ``numeric`` ones (default: all but ``text``) as float64
    (unknown = NaN), the others as text. Rows as in the file (not sorted); ``t`` finite in every row."""
    reader = csv.reader(_lines(path), strict=True)
    start = 1  # the line a record starts on (a quoted field may span lines)
    try:
        header = [_name(field) for field in next(reader, [])]
        if "t" not in header and "t_s" in header:
            header[header.index("t_s")] = "t"
        missing = [k for k in required if k not in header]
        if missing:
            raise LogError(f"{path}: missing column(s) {', '.join(missing)}")
        repeated = sorted({k for k in header if header.count(k) > 1})
        if repeated:
            raise LogError(f"{path}: column(s) {', '.join(repeated)} appear more than once in the header")
        words = [key in text or (numeric is not None and not numeric(key)) for key in header]
        columns: list[array[float] | list[str]] = [[] if w else array("d") for w in words]
        start = reader.line_num + 1
        for row in reader:
            if row and (len(row) > 1 or row[0].strip()):
                if len(row) != len(header):
                    raise LogError(f"{path}: line {start}: {len(row)} fields, the header has {len(header)}")
                for key, column, field in zip(header, columns, row, strict=True):
                    if isinstance(column, list):
                        column.append(field.strip())
                        continue
                    value = _number(path, start, key, field)
                    if key == "t" and not math.isfinite(value):
                        raise LogError(f"{path}: line {start}: column 't' has no time ({field.strip()!r})")
                    column.append(value)
            start = reader.line_num + 1
    except csv.Error as e:
        raise LogError(f"{path}: line {start}: not CSV ({e})") from e
    if not columns or not len(columns[0]):
        raise LogError(f"{path}: no data rows")
    return {key: np.array(c) if isinstance(c, list) else np.frombuffer(c, dtype=np.float64).copy()
            for key, c in zip(header, columns, strict=True)}


@dataclass(frozen=True)
class Reference:
    """A reference read by :func:`load_reference`: sorted by ``t``, one row per time."""

    path: str
    columns: Table
    rows: int  # data rows in the file
    out_of_order: int  # rows earlier than a row above them in the file (sorted)
    duplicates: int  # rows dropped because an earlier row of the file has the same time
    unknown: int  # kept rows whose slope_deg is unknown (NaN)
    slope_from: str = "slope_deg"  # the column the slope was read from (a grade in % is converted)

    @property
    def t_s(self) -> FloatArray:
        return np.asarray(self.columns["t"], dtype=np.float64)

    def summary(self) -> str:
        """One line: what was read and what was repaired."""
        t = self.t_s
        notes = [f"{self.rows} rows, t {t[0]:.3f} .. {t[-1]:.3f} s"]
        if self.slope_from != "slope_deg":
            notes.append(f"slope = atan({self.slope_from} / 100)")
        if self.out_of_order:
            notes.append(f"{self.out_of_order} out of time order (sorted)")
        if self.duplicates:
            notes.append(f"{self.duplicates} with a repeated time (dropped, the first kept)")
        if self.unknown:
            notes.append(f"{self.unknown} with an unknown slope (skipped in every metric)")
        return f"reference {self.path}: " + "; ".join(notes)

    def repaired(self) -> bool:
        return bool(self.out_of_order or self.duplicates or self.unknown)


def load_reference(path: str | Path) -> Reference:
    """Read, sort and de-duplicate a reference CSV (see the module docstring)."""
    table = read_table(path, ("t",), numeric=_reference_number)
    slope_from = "slope_deg"
    if slope_from not in table:
        grades = ["grade_pct"] if "grade_pct" in table else [k for k in table if k.endswith("_grade_pct")]
        if len(grades) != 1:
            raise LogError(f"{path}: missing column slope_deg (or a single grade_pct column; found "
                           f"{', '.join(grades) or 'none'})")
        slope_from = grades[0]
        table["slope_deg"] = np.degrees(np.arctan(np.asarray(table[slope_from], dtype=np.float64) / 100.0))
    t = np.asarray(table["t"], dtype=np.float64)
    n = len(t)
    out_of_order = int(np.sum(t[1:] < np.maximum.accumulate(t)[:-1]))
    order = np.argsort(t, kind="stable")
    first = np.concatenate(([True], np.diff(t[order]) > 0.0))
    keep = order[first]
    columns = {k: v[keep] for k, v in table.items()}
    unknown = int(np.sum(~np.isfinite(np.asarray(columns["slope_deg"], dtype=np.float64))))
    return Reference(str(path), columns, n, out_of_order, n - len(keep), unknown, slope_from)


def require_overlap(est_t_s: FloatArray, ref_t_s: FloatArray, est_name: str, ref_name: str) -> None:
    """A LogError unless the two time spans (each of at least one row) overlap: a reference from another
    drive, or on another clock."""
    e0, e1 = float(np.min(est_t_s)), float(np.max(est_t_s))
    r0, r1 = float(np.min(ref_t_s)), float(np.max(ref_t_s))
    if min(e1, r1) < max(e0, r0):
        raise LogError(f"{est_name} (t {e0:.3f} .. {e1:.3f} s) and {ref_name} (t {r0:.3f} .. {r1:.3f} s) "
                       "do not overlap in time: a reference of another drive or another clock?")
