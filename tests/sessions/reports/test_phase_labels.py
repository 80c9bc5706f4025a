"""The signals page names its phases without overlapping names: many short phases (a
protocol's quick changes) stack their labels in rows, measured on the rendered figure."""

from __future__ import annotations

import copy

from matplotlib.backends.backend_agg import FigureCanvasAgg

from sessions.reports.session_pdf import _time_plots, render_session_report
from tests.sessions.reports._data import session_report


def _many_phases(report: dict, n: int = 16) -> dict:
    """``n`` phases of 3 s each over the report's 48 s."""
    r = copy.deepcopy(report)
    t0 = r["session"]["first_sample_t_s"]
    base = r["phases"][0]
    r["phases"] = [{**base, "id": 100 + k, "index": k,
                    "mode": ("passive", "active-1", "active-2", "identification")[k % 4],
                    "t_start_s": t0 + 3.0 * k, "t_end_s": t0 + 3.0 * (k + 1)}
                   for k in range(n)]
    return r


def _label_boxes(fig):
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    ax = fig.axes[0]
    names = [t for t in ax.texts if t.get_visible() and t.get_text().strip()[:2].strip()
             .isdigit()]
    return [(t.get_text(), t.get_window_extent(renderer)) for t in names]


def test_phase_labels_do_not_overlap():
    fig = _time_plots(_many_phases(session_report()))
    boxes = _label_boxes(fig)
    assert len(boxes) >= 12            # most are shown (the rest is in the phase table)
    for i, (a, ba) in enumerate(boxes):
        for b, bb in boxes[i + 1:]:
            assert not ba.overlaps(bb), (a, b)
    # and the page still renders
    assert render_session_report(_many_phases(session_report()))[:4] == b"%PDF"


def test_few_phases_keep_one_row():
    fig = _time_plots(session_report())
    ys = {round(t.get_position()[1], 3) for t in fig.axes[0].texts if t.get_visible()}
    assert ys == {0.98}
