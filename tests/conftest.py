"""Shared helpers: the CLI in-process (Typer's runner), a real subprocess where the process is the
point, and a guard that fails a test if anything heavy is built."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from sphere_track.cache import file_lock

# No test but tests/test_compiled.py is about compiling (the compiled and interpreted paths give the
# same numbers: that module proves it, with `wait`, in the cache every run uses). Elsewhere a cache
# miss would start a detached gcc (~20 s of CPU per planner solver) that the suite never waits for:
# on a fresh clone with an empty cache, a dozen of them fight the tests for the machine's 2 cores.
# Set here, before any test module builds its ENV from os.environ, so the console script and the
# sweeps' workers inherit it; `SPHERE_TRACK_COMPILE=background make test` runs the suite compiled.
os.environ.setdefault("SPHERE_TRACK_COMPILE", "off")

REPO = Path(__file__).resolve().parents[1]
EXE = str(Path(sys.executable).with_name("sphere-track"))
ENV = {**os.environ, "SPHERE_TRACK_NO_PROGRESS": "1", "HYDRA_FULL_ERROR": "0"}


def run_cli(*args: str) -> tuple[int, str, str]:
    """The command line in this process (Typer's runner): (exit code, stdout, stderr). For module
    fixtures; tests take the ``cli`` fixture."""
    from typer.testing import CliRunner

    from sphere_track.cli.main import app

    res = CliRunner(env={"SPHERE_TRACK_NO_PROGRESS": "1"}).invoke(app, list(args))
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        raise res.exception
    return res.exit_code, res.stdout, res.stderr


def run_report(*args: str) -> subprocess.CompletedProcess:
    """`sphere-track report ARGS` in this process, as a CompletedProcess: the report is pure
    computation, and a process of its own would pay ~3 s of imports for each call. The script's
    exit codes and one-line errors are tested from a real process in tests/test_cli.py."""
    code, out, err = run_cli("report", *args)
    return subprocess.CompletedProcess(["sphere-track", "report", *args], code, out, err)


@pytest.fixture
def cli():
    """``cli(*args)`` runs the command line in this process; returns (exit code, stdout, stderr)."""
    return run_cli


def sphere_track(*args: str, timeout: float = 240.0, cwd: Path | None = None, env: dict | None = None):
    """The installed console script in a real process (for signals, exit codes, fresh imports)."""
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=timeout,
                          env=env or ENV, cwd=cwd)


def interrupt_once_started(args: list[str], started, sig, *, start_timeout: float = 120.0,
                           settle_s: float = 0.5, exit_timeout: float = 90.0) -> tuple[int, str]:
    """Run the console script with ``args``, wait until ``started()`` holds (e.g. a run.mcap
    exists), let it run ``settle_s`` more, send ``sig`` and wait for it to exit: (exit code,
    stderr). The process is killed if anything goes wrong, so a test never leaves it behind."""
    import time

    proc = subprocess.Popen([EXE, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        deadline = time.monotonic() + start_timeout
        while not started() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert started(), "the command never got going"
        time.sleep(settle_s)
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=exit_timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, stderr


@pytest.fixture
def nothing_heavy(monkeypatch):
    """Fail the test if an NLP, the Euler–Lagrange model, a plant or a run's components get built."""
    from sphere_track import experiment
    from sphere_track.model import dynamics
    from sphere_track.planners import mpc
    from sphere_track.plant import plant

    def boom(what):
        def _raise(*a, **k):
            raise AssertionError(f"{what} was built during validation")
        return _raise

    monkeypatch.setattr(experiment, "build", boom("a run's components"))
    monkeypatch.setattr(dynamics.EulerLagrangeModel, "__init__", boom("the Euler-Lagrange model"))
    monkeypatch.setattr(mpc.MPCPlanner, "__init__", boom("an MPC planner"))
    monkeypatch.setattr(plant.SpherePlant, "__init__", boom("the plant"))


def plain_config(*overrides: str) -> dict:
    """The composed config of these overrides as plain data (what sphere_track.schema checks)."""
    from sphere_track.compose import compose, to_plain

    return to_plain(compose(list(overrides)))


def schema_error(plain: dict) -> str:
    """The one-line ConfigError the schema raises for ``plain`` (fails if it raises none)."""
    from sphere_track.schema import ConfigError, check

    with pytest.raises(ConfigError) as err:
        check(plain)
    text = str(err.value)
    assert "\n" not in text
    return text


def built_once(tmp_path_factory, name: str, build) -> tuple[Path, dict]:
    """``build(dir)`` once per session, whichever xdist worker asks first; the others wait for it
    and get the same dir: (dir, the JSON-able value build returned). For a costly artefact that
    tests of several modules read and never change. A build that raises is retried by the next
    asker (and fails its test the same way)."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # each worker's basetemp is <session basetemp>/popen-gwN
    out, done = root / f"shared-{name}", root / f"shared-{name}.json"
    with file_lock(root / f"shared-{name}.lock"):
        if not done.is_file():
            shutil.rmtree(out, ignore_errors=True)
            out.mkdir()
            done.write_text(json.dumps(build(out)))
        return out, json.loads(done.read_text())


GRID_2x2 = ["planner=mpc,vanmpc", "seed=0,1", "trajectory.t_end=3"]  # local_grid's, and test_slurm's


@pytest.fixture(scope="session")
def local_grid(tmp_path_factory) -> tuple[Path, dict]:
    """planner mpc, vanmpc × seed 0, 1 (3 s runs, grass) through the joblib launcher on two
    processes: (its sweep dir, {"returncode", "stderr"}). test_sweeps checks the sweep itself,
    test_slurm compares the cluster's runs of the same grid with it."""
    def build(d: Path) -> dict:
        res = sphere_track("run", "--jobs", "2", *GRID_2x2, f"hydra.sweep.dir={d / 's'}")
        return {"returncode": res.returncode, "stderr": res.stderr}

    d, info = built_once(tmp_path_factory, "local_grid", build)
    return d / "s", info


# --- running on several workers (pytest-xdist, `make test`: -n N --dist loadgroup) -------------

# Module-scoped fixtures that cost seconds (a sweep, a run, a wheel, a built model), and the
# fixtures that depend on them: the tests using one go to one worker, so it is built once, not
# once per worker that happens to draw one of its tests. Two of them are also state the tests
# change in file order (test_sweeps' failed_sweep and test_paper_pool's varied: the failure is
# checked before `--resume` mends it), which one worker keeps. Every other test is free to go to
# any worker. A cheap module fixture (test_slurm's `cluster` check) is not listed: it would chain
# the cluster tests, wall-clock waits mostly, on one worker.
SHARED_FIXTURES = {
    "test_report.py": {"sweep", "paper_report"},
    "test_sweeps.py": {"grid", "failed_sweep"},
    "test_paper_pool.py": {"varied"},
    "test_compiled.py": {"runs", "failed_qp"},
    "test_slurm.py": {"slurm_grid"},
    "test_closed_loop.py": {"mpc_dv02"},
    "test_controllers.py": {"controllers"},
    "test_dynamics.py": {"model"},
    "test_log.py": {"real_run"},
    "test_log_columns.py": {"two_runs"},
    "test_layout.py": {"real_run"},
    "test_packaging.py": {"wheel"},
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        module = item.path.name
        used = sorted(SHARED_FIXTURES.get(module, set()) & set(item.fixturenames))
        if used:
            # one group per module: a test using two of its fixtures joins both to one worker
            item.add_marker(pytest.mark.xdist_group(f"{module}:shared"))
