"""`sphere-track report` end to end on a tiny real sweep, and the indicators rebuilt from MCAP."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import run_report, save_png_only

from sphere_track.log import read_run
from sphere_track.metrics import INDICATORS
from sphere_track.report.collect import collect, frame
from sphere_track.report.published import published
from sphere_track.report.tables import PAPER_PLANNERS, TABLES

EXE = str(Path(sys.executable).with_name("sphere-track"))
ENV = {**os.environ, "SPHERE_TRACK_NO_PROGRESS": "1", "HYDRA_FULL_ERROR": "0"}
PLANNERS = ("mpc", "anmpc_small", "vanmpc")


def sphere_track(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=timeout, env=ENV)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    """Six 3 s runs (3 planners × no Δu / 0.2v) through experiment=table1, on Hydra's basic
    launcher: one process runs the six jobs in turn. These tests read the runs; the launchers
    that spread jobs over processes are tests/test_sweeps.py's, and two joblib workers here
    cost ~3 s of CPU (their imports) for no wall time saved on two cores."""
    out = tmp_path_factory.mktemp("sweep") / "s"
    res = sphere_track("run", "-m", "experiment=table1", f"planner={','.join(PLANNERS)}",
                       "uncertainty=none,dv02", "trajectory.t_end=3", f"hydra.sweep.dir={out}")
    assert res.returncode == 0, res.stderr[-2000:]
    assert len(list(out.glob("*/run.mcap"))) == 6
    # the multirun ends with its results, one row per job, and the next command
    assert f"results: {out}" in res.stderr and f"next: sphere-track report {out}" in res.stderr
    return out


@pytest.fixture
def png_figures_only(monkeypatch) -> None:
    """Figures saved as PNG only (conftest.save_png_only), for a test that reads no PDF."""
    from sphere_track.report import figures as F

    monkeypatch.setattr(F, "save", save_png_only)


def _close(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a == pytest.approx(b, rel=1e-9, abs=1e-9)  # times come back from integer nanoseconds


def test_indicators_from_mcap_equal_metrics_json(sweep: Path) -> None:
    runs = collect(sweep).runs
    assert len(runs) == 6
    for r in runs:
        m = json.loads((r.path / "metrics.json").read_text())
        for k in INDICATORS:
            assert _close(r.indicators[k], m[k]), (r.path.name, k, r.indicators[k], m[k])
        assert r.complete and r.labels["planner"] == m["planner"]
        assert r.sim_time_s == pytest.approx(m["sim_time_s"], abs=1e-6)
        row = frame([r]).iloc[0]
        assert row["planner_ms_p50"] == pytest.approx(m["planner_ms_p50"], rel=1e-6)


def _bold_cells(md: Path) -> dict[tuple[str, str], set[str]]:
    """(condition label, planner label) -> indicators in bold, from a Markdown table."""
    lines = [ln for ln in md.read_text().splitlines() if ln.startswith("| ")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    out = {}
    for ln in lines[1:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        bold = {head[i].split(" ")[0] for i, c in enumerate(cells) if c.startswith("**")}
        out[(cells[0], cells[1])] = bold
    return out


def test_report_writes_every_file_with_bold_on_the_best(paper_report: Path) -> None:
    """Read from the paper-style report the other tests read: the tables, bold cells and documents
    do not depend on the figures' style (a second report in the default screen style cost 4-5 s
    of CPU for nothing more; the screen style is test_browser's, and the CLI reports' of
    test_sweeps and test_paper_pool)."""
    out = paper_report
    for name in ("table1", "table2", "table3"):
        for ext in ("md", "tex", "csv"):
            assert (out / "tables" / f"{name}.{ext}").stat().st_size > 0
    for cond in ("flat_sine_none", "flat_sine_dv02"):
        for kind in ("path", "distance", "gamma"):
            for ext in ("png", "pdf"):
                assert (out / "figures" / f"{kind}_{cond}.{ext}").stat().st_size > 0
    assert (out / "figures" / "relerr_flat_sine_dv02.png").is_file()  # Fig. 16: only where Δu is known
    assert not (out / "figures" / "relerr_flat_sine_none.png").exists()
    assert (out / "figures" / "solve_time.pdf").is_file()
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "<img src='figures" not in html  # self-contained
    assert "git_commit" in html and "version.casadi" in html
    assert "report.md" not in html and "figures/path_flat_sine_none.png" in (out / "report.md").read_text()

    # Bold: in every condition and indicator, exactly the smallest of the paper planners' values.
    rows = list(csv.DictReader((out / "tables" / "table1.csv").open()))
    labels = {c: lab for c, lab in TABLES[0].conditions}
    bold = _bold_cells(out / "tables" / "table1.md")
    from sphere_track.report.tables import PLANNER_LABELS
    for cond in (("flat", "sine", "none"), ("flat", "sine", "dv02")):
        mine = [r for r in rows if (r["terrain"], r["trajectory"], r["uncertainty"]) == cond]
        assert {r["planner"] for r in mine if r["runs"] != "0"} == set(PLANNERS)
        for k in INDICATORS:
            nums = {r["planner"]: float(r[k]) for r in mine
                    if r["planner"] in PAPER_PLANNERS and r[k] not in ("", "None")}
            want = {p for p, v in nums.items() if v == min(nums.values())} if len(nums) >= 2 else set()
            got = {p for p in PAPER_PLANNERS if k in bold[(labels[cond], PLANNER_LABELS[p])]}
            assert got == want, (cond, k, nums)
    # Missing cells stay missing, the paper's numbers sit beside ours, None stays None.
    mpc = next(r for r in rows if r["planner"] == "anmpc_large" and r["uncertainty"] == "none")
    assert mpc["runs"] == "0" and mpc["d_m"] == "" and float(mpc["d_m_paper"]) == 0.1179
    mpc = next(r for r in rows if r["planner"] == "mpc" and r["uncertainty"] == "none")
    assert mpc["e_rmsv"] == "None" and mpc["e_rmsv_paper"] == "None"
    tex = (out / "tables" / "table1.tex").read_text()
    assert r"\textbf{" in tex and r"\toprule" in tex


def test_corrupt_mcap_is_skipped_with_one_warning(sweep: Path, tmp_path: Path, png_figures_only) -> None:
    root = tmp_path / "mixed"
    shutil.copytree(next(sweep.glob("0_*")), root / "good")
    (root / "bad").mkdir()
    (root / "bad" / "run.mcap").write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 50)
    res = run_report(str(root))
    assert res.returncode == 0, res.stderr
    warnings = [ln for ln in res.stderr.splitlines() if "warning" in ln]
    assert len(warnings) == 1 and str(root / "bad" / "run.mcap") in warnings[0]
    assert "Traceback" not in res.stderr
    assert "bad/run.mcap" in (root / "report" / "report.md").read_text()
    assert (root / "report" / "tables" / "table1.csv").is_file()


def test_bad_dir_exits_2_with_one_line(cli, tmp_path: Path) -> None:
    # in-process (the console script's own exit codes: tests/test_cli.py)
    for target in (tmp_path / "nope", tmp_path):
        code, _, err = cli("report", str(target))
        assert code == 2
        assert len([ln for ln in err.splitlines() if ln.strip()]) == 1, err


def test_sigkilled_run_is_recovered_and_reported_incomplete(tmp_path: Path, png_figures_only) -> None:
    run_dir = tmp_path / "killed"
    proc = subprocess.Popen([EXE, "run", "planner=vanmpc", "terrain=flat", "uncertainty=dv02", f"hydra.run.dir={run_dir}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    mcap = run_dir / "run.mcap"
    try:
        deadline = time.monotonic() + 60
        # a few 64 KB chunks on disk: several seconds of simulated time
        while (not mcap.exists() or mcap.stat().st_size < 150_000) and time.monotonic() < deadline:
            assert proc.poll() is None, "the run ended before it could be killed"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    log = read_run(mcap)
    assert not log.complete_file and "run" in log.metadata
    t = log.topics["/robot/pose"]["t_s"]
    assert 0.5 < t.iloc[-1] < 37.0
    assert not (run_dir / "metrics.json").exists()

    res = run_report(str(run_dir))
    assert res.returncode == 0, res.stderr
    assert "truncated" in res.stderr
    row = next(r for r in csv.DictReader((run_dir / "report" / "tables" / "table1.csv").open())
               if r["planner"] == "vanmpc" and r["uncertainty"] == "dv02")
    assert row["runs"] == "1" and row["incomplete"] == "1" and row["d_m"] not in ("", "None")
    assert "VAN-MPC (incomplete)" in (run_dir / "report" / "tables" / "table1.md").read_text()
    assert (run_dir / "report" / "figures" / "path_flat_sine_dv02.png").is_file()  # drawn from the truncated log


def test_published_values_are_the_papers() -> None:
    # spot checks against the paper's Tables I and II, one per kind of cell
    assert published(("flat", "sine", "none"), "vanmpc")["t_r"] == 4.9
    assert published(("flat", "sine", "dv04"), "anmpc_small")["d_m"] == 0.859049
    assert published(("flat", "sine", "dv02"), "mpc")["t_r"] is None
    assert published(("grass", "sine", "none"), "vanmpc")["e_rmsq"] == 0.0013
    assert "t_re" not in published(("rubber", "sine", "none"), "vanmpc")  # Table II does not report it
    assert published(("varied", "gerono", "none"), "vanmpc") == {}


# --- figures and tables for a paper -----------------------------------------------------------------

import re  # noqa: E402


def pdf_font_subtypes(pdf: Path) -> list[str]:
    """The /Subtype of every font dictionary of a PDF, read from the file itself (matplotlib writes
    its font dictionaries as plain objects, outside compressed streams)."""
    data = pdf.read_bytes()
    out = []
    for body in re.findall(rb"\d+ 0 obj\s*(<<.*?>>)\s*endobj", data, flags=re.S):
        if re.search(rb"/Type\s*/Font\b", body):
            m = re.search(rb"/Subtype\s*/(\w+)", body)
            out.append(m.group(1).decode() if m else "?")
    return out


@pytest.fixture(scope="module")
def paper_report(sweep: Path, tmp_path_factory) -> Path:
    """`sphere-track report SWEEP --style paper`, each figure laid out once: by its PDF's draw, its
    PNG drawn at those positions (figures.save)."""
    from matplotlib.layout_engine import ConstrainedLayoutEngine

    out = tmp_path_factory.mktemp("paper") / "rep"
    layouts = []
    execute = ConstrainedLayoutEngine.execute
    with pytest.MonkeyPatch.context() as m:
        m.setattr(ConstrainedLayoutEngine, "execute", lambda self, fig: layouts.append(fig) or execute(self, fig))
        res = run_report(str(sweep), "--out", str(out), "--style", "paper")
    assert res.returncode == 0, res.stderr
    figures = [p.stem for p in (out / "figures").glob("*.png")]
    assert len(layouts) == len(set(map(id, layouts))) == len(figures) > 0
    assert sorted(figures) == sorted(p.stem for p in (out / "figures").glob("*.pdf"))
    return out


def test_paper_style_pdfs_embed_only_truetype_fonts(paper_report: Path) -> None:
    pdfs = sorted((paper_report / "figures").glob("*.pdf"))
    assert len(pdfs) >= 7
    for pdf in pdfs:  # Γ_v, Δv̂ and the en-dash are mathtext/unicode: none may fall back to Type 3
        subtypes = pdf_font_subtypes(pdf)
        assert subtypes and not ({"Type3", "Type1"} & set(subtypes)), (pdf.name, subtypes)
        assert set(subtypes) <= {"Type0", "CIDFontType2", "TrueType"}, (pdf.name, subtypes)
    pdffonts = shutil.which("pdffonts")
    if pdffonts is None:
        if os.environ.get("CI") == "true":
            pytest.fail("pdffonts (poppler-utils) is not installed; .ci/run installs it")
        return
    for pdf in pdfs:
        rows = subprocess.run([pdffonts, str(pdf)], capture_output=True, text=True, timeout=30).stdout.splitlines()[2:]
        kinds = {" ".join(r.split()[1:3]) for r in rows}
        assert rows and kinds <= {"CID TrueType", "TrueType"}, (pdf.name, rows)


def test_paper_style_sizes_are_ieee_column_widths(paper_report: Path) -> None:
    from sphere_track.report.style import PAPER

    def width_in(png: Path) -> float:
        import struct

        return struct.unpack(">I", png.read_bytes()[16:20])[0] / PAPER.png_dpi

    figs = paper_report / "figures"
    assert width_in(figs / "distance_flat_sine_dv02.png") == pytest.approx(3.5, abs=0.01)
    assert width_in(figs / "path_flat_sine_dv02.png") == pytest.approx(7.16, abs=0.01)
    # no baked titles: the captions are in the documents
    md = (paper_report / "report.md").read_text()
    assert "*Real path of each planner against the reference" in md and "start pose and heading" in md
    assert "<figcaption>Distance to the reference over time" in (paper_report / "report.html").read_text()


def test_bad_style_is_one_line(cli, sweep: Path) -> None:
    code, _, err = cli("report", str(sweep), "--style", "poster")
    assert code == 2 and "unknown --style 'poster'" in err and "Traceback" not in err


def test_tables_units_footnote_warnings_and_booktabs(paper_report: Path) -> None:
    md = (paper_report / "tables" / "table1.md").read_text()
    assert "e_rmsv (m/s)" in md and "e_rmsq (rad)" in md and "e_rmser (–)" in md
    assert "¹ Units:" in md and "the paper's tables label all three (m)" in md
    # three of the paper's four planners ran: the bold is "best of the planners present"
    assert "the paper's planners present (MPC, AN-MPC (Small), VAN-MPC)" in md and "paper's four" not in md
    assert "Runs of 3 s against the paper's 37.7 s" in md  # shortened runs are flagged
    assert "## Seed statistics" not in (paper_report / "report.md").read_text()  # one seed: no section
    tex = (paper_report / "tables" / "table1.tex").read_text()
    assert r"\usepackage{booktabs}" in tex.splitlines()[1] and r"\multicolumn{19}{l}" in tex


def test_runs_table_is_in_natural_order() -> None:
    from sphere_track.report.tables import natural_key

    names = ["10_vanmpc", "2_mpc", "1_mpc", "11_a"]
    assert sorted(names, key=natural_key) == ["1_mpc", "2_mpc", "10_vanmpc", "11_a"]


def test_settings_warnings_name_duration_and_seed_counts() -> None:
    from sphere_track.report.tables import Row, settings_warnings

    class R:  # the one thing settings_warnings reads of a run
        def __init__(self, t_end: float) -> None:
            self.config_yaml = f"trajectory: {{name: sine, t_end: {t_end}}}\n"

    def row(planner: str, n: int) -> Row:
        return Row(("flat", "sine", "none"), "x", planner, {}, {}, n, 0)

    full = 12 * 3.141592653589793
    assert settings_warnings(("flat", "sine", "none"), [R(full)], [row("mpc", 1), row("vanmpc", 1)], True) == []
    (w,) = settings_warnings(("flat", "sine", "none"), [R(10.0)], [row("mpc", 1)], True)
    assert w.startswith("Runs of 10 s against the paper's 37.7 s")
    (w,) = settings_warnings(("flat", "sine", "none"), [R(full)], [row("mpc", 3), row("vanmpc", 3)], True)
    assert "Means over seeds (MPC 3, VAN-MPC 3)" in w
    (w,) = settings_warnings(("varied", "gerono", "none"), [R(32 * 3.141592653589793)],
                             [row("mpc", 2), row("vanmpc", 1)], False)
    assert w == "Seed counts differ between planners (MPC 2, VAN-MPC 1)."


def test_multirun_results_table_has_a_row_per_job(tmp_path: Path) -> None:
    from rich.console import Console

    from sphere_track.cli.sweep import print_results

    for name, metrics in (("10_vanmpc_flat_sine_none_s0", {"planner": "vanmpc", "terrain": "flat", "trajectory": "sine",
                                                            "uncertainty": "none", "seed": 0, "t_r": 4.91, "d_m": 0.1154,
                                                            "d_mr": 0.064, "d_fp": 0.6699, "planner_ms_p50": 17.25,
                                                            "complete": True}),
                          ("2_mpc_flat_sine_none_s0", {"planner": "mpc", "terrain": "flat", "trajectory": "sine",
                                                       "uncertainty": "none", "seed": 0, "t_r": None, "d_m": 0.8425,
                                                       "d_mr": None, "d_fp": 1.113, "planner_ms_p50": 12.0,
                                                       "complete": False}),
                          ("3_mpc_grass_sine_none_s0", None)):
        d = tmp_path / name
        (d / ".hydra").mkdir(parents=True)
        if metrics is None:
            (d / "failed.json").write_text('{"error": "boom", "type": "RuntimeError"}')
        else:
            (d / "metrics.json").write_text(json.dumps(metrics))
    import io

    console = Console(file=io.StringIO(), width=80)  # as in a log file: not a terminal
    print_results(tmp_path, console)
    text = console.file.getvalue()
    lines = [ln for ln in text.splitlines() if ln.startswith("│")]
    assert [ln.split("│")[1].strip() for ln in lines] == ["2", "3", "10"]  # natural order
    assert "0.8425" in lines[0] and "None" in lines[0] and "incomplete" in lines[0]
    assert "failed" in lines[1]
    assert "4.91" in lines[2] and "0.1154" in lines[2] and "complete" in lines[2]
    assert text.rstrip().endswith(f"next: sphere-track report {tmp_path}")


def _pdffonts(pdf: Path) -> list[str]:
    exe = shutil.which("pdffonts")
    if exe is None:
        if os.environ.get("CI") == "true":
            pytest.fail("pdffonts (poppler-utils) is not installed; .ci/run installs it")
        return []
    return subprocess.run([exe, str(pdf)], capture_output=True, text=True, timeout=30).stdout.splitlines()


def test_pdf_font_subsets_are_matplotlibs_own(sweep: Path, tmp_path: Path, monkeypatch) -> None:
    """report.pdf_fonts (each figure's TrueType subset made from a font cut down once, the same
    subset reused, both kept on disk for the next process) writes the PDFs matplotlib's own
    subsetting writes, byte for byte, also when every subset is read from the disk.

    Two of the paper style's figures, PDF only (the PNG does not embed fonts): Fig. 16's relative
    error (mathtext: a wide accent over Δ, the en-dash) and VAN-MPC's Γ (Greek subscripts), the
    report's widest glyph sets, over mathtext's faces besides the text's (DejaVu Sans Oblique and
    Display, STIX's size-3 symbols for the wide accent); in our pass Γ again, whose subsets must
    be reused.  The figures the report also draws (path, distance, solve time) use a subset of
    these glyphs and faces, so rendering them as well (as this test once did, 18 s for the two
    styles) proves nothing more about the subsetting; every figure's fonts are checked in the
    paper-style report by test_paper_style_pdfs_embed_only_truetype_fonts.  One style: the
    subsetting sees fonts and glyph ids, never sizes, and the screen style draws the same
    labels in the same faces (this test ran in both, 3.8 s of CPU each, for no other path)."""
    import contextlib

    from sphere_track.report import figures as F
    from sphere_track.report import pdf_fonts
    from sphere_track.report.style import PAPER as st

    monkeypatch.setenv("SOURCE_DATE_EPOCH", "0")  # the PDFs' creation date, the one thing that would differ
    runs = collect(sweep).runs
    cond = next(r.condition for r in runs if r.labels["uncertainty"] == "dv02")
    rs = F.one_per_planner([r for r in runs if r.condition == cond])
    plt = F._pyplot()

    def pdf(kind: str, out: Path, stem: str) -> None:
        """F.render's drawing and PDF saving, without its PNG."""
        out.mkdir(parents=True, exist_ok=True)
        with plt.rc_context(st.rc):
            fig = F.DRAW[kind](cond, rs, st=st)
            assert fig is not None, kind
            with pdf_fonts.subsets_from_a_smaller_font():
                fig.savefig(out / f"{stem}.pdf")
            plt.close(fig)

    def render_all(out: Path) -> int:
        for kind in ("relerr", "gamma"):
            pdf(kind, out, kind)
        return len(pdf_fonts._DONE)

    from matplotlib.backends import _backend_pdf_ps

    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(tmp_path / "cache"))  # an empty on-disk cache
    monkeypatch.setattr(pdf_fonts, "_SMALL", {})
    monkeypatch.setattr(pdf_fonts, "_DONE", {})
    made = render_all(tmp_path / "ours")
    assert made >= 3 and any(v is not None for v in pdf_fonts._SMALL.values())  # the cut-down font was used
    pdf("gamma", tmp_path / "ours", "gamma_again")  # the same glyphs: the subsets made are reused
    assert len(pdf_fonts._DONE) == made
    stored = sorted((tmp_path / "cache" / "fonts").glob("subset-*.bin"))
    assert len(stored) >= made + 1  # each subset and the cut-down font, kept for the next process
    with monkeypatch.context() as m:  # another process: nothing in memory, no subsetting at all
        m.setattr(pdf_fonts, "_SMALL", {})
        m.setattr(pdf_fonts, "_DONE", {})

        def no_subsetting(*a, **k):
            raise AssertionError("subset again although the disk holds it")

        m.setattr(_backend_pdf_ps, "get_glyphs_subset", no_subsetting)
        render_all(tmp_path / "from_disk")
    with monkeypatch.context() as m:  # matplotlib's own subsetting
        m.setattr(pdf_fonts, "subsets_from_a_smaller_font", contextlib.nullcontext)
        render_all(tmp_path / "theirs")
    ours = sorted((tmp_path / "ours").glob("*.pdf"))
    assert [p.name for p in ours] == ["gamma.pdf", "gamma_again.pdf", "relerr.pdf"]
    assert ours[0].read_bytes() == ours[1].read_bytes()  # a reused subset embeds what a made one does
    for a in (ours[0], ours[2]):
        d, b = tmp_path / "from_disk" / a.name, tmp_path / "theirs" / a.name
        assert a.read_bytes() == d.read_bytes() == b.read_bytes(), a.name
        assert _pdffonts(a) == _pdffonts(b)

    assert not getattr(_backend_pdf_ps.get_glyphs_subset, "_sphere_track", False)  # put back after saving


def test_collect_takes_logs_read_already_only_for_the_same_file(sweep: Path) -> None:
    """`paper`'s jobs read their logs right after their runs (collect's ``preread``): a reading is
    used for the very file it was made from, and a file changed since is read again."""
    from sphere_track.report.collect import find_logs, preread_entry

    logs = find_logs(sweep)
    plain = collect(sweep)
    pre = dict(preread_entry(m) for m in logs)
    same = collect(sweep, preread=pre)
    assert [r.path for r in same.runs] == [r.path for r in plain.runs] == [m.parent for m in logs]
    assert [r.indicators for r in same.runs] == [r.indicators for r in plain.runs]
    used, changed = (str(m.resolve()) for m in logs[:2])
    pre[used] = (*pre[used][:2], (None, None, "the reading given"))           # same file: taken as given
    pre[changed] = (pre[changed][0] + 1, pre[changed][1], (None, None, "stale"))  # another size: read again
    got = collect(sweep, preread=pre)
    assert [(p.parent, why) for p, why in got.skipped] == [(logs[0].parent, "the reading given")]
    assert len(got.runs) == len(logs) - 1 and logs[1].parent in {r.path for r in got.runs}


def test_latex_cells_escape_every_special_character_a_name_may_hold():
    """A user's planner or condition name goes into the .tex tables as text: each of LaTeX's ten
    special characters comes out as its escape (before, ~ ^ and \\ went through as they were: a
    non-breaking space, a superscript, a command)."""
    from sphere_track.report.tables import _tex

    assert _tex(r"a&b%c$d#e_f{g}h~i^j\k") == (
        r"a\&b\%c\$d\#e\_f\{g\}h\textasciitilde{}i\textasciicircum{}j\textbackslash{}k")
