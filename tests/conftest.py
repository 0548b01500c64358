"""Shared helpers: the CLI in-process (Typer's runner), a real subprocess where the process is the
point, and a guard that fails a test if anything heavy is built."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
EXE = str(Path(sys.executable).with_name("sphere-track"))
ENV = {**os.environ, "SPHERE_TRACK_NO_PROGRESS": "1", "HYDRA_FULL_ERROR": "0"}


@pytest.fixture
def cli():
    """``cli(*args)`` runs the command line in this process; returns (exit code, stdout, stderr)."""
    from typer.testing import CliRunner

    from sphere_track.cli.main import app

    def invoke(*args: str):
        res = CliRunner(env={"SPHERE_TRACK_NO_PROGRESS": "1"}).invoke(app, list(args))
        if res.exception is not None and not isinstance(res.exception, SystemExit):
            raise res.exception
        return res.exit_code, res.stdout, res.stderr

    return invoke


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
