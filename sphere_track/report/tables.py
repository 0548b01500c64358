"""The paper's three tables as cells (pure), rendered to Markdown, LaTeX and CSV.

Rows are condition × planner, columns the eight indicators, each followed by the paper's
published value.  A cell is one of: a number, ``None`` (the quantity does not exist for the run,
as the paper writes it), or MISSING (no such run under the report's directory, never invented).
The best value per condition and indicator is bold as in the paper: smaller is better for all
eight, and only the paper's planners compete (our oracle is a lower bound, not a rival) — those
present in the condition, which the legend names.  Several seeds of one cell are averaged; the
row says how many.  A condition whose runs were made with other settings than the paper's
(shorter trajectories, several seeds against the paper's one experiment) gets a warning row, and
so does a cell whose runs differ in more than their seeds, or repeat a seed (``cell_settings``).

Units are those of the quantities: e_rmsv is a velocity (m/s), e_rmsq an angle (rad), e_rmser a
ratio (dimensionless).  The paper's tables label all three "(m)"; a footnote says so.
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass, field

import yaml

from sphere_track.metrics import INDICATORS
from sphere_track.report import cell_settings
from sphere_track.report.collect import Run, config_of
from sphere_track.report.published import Condition, printed, published

MISSING = object()  # no run in the directory (distinct from None: "does not exist for the run")

PAPER_PLANNERS = ("mpc", "anmpc_small", "anmpc_large", "vanmpc")
EXTRA_PLANNERS = ("mpc_oracle",)
PLANNER_LABELS = {
    "mpc": "MPC", "anmpc_small": "AN-MPC (Small)", "anmpc_large": "AN-MPC (Large)",
    "vanmpc": "VAN-MPC", "mpc_oracle": "MPC oracle (ours)",
}
UNITS = {"t_r": "s", "d_m": "m", "d_mr": "m", "d_fp": "m", "e_rmsv": "m/s", "e_rmsq": "rad", "t_re": "s",
         "e_rmser": "–"}  # as the console prints them: the units of the quantities
PAPER_UNITS = {**UNITS, "e_rmsv": "m", "e_rmsq": "m", "e_rmser": "m"}  # the paper's own units row
UNITS_NOTE = ("Units: e_rmsv in m/s (a velocity), e_rmsq in rad (an angle), e_rmser dimensionless (a ratio); "
              "the paper's tables label all three (m).")
# The paper's run lengths: t ∈ [0, 12π] for the sine wave (Section IV.A), 32π for the
# lemniscate of Gerono (Section IV.C).  One experiment per cell.
PAPER_DURATION_S = {"sine": 12 * math.pi, "gerono": 32 * math.pi}
PAPER_RUNS_PER_CELL = 1
# The artificial Δu of Fig. 12 each uncertainty row is labelled with (conf/uncertainty/*.yaml):
# Δv = xi_v · v_d and Δq_r, in the paper 0, 0.2v and 0.4v with no Δq_r.
PAPER_UNCERTAINTY = {"none": {"xi_v": 0.0, "dq_r": 0.0}, "dv02": {"xi_v": 0.2, "dq_r": 0.0},
                     "dv04": {"xi_v": 0.4, "dq_r": 0.0}}


@dataclass(frozen=True)
class TableSpec:
    name: str           # file stem: table1, table2, table3
    title: str
    source: str         # where the published values come from
    conditions: tuple[tuple[Condition, str], ...]  # (condition, row label)


TABLES = (
    TableSpec("table1", "Trajectory tracking on the flat tiled floor (paper Table I)", "Table I", (
        (("flat", "sine", "none"), "No uncertainty"),
        (("flat", "sine", "dv02"), "Δv = 0.2v"),
        (("flat", "sine", "dv04"), "Δv = 0.4v"),
    )),
    TableSpec("table2", "Trajectory tracking on multiple terrains (paper Table II)", "Table II", (
        (("rubber", "sine", "none"), "Rubber ground"),
        (("hollow_tiles", "sine", "none"), "Ground with hollow tiles"),
        (("grass", "sine", "none"), "Grass"),
    )),
    TableSpec("table3", "Varied terrain, Lemniscate of Gerono (paper Section IV.C, Fig. 20; no published table)",
              "none", (
        (("varied", "gerono", "none"), "Varied terrain"),
    )),
)

Cell = object  # float | None | MISSING


@dataclass
class Row:
    condition: Condition
    condition_label: str
    planner: str
    values: dict[str, Cell]
    paper: dict[str, Cell]
    n_runs: int
    n_incomplete: int
    bold: set[str] = field(default_factory=set)
    paper_printed: dict[str, str] = field(default_factory=dict)  # the paper's cells as it prints them

    def paper_text(self, key: str) -> str:
        """The paper's value of ``key`` as the paper prints it ("None" included); "—" where the
        paper does not report it."""
        if key in self.paper_printed:
            return self.paper_printed[key]
        return _text(key, self.paper[key]) if key in self.paper else fmt(MISSING)

    @property
    def planner_label(self) -> str:
        label = PLANNER_LABELS.get(self.planner, self.planner)
        if self.n_incomplete:
            label += " (incomplete)" if self.n_runs == 1 else f" ({self.n_incomplete}/{self.n_runs} incomplete)"
        return label


@dataclass
class Table:
    spec: TableSpec
    rows: list[Row]
    warnings: dict[Condition, list[str]] = field(default_factory=dict)  # settings that differ from the paper's

    @property
    def has_data(self) -> bool:
        return any(r.n_runs for r in self.rows)

    @property
    def planners_present(self) -> list[str]:
        """The paper's planners with at least one run in this table, in the paper's order."""
        have = {r.planner for r in self.rows if r.n_runs}
        return [p for p in PAPER_PLANNERS if p in have]

    def rows_with_warnings(self) -> list[tuple[Row | None, str]]:
        """The rows in order, each condition's warnings (row None) after its last row."""
        out: list[tuple[Row | None, str]] = []
        for i, row in enumerate(self.rows):
            out.append((row, ""))
            last = i + 1 == len(self.rows) or self.rows[i + 1].condition != row.condition
            if last:
                out += [(None, w) for w in self.warnings.get(row.condition, [])]
        return out


def _t_end(r: Run) -> float | None:
    """The run's configured trajectory length, from the resolved config in its log."""
    try:
        cfg = config_of(r.config_yaml) or {}
        t_end = cfg["trajectory"]["t_end"]
        return float(t_end) if isinstance(t_end, (int, float)) and not isinstance(t_end, bool) else None
    except (yaml.YAMLError, KeyError, TypeError):
        return None


def uncertainty_departures(condition: Condition, here: list[Run]) -> list[str]:
    """The Δu settings in which runs of a condition are not what its row's label says: a run of
    ``uncertainty=dv02 uncertainty.xi_v=0.35`` keeps the name dv02, and was reported as
    "Δv = 0.2v" beside the paper's 0.2v values without a word."""
    wanted = PAPER_UNCERTAINTY.get(condition[2])
    if wanted is None:
        return []
    out = []
    for key, paper_value in wanted.items():
        seen = set()
        for r in here:
            try:
                value = (config_of(r.config_yaml) or {})["uncertainty"][key]
            except (yaml.YAMLError, KeyError, TypeError):
                continue
            if isinstance(value, (int, float)) and not isinstance(value, bool) and abs(float(value) - paper_value) > 1e-12:
                seen.add(float(value))
        if seen:
            out.append(f"uncertainty.{key} {', '.join(f'{v:g}' for v in sorted(seen))} against the paper's {paper_value:g}")
    return out


def _s(x: float) -> str:
    return f"{x:.1f}".rstrip("0").rstrip(".")


def settings_warnings(condition: Condition, here: list[Run], rows: list[Row], has_paper: bool) -> list[str]:
    """Where the runs of a condition were made otherwise than the paper's experiment: their
    duration, and how many seeds a row averages (the paper reports one experiment per cell)."""
    out = []
    paper_t = PAPER_DURATION_S.get(condition[1])
    if paper_t is not None:
        lengths = sorted({round(t, 3) for t in (_t_end(r) for r in here) if t is not None})
        short = [t for t in lengths if abs(t - paper_t) > 1e-3]
        if short:
            out.append(f"Runs of {', '.join(_s(t) for t in short)} s against the paper's {_s(paper_t)} s: "
                       "the indicators cover a different run length and are not comparable with the paper's values.")
    departed = uncertainty_departures(condition, here)
    if departed:
        out.append(f"Runs with {'; '.join(departed)}: not the condition this row names, nor the paper's.")
    counts = {r.planner: r.n_runs for r in rows if r.n_runs}
    if counts and has_paper and max(counts.values()) > PAPER_RUNS_PER_CELL:
        out.append(f"Means over seeds ({', '.join(f'{PLANNER_LABELS.get(p, p)} {n}' for p, n in counts.items())}); "
                   "the paper's values are one experiment each.")
    elif len(set(counts.values())) > 1:
        out.append("Seed counts differ between planners (" +
                   ", ".join(f"{PLANNER_LABELS.get(p, p)} {n}" for p, n in counts.items()) + ").")
    return out


def partly_existing(label: str, runs: list[Run]) -> list[str]:
    """A cell's indicators that exist in some of its runs but not all: the mean is over those, and
    the others' None (no t_r: never within the threshold) would be lost without a word."""
    by_count: dict[int, list[str]] = {}
    for k in INDICATORS:
        n = sum(r.indicators[k] is not None for r in runs)
        if 0 < n < len(runs):
            by_count.setdefault(n, []).append(k)
    return [f"{label}: {', '.join(keys)} exist in {n} of {len(runs)} runs; the row's means are over those "
            "(in the others the quantity does not exist, None)." for n, keys in sorted(by_count.items())]


def _mean(values: list[float | None]) -> Cell:
    nums = [v for v in values if v is not None]
    if not values:
        return MISSING
    return sum(nums) / len(nums) if nums else None


def build_table(spec: TableSpec, runs: list[Run]) -> Table:
    rows: list[Row] = []
    warnings: dict[Condition, list[str]] = {}
    for condition, label in spec.conditions:
        here = [r for r in runs if r.condition == condition]
        extras = [p for p in EXTRA_PLANNERS if any(r.labels["planner"] == p for r in here)]
        others = sorted({r.labels["planner"] for r in here} - set(PAPER_PLANNERS) - set(EXTRA_PLANNERS))
        block, mixed, cells = [], [], []
        for planner in (*PAPER_PLANNERS, *extras, *others):
            mine = [r for r in here if r.labels["planner"] == planner]
            name = PLANNER_LABELS.get(planner, planner)
            mixed += cell_settings.warnings(name, mine) + partly_existing(name, mine)
            cells.append((name, mine))
            pub = published(condition, planner)
            block.append(Row(
                condition=condition, condition_label=label, planner=planner,
                values={k: _mean([r.indicators[k] for r in mine]) for k in INDICATORS},
                paper={k: pub.get(k, MISSING) for k in INDICATORS}, paper_printed=printed(condition, planner),
                n_runs=len(mine), n_incomplete=sum(not r.complete for r in mine),
            ))
        # bold: smallest among the paper's planners that have a number over complete runs only (a
        # run stopped early covers a shorter stretch: near the start, where the distance is small)
        rivals = [r for r in block if r.planner in PAPER_PLANNERS and r.n_runs and not r.n_incomplete]
        for k in INDICATORS:
            nums = [r.values[k] for r in rivals if isinstance(r.values[k], float)]
            if len(nums) >= 2:  # "best" needs a rival; one number alone is not bolded
                # a tie as printed is a tie: 2.05E-04 and 2.05E-04 were one bold and one not
                # (2.046E-04 < 2.053E-04), a bold no reader of the table can check
                best = _text(k, min(nums))
                for r in rivals:
                    if isinstance(r.values[k], float) and _text(k, r.values[k]) == best:
                        r.bold.add(k)
        rows.extend(block)
        found = settings_warnings(condition, here, block, spec.source != "none") + mixed
        found += cell_settings.between_planners(cells)
        if found:
            warnings[condition] = found
    return Table(spec, rows, warnings)


def fmt(value: Cell) -> str:
    """Numbers the way the paper prints them: times to 0.01 s (our 50 Hz grid), tiny values in
    E-notation, the rest to four decimals."""
    if value is MISSING:
        return "—"
    if value is None:
        return "None"
    v = float(value)
    if not math.isfinite(v):
        return str(v)
    if v != 0.0 and abs(v) < 1e-3:
        return f"{v:.2E}"
    return f"{v:.4f}"


def _fmt_time(value: Cell) -> str:
    return f"{float(value):.2f}" if isinstance(value, float) else fmt(value)


def _text(key: str, value: Cell) -> str:
    return _fmt_time(value) if UNITS[key] == "s" else fmt(value)


def header() -> list[str]:
    cols = ["Condition", "Planner", "runs"]
    for k in INDICATORS:
        cols += [f"{k} ({UNITS[k]})", "paper" + ("¹" if PAPER_UNITS[k] != UNITS[k] else "")]
    return cols


def _cells(row: Row, bold: str) -> list[str]:
    out = [row.condition_label, row.planner_label, str(row.n_runs)]
    for k in INDICATORS:
        text = _text(k, row.values[k])
        out += [bold.format(text) if k in row.bold else text, row.paper_text(k)]
    return out


def best_of(table: Table) -> str:
    """Which planners the bold compares: the paper's planners present, named."""
    present = table.planners_present
    if len(present) == len(PAPER_PLANNERS):
        return "the paper's four planners"
    names = ", ".join(PLANNER_LABELS[p] for p in present) or "none"
    return f"the paper's planners present ({names})"


def legend(table: Table) -> str:
    src = (f"'paper' columns: the published values (Liu et al., {table.spec.source})."
           if table.spec.source != "none" else "The paper publishes no numbers for this experiment.")
    return (f"{src} Bold: best (smallest) of {best_of(table)} in the condition, where two or more have a value "
            "over complete runs (a row with an incomplete run does not compete; equal as printed, all bold). "
            "None: the quantity does not exist for the run (as in the paper). —: no such run in the "
            "directory (or not reported by the paper). 'incomplete': the run stopped before the "
            "trajectory's end; its indicators cover what was logged. Several runs: mean over seeds. "
            "⚠ rows: the runs' settings differ from the paper's experiment.")


def footnote() -> str:
    return f"¹ {UNITS_NOTE}"


def to_markdown(table: Table) -> str:
    head = header()
    n = len(head)
    lines = [f"### {table.spec.title}", "", "| " + " | ".join(head) + " |",
             "|" + "|".join([":--", ":--", "--:"] + ["--:"] * (n - 3)) + "|"]
    for row, warning in table.rows_with_warnings():
        if row is None:
            lines.append("| ⚠ | " + warning.replace("|", "\\|") + " |" + " |" * (n - 2))
            continue
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in _cells(row, "**{}**")) + " |")
    lines += ["", legend(table), "", footnote(), ""]
    return "\n".join(lines)


_TEX_ESCAPE = {"&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_", "{": r"\{", "}": r"\}",
               "Δ": r"$\Delta$", "—": "--", "–": "--", "¹": r"\textsuperscript{1}", "⚠": r"\textbf{!}",
               "π": r"$\pi$", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}", "\\": r"\textbackslash{}"}


def _tex(text: str) -> str:
    return "".join(_TEX_ESCAPE.get(ch, ch) for ch in text)


def to_latex(table: Table) -> str:
    head = ["Condition", "Planner", "runs"]
    for k in INDICATORS:
        sym = k.replace("_", "_{", 1) + "}"
        unit = {"–": "--"}.get(UNITS[k], UNITS[k])
        head += [f"${sym}$ ({unit})", "paper" + (r"\textsuperscript{1}" if PAPER_UNITS[k] != UNITS[k] else "")]
    n_cols = 3 + 2 * len(INDICATORS)
    lines = [
        "% Generated by sphere-track report; paper values from Liu et al., " + table.spec.source + ".",
        r"% Needs \usepackage{booktabs} (\toprule, \midrule, \bottomrule) and \usepackage{graphicx} (\resizebox).",
        r"\begin{table*}[t]", r"\centering", rf"\caption{{{_tex(table.spec.title)}}}",
        rf"\label{{tab:{table.spec.name}}}", r"\resizebox{\textwidth}{!}{%",
        r"\begin{tabular}{ll r" + " rr" * len(INDICATORS) + "}", r"\toprule",
        " & ".join(head) + r" \\", r"\midrule",
    ]
    previous = None
    for row, warning in table.rows_with_warnings():
        if row is None:
            lines.append(rf"\multicolumn{{{n_cols}}}{{l}}{{\footnotesize {_tex('⚠ ' + warning)}}} \\")
            continue
        if previous is not None and row.condition != previous:
            lines.append(r"\midrule")
        cells = [_tex(c) for c in _cells(row, "\x00{}\x01")]
        cells = [c.replace("\x00", r"\textbf{").replace("\x01", "}") for c in cells]
        if row.condition == previous:
            cells[0] = ""
        lines.append(" & ".join(cells) + r" \\")
        previous = row.condition
    lines += [r"\bottomrule", r"\end{tabular}}", rf"\par\footnotesize {_tex(legend(table))}",
              rf"\par\footnotesize {_tex(footnote())}", r"\end{table*}", ""]
    return "\n".join(lines)


def _csv_value(value: Cell) -> str:
    if value is MISSING:
        return ""
    if value is None:
        return "None"
    return repr(float(value))


def to_csv(table: Table) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = ["terrain", "trajectory", "uncertainty", "planner", "runs", "incomplete"]
    for k in INDICATORS:
        cols += [k, f"{k}_paper"]
    w.writerow(cols + ["settings_warning"])
    for row in table.rows:
        out = [*row.condition, row.planner, row.n_runs, row.n_incomplete]
        for k in INDICATORS:
            out += [_csv_value(row.values[k]), _csv_value(row.paper[k])]
        w.writerow(out + [" ".join(table.warnings.get(row.condition, []))])
    return buf.getvalue()


def other_runs(runs: list[Run]) -> list[Run]:
    """Runs whose condition is in none of the three tables (reported in a list, not a table)."""
    known = {c for spec in TABLES for c, _ in spec.conditions}
    return [r for r in runs if r.condition not in known]


def natural_key(text: str) -> list:
    """Sort key that orders digit runs by value: 2_mpc before 10_mpc."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", text)]
