"""The session report: one session on paper, for a clinician's file.

:func:`render_session_report` takes plain data and returns the PDF's bytes; the same
input always gives the same bytes (the creation date is the session's). Input::

    {"subject":  {"code": "S-001", "body_mass_kg": 68.0, "affected_side": "left"},
     "session":  {"id": 12, "started_at": datetime | ISO str, "ended_at": ..., "robot_id":
                  "sim-1", "estimator": "kalman", "params": {...}, "profile_version": 2,
                  "status": "completed", "n_samples": 16000, "first_sample_t_s": 0.0},
     "phases":   [{"index": 0, "mode": "passive", "k_v": 30.0, "b_v": 5.0,
                   "t_start_s": 0.0, "t_end_s": 8.0,
                   "metrics": {row of the store: summarize(...) + "dynamometry": {...}}}],
     "overall":  {the session's "all" row, same shape} | None,
     "series":   {"t_s": [...], "theta_rad", "theta_ref_rad", "tau_robot_nm", "tau_ankle_nm",
                  "tau_ankle_lo_nm", "tau_ankle_hi_nm" (or "tau_ankle_std_nm"),
                  "tau_ankle_min_nm", "tau_ankle_max_nm" (the proven range),
                  "tau_passive_nm", "tau_active_nm"}   (decimated for plotting; any may be absent)
     "notes":    ["observability note", ...],
     "generator": "Talus 0.1.0"}

Pages: (1) the session, its phases and the session's metrics; (2) the metrics per
phase; (3) angle, robot and ankle torque with its 95 % band inside the proven range (lighter),
the passive/active split;
(4) the torque-angle curves, the work per repetition and the observability notes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.ticker import MaxNLocator

from sessions.reports import _pdf
from sessions.reports._pdf import ReportPDF, date_text, fmt, new_figure
from sessions.reports.catalogue import DEG, METRICS, value

#: Phase columns per table on the per-phase page.
PHASES_PER_TABLE = 5
Z95 = 1.959964
#: The proven range's legend, in the words of the dashboard's plots (web/src/bands.js).
PROVEN_LABEL = "proven range (joint held: what the robot's data prove)"


def _arr(series: Mapping[str, Any], key: str) -> np.ndarray | None:
    v = series.get(key)
    if v is None:
        return None
    a = np.asarray(v, dtype=float)
    return a if a.size and np.isfinite(a).any() else None


def _phase_name(p: Mapping[str, Any]) -> str:
    return f"{int(p.get('index', 0)) + 1} {p.get('mode', '')}".strip()


def _t0(report: Mapping[str, Any]) -> float:
    sess = report.get("session", {})
    if sess.get("first_sample_t_s") is not None:
        return float(sess["first_sample_t_s"])
    t = _arr(report.get("series", {}), "t_s")
    if t is not None:
        return float(np.nanmin(t))
    phases = report.get("phases") or []
    return float(phases[0]["t_start_s"]) if phases else 0.0


def _t_last(report: Mapping[str, Any]) -> float | None:
    sess = report.get("session", {})
    if sess.get("last_sample_t_s") is not None:
        return float(sess["last_sample_t_s"])
    t = _arr(report.get("series", {}), "t_s")
    return None if t is None else float(np.nanmax(t))


def phase_span(p: Mapping[str, Any], t0: float, t_last: float | None
               ) -> tuple[float, float | None]:
    """A phase's start and end in seconds since the first sample, inside the recording
    (a phase marked before the first sample starts with it; an open one ends with the
    last)."""
    a = max(float(p["t_start_s"]), t0)
    b = float(p["t_end_s"]) if p.get("t_end_s") is not None else t_last
    if b is not None and t_last is not None:
        b = min(b, t_last)
    return a - t0, None if b is None else max(b, a) - t0


def _shade_phases(ax, phases: Sequence[Mapping[str, Any]], t0: float, t_last: float | None
                  ) -> None:
    for p in phases:
        a, b = phase_span(p, t0, t_last)
        if b is None:
            continue
        ax.axvspan(a, b, color=_pdf.MODE_COLOURS.get(p.get("mode"), "#eeeeee"), lw=0,
                   zorder=0)


def _phase_labels(fig, report: Mapping[str, Any]) -> list[tuple[float, str]]:
    """Where each phase starts on the signals figure (a share of its width) and its label:
    the labels are the page's own text above the figure, not pixels in it, so that short
    phases side by side can be set in rows that never overlap (:func:`_figure_with_phases`)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    FigureCanvasAgg(fig)
    fig.canvas.draw()                  # the constrained layout places the axes
    ax = fig.axes[0]
    to_fig = ax.transData + fig.transFigure.inverted()
    x_lo, x_hi = ax.get_xlim()
    t0, t_last = _t0(report), _t_last(report)
    out = []
    for p in report.get("phases") or []:
        a, b = phase_span(p, t0, t_last)
        if b is None:
            continue
        x = min(max(a, x_lo), x_hi)
        out.append((float(to_fig.transform((x, 0.0))[0]), _phase_name(p)))
    return out


#: The phase labels' type size (pt), the gap kept between two in a row (mm), a row's height.
LABEL_PT, LABEL_GAP_MM, LABEL_ROW_MM = 6.5, 1.0, 3.0


def _strip_layout(pdf: ReportPDF, labels: list[tuple[float, str]], width: float
                  ) -> list[tuple[float, int, float, str]]:
    """``(x, row, w, text)`` of each label over a figure ``width`` mm wide: at its phase's
    start, in the first row where it clears the label before it, so none overlaps another."""
    out, ends = [], []                 # each row's right edge so far (mm)
    for frac, text in sorted(labels):
        w = pdf.get_string_width(text) + 0.5
        x = min(pdf.l_margin + frac * width, pdf.l_margin + width - w)
        row = next((r for r, end in enumerate(ends) if x >= end + LABEL_GAP_MM), len(ends))
        if row == len(ends):
            ends.append(0.0)
        ends[row] = x + w
        out.append((x, row, w, text))
    return out


def _figure_with_phases(pdf: ReportPDF, fig, labels: list[tuple[float, str]]) -> None:
    """The figure under its phase labels, set in rows; the figure a little narrower for each
    row, so that labels, figure and caption stay on one page."""
    pdf.set_font(_pdf.FONT, "", LABEL_PT)
    width = pdf.w - pdf.l_margin - pdf.r_margin
    wi, hi = fig.get_size_inches()
    rows = 1 + max((r for _, r, _, _ in _strip_layout(pdf, labels, width)), default=-1)
    height = width * hi / wi
    width *= max(0.5, (height - rows * LABEL_ROW_MM) / height)
    layout = _strip_layout(pdf, labels, width)
    top = pdf.get_y()
    pdf.set_text_color(68, 68, 68)
    for x, row, w, text in layout:
        pdf.set_xy(x, top + row * LABEL_ROW_MM)
        pdf.cell(w, LABEL_ROW_MM, text)
    pdf.set_text_color(0, 0, 0)
    pdf.set_xy(pdf.l_margin, top + (1 + max((r for _, r, _, _ in layout), default=-1))
               * LABEL_ROW_MM)
    pdf.figure(fig, width_mm=width)


def estimation_gaps(events: Sequence[Mapping[str, Any]], t_end: float | None
                    ) -> list[tuple[float, float]]:
    """``(start, end)`` sample times in which no ankle torque was estimated: from each
    ``estimation_lost`` event to the next ``estimation_back`` (or the session's end)."""
    out, start = [], None
    for e in sorted(events, key=lambda e: e.get("t_s") or 0.0):
        t = e.get("t_s")
        if t is None:
            continue
        if e.get("kind") == "estimation_lost" and start is None:
            start = float(t)
        elif e.get("kind") == "estimation_back" and start is not None:
            out.append((start, max(start, float(t))))
            start = None
    if start is not None:
        out.append((start, max(start, t_end if t_end is not None else start)))
    return out


def _shade_gaps(ax, report: Mapping[str, Any], t0: float, label: bool) -> None:
    sess = report.get("session") or {}
    for k, (a, b) in enumerate(estimation_gaps(sess.get("events") or [],
                                               sess.get("last_sample_t_s"))):
        ax.axvspan(a - t0, max(b - t0, a - t0 + 0.05), color="#c0392b", alpha=0.22, lw=0,
                   zorder=0.5, label="estimation stopped" if label and k == 0 else None)


def _legend(ax, ncols: int = 3) -> None:
    """The legend above the axes, right of the title, so it hides no data (fewer columns
    where a long entry would reach the title)."""
    ax.legend(fontsize=7, loc="lower right", bbox_to_anchor=(1.0, 1.0), ncols=ncols,
              frameon=False, borderaxespad=0.2)


def _time_plots(report: Mapping[str, Any]):
    s = report.get("series") or {}
    t = _arr(s, "t_s")
    if t is None:
        return None
    t0 = _t0(report)
    tr = t - t0
    phases = report.get("phases") or []
    fig, axes = new_figure(7.2, 8.8, 3, 1, sharex=True)
    ax1, ax2, ax3 = axes[:, 0]
    t_last = _t_last(report)
    for k, ax in enumerate((ax1, ax2, ax3)):
        _shade_phases(ax, phases, t0, t_last)
        _shade_gaps(ax, report, t0, label=k == 1)

    th = _arr(s, "theta_rad")
    ref = _arr(s, "theta_ref_rad")
    if ref is not None:
        ax1.plot(tr, ref * DEG, color="#888888", lw=0.8, ls="--", label="reference θ_ref")
    if th is not None:
        ax1.plot(tr, th * DEG, color="#1f4e79", lw=1.0, label="angle θ")
    ax1.set_ylabel("angle (deg)\n> 0 dorsiflexion", fontsize=8)
    _legend(ax1)

    ank = _arr(s, "tau_ankle_nm")
    lo, hi = _arr(s, "tau_ankle_lo_nm"), _arr(s, "tau_ankle_hi_nm")
    std = _arr(s, "tau_ankle_std_nm")
    if ank is not None and (lo is None or hi is None) and std is not None:
        lo, hi = ank - Z95 * std, ank + Z95 * std
    mn, mx = _arr(s, "tau_ankle_min_nm"), _arr(s, "tau_ankle_max_nm")
    if mn is not None and mx is not None:
        # lighter than the interval: the wider statement of what the robot's data prove,
        # not where the torque most likely is
        ax2.fill_between(tr, mn, mx, color="#c0392b", alpha=0.07, lw=0,
                         label=PROVEN_LABEL)
    if lo is not None and hi is not None:
        ax2.fill_between(tr, lo, hi, color="#c0392b", alpha=0.18, lw=0,
                         label="95 % interval")
    rob = _arr(s, "tau_robot_nm")
    if rob is not None:
        ax2.plot(tr, rob, color="#555555", lw=0.8, label="robot")
    if ank is not None:
        ax2.plot(tr, ank, color="#c0392b", lw=1.0, label="ankle (estimate)")
    ax2.set_ylabel("torque (N m)", fontsize=8)
    _legend(ax2, ncols=2 if mn is not None and mx is not None else 3)

    pas, act = _arr(s, "tau_passive_nm"), _arr(s, "tau_active_nm")
    if pas is not None:
        ax3.plot(tr, pas, color="#2e86c1", lw=0.9, label="passive part (−K θ)")
    if act is not None:
        ax3.plot(tr, act, color="#d35400", lw=1.0, label="active part (subject)")
    ax3.set_ylabel("torque (N m)", fontsize=8)
    ax3.set_xlabel("time since the first sample (s)", fontsize=8)
    _legend(ax3)
    ax1.set_title("Angle", fontsize=9, loc="left")
    ax2.set_title("Robot and ankle torque", fontsize=9, loc="left")
    ax3.set_title("Ankle torque: passive and active parts", fontsize=9, loc="left")
    return fig


def _curve_plots(report: Mapping[str, Any]):
    phases = report.get("phases") or []
    curves = []
    for p in phases:
        dyn = (p.get("metrics") or {}).get("dynamometry") or {}
        ta = dyn.get("torque_angle") or {}
        if ta.get("theta_rad"):
            curves.append((p, ta, dyn.get("repetitions") or []))
    if not curves:
        return None
    fig, axes = new_figure(7.2, 6.4, 2, 2)
    (a1, a2), (a3, a4) = axes
    cmap = ["#1f4e79", "#c0392b", "#239b56", "#7d3c98", "#b9770e", "#566573"]

    def series(ta, key):
        x = np.array(ta["theta_rad"], dtype=float) * DEG
        y = np.array([np.nan if v is None else v for v in ta.get(key, [])], dtype=float)
        return (x, y) if y.size == x.size and np.isfinite(y).any() else (None, None)

    for k, (p, ta, _reps) in enumerate(curves):
        c = cmap[k % len(cmap)]
        x, y = series(ta, "tau_ankle_nm")
        if x is not None:
            a1.plot(x, y, marker="o", ms=2.5, lw=1.0, color=c, label=_phase_name(p))
        x, y = series(ta, "tau_active_nm")
        if x is not None:
            a2.plot(x, y, marker="o", ms=2.5, lw=1.0, color=c, label=_phase_name(p))
    for ax, what in ((a1, "ankle torque"), (a2, "active torque")):
        ax.set_xlabel("angle (deg)", fontsize=8)
        ax.set_ylabel(f"mean {what} (N m)", fontsize=8)
        ax.axhline(0, color="#999999", lw=0.6)
        ax.legend(fontsize=6.5)
    a1.set_title("Torque-angle curve: ankle torque", fontsize=9, loc="left")
    a2.set_title("Torque-angle curve: active torque", fontsize=9, loc="left")

    n = 0
    for k, (p, _ta, reps) in enumerate(curves):
        if not reps:
            continue
        xs = np.arange(n + 1, n + 1 + len(reps))
        w = [r.get("work_j") or 0.0 for r in reps]
        err = [r.get("work_std_j") or 0.0 for r in reps]
        below = [min(e, v) for e, v in zip(err, w, strict=True)]   # work is >= 0
        a3.bar(xs, w, yerr=[below, err] if any(err) else None, color=cmap[k % len(cmap)],
               label=_phase_name(p), capsize=2)
        pw = [r.get("mean_power_w") or 0.0 for r in reps]
        a4.bar(xs, pw, color=cmap[k % len(cmap)], label=_phase_name(p))
        n += len(reps)
    a3.set_title("Work per repetition (active torque)", fontsize=9, loc="left")
    a3.set_xlabel("repetition", fontsize=8)
    a3.set_ylabel("work (J)", fontsize=8)
    a4.set_title("Mean power per repetition", fontsize=9, loc="left")
    a4.set_xlabel("repetition", fontsize=8)
    a4.set_ylabel("power (W)", fontsize=8)
    if n:
        for ax in (a3, a4):
            ax.legend(fontsize=6.5)
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
            ax.set_xlim(0.4, n + 0.6)
            ax.set_ylim(bottom=0)
    else:
        for ax in (a3, a4):
            ax.text(0.5, 0.5, "no complete repetition", ha="center", va="center",
                    transform=ax.transAxes, fontsize=8, color="#666666")
    return fig


def _params_text(params: Mapping[str, Any] | None) -> str:
    if not params:
        return "defaults"
    return ", ".join(f"{k} = {v}" for k, v in sorted(params.items()))


def render_session_report(report: Mapping[str, Any]) -> bytes:
    """The session report as PDF bytes (see the module docstring for ``report``)."""
    subj = report.get("subject") or {}
    sess = report.get("session") or {}
    phases = list(report.get("phases") or [])
    overall = report.get("overall")
    generator = report.get("generator", "Talus")
    code = str(subj.get("code", "?"))
    sid = sess.get("id", "?")
    created = _pdf.as_datetime(sess.get("ended_at") or sess.get("started_at"))
    if created is None:
        raise ValueError("session.started_at: a session report needs the session's date")
    pdf = ReportPDF(f"Talus session {sid} — subject {code}",
                    f"Talus session report · subject {code} · session {sid}", created, generator)
    pdf.add_page()
    pdf.title_block(f"Session report — subject {code}, session {sid}",
                    f"Recorded {date_text(sess.get('started_at'))} on robot "
                    f"{sess.get('robot_id', '?')}. θ > 0 is dorsiflexion; torques are positive "
                    "in the same sense. ± gives one standard uncertainty.")
    t0 = _t0(report)
    duration = None
    if sess.get("first_sample_t_s") is not None and sess.get("last_sample_t_s") is not None:
        duration = float(sess["last_sample_t_s"]) - float(sess["first_sample_t_s"])
    mass = subj.get("body_mass_kg")
    pdf.key_values([
        ("Subject code", code),
        ("Session", str(sid)),
        ("Started", date_text(sess.get("started_at"))),
        ("Ended", date_text(sess.get("ended_at"))),
        ("Robot", str(sess.get("robot_id", "–"))),
        ("Status", str(sess.get("status", "–"))),
        ("Estimator", str(sess.get("estimator", "–"))),
        ("Parameters", _params_text(sess.get("params"))),
        # no profile version: the worker estimated with the nominal model, which is what
        # a reader needs to know (not "none")
        ("Profile version", str(sess.get("profile_version") or "nominal model")),
        ("Samples", str(sess.get("n_samples", "–"))),
        ("Duration", fmt(duration, 1, "s")),
        ("Body mass", fmt(mass, 1, "kg")),
        ("Affected side", str(subj.get("affected_side") or "–")),
    ])

    pdf.heading("Phases")
    rows = [["#", "Mode", "K_v (N m/rad)", "B_v (N m s/rad)", "Start (s)", "Duration (s)",
             "Repetitions"]]
    t_last = _t_last(report)
    for p in phases:
        a, b = phase_span(p, t0, t_last)
        d = None if b is None else b - a
        reps = value(p.get("metrics"), "n_repetitions")
        rows.append([str(int(p.get("index", 0)) + 1), str(p.get("mode", "")),
                     fmt(p.get("k_v"), 1), fmt(p.get("b_v"), 2), fmt(a, 2), fmt(d, 2),
                     "–" if reps is None else str(int(reps))])
    if not phases:
        rows.append(["–", "no phase marked", "", "", "", "", ""])
    pdf.table(rows, col_widths=(8, 26, 28, 30, 20, 24, 24),
              align=("RIGHT", "LEFT", "RIGHT", "RIGHT", "RIGHT", "RIGHT", "RIGHT"))

    pdf.heading("Session metrics (all samples; passive stiffness from the passive phases)")
    rows = [["Metric", "Value"]]
    for m in METRICS:
        rows.append([m.label, m.text(overall)])
    pdf.table(rows, col_widths=(110, 70), align=("LEFT", "RIGHT"))

    # -- page 2: per phase ------------------------------------------------------------
    pdf.add_page()
    pdf.heading("Metrics per phase")
    pdf.paragraph("Each phase's metrics from its own samples; the unit of a row is in its "
                  "label. Plantarflexion torques are magnitudes (N m in the plantar sense).",
                  size=8.5, style="I")
    for start in range(0, max(len(phases), 1), PHASES_PER_TABLE):
        chunk = phases[start:start + PHASES_PER_TABLE]
        if not chunk:
            pdf.paragraph("No phase was marked in this session.")
            break
        rows = [["Metric"] + [_phase_name(p) for p in chunk]]
        for m in METRICS:
            label = f"{m.label} ({m.unit})" if m.unit else m.label
            rows.append([label] + [m.text(p.get("metrics"), with_unit=False) for p in chunk])
        rest = (180 - 70) / len(chunk)
        pdf.table(rows, col_widths=(70,) + (rest,) * len(chunk),
                  align=("LEFT",) + ("RIGHT",) * len(chunk), size=7.5)
        pdf.ln(3)

    # -- page 3: time series ----------------------------------------------------------
    pdf.add_page()
    pdf.heading("Signals")
    fig = _time_plots(report)
    if fig is None:
        pdf.paragraph("No samples were recorded in this session.")
    else:
        _figure_with_phases(pdf, fig, _phase_labels(fig, report))
        pdf.paragraph("Shaded spans are the phases (above them: number and mode). The band is the "
                      "estimate's 95 % interval; the lighter band around it, where the "
                      "session has one, is the proven range: while the joint is held by "
                      "friction, what the robot's data prove about the ankle torque (wider "
                      "than the interval), while it moves the interval itself. The passive "
                      "part is what the subject's identified passive stiffness predicts; the "
                      "active part is the rest.", size=8, style="I")

    # -- page 4: torque-angle, repetitions, notes ------------------------------------
    pdf.add_page()
    pdf.heading("Torque-angle curves and repetitions")
    fig = _curve_plots(report)
    if fig is None:
        pdf.paragraph("No phase has enough motion for a torque-angle curve.")
    else:
        pdf.figure(fig)
        pdf.paragraph("A repetition is one full cycle of the reference angle (or of the "
                      "measured angle when there is no moving reference), between upward "
                      "crossings of its midline. Work is the positive work of the active "
                      "torque; error bars are one standard uncertainty.", size=8, style="I")
    pdf.heading("Observability notes")
    notes = [str(n) for n in (report.get("notes") or [])]
    if not notes:
        notes = ["No observability note was recorded for this session."]
    for n in notes:
        pdf.paragraph("• " + n)
    return bytes(pdf.output())


