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
    """Six 3 s runs (3 planners × no Δu / 0.2v) through experiment=table1, 2 local processes."""
    out = tmp_path_factory.mktemp("sweep") / "s"
    res = sphere_track("run", "-m", "experiment=table1", f"planner={','.join(PLANNERS)}",
                       "uncertainty=none,dv02", "trajectory.t_end=3", f"hydra.sweep.dir={out}",
                       "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    assert res.returncode == 0, res.stderr[-2000:]
    assert len(list(out.glob("*/run.mcap"))) == 6
    return out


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


def test_report_writes_every_file_with_bold_on_the_best(sweep: Path, tmp_path: Path) -> None:
    out = tmp_path / "rep"
    res = sphere_track("report", str(sweep), "--out", str(out))
    assert res.returncode == 0, res.stderr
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


def test_corrupt_mcap_is_skipped_with_one_warning(sweep: Path, tmp_path: Path) -> None:
    root = tmp_path / "mixed"
    shutil.copytree(next(sweep.glob("0_*")), root / "good")
    (root / "bad").mkdir()
    (root / "bad" / "run.mcap").write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 50)
    res = sphere_track("report", str(root))
    assert res.returncode == 0, res.stderr
    warnings = [ln for ln in res.stderr.splitlines() if "warning" in ln]
    assert len(warnings) == 1 and str(root / "bad" / "run.mcap") in warnings[0]
    assert "Traceback" not in res.stderr
    assert "bad/run.mcap" in (root / "report" / "report.md").read_text()
    assert (root / "report" / "tables" / "table1.csv").is_file()


def test_bad_dir_exits_2_with_one_line(tmp_path: Path) -> None:
    for target in (tmp_path / "nope", tmp_path):
        res = sphere_track("report", str(target))
        assert res.returncode == 2
        assert len([ln for ln in res.stderr.splitlines() if ln.strip()]) == 1, res.stderr


def test_sigkilled_run_is_recovered_and_reported_incomplete(tmp_path: Path) -> None:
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

    res = sphere_track("report", str(run_dir))
    assert res.returncode == 0, res.stderr
    assert "truncated" in res.stderr
    row = next(r for r in csv.DictReader((run_dir / "report" / "tables" / "table1.csv").open())
               if r["planner"] == "vanmpc" and r["uncertainty"] == "dv02")
    assert row["runs"] == "1" and row["incomplete"] == "1" and row["d_m"] not in ("", "None")
    assert "VAN-MPC (incomplete)" in (run_dir / "report" / "tables" / "table1.md").read_text()


def test_published_values_are_the_papers() -> None:
    # spot checks against the paper's Tables I and II, one per kind of cell
    assert published(("flat", "sine", "none"), "vanmpc")["t_r"] == 4.9
    assert published(("flat", "sine", "dv04"), "anmpc_small")["d_m"] == 0.859049
    assert published(("flat", "sine", "dv02"), "mpc")["t_r"] is None
    assert published(("grass", "sine", "none"), "vanmpc")["e_rmsq"] == 0.0013
    assert "t_re" not in published(("rubber", "sine", "none"), "vanmpc")  # Table II does not report it
    assert published(("varied", "gerono", "none"), "vanmpc") == {}
