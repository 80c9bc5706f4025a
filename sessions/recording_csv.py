"""The recording CSV contract (docs/design.md): read it strictly, write it atomically.

Columns (header row, SI units, one row per sample): ``t_s, theta_rad,
theta_dot_rad_s, tau_robot_nm`` required; ``theta_ref_rad``, ``tau_ext_nm``
(load cell or simulator truth) and ``phase`` (integer or mode name) optional.
Unknown extra columns are kept and ignored. A ``.gz`` path is read through gzip.

A broken file is refused with a :class:`RecordingError` naming the row (the
header is row 1, the first sample row 2) and the column: a missing column, text
in a number, an empty or non-finite required value, time that does not increase,
or a sample rate other than the one expected.

:func:`read_recording` first tries a fast path (numpy's C parser, chunk by chunk)
that accepts only clean files: plain ASCII, no quotes, every line with the header's
number of fields, every number parseable. Anything else, and any broken value, falls
back to the strict row-by-row parser, which names the row and column. Both give
the same arrays; a one-hour recording (7.2 M rows) reads in seconds.
"""

from __future__ import annotations

import csv
import gzip
import io
import math
import os
import tempfile
import warnings
from array import array
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from estimation.errors import RecordingError

REQUIRED = ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm")
OPTIONAL_NUMERIC = ("theta_ref_rad", "tau_ext_nm")
COLUMNS = REQUIRED + OPTIONAL_NUMERIC + ("phase",)
#: A sample interval may stray this far (relative) from the nominal one.
DT_TOLERANCE = 0.05


@dataclass
class Recording:
    """Arrays of one recording; optional channels are ``None`` when absent."""

    t_s: np.ndarray
    theta_rad: np.ndarray
    theta_dot_rad_s: np.ndarray
    tau_robot_nm: np.ndarray
    theta_ref_rad: np.ndarray | None = None
    tau_ext_nm: np.ndarray | None = None
    phase: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t_s.size)

    @property
    def dt_s(self) -> float:
        return float(np.median(np.diff(self.t_s))) if len(self) > 1 else math.nan

    @property
    def sample_rate_hz(self) -> float:
        return 1.0 / self.dt_s


def _open_text(path: str | os.PathLike) -> io.TextIOBase:
    p = Path(path)
    if p.suffix == ".gz":
        return io.TextIOWrapper(gzip.open(p, "rb"), encoding="utf-8-sig", newline="")
    return open(p, encoding="utf-8-sig", newline="")


def read_recording(path: str | os.PathLike, *, sample_rate_hz: float | None = 2000.0,
                   uniform: bool = True) -> Recording:
    """Read and validate a recording CSV (``.csv`` or ``.csv.gz``).

    ``sample_rate_hz`` is the rate the recording must have (within 1 %); ``None``
    accepts any uniform rate. ``uniform=False`` checks only that time increases: lost rows
    and jittered timestamps are then :func:`sample_grid`'s to measure.
    """
    rate = sample_rate_hz if uniform else _NOT_UNIFORM
    try:
        with _open_text(path) as fh:
            rec = _parse_clean(fh, sample_rate_hz=rate)
        if rec is not None:
            return rec
        with _open_text(path) as fh:
            return parse_recording(fh, sample_rate_hz=rate)
    except FileNotFoundError:
        raise RecordingError(f"no such file: {os.fspath(path)!r}") from None
    except (UnicodeDecodeError, gzip.BadGzipFile, EOFError) as exc:
        raise RecordingError(f"not a readable CSV file: {exc}") from None


def read_recording_stream(open_text: Callable[[], io.TextIOBase], *, max_rows: int | None = None,
                          sample_rate_hz: float | None = 2000.0) -> Recording:
    """:func:`read_recording` of the stream ``open_text()`` opens (again if the fast path
    declines): float64 arrays, never the whole text; past ``max_rows`` rows an error."""
    with open_text() as fh:
        rec = _parse_clean(fh, sample_rate_hz=sample_rate_hz, max_rows=max_rows)
    if rec is not None:
        return rec
    with open_text() as fh:
        return parse_recording(_bounded_lines(fh), sample_rate_hz=sample_rate_hz,
                               max_rows=max_rows)


def _bounded_lines(fh: io.TextIOBase) -> Iterable[str]:
    """The lines of ``fh``, none longer than :data:`MAX_LINE_CHARS` (else RecordingError)."""
    for row_no, line in enumerate(iter(lambda: fh.readline(MAX_LINE_CHARS + 1), ""), 1):
        if len(line) > MAX_LINE_CHARS:
            raise RecordingError(f"a line is over {MAX_LINE_CHARS} characters", row=row_no)
        yield line


def _too_many(n: int, max_rows: int | None) -> None:
    if max_rows is not None and n > max_rows:
        raise RecordingError(f"the recording has more than {max_rows} sample rows (limit)")


def parse_recording(lines: Iterable[str], *, sample_rate_hz: float | None = 2000.0,
                    max_rows: int | None = None) -> Recording:
    """Parse CSV lines (see :func:`read_recording`), at most ``max_rows`` rows."""
    reader = csv.reader(lines)
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise RecordingError("the file is empty; expected a header row", row=1) from None
    for name in REQUIRED:
        if name not in header:
            raise RecordingError(f"required column {name!r} is missing "
                                 f"(header: {', '.join(header)})", row=1, column=name)
    dupes = {h for h in header if header.count(h) > 1}
    if dupes:
        raise RecordingError(f"duplicate columns {sorted(dupes)}", row=1)
    index = {name: i for i, name in enumerate(header)}
    numeric = [c for c in header if c != "phase"]
    values: dict[str, array] = {c: array("d") for c in numeric}
    phase: list[str] = []
    has_phase = "phase" in index
    width = len(header)
    for row_no, row in enumerate(reader, start=2):
        if not row or (len(row) == 1 and not row[0].strip()):
            continue  # blank line
        if len(row) != width:
            raise RecordingError(f"expected {width} fields, found {len(row)}", row=row_no)
        _too_many(len(values["t_s"]) + 1, max_rows)
        for name in numeric:
            cell = row[index[name]].strip()
            if cell == "" or cell.lower() == "nan":
                if name in REQUIRED:
                    raise RecordingError("required value is empty or NaN", row=row_no,
                                         column=name)
                values[name].append(math.nan)
                continue
            try:
                v = float(cell)
            except ValueError:
                raise RecordingError(f"{cell!r} is not a number", row=row_no,
                                     column=name) from None
            if not math.isfinite(v) and name in REQUIRED:
                raise RecordingError(f"value {cell!r} is not finite", row=row_no, column=name)
            values[name].append(v)
        if has_phase:
            phase.append(row[index["phase"]].strip())
    n = len(values["t_s"])
    if n < 2:
        raise RecordingError(f"a recording needs at least 2 samples, found {n}")
    arrays = {name: np.frombuffer(values.pop(name), dtype=np.float64).copy()
              for name in list(values)}
    _check_time(arrays["t_s"], sample_rate_hz)
    extra = {c: arrays[c] for c in numeric if c not in REQUIRED + OPTIONAL_NUMERIC}
    if has_phase:
        extra_phase = np.asarray(phase, dtype=object)
    else:
        extra_phase = None
    return Recording(
        t_s=arrays["t_s"], theta_rad=arrays["theta_rad"],
        theta_dot_rad_s=arrays["theta_dot_rad_s"], tau_robot_nm=arrays["tau_robot_nm"],
        theta_ref_rad=arrays.get("theta_ref_rad"), tau_ext_nm=arrays.get("tau_ext_nm"),
        phase=extra_phase, extra=extra,
    )


#: Characters read per chunk by the fast path.
_CHUNK_CHARS = 1 << 22
#: The longest line a recording may have (over twice the csv module's field limit).
MAX_LINE_CHARS = 1 << 18


def _parse_clean(fh: io.TextIOBase, *, sample_rate_hz: float | None,
                 max_rows: int | None = None) -> Recording | None:
    """The fast path: a Recording for a clean file, ``None`` to use the strict parser.

    Field counts: the two ``loadtxt`` passes together use every column, so a line
    with too few fields fails one of them, and the comma count of each chunk must be
    ``(width - 1)`` per parsed row, so no line has too many. Only the time checks
    raise here (naming the row as the strict parser would); every other problem
    returns ``None`` so that the strict parser reports it.
    """
    header_line = fh.readline(MAX_LINE_CHARS)
    if not header_line or '"' in header_line or not header_line.isascii():
        return None
    header = [h.strip() for h in header_line.rstrip("\r\n").split(",")]
    if any(name not in header for name in REQUIRED) or len(set(header)) != len(header):
        return None
    width = len(header)
    numeric = [c for c in header if c != "phase"]
    numeric_idx = [header.index(c) for c in numeric]
    phase_idx = header.index("phase") if "phase" in header else None
    columns: list[list[np.ndarray]] = [[] for _ in numeric]
    phases: list[np.ndarray] = []
    while True:
        chunk = fh.read(_CHUNK_CHARS)
        if not chunk:
            break
        if not chunk.endswith("\n"):
            chunk += fh.readline(MAX_LINE_CHARS)
            if not chunk.endswith("\n") and fh.read(1):
                return None                     # a line too long: the strict parser says
        if "\r" in chunk:
            chunk = chunk.replace("\r\n", "\n")
        if '"' in chunk or "\r" in chunk or not chunk.isascii():
            return None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # "input contained no data" for blank lines
            try:
                block = np.loadtxt(io.StringIO(chunk), delimiter=",", usecols=numeric_idx,
                                   dtype=np.float64, comments=None, ndmin=2)
                if phase_idx is not None:
                    phase = np.loadtxt(io.StringIO(chunk), delimiter=",", usecols=[phase_idx],
                                       dtype=str, comments=None, ndmin=1)
                    if phase.shape[0] != block.shape[0]:
                        return None
                    phases.append(phase)
            except ValueError:
                return None
        if chunk.count(",") != (width - 1) * block.shape[0]:
            return None
        for j, col in enumerate(columns):
            col.append(np.ascontiguousarray(block[:, j]))
        _too_many(sum(c.size for c in columns[0]), max_rows)
    if not columns[0] or sum(c.size for c in columns[0]) < 2:
        return None
    arrays = {name: np.concatenate(col) for name, col in zip(numeric, columns, strict=True)}
    if not all(np.isfinite(arrays[name]).all() for name in REQUIRED):
        return None
    _check_time(arrays["t_s"], sample_rate_hz)
    phase_arr = None
    if phase_idx is not None:
        phase_arr = _labels(np.concatenate(phases))
    extra = {c: arrays[c] for c in numeric if c not in REQUIRED + OPTIONAL_NUMERIC}
    return Recording(
        t_s=arrays["t_s"], theta_rad=arrays["theta_rad"],
        theta_dot_rad_s=arrays["theta_dot_rad_s"], tau_robot_nm=arrays["tau_robot_nm"],
        theta_ref_rad=arrays.get("theta_ref_rad"), tau_ext_nm=arrays.get("tau_ext_nm"),
        phase=phase_arr, extra=extra,
    )


def _labels(raw: np.ndarray) -> np.ndarray:
    """Stripped ``str`` objects of a numpy string array (phases come in long runs)."""
    starts = np.flatnonzero(np.r_[True, raw[1:] != raw[:-1]])
    out = np.empty(raw.size, dtype=object)
    if starts.size <= 100_000:
        stops = np.r_[starts[1:], raw.size]
        for a, b in zip(starts.tolist(), stops.tolist(), strict=True):
            out[a:b] = str(raw[a]).strip()
        return out
    uniq, inverse = np.unique(raw, return_inverse=True)
    labels = np.empty(uniq.size, dtype=object)
    labels[:] = [str(u).strip() for u in uniq]
    return labels[inverse.reshape(-1)]


#: ``sample_rate_hz`` of a read that checks only that time increases.
_NOT_UNIFORM = -1.0


def _check_time(t: np.ndarray, sample_rate_hz: float | None) -> None:
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0.0)
    if bad.size:
        i = int(bad[0]) + 1
        raise RecordingError(f"time does not increase ({float(t[i - 1]):.9g} s then "
                             f"{float(t[i]):.9g} s)", row=i + 2, column="t_s")
    if sample_rate_hz == _NOT_UNIFORM:
        return
    nominal = 1.0 / sample_rate_hz if sample_rate_hz else float(np.median(dt))
    if sample_rate_hz:
        measured = float(np.median(dt))
        if abs(measured - nominal) > 0.01 * nominal:
            raise RecordingError(
                f"sample rate is {1.0 / measured:.6g} Hz, expected {sample_rate_hz:g} Hz",
                row=2, column="t_s")
    off = np.flatnonzero(np.abs(dt - nominal) > DT_TOLERANCE * nominal)
    if off.size:
        i = int(off[0]) + 1
        raise RecordingError(
            f"sample interval {float(dt[i - 1]):.6g} s differs from the nominal {nominal:g} s "
            f"(a gap or an uneven rate; talus estimate accepts lost rows and jitter)",
            row=i + 2, column="t_s")


#: A timestamp may stray this share of the sample period from its slot on the sample grid
#: (a quarter: 125 us at 2 kHz, twelve standard deviations of a real-time loop's 10 us).
JITTER_FRACTION = 0.25
#: The longest run of lost rows :func:`fill_gaps` predicts across.
MAX_GAP_S = 0.25


@dataclass
class SampleGrid:
    """Where each row of a recording sits on its sample grid.

    ``slots[k]``: row k's sample number from the first (a lost row leaves a slot empty);
    ``dt_s``: the period measured by a straight line through the timestamps;
    ``max_jitter_s``: the largest distance of a timestamp from its slot; ``gaps``:
    ``(row, missing)`` for each row that follows lost rows (row counted from 0).
    """

    slots: np.ndarray
    dt_s: float
    max_jitter_s: float
    jitter_tolerance_s: float
    gaps: list[tuple[int, int]]

    @property
    def missing(self) -> int:
        return int(sum(m for _, m in self.gaps))


def sample_grid(t_s: np.ndarray, sample_rate_hz: float | None = None,
                jitter_s: float | None = None) -> SampleGrid:
    """Put each timestamp on the sample grid: lost rows are gaps, small deviations jitter.

    The period is the median interval, refined by a straight line through the timestamps
    (a clock a little off its nominal rate is no error); with ``sample_rate_hz`` it must be
    within 1 % of that rate. A timestamp farther than ``jitter_s`` (default
    :data:`JITTER_FRACTION` of the period) from its slot, or two rows in one slot, is refused
    with the row and the figures measured.
    """
    t = np.asarray(t_s, dtype=float)
    if t.size < 2:
        raise RecordingError(f"a recording needs at least 2 samples, found {t.size}")
    dt = np.diff(t)
    first = float(np.median(dt))
    if not first > 0.0:
        raise RecordingError("time does not increase", column="t_s")
    rel = t - t[0]
    # each interval counts the periods it spans (robust to a period a little off: the
    # slots accumulate the intervals' own counts, not the time over a guessed period)
    step = np.rint(dt / first).astype(np.int64)
    dup = np.flatnonzero(step < 1)
    if dup.size:
        i = int(dup[0]) + 1
        raise RecordingError(f"two rows in one sample period ({float(t[i - 1]):.9g} s and "
                             f"{float(t[i]):.9g} s at {1.0 / first:.6g} Hz)", row=i + 2,
                             column="t_s")
    slots = np.concatenate(([0], np.cumsum(step)))
    # the period and the offset by least squares over the slots
    a = np.vstack([slots.astype(float), np.ones(t.size)]).T
    (period, offset), *_ = np.linalg.lstsq(a, rel, rcond=None)
    period, offset = float(period), float(offset)
    if sample_rate_hz:
        if abs(period * sample_rate_hz - 1.0) > 0.01:
            raise RecordingError(f"sample rate is {1.0 / period:.6g} Hz, expected "
                                 f"{sample_rate_hz:g} Hz", column="t_s")
    tol = JITTER_FRACTION * period if jitter_s is None else float(jitter_s)
    dev = rel - offset - slots * period
    worst = int(np.argmax(np.abs(dev)))
    max_jitter = float(abs(dev[worst]))
    if max_jitter > tol:
        raise RecordingError(
            f"timestamp {float(t[worst]):.9g} s is {max_jitter * 1e6:.0f} us from its sample "
            f"slot (tolerance {tol * 1e6:.0f} us at {1.0 / period:.6g} Hz): the rate is "
            f"uneven beyond jitter", row=worst + 2, column="t_s")
    after = np.flatnonzero(step > 1)
    gaps = [(int(i) + 1, int(step[i]) - 1) for i in after]
    return SampleGrid(slots, period, max_jitter, tol, gaps)


def fill_gaps(rec: Recording, grid: SampleGrid, max_gap_s: float = MAX_GAP_S
              ) -> tuple[Recording, np.ndarray]:
    """The recording on its full grid, lost rows filled by straight lines between their
    neighbours (the estimators then predict across them sample by sample, as live), and the
    filled recording's index of each original row. A gap longer than ``max_gap_s`` is
    refused: across it a straight line would be invented data."""
    if not grid.gaps:
        return rec, np.arange(len(rec))
    longest = max(grid.gaps, key=lambda g: g[1])
    if longest[1] * grid.dt_s > max_gap_s:
        row = longest[0]
        raise RecordingError(
            f"{longest[1]} rows ({longest[1] * grid.dt_s:.3g} s) are missing before "
            f"{float(rec.t_s[row]):.9g} s, more than the {max_gap_s:g} s Talus predicts "
            f"across; split the recording there", row=row + 2, column="t_s")
    slots = grid.slots - grid.slots[0]
    full = np.arange(int(slots[-1]) + 1)

    def fill(x):
        return None if x is None else np.interp(full, slots, np.asarray(x, dtype=float))

    phase = None
    if rec.phase is not None:
        # a lost row belongs to the phase of the row before it
        idx = np.searchsorted(slots, full, side="right") - 1
        phase = np.asarray(rec.phase, dtype=object)[idx]
    filled = Recording(
        t_s=fill(rec.t_s),
        theta_rad=fill(rec.theta_rad), theta_dot_rad_s=fill(rec.theta_dot_rad_s),
        tau_robot_nm=fill(rec.tau_robot_nm), theta_ref_rad=fill(rec.theta_ref_rad),
        tau_ext_nm=fill(rec.tau_ext_nm), phase=phase,
        extra={k: fill(v) for k, v in rec.extra.items()})
    return filled, slots


def recording_columns(rec: Recording) -> dict[str, np.ndarray]:
    """The recording's columns in contract order (absent optional channels left out)."""
    cols: dict[str, np.ndarray] = {
        "t_s": rec.t_s, "theta_rad": rec.theta_rad,
        "theta_dot_rad_s": rec.theta_dot_rad_s, "tau_robot_nm": rec.tau_robot_nm,
    }
    if rec.theta_ref_rad is not None:
        cols["theta_ref_rad"] = rec.theta_ref_rad
    if rec.tau_ext_nm is not None:
        cols["tau_ext_nm"] = rec.tau_ext_nm
    if rec.phase is not None:
        cols["phase"] = rec.phase
    return cols


#: Decimals of the numbers in a written recording (1 ns, 1 nrad, 1 nN m).
DECIMALS = 9
_CHUNK_ROWS = 1 << 18


def _table_columns(columns: Mapping[str, np.ndarray], start: int, stop: int,
                   texts: dict[str, tuple[list[str], np.ndarray]]) -> list[tuple[str, object]]:
    out: list[tuple[str, object]] = []
    for name, col in columns.items():
        col = np.asarray(col)
        if name in texts:
            uniq, code = texts[name]
            out.append(("l", (uniq, code[start:stop])))
        elif col.dtype.kind == "f":
            out.append(("f", col[start:stop]))
        else:
            out.append(("i", col[start:stop]))
    return out


def format_bytes(columns: Mapping[str, np.ndarray], decimals: int = DECIMALS
                 ) -> Iterable[bytes]:
    """CSV (header, then rows in chunks) of equal-length columns, with the compiled
    formatter of :mod:`sessions.exports`: floats with ``decimals`` decimals (trailing zeros
    dropped; NaN as ``nan``), integers as integers, anything else as text."""
    from sessions.exports import factorize, format_table
    names = list(columns)
    yield (",".join(names) + "\n").encode()
    n = len(np.asarray(next(iter(columns.values())))) if columns else 0
    texts = {}
    for name in names:
        col = np.asarray(columns[name])
        if col.dtype.kind not in "fi" and not (col.dtype.kind == "u" and col.itemsize < 8):
            texts[name] = factorize(col)
    for start in range(0, n, _CHUNK_ROWS):
        stop = min(n, start + _CHUNK_ROWS)
        yield format_table(_table_columns(columns, start, stop, texts), decimals,
                           nan_text=True)


def format_columns(columns: Mapping[str, np.ndarray], decimals: int = DECIMALS
                   ) -> Iterable[str]:
    """The text of :func:`format_bytes` (header, then rows in chunks)."""
    for chunk in format_bytes(columns, decimals):
        yield chunk.decode("utf-8")


def write_csv_atomic(path: str | os.PathLike, columns: Mapping[str, np.ndarray]) -> None:
    """Write columns as CSV to ``path``: a temporary file renamed at the end, never half."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            for chunk in format_bytes(columns):
                fh.write(chunk)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
