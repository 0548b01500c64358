"""The compiled hot paths (sphere_track.compiled; issue #13): the planner's whole SQP solver, the
plant's right-hand side and the bottom controllers as C that CasADi generates and the system
compiler builds into a cached shared library. Real compiler, real files, real processes.

Where the libraries live: the heavy ones (the planners' solvers, ~20 s of gcc each at horizon 15)
go to the cache every run and every other test uses (``$SPHERE_TRACK_CACHE`` or the user's cache
dir), because their keys are exactly the keys the rest of the suite and the CLI compile: a session
reuses what is there instead of paying ~50 s of compiling per session on a 2-core machine, and a
library found there is still checked below to be the compiled one. Tests whose point is what an
empty, corrupt or contended cache does get a fresh directory of their own (``fresh_cache``) and use
small functions (the bottom controllers, a toy NLP), so their compiles take a second or two.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from sphere_track import compiled
from sphere_track.compose import compose, to_plain
from sphere_track.experiment import ClosedLoop, build, run
from sphere_track.metrics import INDICATORS
from sphere_track.planners.solvers import CompiledSqpStatus, SolverSettings, nlpsol_options, sqp_status_patch

@pytest.fixture(autouse=True, scope="module")
def compile_now():
    """The tests here look at compiled libraries in the process that asks for them, so a cache
    miss compiles at once (``wait``) instead of in the background (the default, tested below)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(compiled.POLICY_ENV, "wait")
        yield


INTERPRETED = ("planner.solver.compiled=false", "backend.compiled=false", "controller.compiled=false")
CONDITION = ("terrain=flat", "trajectory=sine", "uncertainty=dv02")  # the flat/sine/0.2v

# The indicators of main before the compiled paths (commit 00a8016) on flat/sine/dv02, default
# configs. Provenance: the lead measured d_m, d_mr, t_r of vanmpc; the rest were measured for this
# test on the same commit (`git archive 00a8016`, run in-process with sphere_track.experiment.run,
# casadi 3.8.2, 2026-12-13). None: the indicator is undefined for that run (MPC never gets within
# the rise threshold under dv02, and has no estimate for the estimate indicators).
BEFORE = {
    "vanmpc": {"d_m": 0.1590047717951423, "d_mr": 0.07184920903209975, "t_r": 6.44,
               "d_fp": 0.8701508904972524, "e_rmsv": 0.015084466863596279, "e_rmsq": 8.884385713996467e-05,
               "t_re": 0.6, "e_rmser": 0.3020174323514133},
    "mpc": {"d_m": 0.8614161730007269, "d_mr": None, "t_r": None, "d_fp": 1.0094133827963416,
            "e_rmsv": None, "e_rmsq": None, "t_re": None, "e_rmser": None},
}
TOL_M = 1e-4  # the "same numbers": 1e-4 m (and 1e-4 s for the times)


def config(*overrides: str) -> dict:
    return to_plain(compose(["progress=false", "log_mcap=false", *CONDITION, *overrides]))


class RecordingPlanner:
    """The run's planner, recording each step's solver stats (Records keeps only a failure count)."""

    def __init__(self, planner) -> None:
        self._planner = planner
        self.stats: list[tuple[bool, int, str]] = []

    def __getattr__(self, name):
        return getattr(self._planner, name)

    def reset(self, obs) -> None:
        self._planner.reset(obs)

    def step(self, obs, k):
        out = self._planner.step(obs, k)
        self.stats.append((out.solver.success, out.solver.iterations, out.solver.status))
        return out


def kinds(c) -> dict[str, str]:
    """Which implementation each hot path of a run's components evaluates (External = compiled)."""
    nlp = c.planner._rh.nlp
    return {"planner": nlp._solver.class_name(), "plant": c.backend._plant._rhs.class_name(),
            "controllers": c.controllers._fn.class_name()}


def all_compiled(c) -> bool:
    return set(kinds(c).values()) == {"External"} and c.planner._rh.nlp._status is not None


def same_indicator(a, b, tol: float = TOL_M) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and abs(a - b) <= tol)


@pytest.fixture(scope="session")
def compiled_cache() -> Path:
    """The shared cache the heavy libraries go to (see the module docstring for why)."""
    from sphere_track.cache import cache_dir

    return cache_dir()


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch) -> Path:
    """An empty cache of this test's own, and the once-per-process warnings forgotten."""
    path = tmp_path / "cache"
    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(path))
    monkeypatch.setattr(compiled, "_warned", set())
    return path


def libraries(cache: Path, name: str = "") -> list[Path]:
    return sorted((cache / "compiled").glob(f"{name}*.so"))


def runtime_warnings(caught) -> list[str]:
    return [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]


# --- 1. the same numbers ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def runs(compiled_cache):
    """flat/sine/dv02 per planner, fully compiled and fully interpreted: (metrics, per-step solver
    stats, which implementation each hot path used, records)."""
    out = {}
    for planner in ("vanmpc", "mpc"):
        for path, overrides in (("compiled", ()), ("interpreted", INTERPRETED)):
            c = build(config(f"planner={planner}", *overrides))
            c.planner = RecordingPlanner(c.planner)
            how = {**kinds(c), "status": c.planner._rh.nlp._status, "fused": c.planner._fused is not None}
            res = run(c)
            out[planner, path] = (res.metrics, c.planner.stats, how, res.records)
    return out


@pytest.mark.timeout(600)  # a cold cache compiles both solvers (~20 s each unloaded)
@pytest.mark.parametrize("planner", ["vanmpc", "mpc"])
def test_compiled_and_interpreted_paths_give_the_same_indicators_and_solver_stats(runs, planner):
    (m_c, st_c, how_c, rec_c), (m_i, st_i, how_i, rec_i) = runs[planner, "compiled"], runs[planner, "interpreted"]
    # each path is what it says: every hot path compiled in one, none in the other
    assert how_c["planner"] == how_c["plant"] == how_c["controllers"] == "External" and how_c["status"] is not None
    assert "External" not in (how_i["planner"], how_i["plant"], how_i["controllers"]) and how_i["status"] is None
    # the compiled planner's warm steps are its fused step (planners/horizon_step.py); the
    # interpreted one keeps every step in Python: so the comparison below is fused against Python
    assert how_c["fused"] and not how_i["fused"]
    assert m_c["complete"] and m_i["complete"]
    differ = {k: (m_c[k], m_i[k]) for k in INDICATORS if not same_indicator(m_c[k], m_i[k])}
    assert not differ, differ
    # per planner step: the compiled solver's own status report matches the interpreted stats()
    assert len(st_c) == len(st_i) > 300
    mismatched = [(k, a, b) for k, (a, b) in enumerate(zip(st_c, st_i)) if a != b]
    assert not mismatched, mismatched[:5]
    assert m_c["solver_failures"] == m_i["solver_failures"]
    # the loop itself agrees far below the indicators' tolerance (bit for bit on this machine;
    # 1e-9 leaves room for a compiler that orders floating-point operations differently)
    for series in ("command", "pose", "tau"):
        assert np.max(np.abs(rec_c.array(series) - rec_i.array(series))) <= 1e-9, series


@pytest.mark.timeout(600)  # the shared fixture may compile, as above
@pytest.mark.parametrize("planner", ["vanmpc", "mpc"])
def test_compiled_path_gives_the_indicators_of_main_before_it(runs, planner):
    m = runs[planner, "compiled"][0]
    differ = {k: (m[k], v) for k, v in BEFORE[planner].items() if not same_indicator(m[k], v)}
    assert not differ, differ


@pytest.mark.timeout(600)  # the shared library of the fixture above (may compile on a cold cache)
def test_a_fused_step_whose_solve_fails_goes_on_as_the_python_path_does(compiled_cache, monkeypatch):
    """A warm step whose fused solve is not accepted is run again by the Python path (its fast
    solve fails the same way, then IPOPT): the law must not advance twice, the multipliers of the
    refused solve must not be kept, and the CLF terms must be the fused law's. Refusing the fast
    solve at chosen steps (two in a row among them) in both paths, the runs are the same bits."""
    from sphere_track.planners import horizon_step

    refused, now = {12, 13, 25}, {"k": -1}
    accepts = SolverSettings.accepts
    monkeypatch.setattr(SolverSettings, "accepts",
                        lambda self, converged, status: now["k"] not in refused and accepts(self, converged, status))
    fused_calls = []
    call = horizon_step.FusedStep.__call__

    def counted(self, rh, k, *args, **kwargs):
        fused_calls.append(k)
        return call(self, rh, k, *args, **kwargs)

    monkeypatch.setattr(horizon_step.FusedStep, "__call__", counted)
    out = {}
    for path, overrides in (("compiled", ()), ("interpreted", INTERPRETED)):
        c = build(config("planner=vanmpc", "trajectory.t_end=4", *overrides))
        c.planner = RecordingPlanner(c.planner)
        step = c.planner.step

        def at(obs, k, step=step):
            now["k"] = k
            return step(obs, k)

        c.planner.step = at
        fused_calls.clear()
        res = run(c)
        out[path] = (res.records, c.planner.stats, list(fused_calls))
    (rec_c, st_c, calls_c), (rec_i, st_i, calls_i) = out["compiled"], out["interpreted"]
    assert calls_i == [] and refused <= set(calls_c) and len(calls_c) >= 35
    for k in refused:  # the refused solves went to IPOPT, in both paths alike
        assert st_c[k][2].startswith("ipopt after sqpmethod") and st_c[k] == st_i[k], (k, st_c[k], st_i[k])
    assert st_c == st_i
    for series in ("command", "pose", "tau", "du_hat", "Gamma"):
        np.testing.assert_array_equal(rec_c.array(series), rec_i.array(series), err_msg=series)


@pytest.mark.timeout(600)  # the planners' libraries (may compile on a cold cache)
@pytest.mark.parametrize("planner", ["vanmpc", "mpc"])
def test_the_fused_steps_c_call_and_its_python_glue_give_the_same_run(compiled_cache, monkeypatch, planner):
    """The fused step is called from C (planners/step_call.py) where the extension builds, and
    through CasADi's buffer with the copies in Python where it does not: the same run, bit for
    bit, and the same solver stats at every step."""
    from sphere_track.planners import step_call

    out = {}
    for glue in ("C", "python"):
        if glue == "python":
            monkeypatch.setattr(step_call, "module", lambda: None)  # no Python headers, say
        c = build(config(f"planner={planner}", "trajectory.t_end=12"))
        fused = c.planner._rh.nlp.fused
        assert fused is not None and (fused._c is not None) == (glue == "C"), glue
        c.planner = RecordingPlanner(c.planner)
        res = run(c)
        out[glue] = (res, c.planner.stats)
    (res_c, st_c), (res_p, st_p) = out["C"], out["python"]
    assert st_c == st_p and len(st_c) == 120 and all(ok for ok, _, _ in st_c)
    # timings differ run to run: the step times, the wall time, and overruns (steps slower than
    # the 100 ms period: one under a loaded machine's scheduling, seen once in the suite)
    untimed = lambda m: {k: v for k, v in m.items()  # noqa: E731
                         if not k.startswith("planner_ms") and k not in ("wall_time_s", "overruns")}
    assert untimed(res_c.metrics) == untimed(res_p.metrics)
    for series in ("command", "pose", "tau", "du_hat", "Gamma"):
        np.testing.assert_array_equal(res_c.records.array(series), res_p.records.array(series), err_msg=series)


# --- 2. no compiler: the interpreted fallback --------------------------------------------------


def first_second(*overrides: str):
    """One second of the closed loop (10 planner steps, 50 controller ticks): its records and components."""
    c = build(config("trajectory.t_end=1", *overrides))
    return run(c).records, c


def same_loop(a, b, tol: float = 1e-9) -> None:
    for series in ("command", "tau", "pose", "q", "qdot"):
        assert a.array(series).shape == b.array(series).shape, series
        assert np.max(np.abs(a.array(series) - b.array(series))) <= tol, series


@pytest.mark.timeout(600)
def test_without_a_compiler_a_run_builds_warns_once_and_gives_the_same_commands(compiled_cache, tmp_path, monkeypatch):
    reference, c = first_second()  # compiled, from the shared cache
    assert all_compiled(c)
    empty = tmp_path / "cache"
    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(empty))
    monkeypatch.setattr(compiled, "_warned", set())
    monkeypatch.setattr(compiled, "compiler", lambda: None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fallback, c = first_second()  # planner, plant and controllers all asked for compiled
    found = runtime_warnings(caught)
    # one warning for the three fallbacks (same reason), naming the reason and what was asked
    assert len(found) == 1, found
    assert "no C compiler" in found[0], found[0]
    assert any(name in found[0] for name in ("adaptive_law", "tracking_nlp", "sphere_rhs", "bottom_controllers")), found[0]
    assert "External" not in kinds(c).values() and c.planner._rh.nlp._status is None
    assert libraries(empty) == []
    same_loop(reference, fallback)


@pytest.mark.parametrize("trouble", ["compiler fails", "cache unwritable"])
def test_a_failed_compile_or_an_unwritable_cache_falls_back_with_one_warning(fresh_cache, monkeypatch, trouble):
    from sphere_track.control import make_bottom_controllers

    robot, cfg = robot_and_controller_cfg()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        monkeypatch.setattr(compiled, "compiler", lambda: None)
        reference = torque_of(make_bottom_controllers(robot, cfg))  # interpreted
    monkeypatch.undo()
    monkeypatch.setattr(compiled, "_warned", set())
    if trouble == "compiler fails":
        monkeypatch.setenv("SPHERE_TRACK_CACHE", str(fresh_cache))
        monkeypatch.setenv("CC", "false")  # a "compiler" that exits 1 with no output
        expected = "false failed on bottom_controllers"
    else:
        fresh_cache.parent.mkdir(parents=True, exist_ok=True)
        # (composing the config above may have made the directory already: the config cache)
        shutil.rmtree(fresh_cache, ignore_errors=True)
        fresh_cache.write_text("a file where the cache directory should be\n")
        monkeypatch.setenv("SPHERE_TRACK_CACHE", str(fresh_cache))
        expected = "Error"  # the OSError's class name
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first = make_bottom_controllers(robot, cfg)
        second = make_bottom_controllers(robot, cfg)  # the same reason: not warned again
    found = runtime_warnings(caught)
    assert len(found) == 1 and expected in found[0] and "bottom_controllers" in found[0], found
    assert first._fn.class_name() == second._fn.class_name() == "SXFunction"
    if fresh_cache.is_dir():  # nothing half-built left behind
        assert [p.name for p in (fresh_cache / "compiled").iterdir() if p.suffix != ".lock"] == []
    np.testing.assert_array_equal(torque_of(first), reference)


# --- 3. the cache ------------------------------------------------------------------------------


def robot_and_controller_cfg(*overrides: str):
    from sphere_track.schema import check

    rc = check(config(*overrides))
    return rc.robot.params(), rc.model_dump(by_alias=True)["controller"]


def torque_of(controllers) -> np.ndarray:
    """A torque inside both saturation limits (rolling at about the commanded speed, leaning a little)."""
    q = np.array([0.0, 0.0, 0.02, -0.01])
    qdot = np.array([0.5, 0.0, 0.01, 0.0])
    return controllers.torque(q, qdot, np.array([0.2, 0.01]))


def test_a_second_build_loads_the_cached_library_without_compiling(fresh_cache, monkeypatch):
    from sphere_track.control import make_bottom_controllers

    robot, cfg = robot_and_controller_cfg()
    first = make_bottom_controllers(robot, cfg)
    assert first._fn.class_name() == "External"
    (so,) = libraries(fresh_cache)
    stamp = so.stat().st_mtime_ns

    def no_compiler_run(*a, **k):
        raise AssertionError("the cached library was compiled again")

    monkeypatch.setattr(compiled.subprocess, "run", no_compiler_run)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no fallback either
        second = make_bottom_controllers(robot, cfg)
    assert second._fn.class_name() == "External"
    assert libraries(fresh_cache) == [so] and so.stat().st_mtime_ns == stamp
    tau = torque_of(first)
    assert np.all(np.abs(tau) < [robot.tau_v_max, robot.tau_r_max])  # a torque the law computed, not a limit
    np.testing.assert_array_equal(tau, torque_of(second))


@pytest.mark.timeout(600)
def test_a_second_planner_build_loads_the_cached_solver_without_compiling(compiled_cache, monkeypatch):
    from sphere_track.planners import make_planner
    from sphere_track.trajectories import make_trajectory

    cfg = config()
    robot, _ = robot_and_controller_cfg()
    trajectory = make_trajectory(cfg["trajectory"], robot.R)
    make_planner(cfg["planner"], trajectory, robot.R)  # compiles only on a cold cache
    monkeypatch.setattr(compiled.subprocess, "run", lambda *a, **k: pytest.fail("the solver was compiled again"))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        planner = make_planner(cfg["planner"], trajectory, robot.R)
    assert planner._rh.nlp._solver.class_name() == "External" and planner._rh.nlp._status is not None
    assert time.perf_counter() - t0 < 10.0  # loading, not the ~20 s of generating and compiling


@pytest.mark.parametrize("fused", [False, True], ids=["solver", "solver+fused step"])
def test_a_keyed_setting_changes_the_solver_key_and_a_runtime_bound_does_not(fresh_cache, monkeypatch, fused):
    """What the planner's key covers, without compiling: a spy stands in for the build step and
    stops the planner's construction there (no fallback solver is built either). With the fused
    warm step in the library (planners/horizon_step.py), the bounds, Δu and ξ are its inputs too."""
    import copy

    from sphere_track.planners.horizon_step import StepSpec
    from sphere_track.planners.mpc import MPCSettings, TrackingNLP

    class Captured(Exception):  # not one load() catches: it reaches the test
        pass

    def spy(name, key, generate, patch=None, cc=None, flags=()):
        raise Captured(key)

    monkeypatch.setattr(compiled, "build_library", spy)
    base_cfg = config("planner=mpc")["planner"]

    def key(R_sphere: float = 0.4, du=(0.0, 0.0), xi=0.0, **changes) -> str:
        cfg = copy.deepcopy(base_cfg)
        for dotted, value in changes.items():
            *path, leaf = dotted.split("__")
            node = cfg
            for part in path:
                node = node[part]
            node[leaf] = value
        with pytest.raises(Captured) as got:
            TrackingNLP(MPCSettings.from_cfg(cfg), R_sphere, step=StepSpec(np.array(du), xi) if fused else None)
        return str(got.value)

    base = key()
    assert key() == base
    changed = {"horizon": key(horizon=10), "Q": key(Q=[10.0, 10.0, 4.0]), "dt_s": key(dt_s=0.05),
               "max_iter": key(solver__max_iter=50), "R_sphere": key(R_sphere=0.41)}
    assert base not in changed.values() and len(set(changed.values())) == len(changed), changed
    # the bounds are the solver's inputs (lbx/ubx), not its code: no new library for them (a
    # calibration varies u_max); nor for the oracle's Δu and ξ, inputs of the fused step
    assert key(u_max=[0.6, 0.35]) == key(x_min=[-50.0, -50.0, -np.inf]) == key(du=(0.0, 0.05), xi=0.2) == base


def test_a_changed_robot_parameter_makes_a_new_library_and_keeps_the_old(fresh_cache):
    import dataclasses

    from sphere_track.control import make_bottom_controllers

    robot, cfg = robot_and_controller_cfg()
    a = make_bottom_controllers(robot, cfg)
    (first,) = libraries(fresh_cache)
    heavier = dataclasses.replace(robot, pendulum_mass=robot.pendulum_mass * 1.1)
    b = make_bottom_controllers(heavier, cfg)
    assert a._fn.class_name() == b._fn.class_name() == "External"
    assert len(libraries(fresh_cache)) == 2 and first in libraries(fresh_cache)
    assert not np.allclose(torque_of(a), torque_of(b))  # the new library holds the new mass
    again = make_bottom_controllers(robot, cfg)
    np.testing.assert_array_equal(torque_of(again), torque_of(a))


def test_a_corrupt_library_falls_back_once_is_removed_and_the_next_build_compiles_it_again(fresh_cache):
    from sphere_track.control import make_bottom_controllers

    robot, cfg = robot_and_controller_cfg()
    good = torque_of(make_bottom_controllers(robot, cfg))
    (so,) = libraries(fresh_cache)
    so.write_bytes(b"not a shared library\n" * 64)  # e.g. a disk that filled up, a foreign file
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        controllers = make_bottom_controllers(robot, cfg)
    # this build falls back, says so once naming the library, and drops it ...
    found = runtime_warnings(caught)
    assert controllers._fn.class_name() != "External"
    assert len(found) == 1 and so.name in found[0] and "removed" in found[0], found
    assert not so.exists()
    np.testing.assert_allclose(torque_of(controllers), good, rtol=0, atol=1e-12)
    # ... so the next one compiles a real library again
    again = make_bottom_controllers(robot, cfg)
    assert again._fn.class_name() == "External" and so.read_bytes()[:4] == b"\x7fELF"
    np.testing.assert_allclose(torque_of(again), good, rtol=0, atol=1e-12)


# --- 4. two processes, one key -----------------------------------------------------------------

RACER = textwrap.dedent('''
    import json, sys, time
    from pathlib import Path

    import casadi as ca

    from sphere_track import compiled

    me, go = sys.argv[1], Path(sys.argv[2])
    events = {}

    def generate():
        events["generated"] = time.time()
        time.sleep(1.0)  # hold the lock long enough that the other process surely waits on it
        x = ca.SX.sym("x", 3)
        return ca.Function("race_fn", [x], [ca.sin(x) * ca.sumsqr(x)])

    Path(go.parent / (me + ".ready")).touch()
    while not go.exists():
        time.sleep(0.002)
    t0 = time.time()
    fn, so = compiled.load("race_fn", {"test": "two processes"}, [], generate)
    y = fn(ca.DM([1.0, 2.0, 3.0])).full().ravel().tolist()
    print(json.dumps({"so": str(so), "y": y, "t0": t0, "t1": time.time(), **events}))
''')


@pytest.mark.timeout(120)
def test_two_processes_compiling_the_same_key_make_one_library_and_both_load_it(fresh_cache, tmp_path):
    script = tmp_path / "racer.py"
    script.write_text(RACER)
    go = tmp_path / "go"
    env = {**os.environ, "SPHERE_TRACK_CACHE": str(fresh_cache)}
    procs = [subprocess.Popen([sys.executable, str(script), name, str(go)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for name in ("a", "b")]
    try:
        deadline = time.monotonic() + 60
        while not all((tmp_path / f"{n}.ready").exists() for n in ("a", "b")):
            assert time.monotonic() < deadline and all(p.poll() is None for p in procs), "racers did not start"
            time.sleep(0.01)
        go.touch()  # both start loading within milliseconds of each other
        outs = [p.communicate(timeout=90) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert [p.returncode for p in procs] == [0, 0], [err for _, err in outs]
    results = [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]
    x = np.array([1.0, 2.0, 3.0])
    for r in results:
        np.testing.assert_allclose(r["y"], np.sin(x) * np.sum(x**2), rtol=1e-15)
    generators = [r for r in results if "generated" in r]
    assert len(generators) == 1, results  # one compile, under the lock
    (gen,) = generators
    (waiter,) = [r for r in results if "generated" not in r]
    assert waiter["t0"] < gen["t1"]  # it really came while the other one was compiling
    assert results[0]["so"] == results[1]["so"]
    assert libraries(fresh_cache) == [Path(gen["so"])]
    leftovers = [p.name for p in (fresh_cache / "compiled").iterdir() if p.suffix not in (".so", ".lock")]
    assert leftovers == []  # no half-written library, no temporary build directory


# --- 5. the compiled SQP's exit status ---------------------------------------------------------


def toy_sqp(max_iter: int) -> ca.Function:
    """Rosenbrock with an active linear constraint, by the planner's own sqpmethod options."""
    x = ca.SX.sym("x", 2)
    nlp = {"x": x, "f": (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2, "g": x[0] + x[1]}
    settings = SolverSettings(name="sqpmethod", max_iter=max_iter, tol=1e-8, qpsol="qrqp")
    return ca.nlpsol("toy_sqp", "sqpmethod", nlp, nlpsol_options(settings))


TOY_ARGS = {"x0": [-1.2, 1.0], "lbg": -np.inf, "ubg": 1.5}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("max_iter", [100, 3])
def test_the_compiled_sqp_reports_what_the_interpreted_one_does(fresh_cache, max_iter):
    got = compiled.load("toy_sqp", {"max_iter": max_iter}, [], lambda: toy_sqp(max_iter), patch=sqp_status_patch)
    assert got is not None
    fn, so = got
    status = CompiledSqpStatus(str(so))
    interpreted = toy_sqp(max_iter)
    x_i = interpreted(**TOY_ARGS)["x"].full().ravel()
    st = interpreted.stats()
    x_c = fn(**TOY_ARGS)["x"].full().ravel()
    expected = (bool(st["success"]), int(st["iter_count"]), st["return_status"])
    assert status() == expected
    assert expected[2] == ("Solve_Succeeded" if max_iter == 100 else "Maximum_Iterations_Exceeded")
    np.testing.assert_allclose(x_c, x_i, rtol=0, atol=1e-12)
    if max_iter == 100:
        np.testing.assert_allclose(x_c.sum(), 1.5, atol=1e-8)  # on the active constraint


@pytest.mark.timeout(300)
def test_a_planner_solve_at_the_iteration_cap_fails_alike_compiled_and_interpreted(compiled_cache):
    """max_iter = 1 from a cold start: the SQP stops at the cap, reports it, and IPOPT's backup
    (also capped) fails too; horizon 3 keeps this library's compile to a few seconds."""
    capped = ("planner=mpc", "planner.horizon=3", "planner.solver.max_iter=1")
    seen = {}
    for path, overrides in (("compiled", ()), ("interpreted", ("planner.solver.compiled=false",))):
        c = build(config(*capped, *overrides))
        nlp = c.planner._rh.nlp
        obs = c.backend.reset(c.initial_pose)
        c.planner.reset(obs)
        out = c.planner.step(obs, 0)
        primary = nlp._status() if nlp._status is not None else (
            bool(nlp._buf.stats()["success"]), int(nlp._buf.stats()["iter_count"]), nlp._buf.stats()["return_status"])
        seen[path] = (out.solver.success, out.solver.iterations, out.solver.status, primary, out.command)
        c.backend.close()
    assert c.planner._rh.nlp._status is None  # the interpreted one really was
    comp, interp = seen["compiled"], seen["interpreted"]
    assert comp[3] == interp[3] == (False, 1, "Maximum_Iterations_Exceeded")
    assert comp[:3] == interp[:3] and not comp[0]
    assert "sqpmethod Maximum_Iterations_Exceeded" in comp[2]
    np.testing.assert_array_equal(comp[4], interp[4])


def infeasible_sqp() -> ca.Function:
    """Two contradicting linear constraints (x0 + x1 = 1 and = 2): the first QP has no solution."""
    x = ca.SX.sym("x", 2)
    nlp = {"x": x, "f": (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2, "g": ca.vertcat(x[0] + x[1], x[0] + x[1])}
    settings = SolverSettings(name="sqpmethod", max_iter=20, tol=1e-8, qpsol="qrqp")
    return ca.nlpsol("infeasible_sqp", "sqpmethod", nlp, nlpsol_options(settings))


INFEASIBLE_ARGS = {"x0": [-1.2, 1.0], "lbg": [1.0, 2.0], "ubg": [1.0, 2.0]}


@pytest.fixture(scope="module")
def failed_qp(tmp_path_factory):
    """One solve whose QP fails, compiled (in a cache of its own) and interpreted:
    ((success, iterations, status), x) of each."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SPHERE_TRACK_CACHE", str(tmp_path_factory.mktemp("cache")))
        fn, so = compiled.load("infeasible_sqp", {}, [], infeasible_sqp, patch=sqp_status_patch)
        x_c = fn(**INFEASIBLE_ARGS)["x"].full().ravel()
        status = CompiledSqpStatus(str(so))()
    interpreted = infeasible_sqp()
    x_i = interpreted(**INFEASIBLE_ARGS)["x"].full().ravel()
    st = interpreted.stats()
    return (status, x_c), ((bool(st["success"]), int(st["iter_count"]), st["return_status"]), x_i)


@pytest.mark.timeout(120)
def test_a_failed_qp_fails_the_compiled_solve_as_it_fails_the_interpreted_one(failed_qp):
    (st_c, x_c), (st_i, x_i) = failed_qp
    assert st_c[:2] == st_i[:2] and st_c[0] is False
    np.testing.assert_array_equal(x_c, x_i)


def test_a_failed_qp_has_the_interpreted_status_name(failed_qp):
    (st_c, _), (st_i, _) = failed_qp
    assert st_c[2] == st_i[2]


def toy_source() -> str:
    gen = ca.CodeGenerator("toy_sqp.c", {"with_header": False})
    gen.add(toy_sqp(10))
    return gen.dump()


def test_the_status_patch_refuses_code_without_its_patterns(fresh_cache):
    source = toy_source()
    patched = sqp_status_patch(source)
    assert "sphere_track_sqp_status" in patched and patched.count("st_status = 2;") == 1
    with pytest.raises(compiled.CompileError, match="expected shape"):
        sqp_status_patch("int main(void) { return 0; }\n")
    with pytest.raises(compiled.CompileError, match="expected shape"):
        sqp_status_patch(source + source)  # every pattern twice: ambiguous, refused too
    # refused inside a build: no library, one warning, and the caller's interpreted path
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        got = compiled.load("toy_sqp", {"refused": True}, [], lambda: toy_sqp(10),
                            patch=lambda src: sqp_status_patch("/* not an SQP */"))
    assert got is None and libraries(fresh_cache) == []
    found = runtime_warnings(caught)
    assert len(found) == 1 and "expected shape" in found[0], found


# --- 6. several planners of one library in one process -----------------------------------------


def interleaved(components) -> list:
    """Run these closed loops one planner period each in turn (all alive at once); their records."""
    loops = [ClosedLoop(c) for c in components]
    obs = [loop.reset() for loop in loops]
    for c, o in zip(components, obs):
        c.planner.reset(o)
    while not all(loop.done for loop in loops):
        for i, (c, loop) in enumerate(zip(components, loops)):
            if not loop.done:
                obs[i] = loop.step(c.planner.step(obs[i], loop.k))
    for c in components:
        c.backend.close()
    return [loop.records for loop in loops]


@pytest.mark.timeout(600)
def test_planners_of_one_library_alive_together_solve_as_each_does_alone(compiled_cache):
    starts = ("initial_pose=null", "initial_pose=[0.0,-0.4,0.3]")  # two different problems
    def components():
        return [build(config("trajectory.t_end=4", start)) for start in starts]

    together = components()
    assert all(all_compiled(c) for c in together)
    names = {c.planner._rh.nlp._status._lib._name for c in together}
    assert len(names) == 1  # one library, two planners (and two plants, two controllers) on it
    both = interleaved(together)
    alone = [interleaved([c])[0] for c in components()]
    for a, b in zip(both, alone):
        assert a.solver_failures == 0
        same_loop(a, b, tol=0.0)
    assert not np.allclose(both[0].array("pose")[-1], both[1].array("pose")[-1])


def test_a_change_to_a_source_module_changes_its_hash(tmp_path, monkeypatch):
    """The key holds the source of the modules that build a function: edited code never loads a
    library generated by the old code."""
    import importlib

    monkeypatch.syspath_prepend(str(tmp_path))
    module = tmp_path / "ctests_builder.py"
    module.write_text("GAIN = 1.0\n")
    importlib.invalidate_caches()
    before = compiled.source_hash(["ctests_builder", "sphere_track.compiled"])
    assert compiled.source_hash(["sphere_track.compiled", "ctests_builder"]) == before  # order-free
    module.write_text("GAIN = 2.0\n")
    assert compiled.source_hash(["ctests_builder", "sphere_track.compiled"]) != before


def tiny(name: str) -> ca.Function:
    x = ca.SX.sym("x", 2)
    return ca.Function(name, [x], [ca.cos(x) * ca.sumsqr(x)])


@pytest.mark.timeout(120)
def test_a_miss_compiles_in_the_background_and_the_next_load_finds_the_library(fresh_cache, monkeypatch):
    monkeypatch.setenv(compiled.POLICY_ENV, "background")
    assert compiled.load("bg_fn", {"test": "background"}, [], lambda: tiny("bg_fn")) is None  # this run: interpreted
    building = list((fresh_cache / "compiled").glob("bg_fn-*.building"))
    assert len(building) == 1
    # a second holder while the compiler runs starts no second compile and also gets None
    assert compiled.load("bg_fn", {"test": "background"}, [], lambda: tiny("bg_fn")) is None
    deadline = time.monotonic() + 90
    while not libraries(fresh_cache, "bg_fn") and time.monotonic() < deadline:
        time.sleep(0.1)
    assert len(libraries(fresh_cache, "bg_fn")) == 1
    while list((fresh_cache / "compiled").glob("bg_fn-*.building")) and time.monotonic() < deadline:
        time.sleep(0.1)  # the detached shell removes its marker and sources after installing
    assert sorted(p.name for p in (fresh_cache / "compiled").iterdir()) == [libraries(fresh_cache, "bg_fn")[0].name]
    fn, _ = compiled.load("bg_fn", {"test": "background"}, [], lambda: pytest.fail("compiled again"))
    np.testing.assert_allclose(fn(ca.DM([1.0, 2.0])).full().ravel(), np.cos([1.0, 2.0]) * 5.0)


@pytest.mark.timeout(120)
def test_a_background_compile_that_fails_is_recorded_and_not_retried(fresh_cache, monkeypatch):
    monkeypatch.setenv(compiled.POLICY_ENV, "background")
    monkeypatch.setenv("CC", "false")  # exits 1
    assert compiled.load("bad_fn", {"test": "fails"}, [], lambda: tiny("bad_fn")) is None
    deadline = time.monotonic() + 60
    while not list((fresh_cache / "compiled").glob("bad_fn-*.failed")) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert list((fresh_cache / "compiled").glob("bad_fn-*.failed")) and not libraries(fresh_cache, "bad_fn")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert compiled.load("bad_fn", {"test": "fails"}, [], lambda: pytest.fail("retried")) is None
    assert any("earlier compile of bad_fn failed" in m for m in runtime_warnings(caught))


def test_off_never_compiles(fresh_cache, monkeypatch):
    monkeypatch.setenv(compiled.POLICY_ENV, "off")
    assert compiled.load("off_fn", {}, [], lambda: pytest.fail("generated")) is None
    assert not (fresh_cache / "compiled").exists() or not any((fresh_cache / "compiled").iterdir())


@pytest.mark.timeout(120)
def test_holders_beyond_the_librarys_memory_slots_get_the_interpreter(fresh_cache):
    import gc

    held = [compiled.load("slot_fn", {}, [], lambda: tiny("slot_fn"))[0] for _ in range(compiled.SLOTS)]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert compiled.load("slot_fn", {}, [], lambda: tiny("slot_fn")) is None
    assert any(f"{compiled.SLOTS} holders" in m for m in runtime_warnings(caught))
    del held[0]
    gc.collect()
    assert compiled.load("slot_fn", {}, [], lambda: pytest.fail("compiled again")) is not None
