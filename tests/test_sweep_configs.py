"""Hydra's config loader with its composes read from the on-disk cache (cli/sweep_configs.py):
what a multirun composes (its master, each job's config) is Hydra's own, from a miss and from a
hit with another sweep dir; what decides Hydra's checks is part of the key; and a second sweep
through the CLI composes nothing."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import same_config
from omegaconf import OmegaConf

from sphere_track.cli import sweep_configs as SC

MASTER = ["planner=mpc,vanmpc", "seed=0,1", "trajectory.t_end=1"]


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("SPHERE_TRACK_CONFIG_CACHE", raising=False)
    return tmp_path / "cache" / "config"


def _hydras(cached: bool):
    """A Hydra set up as hydra.main sets one up for the CLI, with the cached loader or Hydra's."""
    from hydra.core.global_hydra import GlobalHydra

    from sphere_track.compose import run_hydra

    GlobalHydra.instance().clear()
    if not cached:
        return run_hydra()
    with SC.cached_loader():
        return run_hydra()


def _misses(monkeypatch) -> list:
    """Every compose the cached loader hands to Hydra's own loader from here on."""
    from hydra._internal.config_loader_impl import ConfigLoaderImpl

    calls: list = []
    real = ConfigLoaderImpl.load_configuration

    def load_configuration(self, *args, **kwargs):
        calls.append(kwargs.get("run_mode"))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(ConfigLoaderImpl, "load_configuration", load_configuration)
    return calls


def test_a_multiruns_master_and_jobs_are_hydras_from_a_miss_and_from_a_hit(cache, tmp_path, monkeypatch):
    from hydra.types import RunMode

    clock = ["first-"]  # Hydra's ${now:FORMAT}, on a clock the test sets (after each Hydra sets its own)
    misses = _misses(monkeypatch)

    def lines(root: Path) -> list[str]:
        return [*MASTER, f"hydra.sweep.dir={root}", "hydra.mode=MULTIRUN"]

    def both(root: Path):
        out = []
        for cached in (True, False):
            h = _hydras(cached)
            assert type(h.config_loader).__name__ == ("CachedConfigLoader" if cached else "ConfigLoaderImpl")
            OmegaConf.register_new_resolver("now", lambda fmt: clock[0] + fmt, use_cache=True, replace=True)
            master = h.compose_config(config_name="config", overrides=lines(root), run_mode=RunMode.MULTIRUN)
            job = h.config_loader.load_sweep_config(master, ["planner=vanmpc", "seed=1", "trajectory.t_end=1"])
            out.append((master, job))
        return out

    try:
        (master, job), (hydras_master, hydras_job) = both(tmp_path / "first")  # the cached loader's misses
        assert misses.count(RunMode.MULTIRUN) == 2 and misses.count(RunMode.RUN) == 2  # ours composed, then Hydra's
        same_config(master, hydras_master)
        same_config(job, hydras_job)
        assert len(list(cache.glob("composed-*"))) == 2

        del misses[:]
        clock[0] = "second-"  # a later sweep, another dir
        (master, job), (hydras_master, hydras_job) = both(tmp_path / "second")
        assert misses == [RunMode.MULTIRUN, RunMode.RUN]  # Hydra's own only: ours were read back
        same_config(master, hydras_master)
        same_config(job, hydras_job)
        assert str(tmp_path / "second") in OmegaConf.to_yaml(job.hydra) and "first" not in OmegaConf.to_yaml(job.hydra)
    finally:
        from hydra.core.global_hydra import GlobalHydra

        GlobalHydra.instance().clear()
        OmegaConf.clear_resolver("now")
        from hydra.core.utils import setup_globals

        setup_globals()  # Hydra's own ${now:} back


def test_what_decides_hydras_checks_is_part_of_the_key(cache, tmp_path):
    """Hydra's mode probe composes a sweep without checking its overrides; the sweep itself checks
    them. A sweep over Hydra's own config, composed and stored by the probe, is still refused."""
    from hydra.errors import ConfigCompositionException
    from hydra.types import RunMode

    h = _hydras(True)
    try:
        lines = ["planner=mpc", "hydra.job.chdir=true,false", f"hydra.sweep.dir={tmp_path}", "hydra.mode=MULTIRUN"]
        probe = h.compose_config(config_name="config", overrides=lines, run_mode=RunMode.MULTIRUN,
                                 validate_sweep_overrides=False)
        assert probe.hydra.mode.name == "MULTIRUN" and len(list(cache.glob("composed-*"))) == 1
        with pytest.raises(ConfigCompositionException, match="Sweeping over Hydra's configuration is not supported"):
            h.compose_config(config_name="config", overrides=lines, run_mode=RunMode.MULTIRUN)
    finally:
        from hydra.core.global_hydra import GlobalHydra

        GlobalHydra.instance().clear()


def test_a_search_path_it_cannot_key_is_composed_by_hydra():
    from hydra._internal.config_search_path_impl import ConfigSearchPathImpl

    sp = ConfigSearchPathImpl()
    sp.append("hydra", "pkg://hydra.conf")
    sp.append("command-line", "file:///some/dir")
    assert SC._command_line_dirs(sp) == ("/some/dir",)
    sp.append("main", "file:///elsewhere")  # a file:// entry not from -cd
    assert SC._command_line_dirs(sp) is None
