"""Where the CLI meets Hydra: locating conf/, composing and validating a config before anything is
written, expanding a multirun's sweep, and the Hydra task that runs one experiment."""

from __future__ import annotations

import os
import re
from pathlib import Path

from omegaconf import DictConfig, OmegaConf


class UserError(Exception):
    """A mistake in what the user typed: reported as one line, exit code 2."""


def conf_dir() -> Path:
    """conf/ of this checkout (or $SPHERE_TRACK_CONF)."""
    env = os.environ.get("SPHERE_TRACK_CONF")
    path = Path(env) if env else Path(__file__).resolve().parents[1] / "conf"
    if not (path / "config.yaml").is_file():
        raise UserError(f"no config.yaml in {path} (set SPHERE_TRACK_CONF to the project's conf/ folder)")
    return path


def group_choices() -> dict[str, list[str]]:
    """Each config group with its options, from the files in conf/ (subfolders holding shared
    parts are not options, and empty groups are left out)."""
    root = conf_dir()
    out = {}
    for group in sorted(p for p in root.iterdir() if p.is_dir() and p.name != "hydra"):
        choices = sorted(f.stem for f in group.glob("*.yaml"))
        if choices:
            out[group.name] = choices
    return out


def group_defaults() -> dict[str, str]:
    """The option each group takes when not overridden (conf/config.yaml's defaults list)."""
    defaults = OmegaConf.load(conf_dir() / "config.yaml").get("defaults", [])
    out = {}
    for entry in defaults:
        if isinstance(entry, DictConfig) or isinstance(entry, dict):
            for key, value in entry.items():
                if not str(key).startswith("override") and value is not None:
                    out[str(key)] = str(value)
    return out


def _one_line(exc: BaseException) -> str:
    """Hydra's and OmegaConf's messages span lines and carry full keys; keep the first useful line."""
    text = str(exc)
    missing = re.search(r"Could not find '([^/']+)/([^']+)'", text)
    if missing:
        group, name = missing.groups()
        choices = group_choices().get(group, [])
        return f"unknown {group} '{name}' (choose from: {', '.join(choices)})"
    unknown = re.search(r"Could not override '([^']+)'", text)
    if unknown and "To append to your config" in text:
        key = unknown.group(1)
        return f"unknown key '{key}' (see `sphere-track config` for the keys; +{key}=... adds a new one)"
    text = " ".join(line.strip() for line in text.splitlines() if line.strip())
    text = re.sub(r"\s*full_key: .*$", "", text)
    return text


def compose(overrides: list[str]) -> DictConfig:
    """The composed config for these overrides, or UserError naming what is wrong."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    job_overrides = [o for o in overrides if not o.lstrip("+~").startswith("hydra")]
    try:
        with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
            cfg = hydra_compose(config_name="config", overrides=job_overrides)
    except (HydraException, OmegaConfBaseException, ValueError) as exc:
        raise UserError(_one_line(exc)) from None
    return cfg


def to_plain(cfg: DictConfig) -> dict:
    from omegaconf.errors import OmegaConfBaseException

    try:
        return OmegaConf.to_container(cfg, resolve=True)
    except OmegaConfBaseException as exc:
        raise UserError(_one_line(exc)) from None


def validate(overrides: list[str]) -> dict:
    """Compose and build every component once (no file written): UserError on any bad value."""
    from sphere_track.experiment import build

    plain = to_plain(compose(overrides))
    try:
        build(plain)
    except (ValueError, TypeError, KeyError) as exc:
        text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
        raise UserError(text.splitlines()[0]) from None
    return plain


def sweep_jobs(overrides: list[str]) -> list[list[str]]:
    """The override list of each job of a multirun (Hydra's basic sweeper's cartesian product)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
        batches = BasicSweeper.split_arguments(parsed, None)
    except HydraException as exc:
        raise UserError(_one_line(exc)) from None
    return [job for batch in batches for job in batch]
