"""The calibration report: per MPC cell the paper's indicators, ours before and after, the
residual; and one figure of ours against the paper's for each cell (d_m and d_fp)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _f(v, spec=".3f") -> str:
    return "None" if v is None else format(v, spec)


def to_markdown(prov: dict, figure: str | None = "calibration.png") -> str:
    command = prov.get("command", "sphere-track calibrate")  # records before the command was kept
    overrides = prov.get("overrides") or []
    lines = [
        "# Calibration of the simulated world",
        "",
        f"Fitted by `{command}` on {prov['date']} at commit `{prov['commit']}`; "
        f"seeds {prov['seeds']}, at most {prov['budget_per_stage']} evaluations per stage, "
        f"{prov['jobs']} worker processes. Fitted against {prov['fitted_against']}; the adaptive "
        "planners' rows never enter.",
        "",
        "Overrides of every run: " + (", ".join(f"`{o}`" for o in overrides) if overrides else "none") + ".",
        "",
        f"Objective per cell: `{prov['objective']['formula']}` with w_m = {prov['objective']['w_m']}, "
        f"w_fp = {prov['objective']['w_fp']}, w_t = {prov['objective']['w_t']} "
        "(sphere_track/calibration/objective.py). Total after calibration: "
        f"{prov['objective']['total']:.4f}.",
        "",
        "## Parameters",
        "",
        "| stage | parameter | range | start | calibrated | why |",
        "|:--|:--|--:|--:|--:|:--|",
    ]
    for s in prov["stages"]:
        for p in s["parameters"]:
            lines.append(f"| {s['stage']} | `{p['name']}` | [{p['low']}, {p['high']}] | {p['start']:.4g} | "
                         f"{p['best']:.4g} | {p['why']} |")
    kept = [s for s in prov["stages"] if "kept_from" in s]
    if kept:
        lines += ["", "Stages kept from an earlier record (not fitted again by this command):", ""]
        for s in kept:
            k = s["kept_from"]
            lines.append(f"- {s['stage']}: fitted on {k.get('date')} at commit `{k.get('commit')}`"
                         + (f" by `{k['command']}`" if k.get("command") else "")
                         + f", seeds {k.get('seeds')}, at most {k.get('budget_per_stage')} evaluations")
    lines += ["", "## Cells (MPC only; ours = mean over seeds)", "",
              "| cell | paper t_r | paper d_m | paper d_fp | ours t_r share | ours d_m | ours d_fp | "
              "d_m ratio | residual (start → calibrated) | stage, optimiser, evaluations |",
              "|:--|--:|--:|--:|--:|--:|--:|--:|--:|:--|"]
    for s in prov["stages"]:
        for c in s["cells"]:
            pp, o = c["paper"], c["ours"]
            lines.append(
                f"| {c['cell']} | {_f(pp['t_r'], '.1f')} | {_f(pp['d_m'], '.4f')} | {_f(pp['d_fp'], '.3f')} | "
                f"{o['t_r_share']:.2f} | {o['d_m']:.4f} | {o['d_fp']:.3f} | {c['d_m_ratio']:.2f} | "
                f"{c['residual_at_start']['value']:.3f} → {c['residual']['value']:.3f} | "
                f"{s['stage']}, {s['method']}, {s['evaluations']} |")
    if figure:
        lines += ["", f"![ours against the paper per MPC cell]({figure})", ""]
    return "\n".join(lines) + "\n"


def figure(prov: dict, path: Path) -> Path:
    cells = [c for s in prov["stages"] for c in s["cells"]]
    labels = [c["cell"].replace("Table ", "T") for c in cells]
    x = np.arange(len(cells))
    fig, axes = plt.subplots(1, 2, figsize=(7.16, 2.8), constrained_layout=True)
    for ax, key, title in ((axes[0], "d_m", "mean distance d_m (m)"), (axes[1], "d_fp", "first peak d_fp (m)")):
        paper = [c["paper"][key] for c in cells]
        ours = [c["ours"][key] for c in cells]
        ax.bar(x - 0.2, paper, 0.4, label="paper (MPC)", color="#999999")
        ax.bar(x + 0.2, ours, 0.4, label="ours (MPC, calibrated)", color="#d62728")
        ax.set_xticks(x, labels, rotation=35, ha="right", fontsize=7)
        ax.set_title(title)
        ax.set_yscale("log")
    axes[0].legend(fontsize=7)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
