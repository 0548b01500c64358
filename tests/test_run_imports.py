"""A run imports what it uses: every SLURM task, joblib job, pool worker and CLI test pays a run
process's start. A run without a log imports no MCAP writer (mcap, zstandard, orjson and our
columns, ~25 ms), an MPC run no adaptive planner, and no run imports importlib.metadata (~15 ms
with the email package it pulls in) to record the versions of what it ran."""

from __future__ import annotations

import json
import subprocess
import sys

from conftest import ENV, run_cli

WATCHED = ("mcap", "zstandard", "orjson", "sphere_track.log", "importlib.metadata", "email",
           "sphere_track.planners.adaptive", "rich")


def _run_imports(run_dir, *overrides: str) -> list[str]:
    """The watched modules a fresh `sphere-track run` process holds once the run is done, with the
    config cache warm (the run's composed and checked config found on disk, as from a sweep's
    second job on: a cold check builds the pydantic schema, and pydantic imports importlib.metadata)."""
    args = ["run", *overrides, "trajectory.t_end=0.2", "progress=false"]
    code, _, err = run_cli(*args, f"hydra.run.dir={run_dir.with_name('warm')}")
    assert code == 0, err
    code = ("import json, sys\n"
            "from sphere_track.cli.main import main\n"
            "try:\n    main(sys.argv[1:])\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
            f"watched = {WATCHED!r}\n"
            "print('LOADED', json.dumps([w for w in watched if any(m == w or m.startswith(w + '.') for m in sys.modules)]),"
            " file=sys.stderr)\n")
    res = subprocess.run([sys.executable, "-c", code, *args, f"hydra.run.dir={run_dir}"],
                         capture_output=True, text=True, timeout=180, env=ENV)
    assert res.returncode == 0, res.stderr
    assert (run_dir / "metrics.json").exists()
    return json.loads(res.stderr.rsplit("LOADED", 1)[1])


def test_an_mpc_run_without_a_log_imports_no_writer_no_adaptive_planner_no_metadata(tmp_path):
    loaded = _run_imports(tmp_path / "run", "planner=mpc", "terrain=flat", "log_mcap=false")
    assert loaded == [], loaded
    assert not (tmp_path / "run" / "run.mcap").exists()


def test_a_logged_run_records_its_versions_without_the_metadata_lookup(tmp_path):
    from mcap.reader import make_reader

    from sphere_track.cli import task

    loaded = _run_imports(tmp_path / "run", "planner=vanmpc")  # the default, logged
    # what it needs, it has: the writer's stack and the adaptive planner (so the check above can fail)
    assert {"mcap", "zstandard", "orjson", "sphere_track.log", "sphere_track.planners.adaptive"} <= set(loaded)
    assert not {"importlib.metadata", "email", "rich"} & set(loaded), loaded
    with open(tmp_path / "run" / "run.mcap", "rb") as f:
        run_meta = next(m for m in make_reader(f).iter_metadata() if m.name == "run").metadata
    assert {k.removeprefix("version."): v for k, v in run_meta.items() if k.startswith("version.")} == task._versions.__wrapped__()  # not the cache: a test may have changed it
