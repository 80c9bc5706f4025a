"""The progress report: a subject's metrics across sessions, for a clinician's file.

:func:`render_progress_report` takes plain data and returns the PDF's bytes, the same
bytes for the same input (the creation date is the latest session's). Input::

    {"subject":  {"code": "S-001", "body_mass_kg": 68.0, "affected_side": "left",
                  "created_at": datetime | ISO str},
     "sessions": [{"id": 3, "started_at": ..., "ended_at": ..., "robot_id": "sim-1",
                   "estimator": "kalman", "status": "completed", "duration_s": 60.0,
                   "overall": {the session's "all" metrics row, see catalogue}}, ...],
     "generator": "Talus 0.1.0"}

Sessions are listed oldest first. Pages: (1) the sessions with their key metrics and
the change of each metric from the first session to the latest; (2) trend plots.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from sessions.reports import _pdf
from sessions.reports._pdf import ReportPDF, date_text, fmt, new_figure
from sessions.reports.catalogue import BY_KEY, METRICS, TREND_KEYS, MetricSpec

#: Columns of the sessions table: (metric key, heading).
TABLE_COLUMNS = (("peak_active_dorsi_nm", "Peak DF\n(N m)"),
                 ("peak_active_plantar_nm", "Peak PF\n(N m)"),
                 ("rom_rad", "ROM\n(deg)"),
                 ("passive_stiffness_nm_per_rad", "K passive\n(N m/rad)"),
                 ("mean_work_j", "Work/rep\n(J)"),
                 ("fatigue_index_percent", "Fatigue\n(%)"))


def _sorted(sessions: list[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return sorted(sessions, key=lambda s: (_pdf.as_datetime(s.get("started_at")) or 0,
                                           s.get("id", 0)))


def change_from_first(sessions: list[Mapping[str, Any]], spec: MetricSpec
                      ) -> tuple[float | None, float | None, float | None, float | None]:
    """``(first, latest, latest - first, percent change)`` of a metric, display units.

    First and latest are the oldest and newest sessions that have the metric."""
    have = [(s, spec.display(s.get("overall"))) for s in sessions]
    have = [(s, v) for s, v in have if v is not None]
    if not have:
        return None, None, None, None
    first, latest = have[0][1], have[-1][1]
    pct = (latest - first) / abs(first) * 100.0 if first else None
    return first, latest, latest - first, pct


def _trend_plot(sessions: list[Mapping[str, Any]]):
    fig, axes = new_figure(7.2, 8.4, 3, 2)
    labels = [f"{s.get('id')}\n{date_text(s.get('started_at'))[:10]}" for s in sessions]
    x = np.arange(1, len(sessions) + 1)
    for ax, key in zip(axes.flat, TREND_KEYS, strict=True):
        spec = BY_KEY[key]
        y = np.array([np.nan if (v := spec.display(s.get("overall"))) is None else v
                      for s in sessions], dtype=float)
        e = np.array([np.nan if (v := spec.display_std(s.get("overall"))) is None else v
                      for s in sessions], dtype=float)
        ok = np.isfinite(y)
        if ok.any():
            ax.errorbar(x[ok], y[ok], yerr=np.where(np.isfinite(e), e, 0.0)[ok]
                        if np.isfinite(e).any() else None,
                        marker="o", ms=4, lw=1.2, color="#1f4e79", capsize=3)
            first = y[ok][0]
            ax.axhline(first, color="#999999", lw=0.8, ls="--", label="first session")
            ax.legend(fontsize=6.5, frameon=False)
        else:
            ax.text(0.5, 0.5, "no value yet", transform=ax.transAxes, ha="center",
                    va="center", fontsize=8, color="#666666")
        ax.set_title(f"{spec.label}", fontsize=8.5, loc="left")
        ax.set_ylabel(spec.unit or "count", fontsize=8)
        ax.set_xticks(x, labels if len(x) <= 8 else [str(s.get("id")) for s in sessions],
                      fontsize=6.5)
        ax.set_xlim(0.5, len(x) + 0.5)
    for ax in axes[-1]:
        ax.set_xlabel("session (id, date)", fontsize=8)
    return fig


def render_progress_report(report: Mapping[str, Any]) -> bytes:
    """The progress report as PDF bytes (see the module docstring for ``report``)."""
    subj = report.get("subject") or {}
    sessions = _sorted(list(report.get("sessions") or []))
    generator = report.get("generator", "Talus")
    code = str(subj.get("code", "?"))
    created = None
    if sessions:
        last = sessions[-1]
        created = _pdf.as_datetime(last.get("ended_at") or last.get("started_at"))
    created = created or _pdf.as_datetime(subj.get("updated_at") or subj.get("created_at"))
    if created is None:
        raise ValueError("subject.created_at: a progress report needs a date")
    pdf = ReportPDF(f"Talus progress report — subject {code}",
                    f"Talus progress report · subject {code}", created, generator)
    pdf.add_page()
    span = (f"{len(sessions)} session(s), {date_text(sessions[0].get('started_at'))} to "
            f"{date_text(sessions[-1].get('started_at'))}" if sessions else "no session yet")
    pdf.title_block(f"Progress report — subject {code}",
                    f"{span}. θ > 0 is dorsiflexion; plantarflexion torques are magnitudes. "
                    "± gives one standard uncertainty.")
    pdf.key_values([("Subject code", code), ("Sessions", str(len(sessions))),
                    ("Body mass", fmt(subj.get("body_mass_kg"), 1, "kg")),
                    ("Affected side", str(subj.get("affected_side") or "–"))])

    pdf.heading("Sessions")
    rows = [["Session", "Date", "Robot", "Duration\n(s)"] + [h for _, h in TABLE_COLUMNS]]
    for s in sessions:
        ov = s.get("overall")
        rows.append([str(s.get("id")), date_text(s.get("started_at"))[:16],
                     str(s.get("robot_id", "–")), fmt(s.get("duration_s"), 1)]
                    + [BY_KEY[k].text(ov, with_unit=False) for k, _ in TABLE_COLUMNS])
    if not sessions:
        rows.append(["–", "no session recorded", "", ""] + [""] * len(TABLE_COLUMNS))
    pdf.table(rows, col_widths=(14, 27, 16, 16, 19, 19, 15, 22, 16, 16),
              align=("RIGHT", "LEFT", "LEFT") + ("RIGHT",) * 7, size=7)

    pdf.heading("Change from the first session to the latest")
    rows = [["Metric", "First", "Latest", "Change", "Change (%)"]]
    for m in METRICS:
        first, latest, delta, pct = change_from_first(sessions, m)
        if first is None:
            continue
        d = m.digits
        rows.append([m.label, fmt(first, d, m.unit), fmt(latest, d, m.unit),
                     ("+" if delta > 0 else "") + fmt(delta, d, m.unit),
                     "–" if pct is None else f"{pct:+.1f} %"])
    if len(rows) == 1:
        rows.append(["no metric recorded yet", "", "", "", ""])
    pdf.table(rows, col_widths=(70, 28, 28, 28, 26),
              align=("LEFT", "RIGHT", "RIGHT", "RIGHT", "RIGHT"), size=7.5)

    pdf.add_page()
    pdf.heading("Trends across sessions")
    if sessions:
        pdf.figure(_trend_plot(sessions))
        pdf.paragraph("Each point is one session's value over all its samples (passive "
                      "stiffness: its passive phases; work and fatigue: its active phases); "
                      "error bars are one standard uncertainty; the dashed line is the first "
                      "session's value.", size=8, style="I")
    else:
        pdf.paragraph("No session has been recorded for this subject yet.")
    return bytes(pdf.output())
