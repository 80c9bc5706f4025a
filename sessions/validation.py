"""Validation against a measured or known torque: how the default output and the estimator
alone do on recordings that carry their truth (``talus validate``, and the reproduction
report's table of the independent recordings).

A recording validates when it holds the ankle torque from somewhere other than the robot:

- a truth file beside it (``REC.truth.csv`` or ``REC.truth.csv.gz``, columns ``t_s``, a
  torque ``tau_ankle_true_nm`` or ``tau_ext_true_nm`` and optionally ``at_rest``, 1 where the
  joint was truly stuck), as an independent simulator writes;
- else a load cell in the recording itself (``tau_ext_nm``, or ``load_cell_v`` converted by
  eq. 4.1-4.2), as a clinic records a validation run.

Each recording runs through each estimator twice: the default output (the held-joint logic
and the intervals, :mod:`estimation.intervals`) and the estimator alone. Per phase and
overall: RMSE of both and their ratio; the 95 % interval's coverage overall / moving / held,
its mean width and interval score; the proven band's coverage (on the truly stuck rows where
the truth says which, else on the held ones). :func:`validate` returns the rows;
:func:`write_outputs` writes them as CSV, JSON and a figure.
"""

from __future__ import annotations

import csv
import gzip
import json
import math
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from estimation.errors import TalusInputError
from estimation.profile import Profile

#: Columns of a truth file that hold the torque, in the order they are looked for.
TRUTH_TORQUE_COLUMNS = ("tau_ankle_true_nm", "tau_ext_true_nm")


@dataclass
class Truth:
    """The torque to validate against, where it came from, and the stuck rows if known."""

    tau_nm: np.ndarray
    source: str
    at_rest: np.ndarray | None = None


@dataclass
class Row:
    """One recording x estimator x phase ("all" for the whole recording)."""

    recording: str
    estimator: str
    phase: str
    samples: int
    truth: str
    rmse_default_nm: float
    rmse_alone_nm: float
    ratio: float
    coverage: float
    coverage_moving: float
    coverage_held: float
    coverage_stuck: float
    proven_coverage: float
    proven_coverage_stuck: float
    mean_width_nm: float
    interval_score: float
    held_share: float

    def to_dict(self) -> dict:
        """JSON-ready: NaN (no such rows) as None."""
        return {k: _finite(v) for k, v in asdict(self).items()}


def _sibling(path: Path, suffix: str) -> Path | None:
    name = path.name
    for ext in (".csv.gz", ".csv"):
        if name.endswith(ext):
            stem = name[: -len(ext)]
            for cand in (path.with_name(stem + suffix), path.with_name(stem + suffix + ".gz")):
                if cand.is_file():
                    return cand
    return None


def truth_file(path: str | os.PathLike) -> Path | None:
    """``REC.truth.csv[.gz]`` beside a recording, if there is one."""
    return _sibling(Path(path), ".truth.csv")


def profile_file(path: str | os.PathLike) -> Path | None:
    """``REC.profile.json`` beside a recording, if there is one."""
    p = Path(path)
    for ext in (".csv.gz", ".csv"):
        if p.name.endswith(ext):
            cand = p.with_name(p.name[: -len(ext)] + ".profile.json")
            if cand.is_file():
                return cand
    return None


def read_truth(path: str | os.PathLike, n: int) -> Truth:
    """A truth file's torque (and stuck rows), checked to have ``n`` rows of numbers."""
    path = Path(path)
    opener = gzip.open if path.name.endswith(".gz") else open
    with opener(path, "rt", newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise TalusInputError(f"{path}: the truth file is empty") from None
        col = next((c for c in TRUTH_TORQUE_COLUMNS if c in header), None)
        if col is None:
            raise TalusInputError(f"{path}: no torque column (one of "
                                  f"{', '.join(TRUTH_TORQUE_COLUMNS)})")
        i = header.index(col)
        j = header.index("at_rest") if "at_rest" in header else None
        tau, rest = [], []
        for k, row in enumerate(reader, start=2):
            try:
                tau.append(float(row[i]))
            except (ValueError, IndexError):
                raise TalusInputError(f"{path}, line {k}: {col} is not a number") from None
            if j is not None:
                cell = row[j].strip() if j < len(row) else ""
                rest.append(float(cell) if cell else math.nan)
    if len(tau) != n:
        raise TalusInputError(f"{path}: {len(tau)} rows of truth for a recording of {n}")
    at_rest = None
    if j is not None:
        r = np.asarray(rest)
        # a column left empty says nothing: no stuck rows are known
        at_rest = (r > 0.5) if np.isfinite(r).any() else None
    return Truth(np.asarray(tau, dtype=float), f"truth file {path.name}:{col}", at_rest)


def recording_truth(path: str | os.PathLike, rec) -> Truth | None:
    """The truth of a recording: its truth file, else its load cell, else None."""
    tf = truth_file(path)
    if tf is not None:
        return read_truth(tf, len(rec))
    from estimation.conformal import load_cell_truth
    y = load_cell_truth(rec.tau_ext_nm, rec.extra.get("load_cell_v"))
    if y is None:
        return None
    src = "load cell load_cell_v" if rec.extra.get("load_cell_v") is not None else \
        "load cell tau_ext_nm"
    return Truth(np.asarray(y, dtype=float), src)


def find_recordings(inputs: Iterable[str | os.PathLike]) -> list[Path]:
    """Recording CSVs among files and folders (a folder: its ``*.csv`` and ``*.csv.gz``,
    not truth files), in a stable order; a missing input is refused by name."""
    out: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.is_file() and (
                q.name.endswith(".csv") or q.name.endswith(".csv.gz"))
                and ".truth.csv" not in q.name)
            out.extend(found)
        elif p.is_file():
            out.append(p)
        else:
            raise TalusInputError(f"{p}: no such file or folder")
    return out


def _rmse(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


def _cov(lo, hi, y, m) -> float:
    if not m.any():
        return math.nan
    return float(np.mean((y[m] >= lo[m]) & (y[m] <= hi[m])))


def _rows_for(name: str, estimator: str, truth: Truth, phase, default, alone) -> list[Row]:
    from estimation.intervals import winkler_score
    y = truth.tau_nm
    ok = np.isfinite(y)
    n = y.size
    phases = [("all", np.ones(n, bool))]
    if phase is not None:
        ph = np.asarray(phase).astype(str)
        phases += [(p, ph == p) for p in dict.fromkeys(ph.tolist())]
    held = np.asarray(default.held, bool)
    lo, hi = default.tau_ankle_lo_nm, default.tau_ankle_hi_nm
    mn, mx = default.tau_ankle_min_nm, default.tau_ankle_max_nm
    stuck = truth.at_rest if truth.at_rest is not None else None
    score = winkler_score(lo, hi, np.where(ok, y, 0.0))
    rows = []
    for label, sel in phases:
        m = sel & ok
        rd = _rmse((default.tau_ankle_nm - y)[m])
        ra = _rmse((alone.tau_ankle_nm - y)[m])
        st = (m & stuck) if stuck is not None else None
        rows.append(Row(
            recording=name, estimator=estimator, phase=label, samples=int(m.sum()),
            truth=truth.source, rmse_default_nm=rd, rmse_alone_nm=ra,
            ratio=rd / ra if ra > 0 else math.nan,
            coverage=_cov(lo, hi, y, m), coverage_moving=_cov(lo, hi, y, m & ~held),
            coverage_held=_cov(lo, hi, y, m & held),
            coverage_stuck=_cov(lo, hi, y, st) if st is not None else math.nan,
            proven_coverage=_cov(mn, mx, y, m & held),
            proven_coverage_stuck=_cov(mn, mx, y, st) if st is not None else math.nan,
            mean_width_nm=float(np.mean((hi - lo)[m])) if m.any() else math.nan,
            interval_score=float(np.mean(score[m])) if m.any() else math.nan,
            held_share=float(np.mean(held[m])) if m.any() else math.nan))
    return rows


def validate(paths: Sequence[str | os.PathLike], estimators: Sequence[str],
             profile: Profile | None = None, *,
             progress: Callable[[str], None] | None = None,
             interval_params: dict | None = None) -> tuple[list[Row], list[str]]:
    """Rows for every recording with a truth (``profile``, else each one's
    ``REC.profile.json``) x estimator; and the skipped recordings, each with why."""
    from estimation.estimators import estimate_batch
    from sessions.recording_csv import fill_gaps, read_recording, sample_grid

    rows: list[Row] = []
    skipped: list[str] = []
    for path in find_recordings(paths):
        try:
            rec = read_recording(path, sample_rate_hz=None, uniform=False)
            # lost rows are predicted across, the figures taken on the recording's own rows
            grid = sample_grid(rec.t_s)
            full, kept = fill_gaps(rec, grid)
        except TalusInputError as exc:
            skipped.append(f"{path.name}: not a recording ({exc})")
            continue
        truth = recording_truth(path, rec)
        if truth is None:
            skipped.append(f"{path.name}: no load cell and no truth file")
            continue
        prof = profile
        if prof is None:
            pf = profile_file(path)
            if pf is None:
                skipped.append(f"{path.name}: no profile (give --profile or put "
                               f"{path.name.split('.csv')[0]}.profile.json beside it)")
                continue
            prof = Profile.from_json(pf.read_text(encoding="utf-8"))
        args = (full.theta_rad, full.theta_dot_rad_s, full.tau_robot_nm)
        for est in estimators:
            if progress is not None:
                progress(f"{path.name}: {est}")
            default = estimate_batch(est, prof, *args, grid.dt_s,
                                     interval_params=interval_params).take(kept)
            alone = estimate_batch(est, prof, *args, grid.dt_s, intervals=False).take(kept)
            rows.extend(_rows_for(path.name, est, truth, rec.phase, default, alone))
    return rows, skipped


def _finite(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_outputs(rows: Sequence[Row], skipped: Sequence[str], out_dir: str | os.PathLike
                  ) -> dict[str, Path]:
    """``validation.csv``, ``validation.json`` and ``validation.png`` in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = list(Row.__dataclass_fields__)
    csv_path = out / "validation.csv"
    with open(csv_path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for r in rows:
            w.writerow(["" if isinstance(v := getattr(r, k), float) and not math.isfinite(v)
                        else (f"{v:.6g}" if isinstance(v, float) else v) for k in names])
    json_path = out / "validation.json"
    json_path.write_text(json.dumps({
        "rows": [r.to_dict() for r in rows],
        "skipped": list(skipped)}, indent=1, allow_nan=False), encoding="utf-8")
    png_path = out / "validation.png"
    figure(rows, png_path)
    return {"csv": csv_path, "json": json_path, "png": png_path}


def figure(rows: Sequence[Row], path: str | os.PathLike) -> None:
    """Per phase: the default's RMSE over the estimator's alone (1: no change), and the
    interval's coverage against the 95 % it aims at."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    per = [r for r in rows if r.phase != "all"] or list(rows)
    labels = [f"{r.recording.split('.csv')[0][:28]}\n{r.estimator} {r.phase}" for r in per]
    fig = Figure(figsize=(max(6.0, 0.55 * len(per) + 2.0), 7.0))
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    x = np.arange(len(per))
    ax1.bar(x, [r.ratio for r in per], color="C0")
    ax1.axhline(1.0, color="k", lw=1)
    ax1.axhline(1.05, color="C3", lw=1, ls="--", label="1.05: worse than the estimator alone")
    ax1.set_ylabel("RMSE default / estimator alone")
    ax1.legend(loc="upper right", fontsize=8)
    ax2.bar(x - 0.2, [r.coverage for r in per], 0.4, label="95 % interval", color="C0")
    ax2.bar(x + 0.2, [r.proven_coverage for r in per], 0.4, label="proven band (held rows)",
            color="0.7")
    ax2.axhline(0.95, color="k", lw=1)
    ax2.set_ylim(0.5, 1.02)
    ax2.set_ylabel("coverage of the truth")
    ax2.legend(loc="lower right", fontsize=8)
    ax2.set_xticks(x, labels, rotation=90, fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def table(rows: Sequence[Row]) -> str:
    """A plain-text table of the rows (what ``talus validate`` prints)."""
    head = (f"{'recording':34s} {'estimator':15s} {'phase':9s} {'RMSE':>6s} {'alone':>6s} "
            f"{'ratio':>5s} {'cov':>5s} {'mov':>5s} {'held':>5s} {'proven':>6s} {'width':>6s} "
            f"{'score':>6s}")
    lines = [head, "-" * len(head)]

    def f(v, spec):
        return "   -" if v is None or (isinstance(v, float) and not math.isfinite(v)) \
            else format(v, spec)
    for r in rows:
        pc = r.proven_coverage_stuck if math.isfinite(r.proven_coverage_stuck) \
            else r.proven_coverage
        lines.append(f"{r.recording.split('.csv')[0][:34]:34s} {r.estimator:15s} "
                     f"{r.phase[:9]:9s} {f(r.rmse_default_nm, '6.3f')} "
                     f"{f(r.rmse_alone_nm, '6.3f')} {f(r.ratio, '5.2f')} "
                     f"{f(r.coverage, '5.3f')} {f(r.coverage_moving, '5.3f')} "
                     f"{f(r.coverage_held, '5.3f')} {f(pc, '6.3f')} "
                     f"{f(r.mean_width_nm, '6.2f')} {f(r.interval_score, '6.2f')}")
    return "\n".join(lines)


#: Where the independent simulator's recordings are kept in a checkout.
REFERENCE_DIR = Path(__file__).resolve().parents[1] / "tests" / "data" / "reference" / \
    "recordings"
#: Those of them that carry their truth.
REFERENCE_RECORDINGS = ("mockup-test2-thesis-friction", "ankle-active1-hold-thesis-friction",
                        "ankle-active2-oppose-half-friction", "mockup-test2-light-friction")


def reference_table(estimators: Sequence[str] | None = None) -> list[dict] | None:
    """:func:`validate` on the independent recordings, as the reproduction report's rows
    (None where the checkout has none)."""
    from estimation.estimators import ESTIMATOR_NAMES
    paths = [REFERENCE_DIR / f"{n}.csv.gz" for n in REFERENCE_RECORDINGS]
    if not all(p.is_file() for p in paths):
        return None
    rows, _ = validate(paths, estimators or ESTIMATOR_NAMES)
    return [r.to_dict() for r in rows]
