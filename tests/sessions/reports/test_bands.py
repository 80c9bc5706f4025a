"""The two levels of honesty in the session report: the signals page draws the proven range
lighter around the 95 % interval, with a legend in plain words, and the observability
notes give both levels' mean widths and coverage. No poppler needed: the figure and the
notes are read before they are rendered."""

from __future__ import annotations

import numpy as np

from sessions.reports.build import observability_notes
from sessions.reports.session_pdf import PROVEN_LABEL, _time_plots, render_session_report
from tests.sessions.reports._data import session_report


def _with_band(report: dict) -> dict:
    """The report's series with an interval and a proven range three times as wide on
    every other stretch (the joint held there)."""
    s = report["series"]
    tau = s["tau_ankle_nm"]
    held = (np.arange(tau.size) // 100) % 2 == 1
    s["tau_ankle_lo_nm"], s["tau_ankle_hi_nm"] = tau - 0.5, tau + 0.5
    s["tau_ankle_min_nm"] = tau - np.where(held, 1.5, 0.5)
    s["tau_ankle_max_nm"] = tau + np.where(held, 1.5, 0.5)
    return report


def _ankle_axes(fig):
    return fig.axes[1]


def test_the_ankle_plot_draws_the_proven_range_lighter_than_the_interval():
    fig = _time_plots(_with_band(session_report()))
    ax = _ankle_axes(fig)
    fills = {c.get_label(): c for c in ax.collections if c.get_label() in
             (PROVEN_LABEL, "95 % interval")}
    assert set(fills) == {PROVEN_LABEL, "95 % interval"}
    assert fills[PROVEN_LABEL].get_alpha() < fills["95 % interval"].get_alpha()
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert PROVEN_LABEL in legend and "95 % interval" in legend
    assert PROVEN_LABEL == "proven range (joint held: what the robot's data prove)"
    # the report renders with it
    assert render_session_report(_with_band(session_report()))[:5] == b"%PDF-"


def test_a_session_recorded_before_the_band_draws_the_interval_only():
    report = session_report()
    s = report["series"]
    s["tau_ankle_lo_nm"], s["tau_ankle_hi_nm"] = s["tau_ankle_nm"] - 0.5, s["tau_ankle_nm"] + 0.5
    s["tau_ankle_min_nm"] = np.full(s["tau_ankle_nm"].size, np.nan)   # as stored: NaN
    s["tau_ankle_max_nm"] = np.full(s["tau_ankle_nm"].size, np.nan)
    ax = _ankle_axes(_time_plots(report))
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "95 % interval" in legend and PROVEN_LABEL not in legend


def test_the_notes_give_both_levels_widths_and_coverage():
    phases = [{"index": 0, "mode": "passive", "metrics": {
                  "coverage_95": 0.93, "coverage_proven": 0.99, "mean_width_95_nm": 0.84,
                  "mean_width_proven_nm": 2.5}},
              {"index": 1, "mode": "active-1", "metrics": {      # recorded before the band
                  "coverage_95": 0.9, "coverage_proven": None, "mean_width_95_nm": 0.7,
                  "mean_width_proven_nm": None}}]
    notes = observability_notes(phases, [])
    assert "Phase 1 (passive): the proven range held the load-cell torque 99 % of the time." \
        in notes
    assert any(n.startswith("Phase 1 (passive): the 95 % interval was 0.84 N m wide on "
                            "average, the proven range 2.50 N m") for n in notes)
    assert "Phase 2 (active-1): the 95 % interval was 0.70 N m wide on average." in notes
    assert not any("proven" in n for n in notes if n.startswith("Phase 2"))
