"""`sphere-track cache --build`: the paper set's libraries compiled before its runs."""

from __future__ import annotations

import os

import pytest

from sphere_track import compiled, warm_cache


def test_the_paper_jobs_are_its_sweeps_distinct_runs():
    jobs = warm_cache.paper_jobs(["trajectory.t_end=1"])
    assert len(jobs) == 15 + 12 + 4  # table1, table2, varied: as `paper` runs them, seed aside
    assert all(j[-1] == "trajectory.t_end=1" for j in jobs)
    flat = {tuple(sorted(o for o in j if o.split("=")[0] in ("planner", "terrain", "uncertainty"))) for j in jobs}
    assert len(flat) == len(jobs)  # no run built twice
    planners = {o.split("=")[1] for j in jobs for o in j if o.startswith("planner=")}
    assert planners == {"mpc", "anmpc_small", "anmpc_large", "vanmpc", "mpc_oracle"}


@pytest.mark.parametrize("given, during", [(None, "wait"), ("background", "wait"), ("off", "off")])
def test_components_are_built_with_the_wait_policy_and_the_callers_is_restored(monkeypatch, given, during):
    import sphere_track.experiment as E

    if given is None:
        monkeypatch.delenv(compiled.POLICY_ENV, raising=False)
    else:
        monkeypatch.setenv(compiled.POLICY_ENV, given)
    seen = []
    monkeypatch.setattr(E, "build", lambda plain: seen.append((plain["planner"]["name"], os.environ.get(compiled.POLICY_ENV))))
    done = []
    warm_cache.build_compiled([["planner=mpc"], ["planner=vanmpc", "terrain=grass"]], lambda i, n: done.append((i, n)))
    assert seen == [("mpc", during), ("vanmpc", during)] and done == [(1, 2), (2, 2)]
    assert os.environ.get(compiled.POLICY_ENV) == given  # "off" kept: nothing compiled


def test_cache_build_and_clear_are_one_at_a_time(cli):
    code, out, err = cli("cache", "--build", "--clear")
    assert code == 2 and out == "" and err.strip() == "error: --clear and --build: one at a time"
