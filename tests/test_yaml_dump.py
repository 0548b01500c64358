"""OmegaConf's YAML through libyaml's emitter (sphere_track/yaml_dump.py) is the same text as
through PyYAML's own: on every config file of the package, a composed run with its hydra node
(resolved and not), and strings chosen to exercise quoting, unicode and line wrapping."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from omegaconf import OmegaConf

from sphere_track import yaml_dump
from sphere_track.compose import compose

TRICKY = {
    "quoted": ["yes", "no", "null", "~", "1e3", "0x1F", "true", "'single'", '"double"', "a: b", "- dash", "#hash"],
    "unicode": ["Δû ζ̄ Γ", "über", "日本"],
    "long": "word " * 40,
    "long_unbroken": "x" * 200,
    "multiline": "line one\nline two\n",
    "spaces": "  leading and trailing  ",
    "empty": "",
    "numbers": [0.1, 1e-12, -0.0, float("inf"), float("-inf"), 12345678901234567890, True, None],
    "nested": {"list": [[1, 2], {"a": [3, {"b": None}]}], "interp": "${nested.list}"},
    "path": "/tmp/some dir/with:colons/and#hash",
}


def _both(cfg, resolve: bool) -> tuple[str, str]:
    container = OmegaConf.to_container(cfg, resolve=resolve, enum_to_str=True)
    kw = dict(default_flow_style=False, allow_unicode=True, sort_keys=False)
    from omegaconf import _utils

    return (yaml.dump(container, Dumper=_utils.get_omega_conf_dumper(), **kw),
            yaml.dump(container, Dumper=yaml_dump.c_dumper(), **kw))


@pytest.mark.timeout(120)
def test_every_config_file_and_a_composed_run_dump_to_the_same_text():
    """Every value the package's configs hold (each YAML file under conf/, read as OmegaConf
    reads it) and one composed run with its hydra node (what Hydra writes to .hydra/)."""
    from sphere_track.compose import conf_root

    assert yaml_dump.c_dumper() is not None  # libyaml is there (PyYAML's wheels ship it)
    files = sorted(Path(str(conf_root())).rglob("*.yaml"))
    assert len(files) > 20
    for path in files:
        py, c = _both(OmegaConf.load(path), False)
        assert py == c, path
    cfg = compose(["planner=vanmpc", "terrain=hollow_tiles"], with_hydra=True)
    for part in (cfg, cfg.hydra, cfg.hydra.overrides.task):
        py, c = _both(part, False)
        assert py == c
    run_part = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
    assert _both(run_part, True)[0] == _both(run_part, True)[1]


def test_tricky_strings_dump_to_the_same_text():
    py, c = _both(OmegaConf.create(TRICKY), False)
    assert py == c
    assert "\n" in py and "Δû" in py  # unicode kept as it is (allow_unicode), the long line wrapped


def test_install_points_to_yaml_at_the_c_emitter_and_the_switch_keeps_omegaconfs(monkeypatch):
    import omegaconf.omegaconf as oc
    from omegaconf import _utils

    # OmegaConf's own (cli/task.py may have installed ours in this process already); undone after
    monkeypatch.setattr(yaml_dump, "_installed", False)
    monkeypatch.setattr(oc, "get_omega_conf_dumper", _utils.get_omega_conf_dumper)
    monkeypatch.setenv("SPHERE_TRACK_YAML_C", "0")
    assert not yaml_dump.install()
    assert issubclass(oc.get_omega_conf_dumper(), yaml.Dumper)
    monkeypatch.delenv("SPHERE_TRACK_YAML_C")
    assert yaml_dump.install()
    assert issubclass(oc.get_omega_conf_dumper(), yaml.CDumper)
    cfg = OmegaConf.create(TRICKY)
    assert yaml.safe_load(OmegaConf.to_yaml(cfg)) == OmegaConf.to_container(cfg)
