"""The session and progress PDFs: rendered to PNG with poppler's pdftoppm, read back with
pdftotext; page count, text, units and values checked, and the bytes deterministic."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sessions.reports.catalogue import BY_KEY
from sessions.reports.progress_pdf import change_from_first, render_progress_report
from sessions.reports.session_pdf import render_session_report
from tests.sessions.reports._data import K_TRUE, progress_report, session_report

pytestmark = pytest.mark.skipif(shutil.which("pdftoppm") is None or
                                shutil.which("pdftotext") is None,
                                reason="poppler-utils (scripts/setup installs it)")


def pages_png(pdf: bytes, tmp_path: Path) -> list[Path]:
    src = tmp_path / "report.pdf"
    src.write_bytes(pdf)
    subprocess.run(["pdftoppm", "-r", "50", "-png", str(src), str(tmp_path / "page")],
                   check=True, timeout=120)
    return sorted(tmp_path.glob("page-*.png"))


def text_of(pdf: bytes, tmp_path: Path, page: int | None = None) -> str:
    src = tmp_path / "text.pdf"
    src.write_bytes(pdf)
    args = ["pdftotext", "-layout"]
    if page is not None:
        args += ["-f", str(page), "-l", str(page)]
    out = subprocess.run(args + [str(src), "-"], check=True, capture_output=True, text=True,
                         timeout=120)
    return out.stdout


def ink(png: Path) -> float:
    """Share of pixels that are not white."""
    a = np.asarray(Image.open(png).convert("L"))
    return float(np.mean(a < 245))


@pytest.fixture(scope="module")
def session_pdf() -> bytes:
    return render_session_report(session_report())


def test_session_report_pages_render(session_pdf, tmp_path):
    pngs = pages_png(session_pdf, tmp_path)
    assert len(pngs) == 4
    inks = [ink(p) for p in pngs]
    assert all(v > 0.01 for v in inks), inks       # no blank page
    assert inks[2] > 0.08 and inks[3] > 0.05       # the plot pages carry figures


def test_session_report_names_subject_session_and_units(session_pdf, tmp_path):
    page1 = text_of(session_pdf, tmp_path, 1)
    assert "subject S-001, session 7" in page1
    assert "2026-12-01 09:30 UTC" in page1 and "sim-1" in page1 and "kalman" in page1
    for mode in ("passive", "active-1", "active-3"):
        assert mode in page1
    assert re.search(r"Peak active torque, dorsiflexion\s+\d+\.\d\d ± 0\.40 N m", page1)
    assert re.search(r"Range of motion\s+\d+\.\d deg", page1)
    # the passive stiffness is the regression's, and it finds the simulated K
    k, se = map(float, re.search(r"Passive stiffness\s+([\d.]+) ± ([\d.]+) N m/rad",
                                 page1).groups())
    assert abs(k - K_TRUE) < max(3 * se, 0.05)
    page2 = text_of(session_pdf, tmp_path, 2)
    assert "Metrics per phase" in page2 and "(N m/kg)" in page2 and "(J)" in page2
    page4 = text_of(session_pdf, tmp_path, 4)
    assert "held by friction 80 %" in page4


def test_session_report_is_deterministic(session_pdf):
    assert render_session_report(session_report()) == session_pdf
    other = render_session_report(session_report(session_id=8))
    assert other != session_pdf


def test_session_report_creation_date_is_the_sessions(session_pdf, tmp_path):
    src = tmp_path / "r.pdf"
    src.write_bytes(session_pdf)
    info = subprocess.run(["pdfinfo", "-isodates", str(src)], capture_output=True, text=True,
                          check=True).stdout
    assert re.search(r"CreationDate:\s+2026-12-01T09:31:00", info)
    assert re.search(r"Pages:\s+4", info)


def test_session_without_samples_or_phases_still_renders(tmp_path):
    rep = session_report()
    rep.update(phases=[], overall=None, series={}, notes=[])
    pdf = render_session_report(rep)
    assert len(pages_png(pdf, tmp_path)) == 4
    text = text_of(pdf, tmp_path)
    assert "no phase marked" in text and "No samples were recorded" in text


def test_progress_report_pages_and_change_from_first(tmp_path):
    rep = progress_report(4)
    pdf = render_progress_report(rep)
    assert pdf == render_progress_report(progress_report(4))
    pngs = pages_png(pdf, tmp_path)
    assert len(pngs) == 2 and ink(pngs[1]) > 0.05
    text = text_of(pdf, tmp_path, 1)
    assert "Progress report — subject S-001" in text and "4 session(s)" in text
    # the peak dorsiflexion torque grew by 3 * 15 % from the first session to the latest
    row = re.search(r"Peak active torque, dorsiflexion\s+([\d.]+) N m\s+([\d.]+) N m\s+"
                    r"\+([\d.]+) N m\s+\+([\d.]+) %", text)
    first, latest, delta, pct = map(float, row.groups())
    assert pct == pytest.approx(45.0, abs=0.1)
    assert latest == pytest.approx(first * 1.45, abs=0.01)
    first_v, latest_v, delta_v, pct_v = change_from_first(rep["sessions"],
                                                          BY_KEY["passive_stiffness_nm_per_rad"])
    assert pct_v == pytest.approx(-12.0, abs=1e-6)
    assert "Passive stiffness" in text and "-12.0 %" in text


def test_progress_report_of_a_subject_without_sessions(tmp_path):
    from datetime import UTC, datetime
    pdf = render_progress_report({"subject": {"code": "S-009",
                                              "created_at": datetime(2026, 1, 2, tzinfo=UTC)},
                                  "sessions": []})
    assert len(pages_png(pdf, tmp_path)) == 2
    assert "no session yet" in text_of(pdf, tmp_path, 1)


def _word_boxes(pdf: bytes, tmp_path: Path, page: int) -> list[tuple[str, float, float, float,
                                                                     float]]:
    """The words of a page with their boxes (pt), from ``pdftotext -bbox``."""
    src = tmp_path / "boxes.pdf"
    src.write_bytes(pdf)
    out = subprocess.run(["pdftotext", "-bbox", "-f", str(page), "-l", str(page), str(src),
                          "-"], check=True, capture_output=True, text=True, timeout=120).stdout
    pat = re.compile(r'<word xMin="([\d.]+)" yMin="([\d.]+)" xMax="([\d.]+)" '
                     r'yMax="([\d.]+)">([^<]*)</word>')
    return [(m[5], float(m[1]), float(m[2]), float(m[3]), float(m[4]))
            for m in pat.finditer(out)]


def test_the_phase_labels_of_the_signals_page_never_overlap(tmp_path):
    """Twelve phases, some half a second long in a 48 s session: every label is the page's
    own text, the caption stays on the page, and no two words of the page overlap (0.3 pt
    allowed for the fonts' side bearings)."""
    report = session_report()
    modes = ("passive", "active-1", "active-2", "active-3")
    spans = [(0.0, 6.0), (6.0, 6.5), (6.5, 7.0), (7.0, 7.4), (7.4, 16.0), (16.0, 16.5),
             (16.5, 17.0), (17.0, 30.0), (30.0, 30.3), (30.3, 30.6), (30.6, 31.0),
             (31.0, 48.0)]
    report["phases"] = [dict(report["phases"][0], index=k, mode=modes[k % 4], t_start_s=a,
                             t_end_s=b) for k, (a, b) in enumerate(spans)]
    pdf = render_session_report(report)
    pages = [_word_boxes(pdf, tmp_path, page) for page in range(3, 7)]
    words = next(w for w in pages if "Signals" in [x[0] for x in w])
    texts = [w[0] for w in words]
    for k in range(len(spans)):
        assert f"{k + 1}" in texts or f"{k}" in texts, (k, texts)
    assert sum(t in modes for t in texts) >= len(spans)
    assert "rest." in texts              # labels, figure and caption on one page
    tol = 0.3
    for i, (ta, ax0, ay0, ax1, ay1) in enumerate(words):
        for tb, bx0, by0, bx1, by1 in words[i + 1:]:
            overlap_x = min(ax1, bx1) - max(ax0, bx0)
            overlap_y = min(ay1, by1) - max(ay0, by0)
            assert not (overlap_x > tol and overlap_y > tol), (ta, tb)
