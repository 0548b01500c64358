"""The paper's figures from the runs of a report: path and distance per condition (Fig. 13-15,
17-20), relative error of the estimate (Fig. 16), VAN-MPC's step size Γ, solve-time histogram.

Each function draws one figure from runs and returns it; ``save`` writes PNG and PDF.  One seed
per planner is drawn (the lowest), so a curve is a real run, not an average of runs.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display; safe in worker processes and CI
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sphere_track.report.collect import Run  # noqa: E402
from sphere_track.report.series import relative_error_series  # noqa: E402
from sphere_track.report.tables import PAPER_PLANNERS, PLANNER_LABELS  # noqa: E402

# One colour per planner across every figure of a report; the reference is always black dashed.
COLORS = {"mpc": "#d62728", "anmpc_small": "#ff7f0e", "anmpc_large": "#9467bd", "vanmpc": "#1f77b4",
          "mpc_oracle": "#7f7f7f"}
# Paper figure numbers of each condition (path + distance), Fig. 16 for the relative error.
PAPER_FIGURE = {
    ("flat", "sine", "none"): "Fig. 13", ("flat", "sine", "dv02"): "Fig. 14",
    ("flat", "sine", "dv04"): "Fig. 15", ("rubber", "sine", "none"): "Fig. 17",
    ("hollow_tiles", "sine", "none"): "Fig. 18", ("grass", "sine", "none"): "Fig. 19",
    ("varied", "gerono", "none"): "Fig. 20",
}
PAPER_FIGURE_RELERR = {("flat", "sine", "dv02"): "Fig. 16a", ("flat", "sine", "dv04"): "Fig. 16b"}

plt.rcParams.update({"figure.dpi": 110, "savefig.dpi": 130, "axes.grid": True, "grid.alpha": 0.3,
                     "axes.spines.top": False, "axes.spines.right": False, "legend.fontsize": 8,
                     "axes.titlesize": 10})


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
    return {"color": COLORS.get(r.labels["planner"]), "lw": 1.4,
            "ls": ":" if r.labels["planner"] == "mpc_oracle" else "-"}


def path_figure(condition, runs: list[Run]) -> plt.Figure:
    """Real path vs reference (paper's "Real Path" panels); green arrow = start pose and heading."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    runs = one_per_planner(runs)
    first = runs[0].series
    ref = first.reference_path if first.reference_path.size else first.ref
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.2, label="reference")
    for r in runs:
        ax.plot(r.series.pos[:, 0], r.series.pos[:, 1], label=_label(r), **_style(r))
    x0, y0 = first.pos[0]
    phi0 = first.heading[0]
    span = float(np.ptp(ref[:, 0])) if ref.size else 1.0
    ax.annotate("", xy=(x0 + 0.06 * span * np.cos(phi0), y0 + 0.06 * span * np.sin(phi0)), xytext=(x0, y0),
                arrowprops={"arrowstyle": "-|>", "color": "green", "lw": 2})
    ax.set(xlabel="X (m)", ylabel="Y (m)", title=f"Real path — {condition_title(condition)}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best")
    fig.tight_layout()
    return fig


def distance_figure(condition, runs: list[Run], threshold_m: float = 0.2) -> plt.Figure:
    """Tracking distance d(t) of every planner (the paper's "Tracking distance" panels)."""
    fig, ax = plt.subplots(figsize=(6.4, 3.4))
    for r in one_per_planner(runs):
        ax.plot(r.series.t, r.series.distance, label=_label(r), **_style(r))
    ax.axhline(threshold_m, color="k", ls="--", lw=0.8, label=f"{threshold_m:g} m (rise threshold)")
    ax.set(xlabel="time (s)", ylabel="distance to reference (m)", ylim=(0, None),
           title=f"Tracking distance — {condition_title(condition)}")
    ax.legend(loc="upper right")
    fig.tight_layout()
    return fig


def relative_error_figure(condition, runs: list[Run]) -> plt.Figure | None:
    """ε(t) = (Δv̂ − Δv)/|Δv| of the adaptive planners (Fig. 16); None without truth or estimate."""
    curves = [(r, relative_error_series(r.series, r.params)) for r in one_per_planner(runs)]
    curves = [(r, c) for r, c in curves if c is not None]
    if not curves:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 3.4))
    for r, (t, eps) in curves:
        ax.plot(t, eps, label=_label(r), **_style(r))
    ax.axhline(0.0, color="k", ls="--", lw=0.8, label="zero (estimate = truth)")
    ax.legend(loc="best")
    fig_no = PAPER_FIGURE_RELERR.get(condition)
    ax.set(xlabel="time (s)", ylabel="relative error of Δv̂ (–)",
           title="Relative error of Δv̂ — " + condition_title(condition).split("  (")[0]
           + (f"  (paper {fig_no})" if fig_no else ""))
    fig.tight_layout()
    return fig


def gamma_figure(condition, runs: list[Run]) -> plt.Figure | None:
    """VAN-MPC's variable step size Γ = (Γ_v, Γ_qr) over time (eq. 30); None without a VAN-MPC run."""
    van = [r for r in one_per_planner(runs) if r.labels["planner"] == "vanmpc"]
    if not van:
        return None
    r = van[0]
    fig, axes = plt.subplots(2, 1, figsize=(6.4, 4.0), sharex=True)
    for ax, ch, name in zip(axes, (0, 1), ("Γ_v (velocity)", "Γ_qr (roll)")):
        ax.step(r.series.t, r.series.Gamma[:, ch], where="post", color=COLORS["vanmpc"], lw=1.4)
        ax.set_ylabel(f"{name} (–)")
    axes[0].set_title(f"VAN-MPC step size — {condition_title(condition).split('  (')[0]}")
    axes[1].set_xlabel("time (s)")
    fig.tight_layout()
    return fig


def solve_time_figure(runs: list[Run], budget_ms: float = 100.0) -> plt.Figure | None:
    """Histogram of planner solve times per planner, over every run; the 10 Hz budget marked."""
    by_planner: dict[str, list[np.ndarray]] = {}
    for r in runs:
        if r.series.solve_ms.size:
            by_planner.setdefault(r.labels["planner"], []).append(r.series.solve_ms)
    if not by_planner:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 3.4))
    every = np.concatenate([np.concatenate(v) for v in by_planner.values()])
    top = max(float(np.percentile(every, 99.5)) * 1.1, 1.0)
    bins = np.linspace(0.0, top, 50)
    for planner in sorted(by_planner, key=_order):
        ms = np.concatenate(by_planner[planner])
        ax.hist(np.clip(ms, 0, top), bins=bins, histtype="step", lw=1.4, color=COLORS.get(planner),
                label=f"{PLANNER_LABELS.get(planner, planner)} (median {np.median(ms):.1f} ms)")
    if budget_ms <= top:
        ax.axvline(budget_ms, color="k", ls="--", lw=0.8, label=f"{budget_ms:g} ms budget (10 Hz)")
    ax.set(xlabel="planner solve time per step (ms)", ylabel="planner steps",
           title="Planner solve time, all runs")
    ax.legend(loc="upper right")
    fig.tight_layout()
    return fig


def save(fig: plt.Figure, out_dir: Path, stem: str) -> Path:
    """PNG and PDF of one figure; returns the PNG's path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    png = out_dir / f"{stem}.png"
    fig.savefig(png)
    fig.savefig(out_dir / f"{stem}.pdf")
    plt.close(fig)
    return png
