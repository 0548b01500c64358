"""Shared helpers: the CLI in-process (Typer's runner), a real subprocess where the process is the
point, and a guard that fails a test if anything heavy is built."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import subprocess
import sys
import threading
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


# Ports for a peer that is not listening yet (an emulator streams to the port a run will bind
# later): bind(0)-and-close hands out a kernel ephemeral port that nobody holds, so another test
# may get the same one meanwhile and the two streams cross. These come from below the kernel's
# ephemeral range (32768-60999 here), 1000 per xdist worker, never the same twice in a session.
_PORT_BASE, _PORTS_PER_WORKER = 20000, 1000
_ports_given = 0


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A loopback port of ``kind`` that is free now and that no other test of this session gets."""
    global _ports_given
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    base = _PORT_BASE + _PORTS_PER_WORKER * (int(worker[2:]) if worker[2:].isdigit() else 0)
    while _ports_given < _PORTS_PER_WORKER:
        port = base + _ports_given
        _ports_given += 1
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:  # held by something outside the suite: the next one
                continue
            return port
    raise RuntimeError(f"no free port left in {base}..{base + _PORTS_PER_WORKER - 1}")


def run_cli(*args: str) -> tuple[int, str, str]:
    """The command line in this process (Typer's runner): (exit code, stdout, stderr). For module
    fixtures; tests take the ``cli`` fixture."""
    from typer.testing import CliRunner

    from sphere_track.cli.main import app

    res = CliRunner(env={"SPHERE_TRACK_NO_PROGRESS": "1"}).invoke(app, list(args))
    _drop_closed_handlers()
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        raise res.exception
    return res.exit_code, res.stdout, res.stderr


def _drop_closed_handlers() -> None:
    """A command that ran Hydra's job in this process left its logging handlers writing to the
    runner's captured streams, closed once it returned: every later log line of the worker then
    printed "--- Logging error --- ValueError: I/O operation on closed file" (~30 in a suite)."""
    import logging

    for name in [None, *logging.root.manager.loggerDict]:
        logger = logging.getLogger(name)
        for h in list(getattr(logger, "handlers", [])):
            if isinstance(h, logging.StreamHandler) and getattr(h.stream, "closed", False):
                logger.removeHandler(h)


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


_PLAIN: dict[tuple[str, ...], dict] = {}  # per worker: plain_config's composes


def plain_config(*overrides: str) -> dict:
    """The composed config of these overrides as plain data (what sphere_track.schema checks):
    Hydra's compose of the packaged configs, made once per worker for each override list (~0.15 s
    each), and a copy each call, which the test may change."""
    import copy

    from sphere_track.compose import compose, to_plain

    if overrides not in _PLAIN:
        _PLAIN[overrides] = to_plain(compose(list(overrides)))
    return copy.deepcopy(_PLAIN[overrides])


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


# --- the tutorial's sweep: the suite's one joblib grid ------------------------------------------

TUTORIAL = REPO / "docs" / "tutorial-own-planner.md"


def tutorial_parts() -> tuple[dict[str, str], list[str]]:
    """The tutorial's files (a ``File: NAME`` line, then a fenced block) and its Run: commands."""
    import re

    text = TUTORIAL.read_text()
    files = dict(re.findall(r"^File: (\S+)\n```[a-z]*\n(.*?)^```", text, flags=re.M | re.S))
    run = re.search(r"^Run:\n```[a-z]*\n(.*?)^```", text, flags=re.M | re.S)
    return files, [line for line in run.group(1).splitlines() if line.strip()]


def tutorial_grid() -> list[str]:
    """The tutorial's sweep restricted to the paper's planners in it (mpc, vanmpc): the overrides
    test_slurm runs on the cluster to compare with the tutorial's runs. Fails with a message when
    the tutorial's sweep no longer holds what the tests that read it rely on."""
    _, commands = tutorial_parts()
    words = dict(w.split("=", 1) for w in commands[0].split() if "=" in w and not w.startswith("PYTHONPATH"))
    assert words.get("planner", "").split(",")[:2] == ["mpc", "vanmpc"] and words.get("seed") == "0,1" \
        and "terrain" in words and "trajectory.t_end" in words and "--jobs 2" in commands[0], (
        f"tests/conftest.py's tutorial_sweep reads {TUTORIAL.name}'s sweep as a joblib grid of "
        f"planner=mpc,vanmpc,... x seed=0,1 with a terrain and a t_end: update it with the tutorial ({commands[0]})")
    return ["planner=mpc,vanmpc", "seed=0,1", f"terrain={words['terrain']}", f"trajectory.t_end={words['trajectory.t_end']}"]


@pytest.fixture(scope="session")
def tutorial_sweep(tmp_path_factory) -> tuple[Path, dict]:
    """The tutorial's files written to a dir outside the repository and its Run: commands run
    there by bash, in order (a sweep of mpc, vanmpc and the user's my_pursuit × seeds 0, 1 on two
    joblib processes, then its report), once per session: (that dir, {"commands": [{"cmd",
    "returncode", "stderr"}, ...]}). test_extension checks the tutorial's outcome, test_sweeps
    reads the sweep as its joblib grid and the report's seed statistics, test_slurm compares the
    cluster's runs of the same grid (``tutorial_grid``) with it: one sweep and one report where
    there were two of each (~13 s of CPU)."""
    def build(d: Path) -> dict:
        files, commands = tutorial_parts()
        for name, body in files.items():
            (d / name).parent.mkdir(parents=True, exist_ok=True)
            (d / name).write_text(body)
        env = {**ENV, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
        done = []
        for cmd in commands:
            res = subprocess.run(["bash", "-c", cmd], cwd=d, env=env, capture_output=True, text=True, timeout=400)
            done.append({"cmd": cmd, "returncode": res.returncode, "stderr": res.stderr})
            if res.returncode != 0:
                break
        return {"commands": done}

    return built_once(tmp_path_factory, "tutorial", build)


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
    "test_results_review.py": {"two_sweeps", "planners_apart"},
}


# The modules whose tests hold the suite's longest chains (a shared fixture and the tests after it
# on one worker, or runs that wait on the wall clock: the SLURM queue, emulator runs, Ctrl-C),
# handed out first, longest first: a worker that draws one at the end keeps the others waiting.
# Every other module keeps its place after them. Rough wall seconds of each chain on 3 workers.
FIRST = ["test_slurm.py",        # ~90: the cluster's queue, 2 CPUs for every job
         "test_compiled.py",     # ~30 on a warm cache; on an empty one it compiles two solvers first
         "test_paper_pool.py",   # ~60: `varied`, then its report, --resume, Ctrl-C
         "test_sweeps.py",       # ~50: the tutorial's sweep (others wait for it), the failed sweep
         "test_extension.py",    # the tutorial's test: waits for that sweep
         "test_report.py",       # ~40: the 6-run sweep, then its full report and two PNG-only ones
         "test_bench.py", "test_robot.py", "test_robot_auth.py", "test_live.py"]


# The modules whose tests are end to end: real SLURM jobs under slurmd, Chromium, robot links in
# real time, the pool's and the launchers' sweeps, the installed wheel, `bench`. Marked ``e2e``:
# `make test` runs them with the rest; `make test-fast` (``-m "not e2e"``) is the quick loop
# while changing code, not a replacement for it (tests/README.md).
E2E = {"test_slurm.py", "test_browser.py", "test_robot.py", "test_robot_auth.py", "test_link_review.py",
       "test_live.py", "test_packaging.py", "test_paper_pool.py", "test_sweeps.py", "test_bench.py"}


def pytest_configure(config):
    config.addinivalue_line("markers", "e2e: an end-to-end test (conftest.E2E); `make test-fast` leaves them out")
    missing = sorted(m for m in E2E if not (Path(__file__).parent / m).is_file())
    if missing:  # a renamed module would fall into the quick loop unnoticed
        raise pytest.UsageError(f"conftest.E2E names modules that are not in tests/: {', '.join(missing)}")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(FIRST)))  # stable: file order within
    for item in items:
        module = item.path.name
        if module in E2E:
            item.add_marker(pytest.mark.e2e)
        used = sorted(SHARED_FIXTURES.get(module, set()) & set(item.fixturenames))
        if used:
            # one group per module: a test using two of its fixtures joins both to one worker
            item.add_marker(pytest.mark.xdist_group(f"{module}:shared"))


# --- CPU per test (`pytest --cpu-log DIR`): the honest measure on a machine others share ---------

def pytest_addoption(parser):
    parser.addoption("--cpu-log", metavar="DIR", default=None,
                     help="append each test's CPU seconds (setup, call and teardown: this process and the "
                          "child processes it waited for) and wall seconds to DIR/<worker>.tsv (tests/README.md)")


def _cpu_s() -> float:
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    out = item.config.getoption("--cpu-log")
    if not out:
        yield
        return
    import time

    t = (_cpu_s(), time.monotonic())
    yield
    c, w = _cpu_s() - t[0], time.monotonic() - t[1]
    Path(out).mkdir(parents=True, exist_ok=True)
    with open(Path(out) / f"{os.environ.get('PYTEST_XDIST_WORKER', 'main')}.tsv", "a") as f:
        f.write(f"{item.nodeid}\t{c:.2f}\t{w:.2f}\n")


# --- the robot link's tests: an emulated bridge over the simulated plant -----------------------

class RecordingPlant:
    """The simulated plant, recording every torque the bridge applies and every pose reset
    (test_robot_auth, test_link_review)."""

    def __init__(self, plant) -> None:
        self.plant, self.taus, self.resets = plant, [], []

    def reset(self, pose):
        self.resets.append(tuple(float(v) for v in pose))
        return self.plant.reset(pose)

    def apply(self, tau, dt_s):
        self.taus.append(tuple(float(t) for t in tau))
        return self.plant.apply(tau, dt_s)

    def close(self) -> None:
        self.plant.close()

    def stats(self) -> dict:
        return {}

    def torques_seen(self) -> set[tuple[float, float]]:
        return set(self.taus)


@contextlib.contextmanager
def serving(emu, seconds: float):
    """``emu`` (a BridgeEmulator) serving in a thread for at most ``seconds``; stopped, joined and
    closed on leaving."""
    server = threading.Thread(target=emu.serve, args=(seconds,), daemon=True)
    server.start()
    try:
        yield emu
    finally:
        emu.stop_serving()
        server.join(timeout=2.0)
        emu.close()


@pytest.fixture(scope="module")
def sim_plant():
    """A maker of flat-floor simulated plants (the default robot, seed 0) for an emulated bridge."""
    from sphere_track.backends.sim import make_sim_backend
    from sphere_track.compose import compose, to_plain
    from sphere_track.model.params import RobotParams

    cfg = to_plain(compose(["terrain=flat"]))
    return lambda: make_sim_backend(cfg["backend"], RobotParams.from_config(cfg["robot"]), cfg["terrain"], 0)


# --- composed configs, compared -------------------------------------------------------------

def same_config(ours, hydras, cache: bool = True) -> None:
    """Two composed configs alike in everything a job or its .hydra files can see."""
    from omegaconf import OmegaConf

    assert OmegaConf.to_container(ours, resolve=False) == OmegaConf.to_container(hydras, resolve=False)
    assert OmegaConf.to_yaml(ours) == OmegaConf.to_yaml(hydras)             # what .hydra/*.yaml hold
    assert OmegaConf.to_yaml(ours.hydra) == OmegaConf.to_yaml(hydras.hydra)
    assert OmegaConf.get_type(ours, "hydra") is OmegaConf.get_type(hydras, "hydra")
    assert (OmegaConf.is_struct(ours), OmegaConf.is_readonly(ours.hydra)) == (
        OmegaConf.is_struct(hydras), OmegaConf.is_readonly(hydras.hydra))
    if cache:  # the resolver cache: ${now:...} as resolved when the master was composed
        assert OmegaConf.get_cache(ours) == OmegaConf.get_cache(hydras)


# --- report figures saved as PNG only ----------------------------------------------------------

def save_png_only(fig, out_dir: Path, stem: str, st) -> Path:
    """``report.figures.save`` for a test that reads a report's tables, documents or PNGs but none
    of its PDFs: each figure is still drawn from the runs and saved as the PNG report.html embeds
    (so a series the figures cannot draw still fails the report), its PDF (the same drawing
    through another backend, half of a figure's CPU) left out. The PDFs are test_report.py's
    every-file and paper-style tests'."""
    from sphere_track.report import figures as F

    out_dir.mkdir(parents=True, exist_ok=True)
    png = out_dir / f"{stem}.png"
    fig.savefig(png, dpi=st.png_dpi)
    F._pyplot().close(fig)
    return png
