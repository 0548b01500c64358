"""The report on disk: tables/, figures/, report.md and a self-contained report.html.

``build_report`` is the one entry point; it reads the runs (``collect``), renders the tables and
figures, and ties them together with the configuration and versions the runs came from.  It
never raises for a bad run (those are listed as skipped); it raises ``NoRuns`` when there is
nothing to report.
"""

from __future__ import annotations

import base64
import datetime as dt
import html
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from sphere_track.report import claims as C
from sphere_track.report import figures as F
from sphere_track.report import seed_tables as S
from sphere_track.report.collect import Collection, Mapper, Preread, Run, collect, serial_map
from sphere_track.report.style import SCREEN, FigureStyle
from sphere_track.report.style import style as figure_style
from sphere_track.report.tables import (
    MISSING,
    TABLES,
    Table,
    build_table,
    footnote,
    legend,
    natural_key,
    other_runs,
    to_csv,
    to_latex,
    to_markdown,
)
from sphere_track.metrics import INDICATORS


class NoRuns(Exception):
    """Nothing to report under the given directory (one line, exit code 2 in the CLI);
    ``skipped``: each unreadable log with why, for the CLI to say before it."""

    def __init__(self, message: str, skipped: list[tuple[Path, str]] | None = None) -> None:
        super().__init__(message)
        self.skipped = list(skipped or [])


@dataclass
class Figure:
    stem: str
    caption: str
    png: Path
    width_in: float = 6.4  # printed width, to show it in report.html at a size that keeps text legible


def _png_width_px(png: Path) -> int:
    """Width from a PNG's IHDR chunk (bytes 16-20, big-endian)."""
    import struct

    with open(png, "rb") as f:
        head = f.read(24)
    return struct.unpack(">I", head[16:20])[0]


@dataclass
class Report:
    out: Path
    collection: Collection
    tables: list[Table]
    figures: list[Figure] = field(default_factory=list)
    seeds: S.SeedReport | None = None
    claims: list = field(default_factory=list)  # claims.Scoreboard per variant (robust default, paper-exact)
    phases_s: dict[str, float] = field(default_factory=dict)  # wall time of each part of the build


Progress = Callable[[str, int, int], None]  # (phase, done, total)


def _captions(c: tuple, title: str, thresholds: list[float] | None = None) -> dict[str, str]:
    """What each figure of a condition shows, for report.md and report.html (the images carry no
    titles, so a paper can use its own captions); ``thresholds``: the rise thresholds of the
    condition's drawn runs (``figures.rise_thresholds``), the paper's 0.2 m when not given."""
    fig = F.PAPER_FIGURE.get(c)
    lines = " and ".join(f"{t:g} m" for t in (thresholds or [0.2]))
    threshold = f"the {lines} threshold{'s' if len(thresholds or [0.2]) > 1 else ''}"
    rel = F.PAPER_FIGURE_RELERR.get(c)
    cond = title.split("  (")[0]
    paper = f" Paper: {fig}." if fig else ""
    return {
        "path": (f"Real path of each planner against the reference (black, dashed) — {cond}. The green arrow "
                 "is the start pose and heading; where the planners' paths overlap at this scale, the right "
                 f"panel zooms on the boxed stretch where they differ most.{paper}"),
        "distance": (f"Distance to the reference over time — {cond}; dashed: {threshold} that defines "
                     f"the rise time t_r.{paper}"),
        "relerr": (f"Relative error (Δv̂ − Δv)/|Δv| of the adaptive planners' estimate — {cond}; it first "
                   "reaches zero at t_re." + (f" Paper: {rel}." if rel else "")),
        "gamma": (f"VAN-MPC's variable step size over time, Γ_v (velocity channel, top) and Γ_qr (roll "
                  f"channel, bottom), eq. 30 — {cond}."),
    }


# The figure kinds by how long one takes to draw and save (measured, CPU s per figure on the
# paper set: path 0.9, gamma 0.85, distance 0.6, solve_time 0.6, relerr 0.25).
_RENDER_COST_RANK = {"path": 0, "gamma": 1, "distance": 2, "solve_time": 3, "relerr": 4}


def _figures(runs: list[Run], out: Path, progress: Progress | None, st: FigureStyle = SCREEN,
             mapper: Mapper = serial_map) -> list[Figure]:
    """Every figure of the report, rendered through ``mapper`` (each a ``figures.render_kind``
    task: in worker processes when the mapper is a pool's).  A per-condition figure draws the
    lowest seed of each planner (``figures.one_per_planner``), so only those runs are handed over."""
    conditions: dict[tuple, list[Run]] = {}
    for r in runs:
        conditions.setdefault(r.condition, []).append(r)
    known = [c for spec in TABLES for c, _ in spec.conditions]
    order = sorted(conditions, key=lambda c: (known.index(c) if c in known else len(known), c))
    specs: list[tuple[str, str, str, tuple | None, list[Run]]] = []
    for c in order:
        rs, s = F.one_per_planner(conditions[c]), F.slug(c)
        cap = _captions(c, F.condition_title(c), F.rise_thresholds(rs))
        specs += [(kind, f"{kind}_{s}", cap[kind], c, rs) for kind in ("path", "distance", "relerr", "gamma")]
    specs.append(("solve_time", "solve_time", "Planner solve time per step of every run, one histogram per planner; "
                  "dashed: the planner period the runs ran at, its budget (the paper's 100 ms at 10 Hz; the legend "
                  "says when it lies beyond the axis).",
                  None, runs))
    on_each = (lambda i, n: progress("figures", i, n)) if progress else None
    # handed out the costliest kinds first, so a pool's last tasks are short ones that even out
    # its workers; the figures and their order in the report stay the same
    order = sorted(range(len(specs)), key=lambda i: _RENDER_COST_RANK.get(specs[i][0], 0))
    colors = F.extra_colors(r.labels["planner"] for r in runs)  # one per planner across the report
    tasks = [(kind, c, rs, out / "figures", stem, st, colors) for kind, stem, _, c, rs in (specs[i] for i in order)]
    pngs: list = [None] * len(specs)
    for i, png in zip(order, mapper(F.render_kind, tasks, on_each)):
        pngs[i] = png
    return [Figure(stem, caption, png, _png_width_px(png) / st.png_dpi)
            for (_, stem, caption, _, _), png in zip(specs, pngs) if png is not None]


def _one_run_per_cell(runs):
    """The first run with a config of each condition × planner: whose configuration to show."""
    seen = set()
    for r in runs:
        key = (r.condition, r.labels["planner"])
        if key not in seen and r.config_yaml:
            seen.add(key)
            yield r


def _provenance(runs: list[Run]) -> dict[str, list[str]]:
    """Each provenance key (git commit, versions) with the distinct values across the runs."""
    out: dict[str, set[str]] = {}
    for r in runs:
        for k, v in r.provenance.items():
            out.setdefault(k, set()).add(v)
    return {k: sorted(v) for k, v in sorted(out.items())}


def _runs_table_rows(runs: list[Run]) -> list[list[str]]:
    rows = []
    for r in sorted(runs, key=lambda r: natural_key(str(r.path))):  # 2_… before 10_…
        status = "complete" if r.complete else f"incomplete: {r.why_incomplete}"
        rows.append([str(r.path), r.labels["planner"], r.labels["terrain"], r.labels["trajectory"],
                     r.labels["uncertainty"], str(r.labels["seed"]), f"{r.sim_time_s:.2f}", status])
    return rows


OTHER_RUNS_TITLE = "Other runs (conditions outside the paper's tables)"
OTHER_COLUMNS = ["run dir", "planner", "terrain", "trajectory", "uncertainty", *INDICATORS]


def _other_runs_rows(runs: list[Run]) -> list[list[str]]:
    """The runs no table has a row for, each with its indicators: report.md and report.html both
    list them (report.html had no such list: a condition outside the paper's tables showed its
    figures but none of its numbers)."""
    from sphere_track.report.tables import _text

    return [[r.path.name, r.labels["planner"], *r.condition, *(_text(k, r.indicators[k]) for k in INDICATORS)]
            for r in other_runs(runs)]


RUN_COLUMNS = ["run dir", "planner", "terrain", "trajectory", "uncertainty", "seed", "logged to (s)", "status"]


def _has_seed_statistics(rep: Report) -> bool:
    """Intervals over seeds need two seeds of some cell; with one seed there is nothing to add."""
    return rep.seeds is not None and bool(rep.seeds.groups) and rep.seeds.max_seeds >= 2


def _markdown(rep: Report, root: Path, when: str) -> str:
    c = rep.collection
    n_inc = sum(not r.complete for r in c.runs)
    lines = [
        "# sphere-track report", "",
        f"Built {when} from `{root}`: {len(c.runs)} runs ({n_inc} incomplete), {len(c.skipped)} skipped. "
        "Every indicator is recomputed from the runs' `run.mcap`. Published values: Y. Liu et al., *Adaptive "
        "Model Prediction Control-Based Multi-Terrain Trajectory Tracking Framework for Mobile Spherical "
        "Robots*, Section IV, Tables I and II.", "",
    ]
    if c.failed:
        lines += [f"**Failed jobs ({len(c.failed)}):**", ""] + [
            f"- `{f.path}`: {f.type}: {f.error}" for f in c.failed] + [""]
    if c.skipped:
        lines += ["**Skipped (unreadable logs):**", ""] + [f"- `{p}`: {why}" for p, why in c.skipped] + [""]
    lines += ["## Tables", ""]
    for t in rep.tables:
        lines += [to_markdown(t) if t.has_data else f"### {t.spec.title}\n\nNo runs for this table.\n", ""]
    others = _other_runs_rows(c.runs)
    if others:
        lines += [f"### {OTHER_RUNS_TITLE}", "", "| " + " | ".join(OTHER_COLUMNS) + " |",
                  "|" + "---|" * len(OTHER_COLUMNS)]
        lines += ["| " + " | ".join([f"`{row[0]}`", *row[1:]]) + " |" for row in others]
        lines.append("")
    if _has_seed_statistics(rep):
        lines += [S.to_markdown(rep.seeds), ""]
    lines += [C.to_markdown(rep.claims)]  # the paper's claims, scored (report/claims.py)
    lines += ["## Figures", ""]
    for f in rep.figures:
        lines += [f"![{f.caption}](figures/{f.png.name})", "", f"*{f.caption}* (PDF: `figures/{f.stem}.pdf`)", ""]
    lines += ["## Runs", "", "| " + " | ".join(RUN_COLUMNS) + " |", "|" + "---|" * len(RUN_COLUMNS)]
    lines += ["| " + " | ".join(row) + " |" for row in _runs_table_rows(c.runs)]
    lines += ["", "## Provenance", ""]
    for k, vs in _provenance(c.runs).items():
        lines.append(f"- **{k}**: {', '.join(vs)}")
    lines += ["", "Resolved configuration of one run per condition:", ""]
    for r in _one_run_per_cell(c.runs):
        lines += [f"<details><summary>{r.labels['planner']} · {' · '.join(r.condition)}</summary>", "",
                  "```yaml", r.config_yaml.rstrip(), "```", "", "</details>", ""]
    return "\n".join(lines) + "\n"


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;max-width:1320px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;font-size:12px;margin:.5em 0}th,td{border:1px solid #ccc;padding:2px 5px;text-align:right}
th{background:#f3f3f3;font-weight:600}th.l{text-align:left}td{white-space:nowrap}td.l{text-align:left;white-space:normal}
td.path{word-break:break-all;white-space:normal;max-width:28em}
span.paper{display:block;color:#777;font-size:11px}tr.warn td{background:#fff6dc;text-align:left;white-space:normal}
table.seeds td{white-space:normal}figure{margin:1.5em 0}img{max-width:100%;height:auto}
pre{background:#f7f7f7;padding:.5em;overflow:auto;font-size:12px}.note{font-size:12px;color:#555;max-width:70em}
"""


def _html_table(t: Table) -> str:
    """Ours and the paper's value in one cell (the paper's below, grey), so the eight indicators fit
    a page width; numbers never wrap (an exponent's minus is no break point)."""
    from sphere_track.metrics import INDICATORS as KEYS
    from sphere_track.report.tables import PAPER_UNITS, UNITS, _text

    n_cols = 3 + len(KEYS)
    head = "".join(f'<th class="l">{h}</th>' for h in ("Condition", "Planner")) + "<th>runs</th>"
    head += "".join(f"<th>{html.escape(k)} ({html.escape(UNITS[k])})<span class='paper'>paper"
                    f"{'¹' if PAPER_UNITS[k] != UNITS[k] else ''}</span></th>" for k in KEYS)
    body = []
    for row, warning in t.rows_with_warnings():
        if row is None:
            body.append(f'<tr class="warn"><td colspan="{n_cols}">⚠ {html.escape(warning)}</td></tr>')
            continue
        cells = [f'<td class="l">{html.escape(row.condition_label)}</td>',
                 f'<td class="l">{html.escape(row.planner_label)}</td>', f"<td>{row.n_runs}</td>"]
        for k in KEYS:
            v = html.escape(_text(k, row.values[k]))
            v = f"<b>{v}</b>" if k in row.bold else v
            cells.append(f"<td>{v}<span class='paper'>{html.escape(row.paper_text(k))}</span></td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (f"<h3>{html.escape(t.spec.title)}</h3><table><tr>{head}</tr>{''.join(body)}</table>"
            f'<p class="note">{html.escape(legend(t))}</p><p class="note">{html.escape(footnote())}</p>')


_SYMBOL = re.compile(r"(?<![\w/.])(Γ|t|d|e)_(qr|re|rmsv|rmsq|rmser|mr|fp|[vrm])\b")


def _subscripts(text: str) -> str:
    """The paper's symbols in HTML: Γ_v → Γ<sub>v</sub>, Γ_qr → Γ<sub>q<sub>r</sub></sub>, t_r → t<sub>r</sub>."""
    def sub(m: re.Match) -> str:
        idx = "q<sub>r</sub>" if m.group(2) == "qr" else m.group(2)
        return f"{m.group(1)}<sub>{idx}</sub>"
    return _SYMBOL.sub(sub, text)


def _html(rep: Report, root: Path, when: str) -> str:
    c = rep.collection
    n_inc = sum(not r.complete for r in c.runs)
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>sphere-track report</title>"
             f"<style>{_CSS}</style></head><body><h1>sphere-track report</h1>",
             f"<p>Built {html.escape(when)} from <code>{html.escape(str(root))}</code>: {len(c.runs)} runs "
             f"({n_inc} incomplete), {len(c.skipped)} skipped. Every indicator is recomputed from the runs' "
             "<code>run.mcap</code>. Published values: Y. Liu et al., <i>Adaptive Model Prediction Control-Based "
             "Multi-Terrain Trajectory Tracking Framework for Mobile Spherical Robots</i>, Section IV, Tables I and II.</p>"]
    if c.failed:
        parts.append(f"<p><b>Failed jobs ({len(c.failed)}):</b></p><ul>" + "".join(
            f"<li><code>{html.escape(str(f.path))}</code>: {html.escape(f.type)}: {html.escape(f.error)}</li>"
            for f in c.failed) + "</ul>")
    if c.skipped:
        parts.append("<p><b>Skipped (unreadable logs):</b></p><ul>" + "".join(
            f"<li><code>{html.escape(str(p))}</code>: {html.escape(w)}</li>" for p, w in c.skipped) + "</ul>")
    parts.append("<h2>Tables</h2>")
    for t in rep.tables:
        parts.append(_html_table(t) if t.has_data else f"<h3>{html.escape(t.spec.title)}</h3><p>No runs for this table.</p>")
    others = _other_runs_rows(c.runs)
    if others:
        parts.append(f"<h3>{html.escape(OTHER_RUNS_TITLE)}</h3><table><tr>"
                     + "".join(f'<th class="l">{html.escape(h)}</th>' for h in OTHER_COLUMNS[:5])
                     + "".join(f"<th>{html.escape(h)}</th>" for h in OTHER_COLUMNS[5:]) + "</tr>"
                     + "".join("<tr>" + "".join(f'<td class="l">{html.escape(x)}</td>' for x in row[:5])
                               + "".join(f"<td>{html.escape(x)}</td>" for x in row[5:]) + "</tr>" for row in others)
                     + "</table>")
    if _has_seed_statistics(rep):
        parts.append(S.to_html(rep.seeds).replace("<table>", '<table class="seeds">'))
    parts.append(C.to_html(rep.claims))  # the paper's claims, scored (report/claims.py)
    parts.append("<h2>Figures</h2>")
    for f in rep.figures:
        data = base64.b64encode(f.png.read_bytes()).decode("ascii")  # embedded: the file stands alone
        width = round(f.width_in * 144)  # 1.5x print size: a paper figure's 8 pt text stays legible
        parts.append(f"<figure><img alt='{html.escape(f.caption)}' style='width:{width}px' "
                     f"src='data:image/png;base64,{data}'><figcaption>{_subscripts(html.escape(f.caption))}</figcaption></figure>")
    parts.append("<h2>Runs</h2><table><tr>" + "".join(f"<th>{h}</th>" for h in RUN_COLUMNS) + "</tr>")
    for row in _runs_table_rows(c.runs):
        parts.append("<tr>" + f'<td class="path">{html.escape(row[0])}</td>'
                     + "".join(f'<td class="l">{html.escape(x)}</td>' for x in row[1:]) + "</tr>")
    parts.append("</table><h2>Provenance</h2><ul>")
    for k, vs in _provenance(c.runs).items():
        parts.append(f"<li><b>{html.escape(k)}</b>: {html.escape(', '.join(vs))}</li>")
    parts.append("</ul><p>Resolved configuration of one run per condition and planner:</p>")
    for r in _one_run_per_cell(c.runs):
        parts.append(f"<details><summary>{html.escape(r.labels['planner'] + ' · ' + ' · '.join(r.condition))}"
                     f"</summary><pre>{html.escape(r.config_yaml)}</pre></details>")
    parts.append("</body></html>")
    return "\n".join(parts)


def _tables(rep: Report) -> None:
    """The tables, seed statistics and claims of a report's runs, into rep and out/tables."""
    runs = rep.collection.runs
    rep.tables = [build_table(spec, runs) for spec in TABLES]
    tdir = rep.out / "tables"
    tdir.mkdir(parents=True, exist_ok=True)
    for t in rep.tables:
        (tdir / f"{t.spec.name}.md").write_text(to_markdown(t))
        (tdir / f"{t.spec.name}.tex").write_text(to_latex(t))
        (tdir / f"{t.spec.name}.csv").write_text(to_csv(t))
    rep.seeds = S.seed_report(runs)
    (tdir / "seed_stats.md").write_text(S.to_markdown(rep.seeds))
    (tdir / "seed_stats.csv").write_text(S.groups_csv(rep.seeds))
    (tdir / "paired_d_m.csv").write_text(S.pairs_csv(rep.seeds))
    rep.claims = C.scoreboards(C.table_from_groups(rep.seeds.groups), C.caveats(runs))
    (tdir / "claims.md").write_text(C.to_markdown(rep.claims))


def build_report(root: Path, out: Path, progress: Progress | None = None, style: str = "screen",
                 mapper: Mapper = serial_map, preread: Preread | None = None) -> Report:
    """Read every run under root and write the whole report into out; ``style`` is the figures'
    style (``paper``: IEEE column widths for print; ``screen``: larger, for report.html).

    ``mapper`` (``collect.serial_map`` by default) runs the two costly parts, reading the logs
    and rendering the figures, one task per log or figure: `paper` passes its worker pool's, so
    they run in the processes that ran the jobs, imports done.  The tables, claims and documents
    are built here from the runs read; the content is the same either way.  ``preread``: logs
    read already (``collect``)."""
    st = figure_style(style)
    clock = [time.perf_counter()]
    phases: dict[str, float] = {}

    def lap(name: str) -> None:
        now = time.perf_counter()
        phases[name] = round(now - clock[0], 3)
        clock[0] = now

    collection = collect(root, on_progress=(lambda i, n: progress("reading runs", i, n)) if progress else None,
                         mapper=mapper, preread=preread)
    if not collection.runs:
        raise NoRuns(f"no readable runs (run.mcap) under {root}", collection.skipped)
    lap("reading")
    rep = Report(out=out, collection=collection, tables=[])
    if mapper is serial_map:
        _tables(rep)
        lap("tables")
        rep.figures = _figures(collection.runs, out, progress, st, mapper)
        lap("figures")
    else:
        # The workers render while this process builds the tables: neither needs the other, and
        # this process is otherwise idle, waiting on the pool (it stays in the main thread, which
        # is where a Ctrl-C lands).
        failed: list[BaseException] = []

        def tables_aside() -> None:
            try:
                _tables(rep)
            except BaseException as exc:  # noqa: BLE001 - raised again in the caller's thread
                failed.append(exc)

        aside = threading.Thread(target=tables_aside, name="report-tables", daemon=True)
        aside.start()
        rep.figures = _figures(collection.runs, out, progress, st, mapper)
        lap("figures")  # the tables were built meanwhile
        aside.join()
        if failed:
            raise failed[0]
        lap("tables")
    when = dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    (out / "report.md").write_text(_markdown(rep, root, when))
    (out / "report.html").write_text(_html(rep, root, when))
    lap("documents")
    rep.phases_s = phases
    return rep


__all__ = ["MISSING", "NoRuns", "Report", "build_report"]
