"""`sphere-track bench --quick`: bench.json carries every key of issues #8 and #13 with sane types.

No wall-clock assertions: the bench measures this machine, the test only checks its report."""

from __future__ import annotations

import json
import math

import pytest
from conftest import run_cli

from sphere_track.bench import peer_dompc
from sphere_track.bench.timing import percentiles_ms


def _positive(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def test_percentiles_ms():
    s = percentiles_ms([1.0, 2.0, 3.0, 4.0, 100.0])
    assert s["p50"] == 3.0 and s["max"] == 100.0 and s["p50"] <= s["p95"] <= s["p99"] <= s["max"]


@pytest.fixture(scope="module")
def quick_bench(tmp_path_factory) -> tuple[dict, str]:
    """`bench --quick` in this process (conftest.run_cli): the bench starts the processes it
    measures itself (its command-line run); one of its own would only add ~2 s of imports."""
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    code, stdout, stderr = run_cli("bench", "--quick", "--out", str(out))
    assert code == 0, stderr
    return json.loads(out.read_text()), stdout


def test_quick_bench_writes_every_key(quick_bench):
    b, stdout = quick_bench
    for name in ("mpc", "anmpc_small", "anmpc_large", "vanmpc"):
        r = b["planner_ms"][name]
        assert all(_positive(r[k]) for k in ("p50", "p95", "p99", "max")), (name, r)
        assert r["p50"] <= r["p95"] <= r["p99"] <= r["max"]
        assert r["steps"] == 30 and r["solver_failures"] == 0
    if peer_dompc.available():
        d = b["peer_ms"]["do_mpc"]
        assert all(_positive(d[k]) for k in ("p50", "p95", "max"))
        assert _positive(b["speedup_vs_do_mpc"])
        assert isinstance(b["peer"]["agreement"]["agree"], bool)
        assert b["peer"]["agreement"]["steps"] == 30
    else:
        assert b["peer_ms"]["do_mpc"] is None and b["speedup_vs_do_mpc"] is None
    assert _positive(b["realtime_factor"])
    assert set(b["split_s"]) >= {"planner", "controllers", "plant", "logging"}
    assert all(isinstance(v, float) and v >= 0 for v in b["split_s"].values())
    assert sum(b["split_s"].values()) == pytest.approx(b["closed_loop"]["wall_s"], rel=0.05)
    assert b["paper_wall_s"] is None and isinstance(b["paper_note"], str)
    # issue #13: the interpreted peer of the same loop, and the run from the command line
    assert _positive(b["realtime_factor_interpreted"])
    assert b["closed_loop_interpreted"]["labels"] == b["closed_loop"]["labels"]
    assert _positive(b["one_run_wall_s"]) and b["one_run"]["warm"]["command"].startswith("sphere-track run")
    assert b["one_run"]["cold"] is None  # --quick skips the cold run (it compiles everything)
    assert set(b["targets"]) == {"realtime_factor_ge_100", "vanmpc_p50_le_0.3ms", "vanmpc_p99_le_1ms",
                                 "speedup_ge_20", "one_run_le_1.2s", "paper_wall_le_30s",
                                 "config_new_combination_lt_0.6s"}
    c = b["config"]  # issue #12: `config` from the command line, each case its own process
    assert len(c["new_combination_walls_s"]) == 2 and all(_positive(w) for w in c["new_combination_walls_s"])
    assert _positive(c["seen_before_s"]) and _positive(c["new_value_s"])
    assert b["targets"]["config_new_combination_lt_0.6s"]["measured"] == c["new_combination_s"]
    assert "sphere-track config: a group combination never composed" in stdout
    assert b["targets"]["paper_wall_le_30s"]["met"] is None
    assert b["quick"] is True
    assert "real-time factor" in stdout and "planner step" in stdout
