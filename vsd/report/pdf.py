"""The PDF report: a title page, then each section's text (sentences, lists, tables) on A4
text pages followed by its figures — the same content as the HTML report."""

from __future__ import annotations

import textwrap

from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure

from vsd.report.document import Report, block_lines

A4 = (8.27, 11.69)  # inches
MARGIN, TOP = 0.08, 0.94  # fractions of the page
LINE = 0.017  # line height as a fraction of the page height (10 pt text)
WIDTH = {"text": 95, "item": 90, "mono": 110}  # characters per line


class _Pages:
    """Text flowed onto A4 pages, a new page when one is full."""

    def __init__(self, save):
        self.save, self.page, self.y = save, None, TOP

    def _new_page(self) -> None:
        self.flush()
        self.page, self.y = Figure(figsize=A4), TOP

    def line(self, text: str, size: float = 10, weight: str = "normal", family="sans-serif"):
        if self.page is None or self.y < MARGIN:
            self._new_page()
        self.page.text(MARGIN, self.y, text, fontsize=size, weight=weight, family=family)
        self.y -= LINE * size / 10 * 1.25

    def gap(self, lines: float = 0.6) -> None:
        self.y -= LINE * lines

    def flush(self) -> None:
        if self.page is not None:
            self.save(self.page)
            self.page = None


def write_pdf(report: Report, handle) -> None:
    with PdfPages(handle, metadata={"Title": report.title, "Creator": "vsd report"}) as pdf:
        pages(report, pdf.savefig)


def pages(report: Report, save) -> None:
    """Every page of the PDF report in order, each handed to ``save(figure)``."""
    text = _Pages(save)
    text.line(report.title, size=18, weight="bold")
    text.gap(2)
    for key, value in report.facts:
        for k, part in enumerate(textwrap.wrap(value, 80) or [""]):
            text.line(f"{key + ':' if k == 0 else '':<12}{part}", family="monospace")
    text.gap(2)
    text.line("Contents", size=12, weight="bold")
    for section in report.sections:
        text.line(f"  {section.heading}")
    text.flush()
    for section in report.sections:
        if section.blocks:  # a section of figures only: each names itself in its title
            text.line(section.heading, size=14, weight="bold")
            text.gap()
            for block in section.blocks:
                _block(text, block)
            text.flush()
        for _, fig in section.images:
            save(fig)


def _block(text: _Pages, block) -> None:
    for style, line in block_lines(block):
        family = "monospace" if style == "mono" else "sans-serif"
        for k, part in enumerate(textwrap.wrap(line, WIDTH[style]) or [""]):
            prefix = ("• " if k == 0 else "  ") if style == "item" else ""
            text.line(prefix + part, size=8 if style == "mono" else 10, family=family)
    text.gap()
