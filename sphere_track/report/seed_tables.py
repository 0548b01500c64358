"""The seed statistics of a report: runs → samples, and the two tables (per group, paired) as
Markdown, CSV and HTML.  The numbers come from ``seed_stats``; this module only reads runs and
formats."""

from __future__ import annotations

import csv
import html
import io
from dataclasses import dataclass, field

from sphere_track.metrics import INDICATORS
from sphere_track.report.collect import Run
from sphere_track.report.seed_stats import (
    LEVEL,
    PAIRED_ON,
    REFERENCE,
    GroupStats,
    Interval,
    Paired,
    Sample,
    group_stats,
    paired,
)
from sphere_track.report.tables import PLANNER_LABELS, TABLES, _text

_KNOWN = [c for spec in TABLES for c, _ in spec.conditions]
_LABEL = {c: label for spec in TABLES for c, label in spec.conditions}


def condition_label(c: tuple[str, str, str]) -> str:
    return _LABEL.get(c, " · ".join(c))


@dataclass
class SeedReport:
    groups: list[GroupStats]
    pairs: list[Paired]
    n_excluded: int  # incomplete runs left out
    warnings: list[str] = field(default_factory=list)  # cells of mixed settings, repeated seeds (cell_settings)

    @property
    def max_seeds(self) -> int:
        return max((g.n_seeds for g in self.groups), default=0)


def samples(runs: list[Run]) -> list[Sample]:
    return [Sample(r.condition, r.labels["planner"], int(r.labels["seed"]), dict(r.indicators))
            for r in runs if r.complete]


def _order(c: tuple[str, str, str]) -> tuple:
    return (_KNOWN.index(c) if c in _KNOWN else len(_KNOWN), c)


def seed_report(runs: list[Run]) -> SeedReport:
    from sphere_track.report.tables import EXTRA_PLANNERS, PAPER_PLANNERS

    rank = {p: i for i, p in enumerate((*PAPER_PLANNERS, *EXTRA_PLANNERS))}
    ss = samples(runs)
    groups = sorted(group_stats(ss), key=lambda g: (_order(g.condition), rank.get(g.planner, 99), g.planner))
    pairs = sorted(paired(ss), key=lambda p: (_order(p.condition), rank.get(p.other, 99), p.other))
    return SeedReport(groups, pairs, sum(not r.complete for r in runs), _warnings(runs, groups))


def _warnings(runs: list[Run], groups: list[GroupStats]) -> list[str]:
    """What the statistics' cells mix, as the tables say it (``cell_settings``), over the complete
    runs they are computed from."""
    from sphere_track.report import cell_settings

    done = [r for r in runs if r.complete]
    out = []
    for cond in dict.fromkeys(g.condition for g in groups):
        here = [r for r in done if r.condition == cond]
        cells = [(PLANNER_LABELS.get(g.planner, g.planner), [r for r in here if r.labels["planner"] == g.planner])
                 for g in groups if g.condition == cond]
        out += [f"{condition_label(cond)}: {w}" for w in cell_settings.condition_warnings(cells, seed_once=True)]
    return out


def interval_text(iv: Interval, key: str = "d_m") -> str:
    """Mean ± half-width, each printed as the paper's tables print that indicator."""
    if iv.mean is None:
        return "None"
    if iv.half is None:
        return f"{_text(key, iv.mean)} (n=1)"
    return f"{_text(key, iv.mean)} ± {_text(key, iv.half)}"


def _signed(v: float | None) -> str:
    return "—" if v is None else (f"{v:+.4f}" if abs(v) >= 1e-3 or v == 0 else f"{v:+.2E}")


def _pct(v: float | None) -> str:
    return "—" if v is None else f"{100 * v:.0f} %"


def group_header() -> list[str]:
    """With each indicator's unit, as the tables print it (e_rmsv is m/s, not the paper's m)."""
    from sphere_track.report.tables import UNITS

    return ["Condition", "Planner", "seeds", "t_r exists", *(f"{k} ({UNITS[k]})" for k in INDICATORS)]


def group_cells(g: GroupStats) -> list[str]:
    return [condition_label(g.condition), PLANNER_LABELS.get(g.planner, g.planner), str(g.n_seeds),
            f"{g.t_r_exists}/{g.n_seeds}", *(interval_text(g.values[k], k) for k in INDICATORS)]


def pair_header() -> list[str]:
    return ["Condition", "VAN-MPC vs", "paired seeds", f"mean Δ{PAIRED_ON} (m)",
            f"{int(LEVEL * 100)} % CI (m)", "VAN-MPC wins"]


def pair_cells(p: Paired) -> list[str]:
    ci = "—" if p.diff.half is None else f"[{_signed(p.diff.low)}, {_signed(p.diff.high)}]"
    wins = "—" if not p.n_pairs else f"{p.wins}/{p.n_pairs} ({_pct(p.win_share)})"
    return [condition_label(p.condition), PLANNER_LABELS.get(p.other, p.other), str(p.n_pairs),
            _signed(p.diff.mean), ci, wins]


def _repeats(rep: SeedReport) -> bool:
    """Whether some interval of two or more seeds has width 0: its seeds gave one value."""
    ivs = [iv for g in rep.groups for iv in g.values.values()] + [p.diff for p in rep.pairs]
    return any(iv.n >= 2 and iv.half == 0.0 for iv in ivs)


def legend(rep: SeedReport) -> str:
    excluded = f" {rep.n_excluded} incomplete run(s) left out." if rep.n_excluded else ""
    if _repeats(rep):  # "± 0.0000" and "2/2 wins" over copies read as the evidence of n seeds
        excluded += (" ± 0 (a CI of width 0): every seed gave the same value, as in a condition without a "
                     "stochastic element (the flat floor): its seeds repeat one experiment, and n counts copies.")
    return (f"Mean ± half-width of the {int(LEVEL * 100)} % t-interval over seeds (complete runs only); n=1: one "
            "seed, no interval. An indicator's mean is over the seeds in which it exists (t_r exists: in how "
            f"many). Paired: Δ{PAIRED_ON} = {PAIRED_ON}(VAN-MPC) − {PAIRED_ON}(other) at the same seed (same "
            "terrain disturbance sequence); negative means VAN-MPC tracks closer; wins: seeds in which "
            f"VAN-MPC's {PAIRED_ON} is smaller.{excluded}")


def _md_table(head: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join([":--", ":--"] + ["--:"] * (len(head) - 2)) + "|"]
    return lines + ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]


def to_markdown(rep: SeedReport) -> str:
    lines = ["## Seed statistics", "", f"### Indicators over seeds (up to {rep.max_seeds} per cell)", ""]
    lines += _md_table(group_header(), [group_cells(g) for g in rep.groups])
    lines += ["", f"### Paired comparison on {PAIRED_ON}: VAN-MPC vs each planner", ""]
    lines += _md_table(pair_header(), [pair_cells(p) for p in rep.pairs]) if rep.pairs else \
        ["No condition has VAN-MPC and another planner at a common seed."]
    return "\n".join(lines + ["", legend(rep), ""] + [f"⚠ {w}" for w in rep.warnings] + ([""] if rep.warnings else []))


def _html_table(head: list[str], rows: list[list[str]]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(
        f'<td class="l">{html.escape(c)}</td>' if i < 2 else f"<td>{html.escape(c)}</td>" for i, c in enumerate(r)
    ) + "</tr>" for r in rows)
    return f"<table><tr>{th}</tr>{body}</table>"


def to_html(rep: SeedReport) -> str:
    parts = ["<h2>Seed statistics</h2>", f"<h3>Indicators over seeds (up to {rep.max_seeds} per cell)</h3>",
             _html_table(group_header(), [group_cells(g) for g in rep.groups]),
             f"<h3>Paired comparison on {PAIRED_ON}: VAN-MPC vs each planner</h3>"]
    parts.append(_html_table(pair_header(), [pair_cells(p) for p in rep.pairs]) if rep.pairs else
                 "<p>No condition has VAN-MPC and another planner at a common seed.</p>")
    parts.append(f'<p class="note">{html.escape(legend(rep))}</p>')
    parts += [f'<p class="note">⚠ {html.escape(w)}</p>' for w in rep.warnings]
    return "\n".join(parts)


def _num(v: float | None) -> str:
    return "" if v is None else repr(float(v))


def groups_csv(rep: SeedReport) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = ["terrain", "trajectory", "uncertainty", "planner", "seeds", "t_r_exists"]
    for k in INDICATORS:
        cols += [f"{k}_n", f"{k}_mean", f"{k}_ci_half"]
    w.writerow(cols)
    for g in rep.groups:
        row = [*g.condition, g.planner, g.n_seeds, g.t_r_exists]
        for k in INDICATORS:
            iv = g.values[k]
            row += [iv.n, _num(iv.mean), _num(iv.half)]
        w.writerow(row)
    return buf.getvalue()


def pairs_csv(rep: SeedReport) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["terrain", "trajectory", "uncertainty", "reference", "other", "n_pairs",
                f"{PAIRED_ON}_diff_mean", "ci_low", "ci_high", "wins", "win_share"])
    for p in rep.pairs:
        w.writerow([*p.condition, REFERENCE, p.other, p.n_pairs, _num(p.diff.mean), _num(p.diff.low),
                    _num(p.diff.high), p.wins, _num(p.win_share)])
    return buf.getvalue()
