"""Figure styles of the report: ``paper`` (print, IEEE column widths) and ``screen`` (the HTML report).

Both embed fonts as TrueType (``pdf.fonttype = 42``; ``ps.fonttype = 42``): Type 3 fonts, the
default of matplotlib's PDF backend, are flagged by IEEE's PDF checker (PDF eXpress).  Mathtext
is drawn from DejaVu Sans (``mathtext.fontset = dejavusans``), the same TrueType family as the
text, so symbols like Γ_v never fall back to a Type 3 font either.  No figure carries a title:
captions live in report.md and report.html, where a paper's own caption will replace them.

Widths: IEEE two-column templates (IEEEtran) have a 3.5 in column and a 7.16 in text width.
"""

from __future__ import annotations

from dataclasses import dataclass, field

IEEE_COLUMN_IN = 3.5
IEEE_TEXT_IN = 7.16

_COMMON = {
    "pdf.fonttype": 42,
    "ps.fonttype": 42,
    "svg.fonttype": "none",
    "font.family": "sans-serif",
    "font.sans-serif": ["DejaVu Sans"],
    "mathtext.fontset": "dejavusans",
    "mathtext.default": "it",
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "legend.frameon": False,
    "figure.constrained_layout.use": True,
}


@dataclass(frozen=True)
class FigureStyle:
    name: str
    single_in: float       # width of a one-column figure
    double_in: float       # width of a figure spanning both columns
    aspect: float          # height / width of a time-series figure
    png_dpi: int
    rc: dict = field(default_factory=dict)

    def size(self, wide: bool = False, aspect: float | None = None) -> tuple[float, float]:
        w = self.double_in if wide else self.single_in
        return (w, w * (self.aspect if aspect is None else aspect))


PAPER = FigureStyle("paper", IEEE_COLUMN_IN, IEEE_TEXT_IN, aspect=0.62, png_dpi=300, rc={
    **_COMMON, "font.size": 8, "axes.labelsize": 8, "xtick.labelsize": 7, "ytick.labelsize": 7,
    "legend.fontsize": 7, "lines.linewidth": 1.0, "axes.linewidth": 0.6, "grid.linewidth": 0.4,
    "xtick.major.width": 0.6, "ytick.major.width": 0.6, "legend.handlelength": 1.6,
    "legend.columnspacing": 1.0, "figure.dpi": 150,
})

SCREEN = FigureStyle("screen", 6.4, 9.0, aspect=0.55, png_dpi=130, rc={
    **_COMMON, "font.size": 10, "legend.fontsize": 8.5, "lines.linewidth": 1.4, "figure.dpi": 110,
})

STYLES = {"paper": PAPER, "screen": SCREEN}


def style(name: str) -> FigureStyle:
    try:
        return STYLES[name]
    except KeyError:
        raise ValueError(f"unknown figure style {name!r} (choose: {', '.join(STYLES)})") from None
