"""The per-phase and per-session metrics, computed from the stored samples.

The numbers are :func:`estimation.metrics.summarize` (RMSE against the reference
torque, eq. 4.13, where one was recorded; e, eq. 5.1; the lag by cross-correlation)
over each closed phase, plus one overall row ``all`` once the session is completed.
Here: when to compute them, over which samples, and how they are stored (one
``Metric`` row per phase).

Beside them, how sure the estimate was (:func:`observability`):

- ``observable_share``: the share of the phase's samples where the joint moved (not held
  by friction), i.e. where the ankle torque was observable; None without the flag;
- ``coverage_95``: with a load cell, the share of samples whose measured torque lies
  inside the 95 % interval ``[tau_ankle_lo_nm, tau_ankle_hi_nm]``; None without;
- ``note``: when less than :data:`MIN_OBSERVABLE_SHARE` of a phase was observable, what
  to do about it (the therapist can raise K_v, or ask for larger movements).

and how wide the two levels of honesty were (:func:`band_summary`):

- ``mean_width_95_nm``: the 95 % interval's mean width ``hi - lo``;
- ``mean_width_proven_nm``: the proven band's mean width ``max - min`` (what the robot's
  data prove while the joint is held, the interval while it moves), None for a session
  recorded before the band;
- ``coverage_proven``: with a load cell, the share of samples whose measured torque lies
  inside the proven band; None without.

Each is over the samples that have it (both edges finite, and a load cell for coverage).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session as OrmSession

from estimation.metrics import NO_ADVICE_MODES, rmse, summarize, time_lag_s
from sessions import samples
from sessions.models import Event, Metric, Phase, Subject
from sessions.store.base import StoreBase

#: Below this observable share a phase gets an actionable note.
MIN_OBSERVABLE_SHARE = 0.5


def observability(held: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  tau_ext: np.ndarray) -> dict[str, Any]:
    """``observable_share``, ``coverage_95`` and ``note`` of one phase (module docstring)."""
    held = np.asarray(held, dtype=float)
    known = np.isfinite(held)
    share = float(1.0 - held[known].mean()) if known.any() else None
    lo, hi, y = (np.asarray(a, dtype=float) for a in (lo, hi, tau_ext))
    ok = np.isfinite(lo) & np.isfinite(hi) & np.isfinite(y)
    coverage = float(np.mean((y[ok] >= lo[ok]) & (y[ok] <= hi[ok]))) if ok.any() else None
    return {"observable_share": share, "coverage_95": coverage,
            "note": observability_note(share)}


def band_summary(lo: np.ndarray, hi: np.ndarray, mn: np.ndarray | None,
                 mx: np.ndarray | None, tau_ext: np.ndarray) -> dict[str, Any]:
    """``mean_width_95_nm``, ``mean_width_proven_nm`` and ``coverage_proven`` of one phase
    (module docstring); ``mn``, ``mx`` None (no band channel) read as no band."""
    lo, hi, y = (np.asarray(a, dtype=float) for a in (lo, hi, tau_ext))
    mn, mx = (np.full(lo.shape, np.nan) if a is None else np.asarray(a, dtype=float)
              for a in (mn, mx))
    ok95 = np.isfinite(lo) & np.isfinite(hi)
    okp = np.isfinite(mn) & np.isfinite(mx)
    okc = okp & np.isfinite(y)
    return {"mean_width_95_nm": float(np.mean(hi[ok95] - lo[ok95])) if ok95.any() else None,
            "mean_width_proven_nm": float(np.mean(mx[okp] - mn[okp])) if okp.any() else None,
            "coverage_proven": float(np.mean((y[okc] >= mn[okc]) & (y[okc] <= mx[okc])))
            if okc.any() else None}


def observability_note(observable_share: float | None, mode: str | None = None
                       ) -> str | None:
    """The actionable note of a phase observable less than :data:`MIN_OBSERVABLE_SHARE`
    (none for a phase of :data:`NO_ADVICE_MODES`)."""
    if observable_share is None or observable_share >= MIN_OBSERVABLE_SHARE \
            or mode in NO_ADVICE_MODES:
        return None
    return (f"The joint was held by friction for {100 * (1 - observable_share):.0f} % of this "
            "phase, so the ankle torque is only known within the band there. To measure it, "
            "raise K_v, or ask for larger movements.")


#: Phases longer than this (samples: 10 min at 2 kHz) get their lag from the middle window.
LAG_WINDOW_SAMPLES = 1_200_000


def _summary(data: Mapping[str, np.ndarray], idx: np.ndarray | None) -> dict[str, Any]:
    """estimation.metrics.summarize over ``idx`` (a phase), or overall without the lag.

    The lag of a phase longer than :data:`LAG_WINDOW_SAMPLES` comes from its middle
    window of that length (``lag_window_s`` says so): the cross-correlation over an hour
    costs more than the rest of the metrics together and a lag does not drift."""
    cols = ("t_s", "theta_rad", "tau_robot_nm", "tau_ankle_nm", "tau_passive_nm",
            "tau_active_nm", "tau_ext_nm", "held", "tau_ankle_lo_nm", "tau_ankle_hi_nm")
    a = {c: np.asarray(data[c], dtype=float) if idx is None else
         np.asarray(data[c][idx], dtype=float) for c in cols}
    n = a["t_s"].size
    direct = idx is not None and n <= LAG_WINDOW_SAMPLES
    with warnings.catch_warnings():  # all-NaN channels give None metrics
        warnings.simplefilter("ignore", RuntimeWarning)
        overall = summarize(a["t_s"], a["theta_rad"], a["tau_robot_nm"], a["tau_ankle_nm"],
                            a["tau_passive_nm"], a["tau_active_nm"],
                            tau_ext_nm=a["tau_ext_nm"] if direct else None)["overall"]
        out = {k: v for k, v in overall.items() if k != "phase"}
        if not direct:
            value = rmse(a["tau_ankle_nm"], a["tau_ext_nm"])
            out["rmse_nm"] = value if math.isfinite(value) else None
            out["lag_s"] = None
            if idx is not None and out["rmse_nm"] is not None:
                mid = slice((n - LAG_WINDOW_SAMPLES) // 2, (n + LAG_WINDOW_SAMPLES) // 2)
                dt = float(np.median(np.diff(a["t_s"][mid])))
                lag = time_lag_s(a["tau_ankle_nm"][mid], a["tau_ext_nm"][mid], dt)
                out["lag_s"] = lag if math.isfinite(lag) else None
                out["lag_window_s"] = LAG_WINDOW_SAMPLES * dt
    out.update(observability(a["held"], a["tau_ankle_lo_nm"], a["tau_ankle_hi_nm"],
                             a["tau_ext_nm"]))
    band = [None if data.get(c) is None else np.asarray(data[c] if idx is None
                                                        else data[c][idx], dtype=float)
            for c in ("tau_ankle_min_nm", "tau_ankle_max_nm")]
    out.update(band_summary(a["tau_ankle_lo_nm"], a["tau_ankle_hi_nm"], *band,
                            a["tau_ext_nm"]))
    return out


class MetricsMixin(StoreBase):
    """Computing and reading the stored metrics."""

    def compute_metrics(self, session_id: int) -> list[dict[str, Any]]:
        """Compute the metrics of closed phases (estimation.metrics.summarize, per phase).

        While the session runs, a phase closed by the next one is computed once, from
        what has been recorded by then. Once the session is completed (or data came in
        after it: ``metrics_stale``), every phase is recomputed from all its samples and
        the session's overall row (``label`` "all") is added; the overall row has no
        ``lag_s`` (a lag across phases of different impedance is not one number).
        """
        with self.read() as s:
            sess = self._session_row(s, session_id)
            completed = sess.status == "completed"
            full = completed or sess.metrics_stale
            first_t, last_t = sess.first_sample_t_s, sess.last_sample_t_s
            body_mass_kg = s.scalar(sa.select(Subject.body_mass_kg).where(
                Subject.id == sess.subject_id))
            phase_rows = list(s.scalars(sa.select(Phase).where(Phase.session_id == session_id)
                                        .order_by(Phase.index)))
            have = set(s.scalars(sa.select(Metric.phase_id).where(
                Metric.session_id == session_id, Metric.phase_id.is_not(None))))
        phases = [(p.index, p.mode, p.t_start_s, math.inf if p.t_end_s is None else p.t_end_s)
                  for p in phase_rows]
        closed = [k for k, p in enumerate(phase_rows) if completed or p.t_end_s is not None]
        todo = closed if full else [k for k in closed if phase_rows[k].id not in have]
        if not todo and not completed:
            with self.read() as s:
                return self._metrics(s, session_id)
        # One pass over the chunks in bounded memory (sessions/store/metrics_stream.py).
        from sessions.store.metrics_stream import BATCH_CHUNKS, small_page_cache, summarize_stream
        lo = None if completed else min(phases[k][2] for k in todo)
        hi = None if completed else max(phases[k][3] for k in todo)
        with self.engine.connect() as conn, small_page_cache(conn):
            per_phase, total = summarize_stream(
                samples.iter_batches(conn, session_id, lo,
                                     None if hi is None or math.isinf(hi) else hi,
                                     batch_chunks=BATCH_CHUNKS),
                phases, todo, completed, first_t, last_t, body_mass_kg=body_mass_kg,
                note=observability_note)
        new: list[Metric] = []
        for k in todo:
            if k in per_phase:
                p = phase_rows[k]
                new.append(Metric(session_id=session_id, phase_id=p.id, label=p.mode,
                                  values=per_phase[k]))
        if total is not None:
            check = self._last_profile_check(session_id)
            if check is not None:
                total = {**total, "profile_check": check}
            new.append(Metric(session_id=session_id, phase_id=None, label="all",
                              values=total))
        with self.write() as s:
            q = sa.delete(Metric).where(Metric.session_id == session_id)
            if not full:
                q = q.where(Metric.phase_id.in_([phase_rows[k].id for k in todo]))
            s.execute(q)
            s.add_all(new)
            sess = self._session_row(s, session_id, lock=True)
            sess.metrics_stale = False
            s.flush()
            return self._metrics(s, session_id)

    def _last_profile_check(self, session_id: int) -> dict[str, Any] | None:
        """The worker's last profile check of the session (its ``profile_check`` events:
        estimation/profile_check.py), or None if it made none."""
        with self.read() as s:
            ev = s.scalars(sa.select(Event).where(Event.session_id == session_id,
                                                  Event.kind == "profile_check")
                           .order_by(Event.id.desc()).limit(1)).first()
            if ev is None:
                return None
            p = dict(ev.payload or {})
            return {"ok": bool(p.get("ok")), "findings": list(p.get("findings") or []),
                    "summary": p.get("summary"), "t_s": ev.t_s}

    @staticmethod
    def _metrics(s: OrmSession, session_id: int) -> list[dict[str, Any]]:
        rows = s.execute(sa.select(Metric, Phase.index)
                         .outerjoin(Phase, Metric.phase_id == Phase.id)
                         .where(Metric.session_id == session_id).order_by(Metric.id)).all()
        return [{"phase_id": m.phase_id, "phase_index": idx, "label": m.label, **m.values}
                for m, idx in rows]
