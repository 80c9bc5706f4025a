"""The plain data the reports and the FHIR export are made from, read from the store.

:func:`session_report_data` gathers one session (subject, phases with their stored
metrics, a decimated copy of the signals, observability notes) for
:func:`sessions.reports.session_pdf.render_session_report`; :func:`progress_data` a
subject's sessions for the progress report and :func:`sessions.reports.fhir.progress_bundle`.
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib import metadata
from typing import Any

import numpy as np

#: Points per channel in the report's plots (min/max decimation keeps the spikes).
PLOT_POINTS = 3000
#: Keys of a phase's metrics row that say how much of it the torque was observable
#: (a share in [0, 1]) or held by friction, and notes written beside them.
_SHARE_KEYS = (("observable_share", "the torque was observable"),
               ("held_fraction", "the joint was held by friction"),
               ("coverage_95", "the 95 % interval held the load-cell torque"),
               ("coverage_proven", "the proven range held the load-cell torque"))


def generator() -> str:
    try:
        return f"Talus {metadata.version('talus')}"
    except metadata.PackageNotFoundError:
        return "Talus"


def _phase_label(p: Mapping[str, Any]) -> str:
    return f"Phase {int(p.get('index', 0)) + 1} ({p.get('mode', '')})"


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and bool(np.isfinite(v))


def width_note(row: Mapping[str, Any]) -> str | None:
    """How wide the two levels were in a metrics row, in words (None without either): the
    95 % interval, and the proven range (a session recorded before it has none)."""
    w95, wp = row.get("mean_width_95_nm"), row.get("mean_width_proven_nm")
    if not _finite(w95):
        return None
    text = f"the 95 % interval was {w95:.2f} N m wide on average"
    if _finite(wp):
        text += (f", the proven range {wp:.2f} N m (while the joint is held, what the "
                 "robot's data prove; while it moves, the interval)")
    return text + "."


def observability_notes(phases: list[Mapping[str, Any]],
                        events: list[Mapping[str, Any]]) -> list[str]:
    """What the stored metrics and events say about how well the torque was seen."""
    notes: list[str] = []
    for p in phases:
        row = p.get("metrics") or {}
        for key, what in _SHARE_KEYS:
            v = row.get(key)
            if _finite(v):
                notes.append(f"{_phase_label(p)}: {what} {100 * v:.0f} % of the time.")
        width = width_note(row)
        if width is not None:
            notes.append(f"{_phase_label(p)}: {width}")
        extra = row.get("notes", row.get("note"))
        for n in [extra] if isinstance(extra, str) else (extra or []):
            notes.append(f"{_phase_label(p)}: {n}")
    alerts: dict[str, int] = {}
    for e in events:
        if e.get("kind") == "alert":
            payload = e.get("payload") or {}
            name = str(payload.get("limit") or payload.get("kind") or "limit")
            alerts[name] = alerts.get(name, 0) + 1
    for name, n in sorted(alerts.items()):
        notes.append(f"Safety alerts ({name}): {n} during the session.")
    # the worker's profile check: the last word on whether the robot fitted its profile
    checks = [e for e in events if e.get("kind") == "profile_check"]
    if checks:
        last = checks[-1].get("payload") or {}
        if last.get("ok"):
            notes.append("Profile check: the robot and subject fitted their profile.")
        else:
            summary = last.get("summary") or "the robot did not fit its profile"
            notes.append(f"Profile check: {summary}; the intervals were widened by what it "
                         f"measured.")
    lost = [e for e in events if e.get("kind") == "estimation_lost"]
    if lost:
        backs = [e for e in events if e.get("kind") == "estimation_back"]
        gaps = [f"{float((b.get('payload') or {}).get('gap_s') or 0):.1f} s" for b in backs]
        notes.append(f"Estimation stopped {len(lost)} time(s) during the recording"
                     f"{' (for ' + ', '.join(gaps) + ')' if gaps else ''}: no ankle torque "
                     f"was estimated then (the red spans of the signals).")
    interrupted = [e for e in events if e.get("kind") in ("interrupted", "interruption")]
    if interrupted:
        notes.append(f"The recording was interrupted {len(interrupted)} time(s).")
    return notes


def _attach_metrics(sess: Mapping[str, Any]) -> tuple[list[dict[str, Any]], dict | None]:
    by_phase = {m.get("phase_id"): m for m in sess.get("metrics") or []
                if m.get("phase_id") is not None}
    overall = next((m for m in sess.get("metrics") or [] if m.get("phase_id") is None), None)
    phases = [{**p, "metrics": by_phase.get(p.get("id"))} for p in sess.get("phases") or []]
    return phases, overall


def _duration_s(sess: Mapping[str, Any]) -> float | None:
    a, b = sess.get("first_sample_t_s"), sess.get("last_sample_t_s")
    return None if a is None or b is None else float(b) - float(a)


def session_report_data(store, session_id: int, plot_points: int = PLOT_POINTS
                        ) -> dict[str, Any]:
    """Everything :func:`~sessions.reports.session_pdf.render_session_report` needs."""
    sess = store.get_session(session_id)
    subject = store.get_subject(sess["subject_id"])
    phases, overall = _attach_metrics(sess)
    series: dict[str, Any] = {}
    if sess.get("n_samples"):
        data = store.decimated_samples(session_id, plot_points)
        series = {k: v for k, v in data.items()
                  if isinstance(v, np.ndarray) and v.dtype.kind == "f"}
    return {"subject": subject, "session": sess, "phases": phases, "overall": overall,
            "series": series, "notes": observability_notes(phases, sess.get("events") or []),
            "generator": generator()}


def progress_data(store, subject_id: int) -> dict[str, Any]:
    """A subject and its sessions, oldest first, each with ``overall`` and ``phases``."""
    subject = store.get_subject(subject_id)
    sessions = []
    for sess in store.progress(subject_id):
        phases, overall = _attach_metrics(sess)
        sessions.append({**sess, "phases": phases, "overall": overall,
                         "duration_s": _duration_s(sess)})
    return {"subject": subject, "sessions": sessions, "generator": generator()}
