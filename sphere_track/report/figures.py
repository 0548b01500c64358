"""The paper's figures from the runs of a report: path and distance per condition (Fig. 13-15,
17-20), relative error of the estimate (Fig. 16), VAN-MPC's step size Γ, solve-time histogram.

Each function draws one figure from runs in a ``FigureStyle`` (``report.style``: paper or
screen) and returns it; ``render`` draws and saves PNG and PDF inside the style's rcParams (the
PDF's font type is read when it is saved).  One seed per planner is drawn (the lowest), so a
curve is a real run, not an average of runs.  No figure has a title (the caption is in the
report), and every legend sits above the axes, off the data.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from contextvars import ContextVar
from pathlib import Path

from typing import TYPE_CHECKING

import numpy as np

from sphere_track.report import pdf_fonts
from sphere_track.report.collect import Run
from sphere_track.report.series import relative_error_series
from sphere_track.report.style import SCREEN, FigureStyle
from sphere_track.report.tables import PAPER_PLANNERS, PLANNER_LABELS

if TYPE_CHECKING:
    import matplotlib.pyplot as plt


def _pyplot():
    """matplotlib's pyplot on the Agg backend (files only, no display; safe in worker processes
    and CI), imported when a figure is drawn: a process that only hands figures to a pool (the
    parent of `paper`, `report --jobs N`) never pays its import (~0.7 s)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt

# One colour per planner across every figure of a report; the reference is always black dashed.
COLORS = {"mpc": "#d62728", "anmpc_small": "#ff7f0e", "anmpc_large": "#9467bd", "vanmpc": "#1f77b4",
          "mpc_oracle": "#7f7f7f"}
START_COLOR = "#2ca02c"
# Any other planner (a user's, an ablation's) gets one of these; with no colour given matplotlib
# took its cycle's first colours, which are VAN-MPC's blue, AN-MPC (Small)'s orange and the start
# arrow's green. A report hands them out in name order over all its planners (``extra_colors``), so
# up to eight such planners are told apart and each keeps its colour in every figure; a figure
# drawn outside a report picks one by a hash of the name (two planners may then share one).
EXTRA_COLORS = ("#8c564b", "#e377c2", "#bcbd22", "#17becf", "#393b79", "#637939", "#843c39", "#7b4173")
PAPER_EXACT_SUFFIX = "_paper"  # conf/planner/*_paper.yaml: the paper-exact variant of a planner
_report_colors: ContextVar[Mapping[str, str]] = ContextVar("report_colors", default={})


def _own_color(planner: str) -> str | None:
    if planner in COLORS:
        return COLORS[planner]
    base = planner.removesuffix(PAPER_EXACT_SUFFIX)
    return COLORS[base] if base != planner and base in COLORS else None


def extra_colors(planners: Iterable[str]) -> dict[str, str]:
    """The ``EXTRA_COLORS`` of a report's planners that have no colour of their own, in name order
    (a ninth takes the first again)."""
    others = sorted({p for p in planners if _own_color(p) is None})
    return {p: EXTRA_COLORS[i % len(EXTRA_COLORS)] for i, p in enumerate(others)}


def planner_color(planner: str) -> str:
    """The planner's colour in every figure: its own, its base planner's for a paper-exact
    variant (drawn dash-dotted, ``_style``), else one of ``EXTRA_COLORS`` (the report's, while
    :func:`render_kind` draws with them), never a paper planner's."""
    import zlib

    own = _own_color(planner)
    if own is not None:
        return own
    given = _report_colors.get().get(planner)
    return given if given is not None else EXTRA_COLORS[zlib.crc32(planner.encode()) % len(EXTRA_COLORS)]


def planner_linestyle(planner: str) -> str:
    if planner == "mpc_oracle":
        return ":"
    return "-." if planner.endswith(PAPER_EXACT_SUFFIX) and planner.removesuffix(PAPER_EXACT_SUFFIX) in COLORS else "-"
# Paper figure numbers of each condition (path + distance), Fig. 16 for the relative error.
PAPER_FIGURE = {
    ("flat", "sine", "none"): "Fig. 13", ("flat", "sine", "dv02"): "Fig. 14",
    ("flat", "sine", "dv04"): "Fig. 15", ("rubber", "sine", "none"): "Fig. 17",
    ("hollow_tiles", "sine", "none"): "Fig. 18", ("grass", "sine", "none"): "Fig. 19",
    ("varied", "gerono", "none"): "Fig. 20",
}
PAPER_FIGURE_RELERR = {("flat", "sine", "dv02"): "Fig. 16a", ("flat", "sine", "dv04"): "Fig. 16b"}
# Curves whose spread stays below this share of the path's extent look like one line at full scale.
OVERLAP_SHARE = 0.05


def slug(condition: tuple[str, str, str]) -> str:
    return "_".join(condition)


def condition_title(condition: tuple[str, str, str]) -> str:
    terrain, trajectory, uncertainty = condition
    du = {"none": "no artificial Δu", "dv02": "Δu = [0.2v, 0]", "dv04": "Δu = [0.4v, 0]"}.get(uncertainty, uncertainty)
    fig = PAPER_FIGURE.get(condition)
    return f"{terrain.replace('_', ' ')}, {trajectory}, {du}" + (f"  (paper {fig})" if fig else "")


def _order(planner: str) -> int:
    order = (*PAPER_PLANNERS, "mpc_oracle")
    return order.index(planner) if planner in order else len(order)


def one_per_planner(runs: list[Run]) -> list[Run]:
    """The lowest-seed run of each planner, in the paper's planner order."""
    best: dict[str, Run] = {}
    for r in sorted(runs, key=lambda r: r.labels["seed"]):
        best.setdefault(r.labels["planner"], r)
    return sorted(best.values(), key=lambda r: _order(r.labels["planner"]))


def _label(r: Run) -> str:
    label = PLANNER_LABELS.get(r.labels["planner"], r.labels["planner"])
    return label + ("" if r.complete else " (incomplete)")


def _style(r: Run) -> dict:
    return {"color": planner_color(r.labels["planner"]), "ls": planner_linestyle(r.labels["planner"])}


def _legend_above(fig: plt.Figure, handles: list, labels: list[str]) -> None:
    """One legend for the figure, above the axes (constrained layout makes room for it), in as
    many columns as fit the figure's width: constrained layout adds rows above the axes but never
    narrows a legend, so one wider than the figure was cut at both edges (the solve-time legend's
    "AN-MPC (Small) (median 0.5 ms)" entries in a 3.5 in column figure)."""
    ncol = min(len(labels), 3 if fig.get_figwidth() < 5 else 6)
    room_px = fig.get_figwidth() * fig.dpi * 0.98  # a margin for the PDF backend's text metrics
    renderer = fig.canvas.get_renderer()
    while True:
        legend = fig.legend(handles, labels, loc="outside upper center", ncol=ncol)
        if ncol == 1 or legend.get_window_extent(renderer).width <= room_px:
            return
        legend.remove()
        ncol -= 1


def _handles(ax: plt.Axes) -> tuple[list, list[str]]:
    return ax.get_legend_handles_labels()


def zoom_window(paths: list[np.ndarray], span: float) -> tuple[float, float, float, float] | None:
    """Where the planners' paths overlap at full scale but differ: the sample at which their
    spread (largest distance of one path from the paths' mean) is greatest while still under
    ``OVERLAP_SHARE`` of the span; a square (x0, x1, y0, y1) around it showing that spread.
    None with fewer than two paths, or where they never overlap (no inset needed)."""
    if len(paths) < 2 or span <= 0:
        return None
    n = min(len(p) for p in paths)
    if n < 2:
        return None
    stack = np.stack([p[:n] for p in paths])            # (planners, n, 2)
    mean = stack.mean(axis=0)
    spread = np.max(np.linalg.norm(stack - mean, axis=2), axis=0)
    ok = np.isfinite(spread) & (spread < OVERLAP_SHARE * span) & (spread > 1e-6)
    if not np.any(ok):
        return None
    i = int(np.argmax(np.where(ok, spread, -1.0)))
    half = max(3.0 * float(spread[i]), 0.01 * span)
    cx, cy = mean[i]
    return (cx - half, cx + half, cy - half, cy + half)


def path_figure(condition, runs: list[Run], st: FigureStyle = SCREEN) -> plt.Figure:
    """Real path vs reference (the paper's "Real Path" panels); the green arrow is the start pose
    and heading. Beside it, where the planners' paths overlap at full scale, a zoom on the stretch
    where they differ most (the box on the full path marks it)."""
    plt = _pyplot()
    runs = one_per_planner(runs)
    first = runs[0].series
    ref = first.reference_path if first.reference_path.size else first.ref
    span = float(max(np.ptp(ref[:, 0]), np.ptp(ref[:, 1]))) if ref.size else 1.0
    window = zoom_window([r.series.pos for r in runs], span)
    w, _ = st.size(wide=True)
    h = w * (0.34 if window is not None else 0.42)
    if window is not None:
        fig, (ax, axz) = plt.subplots(1, 2, figsize=(w, h), gridspec_kw={"width_ratios": [2.7, 1.0]})
    else:
        fig, ax = plt.subplots(figsize=(w, h))
        axz = None
    for a in (ax, axz) if axz is not None else (ax,):
        a.plot(ref[:, 0], ref[:, 1], "k--", lw=0.9 * plt.rcParams["lines.linewidth"], label="reference")
        for r in runs:
            a.plot(r.series.pos[:, 0], r.series.pos[:, 1], label=_label(r), **_style(r))
        a.set_aspect("equal", adjustable="datalim")
        a.set(xlabel="X (m)")
    ax.set_ylabel("Y (m)")
    x0, y0 = first.pos[0]
    phi0 = first.heading[0]
    L = 0.06 * span
    ax.annotate("", xy=(x0 + L * np.cos(phi0), y0 + L * np.sin(phi0)), xytext=(x0, y0),
                arrowprops={"arrowstyle": "-|>", "color": START_COLOR, "lw": 1.6, "mutation_scale": 10})
    handles, labels = _handles(ax)
    from matplotlib.lines import Line2D

    handles.append(Line2D([], [], color=START_COLOR, lw=1.6, marker=">", markersize=5, markevery=[1]))
    labels.append("start pose and heading")
    if axz is not None:
        axz.set_xlim(window[0], window[1])
        axz.set_ylim(window[2], window[3])
        axz.set_aspect("equal", adjustable="box")
        box = ax.indicate_inset_zoom(axz, edgecolor="0.3", lw=0.8)
        # the box alone: connector lines would run across the data of the full path
        connectors = getattr(box, "connectors", None) or (box[1] if isinstance(box, tuple) else ())
        for line in connectors or ():
            line.set_visible(False)
    _legend_above(fig, handles, labels)
    return fig


def rise_thresholds(runs: list[Run]) -> list[float]:
    """The rise thresholds (``metrics.rise_threshold_m``) the drawn runs' t_r were computed with,
    ascending: the line a distance figure marks is the one its table's t_r used, not the paper's
    0.2 m whatever the runs were configured with."""
    return sorted({float(r.params.rise_threshold_m) for r in one_per_planner(runs)})


def distance_figure(condition, runs: list[Run], st: FigureStyle = SCREEN) -> plt.Figure:
    """Tracking distance d(t) of every planner (the paper's "Tracking distance" panels), with the
    rise threshold(s) the runs' t_r use."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=st.size())
    for r in one_per_planner(runs):
        ax.plot(r.series.t, r.series.distance, label=_label(r), **_style(r))
    for threshold_m in rise_thresholds(runs):
        ax.axhline(threshold_m, color="k", ls="--", lw=0.7, label=f"{threshold_m:g} m (rise threshold)")
    ax.set(xlabel="time (s)", ylabel="distance to reference (m)", ylim=(0, None))
    _legend_above(fig, *_handles(ax))
    return fig


def relative_error_figure(condition, runs: list[Run], st: FigureStyle = SCREEN) -> plt.Figure | None:
    """ε(t) = (Δv̂ − Δv)/|Δv| of the adaptive planners (Fig. 16); None without truth or estimate."""
    plt = _pyplot()
    curves = [(r, relative_error_series(r.series, r.params)) for r in one_per_planner(runs)]
    curves = [(r, c) for r, c in curves if c is not None]
    if not curves:
        return None
    fig, ax = plt.subplots(figsize=st.size())
    for r, (t, eps) in curves:
        ax.plot(t, eps, label=_label(r), **_style(r))
    ax.axhline(0.0, color="k", ls="--", lw=0.7, label="zero (estimate = truth)")
    ax.set(xlabel="time (s)", ylabel=r"relative error of $\widehat{\Delta v}$ (–)")
    _legend_above(fig, *_handles(ax))
    return fig


def gamma_figure(condition, runs: list[Run], st: FigureStyle = SCREEN) -> plt.Figure | None:
    """VAN-MPC's variable step size Γ = (Γ_v, Γ_qr) over time (eq. 30); None without a VAN-MPC run."""
    plt = _pyplot()
    van = [r for r in one_per_planner(runs) if r.labels["planner"] == "vanmpc"]
    if not van:
        return None
    r = van[0]
    fig, axes = plt.subplots(2, 1, figsize=st.size(aspect=st.aspect * 1.15), sharex=True)
    for ax, ch, name in zip(axes, (0, 1), (r"$\Gamma_v$", r"$\Gamma_{q_r}$")):
        ax.step(r.series.t, r.series.Gamma[:, ch], where="post", color=COLORS["vanmpc"])
        ax.set_ylabel(f"{name} (–)")
    axes[1].set_xlabel("time (s)")
    return fig


def planner_periods_ms(runs: list[Run]) -> list[float]:
    """The planner periods (``planner.dt_s``, ms) the runs were configured with, ascending; the
    paper's 100 ms (10 Hz) where no run's config says."""
    from sphere_track.report.collect import config_of

    periods = set()
    for r in runs:
        try:
            dt_s = (config_of(r.config_yaml) or {})["planner"]["dt_s"]
        except Exception:  # noqa: BLE001 - a config without it (a user's planner): the paper's rate
            continue
        if isinstance(dt_s, (int, float)) and not isinstance(dt_s, bool) and dt_s > 0:
            periods.add(round(float(dt_s) * 1000.0, 6))
    return sorted(periods) or [100.0]


def solve_time_figure(runs: list[Run], budget_ms: float | None = None, st: FigureStyle = SCREEN) -> plt.Figure | None:
    """Histogram of planner solve times per planner, over every run; each planner period the runs
    ran at (``planner_periods_ms``; ``budget_ms`` to give one) marked as the budget."""
    plt = _pyplot()
    by_planner: dict[str, list[np.ndarray]] = {}
    for r in runs:
        if r.series.solve_ms.size:
            by_planner.setdefault(r.labels["planner"], []).append(r.series.solve_ms)
    if not by_planner:
        return None
    budgets = [float(budget_ms)] if budget_ms is not None else planner_periods_ms(runs)
    fig, ax = plt.subplots(figsize=st.size())
    every = np.concatenate([np.concatenate(v) for v in by_planner.values()])
    top = max(float(np.percentile(every, 99.5)) * 1.1, 1.0)
    if float(every.max()) > budgets[0]:  # a solve over the budget is what this figure is read for:
        top = max(top, max(b for b in budgets if b < float(every.max())) * 1.1)  # never clipped below its line
    bins = np.linspace(0.0, top, 50)
    for planner in sorted(by_planner, key=_order):
        ms = np.concatenate(by_planner[planner])
        ax.hist(np.clip(ms, 0, top), bins=bins, histtype="step", color=planner_color(planner),
                ls=planner_linestyle(planner),
                label=f"{PLANNER_LABELS.get(planner, planner)} (median {np.median(ms):.1f} ms)")
    for b in budgets:
        name = f"{b:g} ms budget ({1000.0 / b:.3g} Hz)"
        if b <= top:
            ax.axvline(b, color="k", ls="--", lw=0.7, label=name)
        else:  # off the axis: said, so that the caption's dashed line is not looked for in vain
            ax.plot([], [], color="k", ls="--", lw=0.7,
                    label=f"{name}, off the axis: the slowest solve {float(every.max()):.3g} ms")
    above = int(np.sum(every > top))
    if above:  # the tail beyond the axis sits in the last bin
        ax.plot([], [], ls="none", label=f"{above} step(s) over {top:.2g} ms counted in the last bin")
    ax.set(xlabel="planner solve time per step (ms)", ylabel="planner steps")
    _legend_above(fig, *_handles(ax))
    return fig


def save(fig: plt.Figure, out_dir: Path, stem: str, st: FigureStyle = SCREEN) -> Path:
    """PDF and PNG of one figure, laid out once; returns the PNG's path.

    Each ``savefig`` draws the figure, and each draw ran the layout engine again (constrained
    layout measures every tick label, axis label and legend entry, twice); the second layout
    was 7-14 % of a figure's CPU.  The PDF's draw lays the figure out; the PNG is then drawn at those positions
    with the layout engine off (positions are figure fractions, sizes points), so the two files
    show the same axes, limits and ticks.  They did not always: a path figure (equal aspect, its
    data limits fitted to its box at every draw) came out of its second draw, the PDF, with other
    limits and tick steps than its PNG.  The PNG's layout is now made from text measured by the
    PDF backend at 72 dpi rather than by Agg at the PNG's dpi: an axes may sit up to ~2 pt from
    where Agg's own layout put it (mathtext labels measure wider at 72 dpi)."""
    plt = _pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    png = out_dir / f"{stem}.png"
    fig.savefig(out_dir / f"{stem}.pdf")
    fig.set_layout_engine("none")
    fig.savefig(png, dpi=st.png_dpi)
    plt.close(fig)
    return png


def render(draw: Callable[[FigureStyle], plt.Figure | None], out_dir: Path, stem: str,
           st: FigureStyle = SCREEN) -> Path | None:
    """Draw and save one figure in a style; None when there is nothing to draw.  The PDF's
    TrueType subsets are matplotlib's, made from a font cut down once per process
    (``report.pdf_fonts``: the same bytes in about a third of the time)."""
    plt = _pyplot()
    with plt.rc_context(st.rc):
        fig = draw(st)
        if fig is None:
            return None
        with pdf_fonts.subsets_from_a_smaller_font():
            return save(fig, out_dir, stem, st)


DRAW = {"path": path_figure, "distance": distance_figure, "relerr": relative_error_figure, "gamma": gamma_figure}


def render_kind(kind: str, condition, runs: list[Run], out_dir: Path, stem: str,
                st: FigureStyle = SCREEN, colors: Mapping[str, str] | None = None) -> Path | None:
    """One figure of the report by name (``DRAW``'s kinds per condition, or ``solve_time`` over
    every run), drawn and saved: a picklable task, so figures can be rendered in worker processes.
    ``colors``: the report's :func:`extra_colors`."""
    token = _report_colors.set(dict(colors or {}))
    try:
        if kind == "solve_time":
            return render(lambda st: solve_time_figure(runs, st=st), out_dir, stem, st)
        draw = DRAW[kind]
        return render(lambda st: draw(condition, runs, st=st), out_dir, stem, st)
    finally:
        _report_colors.reset(token)
