"""Bugs found reviewing the machinery that runs many runs (the pool, the compiled-solver cache,
the bench), each reproduced first; every test here failed on the code before its fix.

Small problems only: a horizon of 3 and 1 s runs, so a compile takes a second or two."""

from __future__ import annotations

import os
import signal
import struct
import time
import warnings
from pathlib import Path

import pytest

from sphere_track import compiled
from sphere_track.compose import compose, to_plain

SMALL = ["planner.horizon=3", "trajectory.t_end=1", "progress=false", "log_mcap=false"]


def small_compose(overrides: list[str]) -> dict:
    return to_plain(compose([*overrides, *SMALL]))


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch) -> Path:
    path = tmp_path / "cache"
    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(path))
    monkeypatch.setattr(compiled, "_warned", set())
    return path


def _wait_for_background_builds(cache: Path, timeout_s: float = 120.0) -> None:
    """A test that started background compiles lets them finish before its tmp dir goes."""
    t0 = time.monotonic()
    while any((cache / "compiled").glob("*.building")) and time.monotonic() - t0 < timeout_s:
        time.sleep(0.2)


# --- the bench timed the interpreter on a cold cache and called it the compiled default ---------
#
# Reproduced: `SPHERE_TRACK_CACHE=<empty> sphere-track bench --quick` printed VAN-MPC at p50 12.7 ms
# (cpu 2.57 ms), do-mpc speedup 5.6x; the same command again, cache warm: 0.554 ms (cpu 0.549 ms),
# 25.3x. bench.json said nothing of it: under the default policy every planner it built on a miss
# ran interpreted while its library compiled in the background (on the other core).


@pytest.mark.timeout(300)
def test_a_bench_measurement_on_a_cold_cache_times_the_compiled_solver(fresh_cache, monkeypatch):
    from sphere_track.bench import runner

    monkeypatch.setenv(compiled.POLICY_ENV, "background")  # the user's default
    try:
        r = runner.planner_steps(small_compose, "mpc", [])
        assert not list((fresh_cache / "compiled").glob("*.building"))     # not left to the background
    finally:
        _wait_for_background_builds(fresh_cache)
    assert list((fresh_cache / "compiled").glob("tracking_nlp-*.so"))  # compiled before the timing
    assert r["compiled_missing"] == []                      # nothing ran interpreted
    assert os.environ[compiled.POLICY_ENV] == "background"  # the user's policy is back afterwards


@pytest.mark.timeout(120)
def test_a_bench_measurement_that_ran_interpreted_says_so(fresh_cache, monkeypatch):
    from sphere_track.bench import runner

    monkeypatch.setenv(compiled.POLICY_ENV, "off")  # the user's choice: kept, and reported
    r = runner.planner_steps(small_compose, "mpc", [])
    assert {"tracking_nlp", "bottom_controllers", "sphere_rhs"} <= set(r["compiled_missing"])
    assert not (fresh_cache / "compiled").exists() or not list((fresh_cache / "compiled").glob("*.so"))
