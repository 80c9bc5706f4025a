"""The per-phase metrics in one pass over the stored chunks, in bounded memory.

Stopping a 20-minute session used to read all of it into memory (2.4 M samples, about
240 MB) to compute its metrics. Here the samples are read batch by batch (about
:data:`BATCH_CHUNKS` seconds at a time) and each phase, and the overall row, keeps only
running sums (:class:`Accumulator`), so memory stays under a few MB whatever the length:

- eq. 4.13 (RMSE): ``sqrt(sum (tau_hat - tau_ext)^2 / n)`` over samples where both are finite;
- eq. 5.1 (e): ``|rms(tau_hat) - rms(tau_robot)| / rms(tau_robot)``, each RMS over its
  finite samples, from the sums of squares;
- peak |active|, |passive| (running maxima), their means, the range of motion (running
  min and max of theta);
- ``observable_share`` from the held flag, ``coverage_95`` from the 95 % band
  (:func:`sessions.store.metrics.observability`); the mean widths of the 95 % interval and
  of the proven band and the proven band's coverage
  (:func:`sessions.store.metrics.band_summary`), from running sums;
- the dynamometry metrics (:class:`estimation.dynamometry.DynamometryAccumulator`, under
  ``"dynamometry"``): exact running peaks and means, and block means of 50 ms for the
  cycles, the passive stiffness and the torque-angle curve (under 10 MB an hour);
- the lag (cross-correlation, :func:`estimation.metrics.time_lag_s`) over the middle
  :data:`LAG_WINDOW_S` seconds of the phase, whose bounds are known from the phase table
  before the pass: the only samples kept, and only until the pass leaves the window
  (``lag_window_s`` says how long it was). A lag does not drift within a phase, and 30 s
  hold 60 000 samples (1 MB as stored); the cross-correlation over them peaks at about
  5 MB, between two batches. A phase shorter than the window gets its lag from all its
  samples, so its figures equal :func:`estimation.metrics.summarize`'s.

What the process keeps of a pass is what the allocator keeps: the pass frees its arrays
as it goes, but freed memory stays resident (in the metrics thread's own malloc arena, or
in holes of the heap that later temporaries touch again), so :func:`release_memory` hands
it back every :data:`TRIM_EVERY_BATCHES` batches, around each lag and after the pass, and
on SQLite the pass reads through a small page cache (:func:`small_page_cache`).
``python -m sessions.stop_bench`` measures it: a 20-minute session's pass peaks 8-11 MB
above the process's size before the stop, and leaves it within about 1 MB of it (3-5 MB
more on the first stop of a process: the FFT plan, the thread, a connection). What grows
with the length is the dynamometry's block means (0.15 MB a minute): 60 minutes peak at
17-18 MB.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimation.metrics import E_MIN_ROBOT_RMS_NM, NO_ADVICE_MODES, time_lag_s

#: Seconds of a phase the lag is computed from (its middle part).
LAG_WINDOW_S = 30.0
#: Chunks (of at most a second each) decoded at a time.
BATCH_CHUNKS = 4
#: Batches between two :func:`release_memory` calls during the pass.
TRIM_EVERY_BATCHES = 16


def _fin(x: np.ndarray) -> np.ndarray:
    return x[np.isfinite(x)]


@dataclass
class Accumulator:
    """Running sums of one phase (or the overall row); see the module docstring."""

    lag_bounds: tuple[float, float] | None = None   # [t0, t1] kept for the lag; None: no lag
    n: int = 0
    t_first: float = math.nan
    t_last: float = math.nan
    sq_err: float = 0.0
    n_ref: int = 0
    sq_hat: float = 0.0
    n_hat: int = 0
    sq_robot: float = 0.0
    n_robot: int = 0
    peak_active: float = -math.inf
    sum_active: float = 0.0
    n_active: int = 0
    peak_passive: float = -math.inf
    sum_passive: float = 0.0
    n_passive: int = 0
    theta_min: float = math.inf
    theta_max: float = -math.inf
    held_sum: float = 0.0
    held_n: int = 0
    cover_in: int = 0
    cover_n: int = 0
    width95_sum: float = 0.0
    width95_n: int = 0
    widthp_sum: float = 0.0
    widthp_n: int = 0
    cover_p_in: int = 0
    cover_p_n: int = 0
    _lag_parts: list = field(default_factory=list)
    _lag: dict | None = None
    _lag_due: bool = False

    def add(self, b: Mapping[str, np.ndarray]) -> None:
        t = b["t_s"]
        if t.size == 0:
            return
        if self.n == 0:
            self.t_first = float(t[0])
        self.t_last = float(t[-1])
        self.n += int(t.size)
        hat = b["tau_ankle_nm"].astype(float)
        ext = b["tau_ext_nm"].astype(float)
        ok = np.isfinite(hat) & np.isfinite(ext)
        d = hat[ok] - ext[ok]
        self.sq_err += float(np.sum(d * d))   # no BLAS: its threads stall a busy machine
        self.n_ref += int(ok.sum())
        h = _fin(hat)
        self.sq_hat += float(np.sum(h * h))
        self.n_hat += h.size
        r = _fin(b["tau_robot_nm"].astype(float))
        self.sq_robot += float(np.sum(r * r))
        self.n_robot += r.size
        for name, attr in (("tau_active_nm", "active"), ("tau_passive_nm", "passive")):
            v = _fin(b[name].astype(float))
            if v.size:
                setattr(self, f"peak_{attr}", max(getattr(self, f"peak_{attr}"),
                                                  float(np.abs(v).max())))
                setattr(self, f"sum_{attr}", getattr(self, f"sum_{attr}") + float(v.sum()))
                setattr(self, f"n_{attr}", getattr(self, f"n_{attr}") + v.size)
        th = _fin(b["theta_rad"].astype(float))
        if th.size:
            self.theta_min = min(self.theta_min, float(th.min()))
            self.theta_max = max(self.theta_max, float(th.max()))
        held = b["held"].astype(float)
        known = np.isfinite(held)
        self.held_sum += float(held[known].sum())
        self.held_n += int(known.sum())
        lo, hi = b["tau_ankle_lo_nm"].astype(float), b["tau_ankle_hi_nm"].astype(float)
        okc = np.isfinite(lo) & np.isfinite(hi) & np.isfinite(ext)
        self.cover_in += int(((ext[okc] >= lo[okc]) & (ext[okc] <= hi[okc])).sum())
        self.cover_n += int(okc.sum())
        self._add_band(lo, hi, b, ext)
        if self.lag_bounds is not None and self._lag is None:
            keep = (t >= self.lag_bounds[0]) & (t <= self.lag_bounds[1])
            if keep.any():                # as stored (float32): half the float64 copies
                self._lag_parts.append((t[keep], b["tau_ankle_nm"][keep],
                                        b["tau_ext_nm"][keep]))
            self._lag_due = bool(t[-1] > self.lag_bounds[1])   # past the window: settle()

    def _add_band(self, lo: np.ndarray, hi: np.ndarray, b: Mapping[str, np.ndarray],
                  ext: np.ndarray) -> None:
        """The sums of :func:`sessions.store.metrics.band_summary` (a batch without the
        band's channels counts as one without a band)."""
        ok95 = np.isfinite(lo) & np.isfinite(hi)
        self.width95_sum += float(np.sum(hi[ok95] - lo[ok95]))
        self.width95_n += int(ok95.sum())
        if b.get("tau_ankle_min_nm") is None or b.get("tau_ankle_max_nm") is None:
            return
        mn = b["tau_ankle_min_nm"].astype(float)
        mx = b["tau_ankle_max_nm"].astype(float)
        okp = np.isfinite(mn) & np.isfinite(mx)
        self.widthp_sum += float(np.sum(mx[okp] - mn[okp]))
        self.widthp_n += int(okp.sum())
        okc = okp & np.isfinite(ext)
        self.cover_p_in += int(((ext[okc] >= mn[okc]) & (ext[okc] <= mx[okc])).sum())
        self.cover_p_n += int(okc.sum())

    def settle(self) -> None:
        """Compute the lag once the pass has left its window, and drop the window's
        samples (called between batches, when the batch's arrays are released)."""
        if self._lag_due and self._lag is None:
            self._lag = self._compute_lag()

    def _compute_lag(self) -> dict:
        parts, self._lag_parts = self._lag_parts, []
        if not parts:
            return {}
        t = np.concatenate([p[0] for p in parts])
        hat = np.concatenate([p[1] for p in parts])
        ext = np.concatenate([p[2] for p in parts])
        del parts
        release_memory()                  # the cross-correlation's peak on a trimmed heap
        if not (np.isfinite(hat) & np.isfinite(ext)).any():
            return {}
        dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
        n, span = t.size, float(t[-1] - t[0]) + dt
        del t
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            lag = time_lag_s(hat, ext, dt)
        del hat, ext
        release_memory()                  # its FFT buffers, freed just now
        return {"lag_s": lag if math.isfinite(lag) else None, "n": n, "span_s": span}

    def result(self, note: Callable[[float | None], str | None] | None = None
               ) -> dict[str, Any]:
        """The same keys as ``sessions.store.metrics._summary`` (``note`` makes the note
        from the observable share: ``sessions.store.metrics.observability_note``)."""
        def clean(v):
            return None if isinstance(v, float) and not math.isfinite(v) else v
        rms_hat = math.sqrt(self.sq_hat / self.n_hat) if self.n_hat else math.nan
        rms_robot = math.sqrt(self.sq_robot / self.n_robot) if self.n_robot else math.nan
        e = (abs((rms_hat - rms_robot) / rms_robot) * 100.0
             if rms_robot >= E_MIN_ROBOT_RMS_NM else math.nan)   # eq. 5.1, not where idle
        rmse = math.sqrt(self.sq_err / self.n_ref) if self.n_ref else None
        out: dict[str, Any] = {
            "t_start_s": self.t_first, "t_end_s": self.t_last, "n_samples": self.n,
            "rmse_nm": rmse, "e_percent": clean(e), "lag_s": None,
            "peak_active_nm": clean(self.peak_active) if self.n_active else None,
            "mean_active_nm": self.sum_active / self.n_active if self.n_active else None,
            "peak_passive_nm": clean(self.peak_passive) if self.n_passive else None,
            "mean_passive_nm": self.sum_passive / self.n_passive if self.n_passive else None,
            "rom_rad": clean(self.theta_max - self.theta_min),
        }
        if self.lag_bounds is not None and rmse is not None:
            lag = self._lag if self._lag is not None else self._compute_lag()
            if lag:
                out["lag_s"] = lag["lag_s"]
                if lag["n"] < self.n:
                    out["lag_window_s"] = lag["span_s"]
        share = 1.0 - self.held_sum / self.held_n if self.held_n else None
        out.update({"observable_share": share,
                    "coverage_95": self.cover_in / self.cover_n if self.cover_n else None,
                    "note": note(share) if note is not None else None})
        out.update({
            "mean_width_95_nm": self.width95_sum / self.width95_n if self.width95_n else None,
            "mean_width_proven_nm": self.widthp_sum / self.widthp_n if self.widthp_n
            else None,
            "coverage_proven": self.cover_p_in / self.cover_p_n if self.cover_p_n else None})
        return out


#: SQLite's page cache (KiB) on the pass's connection: each chunk is read once, so the
#: default 2 MB cache would only keep pages the pass never reads again.
PASS_PAGE_CACHE_KIB = 256


@contextlib.contextmanager
def small_page_cache(conn, kib: int = PASS_PAGE_CACHE_KIB) -> Iterator[None]:
    """Run a pass on ``conn`` with a SQLite page cache of ``kib`` KiB, then give it back
    its own size (shrinking frees the pages over the limit). Other databases: as is."""
    if conn.dialect.name != "sqlite":
        yield
        return
    before = int(conn.exec_driver_sql("PRAGMA cache_size").scalar())
    conn.exec_driver_sql(f"PRAGMA cache_size=-{int(kib)}")
    try:
        yield
    finally:
        conn.exec_driver_sql(f"PRAGMA cache_size={before}")


def lag_bounds(t_start: float, t_end: float, first_t: float | None,
               last_t: float | None, window_s: float = LAG_WINDOW_S) -> tuple[float, float]:
    """The middle ``window_s`` of a phase's span (clipped to the recorded samples)."""
    lo = max(t_start, first_t if first_t is not None else t_start)
    hi = min(t_end, last_t if last_t is not None else t_end)
    if not math.isfinite(hi) or hi - lo <= window_s:
        return (lo, hi)
    mid = 0.5 * (lo + hi)
    return (mid - 0.5 * window_s, mid + 0.5 * window_s)


def summarize_stream(batches: Iterable[Mapping[str, np.ndarray]],
                     phases: list[tuple[int, str, float, float]], todo: list[int],
                     overall: bool, first_t: float | None = None,
                     last_t: float | None = None,
                     window_s: float = LAG_WINDOW_S,
                     body_mass_kg: float | None = None,
                     note: Callable[[float | None], str | None] | None = None
                     ) -> tuple[dict[int, dict], dict | None]:
    """Metrics of the phases ``todo`` (positions in ``phases``) and, if ``overall``, the
    overall row (no lag), in one pass over ``batches`` (time-ordered sample batches).
    ``body_mass_kg`` (the subject's) gives the dynamometry's per-mass peaks."""
    from estimation import dynamometry as dm
    from sessions import samples
    acc = {k: Accumulator(lag_bounds(phases[k][2], phases[k][3], first_t, last_t, window_s))
           for k in todo}
    total = Accumulator() if overall else None
    dyn = {k: dm.DynamometryAccumulator(passive=phases[k][1] == "passive",
                                        block_samples=dm.STORE_BLOCK_SAMPLES) for k in todo}
    dyn_total = dm.DynamometryAccumulator(block_samples=dm.STORE_BLOCK_SAMPLES)
    i = 0
    for b in batches:       # not enumerate(): its tuple would hold the last batch
        i += 1
        if i % TRIM_EVERY_BATCHES == 0:
            release_memory()
        d = dm.store_batch(b)
        if total is not None:
            total.add(b)
            dyn_total.add(d)
        if not acc:
            continue
        where = samples.phase_index(b["t_s"], phases)
        for k, a in acc.items():
            idx = np.flatnonzero(where == k)
            if idx.size == where.size:
                a.add(b)                   # the whole batch in one phase: no copy
                dyn[k].add(d)
            elif idx.size:
                a.add({c: v[idx] for c, v in b.items()})
                dyn[k].add({c: v[idx] for c, v in d.items()})
        del b, d, where
        for a in acc.values():
            a.settle()
    # no friction advice for an idle phase: the controller is off, no K_v to raise
    per_phase = {k: a.result(None if phases[k][1] in NO_ADVICE_MODES else note)
                 for k, a in acc.items() if a.n}
    whole = total.result(note) if total is not None and total.n else None
    # the session's row pools the phases (passive stiffness, active repetitions)
    res = dm.session_result([(phases[k][1], dyn[k]) for k in todo], dyn_total, body_mass_kg)
    for k, r in zip(todo, res["phases"], strict=True):
        if k in per_phase:
            per_phase[k]["dynamometry"] = r
    if whole is not None:
        whole["dynamometry"] = res["overall"]
    return per_phase, whole


# -- off the request ---------------------------------------------------------------------

#: Sessions up to this many samples (a minute at 2 kHz) get their metrics inside the stop
#: request (a few tens of ms); longer ones on :func:`compute_later`'s thread.
SYNC_METRICS_SAMPLES = 120_000

_later_lock = None
_later_queue = None


def compute_later(store, session_id: int) -> None:
    """Compute the session's metrics on a background thread of this process (one for all
    stores; ``metrics_stale`` stays set until done, so a read before that computes them)."""
    import queue
    import threading
    global _later_lock, _later_queue
    if _later_lock is None:
        _later_lock = threading.Lock()
    with _later_lock:
        if _later_queue is None:
            _later_queue = queue.SimpleQueue()
            threading.Thread(target=_later_loop, args=(_later_queue,), daemon=True,
                             name="talus-metrics").start()
    _later_queue.put((store, int(session_id)))


def _fixed_mmap_threshold(nbytes: int = 256 * 1024) -> None:
    """glibc raises its mmap threshold each time a large block is freed (up to 32 MB), so
    after a few batches the arrays of a long pass stay in the heap and the process keeps
    them resident. A fixed threshold sends every array above ``nbytes`` back to the system
    when freed (Linux/glibc only; elsewhere nothing changes)."""
    try:
        import ctypes
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, int(nbytes))      # M_MMAP_THRESHOLD
    except (OSError, AttributeError):
        pass


_libc = None


def release_memory() -> None:
    """Hand the allocator's free pages back to the system (glibc ``malloc_trim``).

    What a pass frees stays in the process otherwise: in the thread's own malloc arena,
    or spread over holes of the main heap that a later allocation touches again, so the
    resident size only grows. A trim costs well under a millisecond here (Linux/glibc
    only; elsewhere nothing happens)."""
    global _libc
    if _libc is None:
        try:
            import ctypes
            _libc = ctypes.CDLL("libc.so.6").malloc_trim
        except (OSError, AttributeError):
            _libc = False
    if _libc:
        _libc(0)


def _later_loop(q) -> None:
    import logging
    log = logging.getLogger("talus.store.metrics")
    _fixed_mmap_threshold()
    while True:
        store, sid = q.get()
        try:
            store.compute_metrics(sid)
        except Exception as exc:  # noqa: BLE001 - a later read computes them again
            log.warning("metrics of session %s: %r (they are computed on the next read)",
                        sid, exc)
        finally:
            release_memory()
