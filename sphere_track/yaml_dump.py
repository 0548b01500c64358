"""OmegaConf's YAML written by libyaml's C emitter: the same text, about 3x sooner.

A run writes its config as YAML four times (Hydra's ``.hydra/config.yaml``, ``hydra.yaml`` and
``overrides.yaml``, and the copy in run.mcap's metadata), through ``OmegaConf.to_yaml``, whose
dumper is PyYAML's pure-Python emitter: ~30 ms a config, ~0.1 s of every run's fixed cost.
PyYAML's ``CDumper`` is libyaml's emitter behind the same representers; :func:`install` points
``OmegaConf.to_yaml`` at a ``CDumper`` with OmegaConf's own representers (its string quoting
included), so the text is unchanged (tests/test_yaml_dump.py compares the two on every config
the package composes) and only the emitter differs.

It replaces one name in ``omegaconf.omegaconf`` (``get_omega_conf_dumper``, an OmegaConf
internal), so it is installed by the CLI's Hydra task module only, never by importing the
library; a PyYAML without libyaml, an OmegaConf without that name, or
``SPHERE_TRACK_YAML_C=0`` leave OmegaConf as it is.
"""

from __future__ import annotations

import os

_installed = False


def c_dumper():
    """A ``yaml.CDumper`` subclass holding OmegaConf's dumper's representers, or None."""
    import yaml
    from omegaconf import _utils

    if not getattr(yaml, "__with_libyaml__", False) or not hasattr(_utils, "get_omega_conf_dumper"):
        return None
    base = _utils.get_omega_conf_dumper()  # adds OmegaConf's str representer to its class first

    class OmegaConfCDumper(yaml.CDumper):
        pass

    for kind, representer in base.yaml_representers.items():
        OmegaConfCDumper.add_representer(kind, representer)
    for kind, representer in base.yaml_multi_representers.items():
        OmegaConfCDumper.add_multi_representer(kind, representer)
    return OmegaConfCDumper


def install() -> bool:
    """Make ``OmegaConf.to_yaml`` use :func:`c_dumper` in this process; whether it does."""
    global _installed
    if _installed:
        return True
    if os.environ.get("SPHERE_TRACK_YAML_C", "1") == "0":
        return False
    import omegaconf.omegaconf as oc

    dumper = c_dumper() if hasattr(oc, "get_omega_conf_dumper") else None
    if dumper is None:
        return False
    oc.get_omega_conf_dumper = lambda: dumper
    _installed = True
    return True
