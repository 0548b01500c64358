"""A review of the report's figures, tables and documents: what each prints against the runs'
own numbers and against each other, on runs built in this process (their series and configs
are what a log gives ``collect``; no log is read)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sphere_track import metrics
from sphere_track.report import figures as F
from sphere_track.report.collect import Collection, Run
from sphere_track.report.series import RunSeries, indicators_of
from sphere_track.report.style import PAPER, SCREEN


def _run(planner: str, condition=("flat", "sine", "none"), seed: int = 0, threshold_m: float = 0.2,
         solve_ms: float = 0.5, name: str | None = None, offset_m: float = 0.0) -> Run:
    """A complete 10 s run at 50 Hz whose distance falls from 0.9 m to 0.1 m (plus ``offset_m``),
    with a planner step every fifth sample."""
    t = np.arange(500) * 0.02
    d = 0.9 - 0.08 * t + offset_m
    ref = np.stack([t, np.zeros_like(t)], axis=1)
    pos = ref + np.stack([np.zeros_like(t), d], axis=1)
    adaptive = planner != "mpc"
    series = RunSeries(
        t=t, pos=pos, ref=ref, heading=np.zeros_like(t),
        du_hat=np.full((t.size, 2), 0.01 if adaptive else 0.0), du_true=np.zeros((t.size, 2)),
        Gamma=np.full((t.size, 2), 0.3 if adaptive else 0.0),
        solve_ms=np.full(100, solve_ms), step_ms=np.full(100, solve_ms), reference_path=ref)
    params = metrics.MetricParams(rise_threshold_m=threshold_m)
    terrain, trajectory, uncertainty = condition
    config = (f"planner: {{name: {planner}}}\nterrain: {{name: {terrain}}}\ntrajectory: {{name: {trajectory}, "
              f"t_end: 10.0}}\nuncertainty: {{name: {uncertainty}}}\nseed: {seed}\n"
              f"metrics: {{rise_threshold_m: {threshold_m}}}\n")
    return Run(path=Path(name or f"{planner}_{'_'.join(condition)}_s{seed}"),
               labels={"planner": planner, "terrain": terrain, "trajectory": trajectory,
                       "uncertainty": uncertainty, "seed": seed},
               indicators=indicators_of(series, params), series=series, params=params, complete=True,
               config_yaml=config)


def _drawn(draw, st):
    """A figure drawn in a style, laid out as when it is saved."""
    plt = F._pyplot()
    with plt.rc_context(st.rc):
        fig = draw(st)
        fig.canvas.draw()
    return fig


@pytest.mark.parametrize("st", [PAPER, SCREEN], ids=lambda s: s.name)
def test_solve_time_legend_fits_the_figure(st) -> None:
    """The solve-time legend names every planner with its median: in three columns it was wider
    than a 3.5 in column figure, and its first and last entries were cut at the figure's edges."""
    runs = [_run(p) for p in ("mpc", "anmpc_small", "anmpc_large", "vanmpc", "mpc_oracle")]
    fig = _drawn(lambda st: F.solve_time_figure(runs, st=st), st)
    try:
        (legend,) = fig.legends
        box = legend.get_window_extent()
        assert box.x0 >= 0 and box.x1 <= fig.bbox.width, (box, fig.bbox.width)
        assert len(legend.get_texts()) == 6  # every planner still named, and the budget
    finally:
        F._pyplot().close(fig)


def test_distance_figure_marks_the_threshold_its_t_r_uses() -> None:
    """A run made with metrics.rise_threshold_m=0.5 has its t_r where the distance falls below
    0.5 m; its distance figure drew the paper's 0.2 m as "(rise threshold)", and the caption said
    0.2 m, so the table's t_r and the figure's crossing disagreed."""
    from sphere_track.report.document import _captions

    run = _run("vanmpc", threshold_m=0.5)
    assert run.indicators["t_r"] == pytest.approx(5.0, abs=0.03)  # 0.9 - 0.08 t = 0.5
    fig = _drawn(lambda st: F.distance_figure(run.condition, [run], st=st), SCREEN)
    try:
        marks = [ln for ln in fig.axes[0].get_lines() if ln.get_label().endswith("(rise threshold)")]
        assert [ln.get_label() for ln in marks] == ["0.5 m (rise threshold)"]
        assert list(marks[0].get_ydata()) == [0.5, 0.5]
    finally:
        F._pyplot().close(fig)
    caption = _captions(run.condition, "flat", F.rise_thresholds([run]))["distance"]
    assert "the 0.5 m threshold" in caption and "0.2 m" not in caption


def test_html_lists_the_runs_outside_the_papers_tables_as_markdown_does() -> None:
    """A run of a condition no table holds (flat floor, Gerono) had its indicators in report.md's
    'Other runs' list only; report.html showed its figures and no number of it."""
    from sphere_track.report import seed_tables as S
    from sphere_track.report.document import Report, _html, _markdown
    from sphere_track.report.tables import TABLES, _text, build_table

    run = _run("vanmpc", condition=("flat", "gerono", "none"), name="7_vanmpc_gerono")
    rep = Report(out=Path("."), collection=Collection(runs=[run], skipped=[], warnings=[]),
                 tables=[build_table(spec, [run]) for spec in TABLES], seeds=S.seed_report([run]))
    d_m = _text("d_m", run.indicators["d_m"])
    md, page = _markdown(rep, Path("r"), "now"), _html(rep, Path("r"), "now")
    for text in (md, page):
        assert "Other runs (conditions outside the paper" in text
        assert "7_vanmpc_gerono" in text and "gerono" in text
    assert f"<td>{d_m}</td>" in page and f"| {d_m} |" in md


def test_console_paired_table_prints_each_interval_whole_in_80_columns(monkeypatch) -> None:
    """`report` and `paper` print VAN-MPC's paired d_m comparison: in an 80-column terminal rich
    shortened the 95 % CI column to "[-4.86E-0…", the one number the table is printed for."""
    import io

    from rich.console import Console

    from sphere_track.cli import report_cmd
    from sphere_track.report import seed_tables as S

    runs = [_run(p, condition=c, seed=s, offset_m=(-4.9e-4 - 1e-5 * s) if p == "vanmpc" else 0.0)
            for c in (("flat", "sine", "none"), ("flat", "sine", "dv02"))
            for p in ("mpc", "anmpc_small", "anmpc_large", "vanmpc", "mpc_oracle") for s in (0, 1)]
    rep = type("Rep", (), {"seeds": S.seed_report(runs)})()
    screen = Console(file=io.StringIO(), width=80, soft_wrap=True, highlight=False)
    monkeypatch.setattr(report_cmd, "out", screen)
    report_cmd._print_paired(rep)
    text = screen.file.getvalue()
    cis = [S.pair_cells(p)[4] for p in rep.seeds.pairs]
    assert len(cis) == 8 and all(ci.startswith("[-") and ci.count("E-04") == 2 for ci in cis)
    assert all(ci in text for ci in cis), text
    assert "…" not in text


def test_bold_marks_every_planner_tied_at_the_printed_precision() -> None:
    """Two means that print alike (2.05E-04 and 2.05E-04, from 2.053E-04 and 2.046E-04: a real
    e_rmsq pair of a 2 s sweep) were one bold and one not; bold = best must be readable from the
    digits shown, in every format of the table."""
    from sphere_track.report.tables import TABLES, build_table, to_csv, to_latex, to_markdown

    runs = [_run("mpc", offset_m=0.3), _run("anmpc_small", offset_m=2.0e-5), _run("vanmpc"),
            _run("anmpc_large", offset_m=0.01)]
    table = build_table(TABLES[0], runs)
    rows = {r.planner: r for r in table.rows if r.condition == ("flat", "sine", "none")}
    assert rows["anmpc_small"].values["d_m"] != rows["vanmpc"].values["d_m"]  # apart in the 5th decimal
    assert {p for p, r in rows.items() if "d_m" in r.bold} == {"anmpc_small", "vanmpc"}
    md, tex = to_markdown(table), to_latex(table)
    d_m = f"{rows['vanmpc'].values['d_m']:.4f}"
    assert md.count(f"**{d_m}**") == 2 and tex.count(rf"\textbf{{{d_m}}}") == 2
    assert to_csv(table).count(repr(rows["anmpc_small"].values["d_m"])) == 1  # the CSV keeps every digit


def test_solve_time_figure_never_hides_a_solve_over_the_budget() -> None:
    """One solve of 400 ms among 0.5 ms ones: the axis ended at ~0.6 ms, the 400 ms solve was drawn
    in the last bin below 1 ms and the 100 ms budget line (the caption's "dashed") was left out, so
    the figure showed a planner within its budget that had overrun it."""
    slow = _run("vanmpc")
    ms = slow.series.solve_ms.copy()
    ms[-1] = 400.0
    import dataclasses

    slow = dataclasses.replace(slow, series=dataclasses.replace(slow.series, solve_ms=ms))
    fig = _drawn(lambda st: F.solve_time_figure([_run("mpc"), slow], st=st), SCREEN)
    try:
        ax = fig.axes[0]
        assert ax.get_xlim()[1] > 100.0
        budget = [ln for ln in ax.get_lines() if "budget" in ln.get_label()]
        assert len(budget) == 1 and list(budget[0].get_xdata()) == [100.0, 100.0]
    finally:
        F._pyplot().close(fig)
    fast = _drawn(lambda st: F.solve_time_figure([_run("mpc")], st=st), SCREEN)
    try:  # all under the budget: the legend says where the line went
        labels = [t.get_text() for t in fast.legends[0].get_texts()]
        assert any("100 ms budget" in x and "off the axis" in x for x in labels), labels
    finally:
        F._pyplot().close(fast)


def test_runs_gathered_by_symbolic_links_are_found_once(tmp_path: Path) -> None:
    """A dir of links to the runs to compare had "no runs (run.mcap)": rglob does not enter a
    linked dir.  Now each linked run is found, a run reached twice (its dir and a link to it)
    once, and a link loop ends."""
    from sphere_track.report.collect import find_failures, find_logs

    sweep = tmp_path / "sweep"
    for name in ("0_mpc", "1_vanmpc"):
        (sweep / name).mkdir(parents=True)
        (sweep / name / "run.mcap").write_bytes(b"")
    (sweep / "1_vanmpc" / "failed.json").write_text('{"error": "boom", "type": "RuntimeError"}')
    pick = tmp_path / "pick"
    pick.mkdir()
    (pick / "a").symlink_to(sweep / "0_mpc")
    (pick / "b").symlink_to(sweep / "1_vanmpc")
    assert find_logs(pick) == [pick / "a" / "run.mcap", pick / "b" / "run.mcap"]
    assert [f.path for f in find_failures(pick)] == [pick / "b"]
    (sweep / "again").symlink_to(sweep / "0_mpc")  # the same run twice under one root
    (sweep / "0_mpc" / "loop").symlink_to(sweep)  # and a loop back to the root
    assert find_logs(sweep) == [sweep / "0_mpc" / "run.mcap", sweep / "1_vanmpc" / "run.mcap"]


def test_seed_statistics_name_each_indicators_unit_as_the_tables_do() -> None:
    """The seed statistics' header named the indicators bare (d_m, e_rmsv): pasted alone, its
    e_rmsv gave no hint that it is m/s where the paper's tables print m."""
    from sphere_track.report import seed_tables as S
    from sphere_track.report.tables import header

    runs = [_run(p, seed=s) for p in ("mpc", "vanmpc") for s in (0, 1)]
    rep = S.seed_report(runs)
    units = [h for h in header() if "(" in h and not h.startswith("paper")]
    assert S.group_header()[4:] == units
    md, page = S.to_markdown(rep), S.to_html(rep)
    assert "| e_rmsv (m/s) |" in md and "<th>e_rmsv (m/s)</th>" in page


def test_every_planner_of_a_figure_is_drawn_apart_from_the_papers() -> None:
    """A planner with no colour of its own (a paper-exact variant, a user's planner) took
    matplotlib's cycle: anmpc_small_paper came out in VAN-MPC's blue, vanmpc_paper in AN-MPC
    (Small)'s orange, a third in the start arrow's green: two legend entries, one look."""
    planners = ("mpc", "anmpc_small", "anmpc_large", "vanmpc", "mpc_oracle", "anmpc_small_paper",
                "vanmpc_paper", "pure_pursuit", "my_planner")
    runs = [_run(p, offset_m=0.01 * i) for i, p in enumerate(planners)]
    fig = _drawn(lambda st: F.distance_figure(runs[0].condition, runs, st=st), SCREEN)
    try:
        from matplotlib.colors import to_hex

        looks = {ln.get_label(): (to_hex(ln.get_color()), ln.get_linestyle())
                 for ln in fig.axes[0].get_lines() if "threshold" not in ln.get_label()}
    finally:
        F._pyplot().close(fig)
    assert len(looks) == len(planners) and len(set(looks.values())) == len(planners), looks
    ours = {c for p, c in F.COLORS.items()} | {F.START_COLOR}
    assert looks["pure_pursuit"][0] not in ours and looks["my_planner"][0] not in ours
    assert looks["vanmpc_paper"] == (F.COLORS["vanmpc"], "-.")  # its base planner's colour, dash-dotted
    assert F.planner_color("my_planner") == F.planner_color("my_planner")  # the same in every figure


def test_a_row_says_when_its_runs_had_another_uncertainty_than_its_label() -> None:
    """`uncertainty=dv02 uncertainty.xi_v=0.35` keeps the name dv02: its runs were reported as
    "Δv = 0.2v" beside the paper's 0.2v values with no ⚠ row, and the claims scored on them."""
    import dataclasses

    from sphere_track.report import claims as C
    from sphere_track.report.tables import TABLES, build_table, to_markdown

    def with_xi(r: Run, xi: float) -> Run:
        cfg = r.config_yaml.replace("uncertainty: {name: dv02}", f"uncertainty: {{name: dv02, xi_v: {xi}, dq_r: 0.0}}")
        return dataclasses.replace(r, config_yaml=cfg)

    dv02 = ("flat", "sine", "dv02")
    odd = [with_xi(_run(p, condition=dv02), 0.35) for p in ("mpc", "vanmpc")]
    (w,) = [w for w in build_table(TABLES[0], odd).warnings[dv02] if "xi_v" in w]
    assert w.startswith("Runs with uncertainty.xi_v 0.35 against the paper's 0.2")
    assert "xi_v 0.35" in to_markdown(build_table(TABLES[0], odd))
    assert any("another Δu" in c for c in C.caveats(odd))
    two = C.caveats([*odd, *[with_xi(_run(p, condition=("flat", "sine", "dv04")), 0.5) for p in ("mpc", "vanmpc")]])
    assert "(flat, 0.2v / flat, 0.4v" in " ".join(two), two  # each label has a comma: "/" between them
    paper_like = [with_xi(_run(p, condition=dv02), 0.2) for p in ("mpc", "vanmpc")]
    assert not [w for w in build_table(TABLES[0], paper_like).warnings.get(dv02, []) if "xi_v" in w]
    assert not any("another Δu" in c for c in C.caveats(paper_like))


def test_report_of_a_file_says_it_is_not_a_directory(cli, tmp_path: Path) -> None:
    """`report RUN/run.mcap` said "no such directory" of a file that is there."""
    log = tmp_path / "run.mcap"
    log.write_bytes(b"")
    code, _, err = cli("report", str(log))
    assert code == 2
    assert err.strip().splitlines() == [f"error: not a directory: {log} (give the run dir or sweep dir that holds "
                                        "the run.mcap files)"]


def test_the_papers_values_are_printed_as_the_paper_prints_them() -> None:
    """The 'paper' columns reformatted the published values in our format: 1.113 read 1.1130,
    6.5 read 6.50, 0.859049 read 0.8590, digits the paper never printed (or dropped)."""
    import csv
    import io

    from sphere_track.metrics import INDICATORS
    from sphere_track.report import published as P
    from sphere_track.report.tables import TABLES, UNITS, build_table, header, to_latex, to_markdown

    PRINTED = {(r["terrain"], r["trajectory"], r["uncertainty"], r["planner"]): {k: v for k, v in r.items() if v}
               for r in csv.DictReader(io.StringIO(P._TABLES))}  # the transcription, as typed
    seen = 0
    for spec in TABLES[:2]:
        table = build_table(spec, [])
        lines = to_markdown(table).splitlines()
        rows = [ln.strip("|").split("|") for ln in lines if ln.startswith("| ") and "paper" not in ln]
        tex = to_latex(table)
        cols = header()
        for row, cells in zip(table.rows, rows):
            want = PRINTED[(*row.condition, row.planner)]
            for k in INDICATORS:
                got = cells[cols.index(f"{k} ({UNITS[k]})") + 1].strip()  # the column after ours
                assert got == want.get(k, "—"), (row.condition, row.planner, k)
                seen += k in want
        assert "0.859049" in tex or spec.name != "table1"
    assert seen == 12 * 8 + 12 * 6
    html_row = build_table(TABLES[0], []).rows[0]
    assert html_row.paper_text("t_r") == "6.5" and html_row.paper_text("e_rmsv") == "None"


def test_solve_time_budget_is_the_runs_planner_period() -> None:
    """The budget line was 100 ms "(10 Hz)" whatever planner.dt_s the runs had: at 20 Hz a 70 ms
    solve overran a 50 ms budget and was drawn under a 100 ms line."""
    import dataclasses

    r = _run("vanmpc")
    fast = dataclasses.replace(r, config_yaml=r.config_yaml.replace("planner: {name: vanmpc}",
                                                                     "planner: {name: vanmpc, dt_s: 0.05}"),
                               series=dataclasses.replace(r.series, solve_ms=np.r_[r.series.solve_ms, 70.0]))
    fig = _drawn(lambda st: F.solve_time_figure([fast], st=st), SCREEN)
    try:
        (line,) = [ln for ln in fig.axes[0].get_lines() if "budget" in ln.get_label()]
        assert line.get_label() == "50 ms budget (20 Hz)" and list(line.get_xdata()) == [50.0, 50.0]
        assert fig.axes[0].get_xlim()[1] > 50.0  # the line on the axis, the overrun past it:
        labels = [t.get_text() for t in fig.legends[0].get_texts()]
        assert "1 step(s) over 55 ms counted in the last bin" in labels, labels
    finally:
        F._pyplot().close(fig)
    assert F.planner_periods_ms([fast]) == [50.0] and F.planner_periods_ms([_run("mpc")]) == [100.0]


def test_no_readable_runs_says_why_each_log_was_skipped(cli, tmp_path: Path) -> None:
    """Every run.mcap unreadable: the error was "no readable runs" and nothing said why (the
    skipped logs' reasons are printed after a built report only)."""
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "run.mcap").write_bytes(b"")
    code, _, err = cli("report", str(tmp_path))
    assert code == 2
    lines = err.strip().splitlines()
    assert lines[0].startswith(f"warning: skipped {tmp_path / 'a' / 'run.mcap'}: unreadable MCAP"), lines
    assert lines[-1] == f"error: no readable runs (run.mcap) under {tmp_path}"


def test_seed_statistics_say_when_seeds_repeat_one_experiment() -> None:
    """On the flat floor every seed is the same run: the paired table read "2/2 (100 %)" wins and a
    CI of width 0, as if two seeds had been two experiments, and nothing said otherwise."""
    from sphere_track.report import seed_tables as S

    copies = [_run(p, seed=s, offset_m=-0.001 if p == "vanmpc" else 0.0) for p in ("mpc", "vanmpc") for s in (0, 1)]
    rep = S.seed_report(copies)
    assert S.pair_cells(rep.pairs[0])[-1] == "2/2 (100 %)"
    assert "its seeds repeat one experiment" in S.legend(rep)
    from sphere_track.report.seed_stats import Interval, Paired

    drawn = S.SeedReport(groups=[], pairs=[Paired(("grass", "sine", "none"), "mpc", 2, Interval(2, -0.01, 0.004), 2)],
                         n_excluded=0)
    assert "repeat one experiment" not in S.legend(drawn)  # seeds that differ: no such note


def test_two_planners_of_ones_own_are_told_apart_in_every_figure(tmp_path, monkeypatch) -> None:
    """A user's planners took an extra colour by a hash of their names, 8 colours: my_pursuit and
    lab_mpc hash alike, so a report comparing them drew both in one colour (found reviewing the
    figures, session 9). A report now hands its planners the extra colours in name order."""
    import zlib

    from matplotlib.colors import to_hex

    from sphere_track.report import document as D

    n = len(F.EXTRA_COLORS)
    assert zlib.crc32(b"my_pursuit") % n == zlib.crc32(b"lab_mpc") % n  # the collision this test is about
    runs = [_run(p, offset_m=0.01 * i) for i, p in enumerate(("vanmpc", "my_pursuit", "lab_mpc"))]
    drawn: dict[str, dict] = {}

    def keep(fig, out_dir, stem, st=SCREEN):  # the figure as render_kind saves it, its lines' colours
        drawn[stem] = {ln.get_label(): to_hex(ln.get_color()) for ax in fig.axes for ln in ax.get_lines()
                       if ln.get_label() in ("my_pursuit", "lab_mpc")}
        F._pyplot().close(fig)
        return None

    monkeypatch.setattr(F, "save", keep)
    D._figures(runs, tmp_path, None)
    assert {"distance_flat_sine_none", "path_flat_sine_none"} <= set(drawn)
    for stem in ("distance_flat_sine_none", "path_flat_sine_none"):
        assert drawn[stem] == {"lab_mpc": F.EXTRA_COLORS[0], "my_pursuit": F.EXTRA_COLORS[1]}, (stem, drawn[stem])
