"""The page furniture the reports share: an A4 document with a Unicode font, a header
and footer, key/value blocks, tables and matplotlib figures.

Deterministic: the same input gives the same bytes. The creation date is the one the
caller passes (the session's), figures are rasterised by matplotlib's Agg canvas
without a timestamp, and fpdf2 writes no random file identifier.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

import matplotlib
from fpdf import FPDF
from fpdf.fonts import FontFace
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

FONT_DIR = Path(matplotlib.get_data_path()) / "fonts" / "ttf"
FONT = "DejaVu"
#: Figure resolution, dots per inch (150 keeps a 4-page report under a megabyte).
DPI = 150
#: Phase colours on the plots, by mode.
MODE_COLOURS = {"passive": "#d9e6f2", "active-1": "#f6e3cf", "active-2": "#e3f1dc",
                "active-3": "#efdcef"}


class ReportPDF(FPDF):
    """A4 portrait, 15 mm margins, DejaVu Sans, a running header and a page footer."""

    def __init__(self, title: str, running_head: str, created: datetime, generator: str):
        super().__init__(orientation="P", unit="mm", format="A4")
        self.running_head = running_head
        self.generator = generator
        self.set_margins(15, 15, 15)
        self.set_auto_page_break(True, margin=18)
        self.add_font(FONT, "", str(FONT_DIR / "DejaVuSans.ttf"))
        self.add_font(FONT, "B", str(FONT_DIR / "DejaVuSans-Bold.ttf"))
        self.add_font(FONT, "I", str(FONT_DIR / "DejaVuSans-Oblique.ttf"))
        self.set_title(title)
        self.set_author("Talus")
        self.set_creator(generator)
        self.set_producer(generator)
        self.set_creation_date(created.astimezone(UTC) if created.tzinfo else
                               created.replace(tzinfo=UTC))
        self.alias_nb_pages()

    def header(self) -> None:
        if self.page_no() == 1:
            return
        self.set_font(FONT, "", 8)
        self.set_text_color(90)
        self.cell(0, 5, self.running_head, align="L")
        self.ln(8)
        self.set_text_color(0)

    def footer(self) -> None:
        self.set_y(-12)
        self.set_font(FONT, "", 8)
        self.set_text_color(90)
        self.cell(0, 5, f"{self.running_head}  ·  {self.generator}", align="L")
        self.set_x(self.l_margin)
        self.cell(0, 5, f"page {self.page_no()} of {{nb}}", align="R")
        self.set_text_color(0)

    # -- blocks ------------------------------------------------------------------------

    def title_block(self, title: str, subtitle: str) -> None:
        self.set_font(FONT, "B", 16)
        self.cell(0, 9, title, new_x="LMARGIN", new_y="NEXT")
        self.set_font(FONT, "", 10)
        self.set_text_color(70)
        self.multi_cell(0, 5, subtitle, new_x="LMARGIN", new_y="NEXT")
        self.set_text_color(0)
        self.ln(2)

    def heading(self, text: str) -> None:
        self.ln(2)
        self.set_font(FONT, "B", 11.5)
        self.cell(0, 7, text, new_x="LMARGIN", new_y="NEXT")
        self.set_font(FONT, "", 9)

    def paragraph(self, text: str, size: float = 9, style: str = "") -> None:
        self.set_font(FONT, style, size)
        self.multi_cell(0, 4.6, text, new_x="LMARGIN", new_y="NEXT")
        self.set_font(FONT, "", 9)

    def key_values(self, pairs: Sequence[tuple[str, str]], columns: int = 2) -> None:
        """Label/value pairs in ``columns`` columns."""
        width = (self.w - self.l_margin - self.r_margin) / columns
        self.set_font(FONT, "", 9)
        for i in range(0, len(pairs), columns):
            for label, text in pairs[i:i + columns]:
                self.set_font(FONT, "B", 9)
                self.cell(width * 0.36, 5.5, label)
                self.set_font(FONT, "", 9)
                self.cell(width * 0.64, 5.5, self._fit(text, width * 0.64 - 1))
            self.ln(5.5)

    def _fit(self, text: str, width_mm: float) -> str:
        """``text`` cut with an ellipsis to fit ``width_mm`` in the current font."""
        if self.get_string_width(text) <= width_mm:
            return text
        while text and self.get_string_width(text + "…") > width_mm:
            text = text[:-1]
        return text + "…"

    def table(self, rows: Sequence[Sequence[str]], col_widths: Sequence[float] | None = None,
              align: Sequence[str] | None = None, size: float = 8.5):
        """A table whose first row is the heading (light grey)."""
        self.set_font(FONT, "", size)
        heading = FontFace(emphasis="BOLD", fill_color=(232, 236, 240))
        with super().table(col_widths=col_widths, text_align=align or "LEFT",
                           headings_style=heading, line_height=size * 0.55,
                           borders_layout="HORIZONTAL_LINES", padding=1) as t:
            for r in rows:
                row = t.row()
                for cell in r:
                    row.cell(cell)
        self.set_font(FONT, "", 9)

    def figure(self, fig: Figure, width_mm: float | None = None) -> None:
        """A matplotlib figure, as PNG at :data:`DPI`, the full text width by default."""
        buf = io.BytesIO()
        FigureCanvasAgg(fig)
        fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
        w = width_mm or (self.w - self.l_margin - self.r_margin)
        wi, hi = fig.get_size_inches()
        h = w * hi / wi
        if self.get_y() + h > self.page_break_trigger:
            self.add_page()
        self.image(buf, x=self.l_margin, w=w, h=h)
        self.ln(1)


def new_figure(width_in: float, height_in: float, rows: int = 1, cols: int = 1,
               sharex: bool = False):
    """A figure with its axes, styled for print (no pyplot: no global state)."""
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    axes = fig.subplots(rows, cols, sharex=sharex, squeeze=False)
    for ax in axes.flat:
        ax.grid(True, color="#dddddd", linewidth=0.6)
        ax.tick_params(labelsize=7.5)
        for side in ("top", "right"):
            ax.spines[side].set_visible(False)
    return fig, axes


def fmt(v: float | None, digits: int = 2, unit: str = "") -> str:
    """``"1.23 N m"``; ``"–"`` for a missing value."""
    if v is None:
        return "–"
    s = f"{v:.{digits}f}"
    return f"{s} {unit}" if unit else s


def as_datetime(v: datetime | str | None) -> datetime | None:
    """A UTC datetime from a datetime or an ISO 8601 string."""
    if v is None or isinstance(v, datetime):
        return v if v is None or v.tzinfo else v.replace(tzinfo=UTC)
    d = datetime.fromisoformat(str(v).replace("Z", "+00:00"))
    return d if d.tzinfo else d.replace(tzinfo=UTC)


def date_text(v: datetime | str | None) -> str:
    d = as_datetime(v)
    return "–" if d is None else d.astimezone(UTC).strftime("%Y-%m-%d %H:%M UTC")
