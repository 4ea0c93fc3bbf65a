"""reference: generated families of damaged reference CSVs, made from a simulated and replayed drive.

Every family is checked through the command line (no traceback, the documented exit code, one line naming
the file and line) and against metrics computed here, independently of the reader and of ``evaluate``'s
alignment code, on the clean, sorted, NaN-free rows.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import pytest

from slope_daemon.cli import main
from slope_daemon.errors import LogError
from slope_daemon.tools import reference
from slope_daemon.tools.evaluate import Metrics, evaluate, load_estimates
from slope_daemon.tools.reference import load_reference, read_table

SCENARIO, SEED = "garage-ramp", 3  # grade steps, standstills and hills: every metric has a value
MAX_AGE_S = 0.1


@dataclass(frozen=True)
class Drive:
    log: Path
    est: Path
    truth: Path
    header: str
    body: tuple[str, ...]  # the truth's data lines, as the simulator wrote them
    estimates: dict[str, np.ndarray]
    clean: Metrics  # on the truth as written


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Drive:
    d = tmp_path_factory.mktemp("drive")
    log, truth, est = d / "drive.log", d / "truth.csv", d / "est.csv"
    assert main(["simulate", "--scenario", SCENARIO, "--seed", str(SEED), "--log", str(log),
                 "--truth", str(truth)]) == 0
    assert main(["replay", str(log), "--out", str(est)]) == 0
    header, *body = truth.read_text(encoding="utf-8").splitlines()
    estimates = load_estimates(est)
    return Drive(log, est, truth, header, tuple(body), estimates, evaluate(estimates, _parse(header, body)))


def _write(path: Path, header: str, lines: list[str]) -> Path:
    path.write_text(header + "\n" + "".join(line + "\n" for line in lines), encoding="utf-8")
    return path


def _parse(header: str, lines: list[str]) -> dict[str, np.ndarray]:
    """The generated rows as arrays, by the csv module and float() (not by the reader under test)."""
    rows = list(csv.reader(lines))
    return {k: np.array([float(r[j]) if r[j] else math.nan for r in rows])
            for j, k in enumerate(header.split(","))}


def _same(a: float, b: float, rel: float = 0.0) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == b or math.isclose(a, b, rel_tol=rel, abs_tol=rel)


def _assert_equal(got: Metrics, want: Metrics) -> None:
    for f in fields(Metrics):
        if f.name != "steps":
            assert _same(getattr(got, f.name), getattr(want, f.name)), f.name
    assert len(got.steps) == len(want.steps)


def _run(capsys: pytest.CaptureFixture[str], *argv: str | Path) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return code, out, err


def _expected(est: dict[str, np.ndarray], truth: dict[str, np.ndarray]) -> dict[str, float]:
    """The metrics that are direct statistics of the counted samples, from the module docstring's rules:
    truth rows sorted, unique and known; estimates interpolated between usable rows at most 0.1 s away."""
    te, ye, se = est["t"], est["slope_deg"], est["sigma_deg"]
    status = est["status"]
    usable = np.isin(status, ["valid", "degraded"])
    settle = float(te[np.argmax(status == "valid")])
    tt, yt, speed = truth["t"], truth["slope_deg"], truth["speed_mps"]
    known = np.isfinite(yt)
    p = np.array([np.max(np.flatnonzero(te <= t), initial=-1) for t in tt])  # the rows either side
    q = np.array([np.min(np.flatnonzero(te >= t), initial=len(te)) for t in tt])
    inside = (p >= 0) & (q < len(te))
    p, q = np.where(inside, p, 0), np.where(inside, q, 0)
    fresh = (tt - te[p] <= MAX_AGE_S) & (te[q] - tt <= MAX_AGE_S)
    ok = inside & known & (tt >= settle) & usable[p] & usable[q] & fresh
    u = usable & np.isfinite(ye)
    y = np.interp(tt, te[u], ye[u])
    sig = np.interp(tt, te[u], se[u])
    e = (y - yt)[ok]
    base = ((tt >= settle) & known).sum()
    out = {"n": float(e.size), "coverage": ok.sum() / base if base else math.nan,
           "settle_time_s": settle - float(tt[0])}
    stats: dict[str, Callable[[np.ndarray], float]] = {
        "err_min_deg": np.min, "err_max_deg": np.max, "err_var_deg2": np.var, "bias_deg": np.mean,
        "rmse_deg": lambda x: np.sqrt(np.mean(x**2)), "p95_deg": lambda x: np.percentile(np.abs(x), 95),
        "max_abs_deg": lambda x: np.max(np.abs(x))}
    out.update({k: float(f(e)) if e.size else math.nan for k, f in stats.items()})
    out["sigma2_fraction"] = float(np.mean(np.abs(e) <= 2 * sig[ok])) if e.size else math.nan
    rows = np.flatnonzero(np.isfinite(speed))  # standstills on the rows whose speed is known
    worst = math.nan
    i = 0
    while i < rows.size:
        if speed[rows[i]] >= 1e-3:
            i += 1
            continue
        j = i
        while j + 1 < rows.size and speed[rows[j + 1]] < 1e-3:
            j += 1
        seg = np.arange(rows[i], rows[j] + 1)
        seg = seg[ok[seg] & (tt[seg] >= tt[rows[i]] + 2.0)]
        if seg.size >= 10:
            m = float(np.mean(y[seg] - yt[seg]))
            worst = m if math.isnan(worst) or abs(m) > abs(worst) else worst
        i = j + 1
    out["standstill_err_deg"] = worst
    return out


def _check(got: Metrics, want: dict[str, float]) -> None:
    for k, v in want.items():
        assert _same(float(getattr(got, k)), v, rel=1e-9), (k, getattr(got, k), v)


def _check_text(m: Metrics, text: str) -> None:
    """Every NaN metric is printed n/a; no fake 100 % coverage or 0.00 s delay without samples."""
    lines = dict(line.split("  ", 1) for line in text.splitlines()[1:])
    names = {"coverage": "coverage", "delay_s": "response delay", "rmse_deg": "RMSE",
             "p95_deg": "p95 |error|",
             "max_abs_deg": "max |error|", "standstill_err_deg": "standstill error",
             "overshoot_pct": "overshoot (worst step)", "sigma2_fraction": "|error| <= 2 sigma"}
    for attr, name in names.items():
        assert (lines[name].strip() == "n/a") == math.isnan(getattr(m, attr)), name


def _out_of_order(t: np.ndarray) -> int:
    late, count = -math.inf, 0
    for x in t:
        count += x < late
        late = max(late, x)
    return count


ORDER_KINDS = ("shuffle", "reverse", "swap-pairs", "duplicates", "conflicting-duplicates",
               "shuffled-duplicates")


def _reorder(kind: str, body: list[str], rng: np.random.Generator) -> list[str]:
    if kind == "shuffle":
        return [body[i] for i in rng.permutation(len(body))]
    if kind == "reverse":
        return body[::-1]
    if kind == "swap-pairs":
        out = list(body)
        for i in range(0, len(out) - 1, 2):
            out[i], out[i + 1] = out[i + 1], out[i]
        return out
    picks = set(rng.choice(len(body), size=int(rng.integers(1, len(body) // 3)), replace=False).tolist())
    out = []
    for i, line in enumerate(body):
        out.append(line)
        if i in picks:
            t, slope, *rest = line.split(",")
            conflicting = ",".join([t, f"{float(slope) + 5.0:.6f}", *rest])
            copy = conflicting if kind == "conflicting-duplicates" else line
            out.extend([copy] * int(rng.integers(1, 4)))  # the first row of a time is kept
    if kind == "shuffled-duplicates":  # a stable sort keeps the file's first row of each time
        out = [out[i] for i in rng.permutation(len(out))]
    return out


@pytest.mark.parametrize("seed", range(2))
@pytest.mark.parametrize("kind", ORDER_KINDS)
def test_order_and_duplicates_give_the_clean_metrics_with_counts(
        drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str, seed: int) -> None:
    lines = _reorder(kind, list(drive.body), np.random.default_rng(seed))
    path = _write(tmp_path / f"{kind}.csv", drive.header, lines)
    t = _parse(drive.header, lines)["t"]
    ref = load_reference(path)
    assert (ref.rows, ref.duplicates, ref.out_of_order) == (len(lines), len(lines) - len(drive.body),
                                                            _out_of_order(t))
    est, clean = drive.estimates, drive.clean
    _assert_equal(evaluate(est, ref.columns), clean)
    code, out, _ = _run(capsys, "evaluate", drive.est, path)
    assert code == 0
    first, table = out.split("\n", 1)
    assert table.strip() == clean.format()
    if ref.out_of_order:
        assert f"{ref.out_of_order} out of time order (sorted)" in first
    if ref.duplicates:
        assert f"{ref.duplicates} with a repeated time (dropped, the first kept)" in first


DAMAGE = ("short-row", "long-row", "word", "open-quote", "stray-quote", "latin-1", "lone-byte", "surrogate",
          "nul", "no-time")


def _damage(kind: str, line: str, rng: np.random.Generator) -> bytes:
    """The line with one defect of ``kind``."""
    if kind == "short-row":
        return line.rsplit(",", int(rng.integers(1, 4)))[0].encode()
    if kind == "long-row":
        return (line + ",1" * int(rng.integers(1, 4))).encode()
    if kind == "word":
        t, _, *rest = line.split(",")
        return ",".join([t, ["abc", "1.2.3", "0x1f", "--1"][int(rng.integers(4))], *rest]).encode()
    if kind in ("open-quote", "stray-quote"):  # a quote that never closes, or text after a closing one
        fields = line.split(",")
        j = int(rng.integers(len(fields)))
        fields[j] = '"' + fields[j] if kind == "open-quote" else f'"{fields[j]}"x'
        return ",".join(fields).encode()
    if kind == "no-time":
        return (["nan", "", "inf", "-inf"][int(rng.integers(4))] + line[line.index(","):]).encode()
    text = line.encode()
    tail = {"latin-1": "é".encode("latin-1"), "lone-byte": bytes([int(rng.integers(0x80, 0x100))]),
            "surrogate": b"\xed\xa0\x80", "nul": b"\0"}[kind]
    at = int(rng.integers(len(text) + 1))
    return text[:at] + tail + text[at:]


@pytest.mark.parametrize("seed", range(2))
@pytest.mark.parametrize("kind", DAMAGE)
def test_a_damaged_row_is_refused_naming_file_and_line(
        drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
        kind: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    if seed:  # the file is read in chunks: a defect anywhere in a chunk, or across two, is placed right
        monkeypatch.setattr(reference, "_CHUNK", int(rng.integers(3, 300)))
    row = int(rng.integers(len(drive.body)))
    data = [line.encode() for line in drive.body]
    data[row] = _damage(kind, drive.body[row], rng)
    path = tmp_path / f"{kind}.csv"
    path.write_bytes(drive.header.encode() + b"\n" + b"".join(x + b"\n" for x in data))
    code, out, err = _run(capsys, "evaluate", drive.est, path)
    assert (code, out) == (LogError.exit_code, "")
    assert err.startswith(f"slope-daemon: {path}: line {row + 2}: ") and err.count("\n") == 1, err
    if kind not in ("surrogate", "latin-1", "lone-byte", "nul"):  # the estimates go through the same reader
        est_lines = drive.est.read_text().splitlines()
        est = tmp_path / "est.csv"
        broken = _damage(kind, est_lines[row + 1], rng).decode()
        est.write_text("\n".join([*est_lines[: row + 1], broken, *est_lines[row + 2:]]) + "\n")
        code, _, err = _run(capsys, "evaluate", est, drive.truth)
        assert code == LogError.exit_code and err.startswith(f"slope-daemon: {est}: line {row + 2}: "), err


NAN_FRACTIONS = (0.0, 0.01, 0.1, 0.5, 0.9, 0.99, 1.0)


def _blank(lines: list[str], fraction: float, pattern: str, whole_row: bool, rng: np.random.Generator
           ) -> list[str]:
    n = len(lines)
    k = round(fraction * n)
    if pattern == "rows":
        rows = rng.choice(n, size=k, replace=False)
    else:
        start = int(rng.integers(0, n - k + 1))
        rows = np.arange(start, start + k)
    out = list(lines)
    for i in rows.tolist():
        t, *rest = out[i].split(",")
        word = ["nan", "NaN", "", "-nan"][int(rng.integers(4))]
        rest = [word] * len(rest) if whole_row else [word, *rest[1:]]
        out[i] = ",".join([t, *rest])
    return out


@pytest.mark.parametrize("whole_row", [False, True])
@pytest.mark.parametrize("pattern", ["rows", "block"])
@pytest.mark.parametrize("fraction", NAN_FRACTIONS)
def test_unknown_rows_are_skipped_in_every_metric(
        drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str], fraction: float, pattern: str,
        whole_row: bool) -> None:
    rng = np.random.default_rng(round(fraction * 100) + 7 * whole_row + 31 * (pattern == "rows"))
    lines = _blank(list(drive.body), fraction, pattern, whole_row, rng)
    path = _write(tmp_path / "nan.csv", drive.header, lines)
    truth = _parse(drive.header, lines)
    est = drive.estimates
    code, out, _ = _run(capsys, "evaluate", drive.est, path)
    assert code == 0
    m = evaluate(est, load_reference(path).columns)
    assert out.strip().split("\n", 1)[1] == m.format()
    _check(m, _expected(est, truth))
    _check_text(m, out)
    unknown = int(np.isnan(truth["slope_deg"]).sum())
    assert (f"{unknown} with an unknown slope" in out.split("\n")[0]) == (unknown > 0)
    clean = drive.clean
    clean_steps = [(s.t_s, s.size_deg) for s in clean.steps]
    for s in m.steps:  # an unknown row can hide a step, never make one
        assert any(abs(s.t_s - t) < 0.05 and s.size_deg == pytest.approx(size) for t, size in clean_steps)
    if fraction == 0.0:
        _assert_equal(m, clean)
    if pattern == "rows" and fraction <= 0.5:  # the best lag is found on the known pairs
        # 0.03 s: the retuned default follows the accelerometer more closely, its best lag moves by up to
        # 0.02 s when half of the rows are unknown
        assert m.delay_s == pytest.approx(clean.delay_s, abs=0.03)
    if m.n < 10:
        assert math.isnan(m.delay_s)


SHIFTS = (-2.0, -1.001, -0.999, -0.6, -0.25, 0.1, 0.5, 0.9, 0.999, 1.001, 3.0)  # in spans of the drive


@pytest.mark.parametrize("shift", SHIFTS)
def test_shifted_spans_are_evaluated_on_the_overlap_or_refused(
        drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str], shift: float) -> None:
    t0, t1 = (float(drive.body[i].split(",", 1)[0]) for i in (0, -1))
    est = drive.estimates
    span = t1 - t0
    delta = round(shift * span, 2)
    lines = []
    for line in drive.body:
        t, rest = line.split(",", 1)
        lines.append(f"{float(t) + delta:.6f},{rest}")
    path = _write(tmp_path / "shifted.csv", drive.header, lines)
    truth = _parse(drive.header, lines)
    te = np.asarray(est["t"], dtype=np.float64)
    overlap = min(te[-1], truth["t"][-1]) >= max(te[0], truth["t"][0])
    code, out, err = _run(capsys, "evaluate", drive.est, path)
    if not overlap:
        assert code == LogError.exit_code and err.count("\n") == 1
        assert f"{drive.est} (t {te[0]:.3f} .. {te[-1]:.3f} s) and {path} (t {truth['t'][0]:.3f} .. " in err
        assert "do not overlap in time" in err
        return
    assert code == 0
    m = evaluate(est, load_reference(path).columns)
    _check(m, _expected(est, truth))
    _check_text(m, out)


def test_replay_and_tune_truth_go_through_the_same_reader(
        drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    reversed_truth = _write(tmp_path / "reversed.csv", drive.header, list(drive.body)[::-1])
    code, out, _ = _run(capsys, "replay", drive.log, "--out", tmp_path / "est.csv", "--truth", reversed_truth)
    assert code == 0 and f"{len(drive.body) - 1} out of time order (sorted)" in out
    ragged = _write(tmp_path / "ragged.csv", drive.header, [*drive.body[:10], "1,2", *drive.body[10:]])
    code, out, err = _run(capsys, "replay", drive.log, "--out", tmp_path / "est2.csv", "--truth", ragged)
    assert code == LogError.exit_code and f"{ragged}: line 12: 2 fields, the header has" in err
    assert not (tmp_path / "est2.csv").exists()  # the truth is read before anything is written
    code, _, err = _run(capsys, "tune", drive.log, "--truth", ragged)
    assert code == LogError.exit_code and f"{ragged}: line 12: 2 fields, the header has" in err
    pairs = (line.split(",", 1) for line in drive.body)
    later = _write(tmp_path / "later.csv", drive.header, [f"{float(t) + 1e5:.6f},{r}" for t, r in pairs])
    code, _, err = _run(capsys, "tune", drive.log, "--truth", later)
    assert code == LogError.exit_code and "do not overlap in time" in err and err.count("\n") == 1


@pytest.mark.parametrize(("text", "why"), [
    ("", "missing column"), ("t,slope_deg\n", "no data rows"),
    ("t,speed_mps\n1,2\n", "missing column slope_deg"),
    ("t,slope_deg,t (s)\n1,2,3\n", r"column\(s\) t appear"), ("t,slope_deg\n\n\n", "no data rows"),
    ('t,slope_deg\n"1,2\n', "line 2: not CSV"), ("t,slope_deg\n1," + "9" * 2**21, "line 2: over"),
    ("t,slope_deg\n" + "1,2\n" * 2**17 + "3" * 2**21, f"line {2**17 + 2}: over")])
def test_files_without_usable_rows_or_columns_are_refused(tmp_path: Path, text: str, why: str) -> None:
    path = tmp_path / "ref.csv"
    path.write_text(text)
    with pytest.raises(LogError, match=f"^{path}: {why}"):
        load_reference(path)


def test_blank_lines_bom_and_spaces_are_accepted(tmp_path: Path) -> None:
    path = tmp_path / "ref.csv"
    path.write_text("\ufeff t , slope_deg \n\n 1.0 , 2.5 \n\n2.0,NAN\n")
    table = read_table(path, ("t", "slope_deg"))
    assert table["t"].tolist() == [1.0, 2.0] and table["slope_deg"][0] == 2.5
    assert math.isnan(table["slope_deg"][1])


HEADER_STYLES = {  # name: (time header, slope header, slope column written, extra text column)
    "units": ("t (s)", "slope_deg (deg)", "slope_deg", None),
    "boot-clock": ("t_s(boot)", "slope_deg", "slope_deg", None),
    "grade": ("t", "grade_pct", "grade_pct", None),
    "real-drive": ("t_s(boot)", "pose_grade_pct(vu/vh)", "grade_pct", "timestamp"),
}


@pytest.mark.parametrize("style", sorted(HEADER_STYLES))
def test_a_real_drives_reference_style_gives_the_same_metrics(
        drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str], style: str) -> None:
    time_name, slope_name, column, text = HEADER_STYLES[style]
    truth = _parse(drive.header, list(drive.body))
    header = [time_name, slope_name, "speed_mps"] + ([text] if text else [])
    raw = [line.split(",") for line in drive.body]
    cols = [drive.header.split(",").index(k) for k in ("t", column, "speed_mps")]
    lines = [",".join([*(r[j] for j in cols), *([f"2026-12-18 00:{i % 60:02d}"] if text else [])])
             for i, r in enumerate(raw)]
    path = _write(tmp_path / f"{style}.csv", ",".join(header), lines)
    code, out, _ = _run(capsys, "evaluate", drive.est, path)
    assert code == 0
    ref = load_reference(path)
    assert ref.slope_from == column.replace("grade_pct", slope_name.split("(")[0])
    assert ("slope = atan(" in out.split("\n")[0]) == (column != "slope_deg")
    m = evaluate(drive.estimates, ref.columns)
    for k, v in _expected(drive.estimates, truth).items():  # a grade with 6 decimals: 1e-6 deg from the slope
        got = float(getattr(m, k))
        assert (math.isnan(got) and math.isnan(v)) or got == pytest.approx(v, rel=1e-4, abs=1e-5), k
    assert len(m.steps) == len(drive.clean.steps)


@pytest.mark.parametrize("header", ["t,a_grade_pct,b_grade_pct", "t,speed_mps", "t,slope (deg)"])
def test_a_reference_without_one_slope_column_is_refused(tmp_path: Path, header: str) -> None:
    path = tmp_path / "ref.csv"
    path.write_text(header + "\n" + "1," * header.count(",") + "1\n")
    with pytest.raises(LogError, match=f"^{path}: missing column slope_deg .*found"):
        load_reference(path)
