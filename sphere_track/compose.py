"""Composing a run's config with Hydra, for the CLI and the Gymnasium environment alike: the
packaged configs, Hydra's own flags, composing and checking a config before anything is written,
and expanding a multirun's sweep. App-level code (it imports Hydra); the loop below it does not.

The configs ship inside the package (``conf/`` installs as ``sphere_track.conf``), so Hydra finds
them as ``pkg://sphere_track.conf`` from any directory. A user adds config dirs of their own with
``-cd DIR`` / ``--config-dir DIR`` or ``hydra.searchpath=[file://DIR]``; their options join the
packaged groups (``planner=mympc`` from ``DIR/planner/mympc.yaml``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Sequence

from omegaconf import DictConfig, OmegaConf

CONF_PACKAGE = "sphere_track.conf"
PRIMARY_CONFIG = "pkg://" + CONF_PACKAGE


class UserError(Exception):
    """A mistake in what the user typed: reported as one line, exit code 2."""


# --- Hydra's own flags ----------------------------------------------------------------------

# Flags hydra.main understands, with whether each takes a value (Hydra's own argparse set).
_VALUE_FLAGS = {"--cfg": "-c", "--package": "-p", "--info": "-i", "--config-path": "-cp",
                "--config-name": "-cn", "--config-dir": "-cd", "--experimental-rerun": None,
                "--shell-completion": "-sc"}
_BARE_FLAGS = {"--resolve", "--hydra-help", "--version"}
_SHORT = {v: k for k, v in _VALUE_FLAGS.items() if v}
_OPTIONAL_VALUE = {"--info", "--shell-completion"}  # a value may follow or not
_CFG_CHOICES = ("job", "hydra", "all")
_INFO_CHOICES = ("all", "config", "defaults", "defaults-tree", "plugins", "searchpath")


def _takes(flag: str, word: str) -> bool:
    """Whether ``word`` after ``flag`` is its value (flags with an optional value take only words
    that can be one, so `--info planner=mpc` keeps the override)."""
    if flag == "--info":
        return word in _INFO_CHOICES
    if flag == "--shell-completion":
        return word.split("=", 1)[0] in ("install", "uninstall", "query")
    return True


@dataclass
class HydraArgs:
    """Hydra flags split off a command line: what we need to compose like Hydra will, and the
    flags as given, forwarded to hydra.main unchanged."""

    config_dirs: list[str] = field(default_factory=list)
    config_name: str = "config"
    flags: list[str] = field(default_factory=list)
    prints: bool = False  # --cfg/--info/--hydra-help: Hydra prints and runs nothing

    def search_overrides(self) -> list[str]:
        """``-cd DIR`` as the equivalent search-path override, for composing outside hydra.main."""
        if not self.config_dirs:
            return []
        return ["hydra.searchpath=[" + ",".join(f"file://{Path(d).resolve()}" for d in self.config_dirs) + "]"]


def shadowed(h: HydraArgs, overrides: list[str]) -> list[tuple[str, str]]:
    """The config files of the user's dirs (``-cd DIR``, ``hydra.searchpath=[file://...]``) that
    Hydra never reads: a file the packaged conf/ holds too (``planner/mpc.yaml``) is found there
    first, as hydra.main's search path puts conf/ before them. Each as (its path, the relative
    path both share)."""
    from sphere_track.config_cache import _search_dirs
    from sphere_track.linked_walk import walk_linked

    root, out = conf_root(), []
    for d in (_search_dirs(root, h.search_overrides() + list(overrides)) or [root])[1:]:
        if not d.is_dir() or d.resolve() == root.resolve():
            continue
        for here, _, files in walk_linked(d):  # through linked folders, as Hydra reads them
            for f in files:
                rel = (Path(here) / f).relative_to(d)
                if f.endswith(".yaml") and (root / rel).is_file():
                    out.append((str(d / rel), rel.as_posix()))
    return out


def split_hydra_flags(args: list[str]) -> tuple[list[str], HydraArgs]:
    """(overrides, Hydra's flags) of a command line; a malformed flag is a UserError."""
    out: list[str] = []
    h = HydraArgs()
    i = 0
    while i < len(args):
        a = args[i]
        name, eq, inline = a.partition("=") if a.startswith("-") else (a, "", "")
        name = _SHORT.get(name, name)
        if name in _BARE_FLAGS:
            h.flags.append(a)
            h.prints = h.prints or name == "--hydra-help"
            i += 1
            continue
        if name not in _VALUE_FLAGS:
            if a.startswith("-") and not re.match(r"^-?\d", a):
                raise UserError(f"unknown option {a} (see `sphere-track run --help`)")
            out.append(a)
            i += 1
            continue
        value = inline if eq else None
        nxt = args[i + 1] if i + 1 < len(args) else None
        if value is None and nxt is not None and not nxt.startswith("-") and _takes(name, nxt):
            value = nxt
            i += 1
        i += 1
        if value is None and name not in _OPTIONAL_VALUE:
            raise UserError(f"{a} needs a value")
        if name == "--cfg" and value not in _CFG_CHOICES:
            raise UserError(f"--cfg takes one of {', '.join(_CFG_CHOICES)} (got {value})")
        if name == "--info" and value is not None and value not in _INFO_CHOICES:
            raise UserError(f"--info takes one of {', '.join(_INFO_CHOICES)} (got {value})")
        if name == "--config-dir":
            if not Path(value).is_dir():
                raise UserError(f"--config-dir {value}: no such directory")
            h.config_dirs.append(value)
        if name == "--config-name":
            h.config_name = value
        if name == "--config-path":
            raise UserError("--config-path replaces the packaged configs; add yours with -cd DIR instead")
        h.prints = h.prints or name in ("--cfg", "--info", "--shell-completion")
        h.flags += [name] + ([value] if value is not None else [])
    # Hydra's `--cfg hydra` keeps only the hydra node, so `--resolve` then fails on hydra.run.dir's
    # ${planner.name} (a traceback, exit 1): the whole config, resolved, and its hydra package
    # (or the part of it `--package hydra.X` names)
    at = h.flags.index("--cfg") if "--cfg" in h.flags else -1
    if at >= 0 and h.flags[at + 1] == "hydra" and "--resolve" in h.flags:
        given = h.flags[h.flags.index("--package") + 1] if "--package" in h.flags else None
        if given is None:
            h.flags[at + 1:at + 2] = ["all", "--package", "hydra"]
        elif given == "hydra" or given.startswith("hydra."):
            h.flags[at + 1] = "all"
    return out, h


# --- the packaged configs -------------------------------------------------------------------


def conf_root():
    """The packaged conf/ (an importlib.resources Traversable)."""
    return resources.files(CONF_PACKAGE)


def source_checkout() -> Path:
    """The repository whose conf/ this package's configs are (an editable install of a clone):
    where `calibrate --apply` writes. UserError for an installed wheel, whose configs are not
    the user's to rewrite."""
    conf = Path(str(conf_root()))
    repo = conf.parent
    if not ((repo / "pyproject.toml").is_file() and (repo / "sphere_track").is_dir()):
        raise UserError(f"the configs at {conf} are an installed package, not a source checkout: "
                        "run this from a clone installed with `pip install -e .` (make install)")
    return repo


def _dirs(extra_dirs: list[str] | None):
    yield conf_root()
    for d in extra_dirs or []:
        yield Path(d)


def group_choices(extra_dirs: list[str] | None = None) -> dict[str, list[str]]:
    """Each config group with its options: the packaged ones and those of the user's config dirs
    (subfolders holding shared parts are not options; empty groups are left out)."""
    out: dict[str, set[str]] = {}
    for root in _dirs(extra_dirs):
        if not root.is_dir():
            continue
        for group in root.iterdir():
            if group.is_dir() and group.name not in ("hydra", "__pycache__"):
                names = {f.name[:-5] for f in group.iterdir() if f.name.endswith(".yaml")}
                if names:
                    out.setdefault(group.name, set()).update(names)
    return {g: sorted(v) for g, v in sorted(out.items())}


def group_defaults() -> dict[str, str]:
    """The option each group takes when not overridden (conf/config.yaml's defaults list)."""
    defaults = OmegaConf.create((conf_root() / "config.yaml").read_text()).get("defaults", [])
    out = {}
    for entry in defaults:
        if isinstance(entry, (DictConfig, dict)):
            for key, value in entry.items():
                key = str(key).removeprefix("optional ")
                if not key.startswith("override") and value is not None:
                    out[key] = str(value)
    return out


def experiment_sweep(name: str, config_dirs: Sequence[str] = ()) -> dict[str, str]:
    """``hydra.sweeper.params`` of an experiment file: the packaged one of that name (the paper's
    sweeps), else the first in the user's ``config_dirs`` (``-cd``), in Hydra's order (the packaged
    configs come first). OSError when there is none."""
    path = conf_root() / "experiment" / f"{name}.yaml"
    if not path.is_file():
        for d in config_dirs:
            if (Path(d) / "experiment" / f"{name}.yaml").is_file():
                path = Path(d) / "experiment" / f"{name}.yaml"
                break
    cfg = OmegaConf.create(path.read_text())
    params = OmegaConf.select(cfg, "hydra.sweeper.params") or {}
    return {str(k): str(v) for k, v in params.items()}


# --- composing ------------------------------------------------------------------------------


def one_line(exc: BaseException, extra_dirs: list[str] | None = None) -> str:
    """Hydra's and OmegaConf's messages span lines and carry full keys; keep the first useful line."""
    text = str(exc)
    missing = re.search(r"Could not find '([^/']+)/([^']+)'", text)
    if missing:
        group, name = missing.groups()
        choices = group_choices(extra_dirs).get(group, [])
        return f"unknown {group} '{name}' (choose from: {', '.join(choices)})"
    unknown = re.search(r"Could not override '([^']+)'", text)
    if unknown and "To append to your config" in text:
        key = unknown.group(1)
        return f"unknown key '{key}' (see `sphere-track config` for the keys; +{key}=... adds a new one)"
    text = " ".join(line.strip() for line in text.splitlines() if line.strip())
    text = re.sub(r"\s*full_key: .*$", "", text)
    text = re.sub(r"\s*See https?://\S+.*$", "", text)
    return text


def compose(overrides: list[str], hydra_args: HydraArgs | None = None, with_hydra: bool = False,
            cached: bool = False) -> DictConfig:
    """The composed config for these overrides (as hydra.main will compose it), or UserError
    naming what is wrong. ``with_hydra`` keeps the ``hydra`` node (sweeper params, dirs).
    ``cached``: take it from, and leave it in, the on-disk cache of composed configs
    (sphere_track.config_cache; the CLI's commands use it, library callers that may register
    structured configs of their own do not)."""
    h = hydra_args or HydraArgs()
    # Of the hydra.* overrides only the search path changes what composes; run/sweep dirs and
    # launcher settings are Hydra's to check when it starts.
    keep = [o for o in overrides if with_hydra or not _is_hydra_line(o)  # `hydrant=1` is the job's
            or o.startswith("hydra.searchpath=")]
    full = _with_config_dirs(h, keep)
    key = None
    if cached:
        from sphere_track import config_cache

        sweep_dirs = [o for o in keep if o.startswith("hydra.sweep.dir=")]
        if with_hydra and len(sweep_dirs) == 1 and "${" not in sweep_dirs[0]:
            # a sweep dir of its own per sweep would make every sweep a new key (`run -m`'s plan
            # of a sweep given a dir, each time): composed without it, the one line applied as
            # Hydra applies it (with_hydra_value). A dir with an interpolation is composed.
            base = compose([o for o in overrides if o != sweep_dirs[0]], h, with_hydra=True, cached=True)
            return with_hydra_value(base, full, sweep_dirs[0], lambda: _hydra_compose(h, full, True))
        # a primary config from a -cd dir may set hydra.searchpath itself (dirs no key stamps)
        key = None if primary_from_config_dirs(h) else config_cache.compose_key(conf_root(), h.config_name, full, with_hydra)
        cfg = config_cache.load_composed(key)
        if cfg is not None:
            return cfg
        cfg = None if with_hydra or key is None else _with_values(keep, h)
        if cfg is not None:
            config_cache.store_composed(key, cfg)
            return cfg
    cfg = _hydra_compose(h, full, with_hydra)
    if key is not None and not (with_hydra and cfg.hydra.job.env_copy):  # env values are not the config's
        config_cache.store_composed(key, cfg)
    return cfg


def _with_config_dirs(h: HydraArgs, lines: list[str]) -> list[str]:
    """``lines`` with the ``-cd`` dirs on the search path as hydra.main puts them: before the
    entries of the user's first ``hydra.searchpath=[...]`` line (Hydra reads only the first, and
    hydra.main searches both), else as a line of their own in front."""
    extra = h.search_overrides()
    for i, line in enumerate(lines):
        key, _, value = line.partition("=")
        value = value.strip()
        if extra and key == "hydra.searchpath":
            if value.startswith("[") and value.endswith("]") and value[1:-1].strip():
                return [*lines[:i], f"{extra[0][:-1]},{value[1:-1]}]", *lines[i + 1:]]
            break
    return extra + lines


# A value override Hydra would read as a plain int, float, bool, null or identifier, of a key
# path (never a config group: those change the defaults tree). Anything else, Hydra's parser reads.
_VALUE_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*")
_INT = re.compile(r"[+-]?(?:0|[1-9][0-9]*)")
# a FLOAT's integer part is an INT's (no leading zero: Hydra reads `01.5` as the string "01.5")
_FLOAT = re.compile(r"[+-]?(?:(?:(?:0|[1-9][0-9]*)\.[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|(?:0|[1-9][0-9]*)[eE][+-]?[0-9]+)")
_ID = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_NOT_PLAIN = object()


def plain_value(text: str):
    """The value Hydra's override grammar gives ``text`` when it is a plain INT, FLOAT (no ``_``,
    ``inf`` or ``nan``), BOOL, NULL or ID; ``_NOT_PLAIN`` for anything else (quotes, lists,
    interpolations, sweeps, other characters)."""
    if _INT.fullmatch(text):
        return int(text)
    if _FLOAT.fullmatch(text):
        return float(text)
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    if low == "null":
        return None
    if low in ("inf", "nan") or not _ID.fullmatch(text):
        return _NOT_PLAIN
    return text


def _value_overrides(overrides: list[str]) -> tuple[list[str], list[tuple[str, object]]] | None:
    """(the group overrides, the plain value overrides as (key, value)) when ``overrides`` are
    only those two kinds (no hydra override), else None."""
    groups = group_choices()
    rest, values = [], []
    for line in overrides:
        key, eq, text = line.partition("=")
        value = plain_value(text)
        if not eq or not _VALUE_KEY.fullmatch(key) or value is _NOT_PLAIN or key.split(".", 1)[0] == "hydra":
            return None
        if "." not in key and key in groups:
            rest.append(line)  # a group's option: part of the defaults tree
        else:
            values.append((key, value))
    return rest, values


def _apply_values(cfg: DictConfig, values: list[tuple[str, object]]) -> bool:
    """``values`` set in ``cfg`` in order, as Hydra applies config overrides (after the defaults
    are composed, on the struct root); False when one cannot be (an unknown key, a type)."""
    from omegaconf.errors import OmegaConfBaseException

    try:
        for key, value in values:
            OmegaConf.update(cfg, key, value, merge=True)
    except (OmegaConfBaseException, ValueError):  # ValueError: `planner.Q.x` into a list
        return False
    return True


def _with_values(overrides: list[str], h: HydraArgs) -> DictConfig | None:
    """The compose of ``overrides`` (no ``hydra`` node) as the compose of its group overrides alone
    (from the disk cache, or composed and left there) with its plain value overrides applied as
    Hydra applies a config override after composing the defaults (``OmegaConf.update(cfg, key,
    value, merge=True)`` on the struct root, in the order given): a new seed or t_end of a config
    composed before costs no compose. None when that does not apply (user config dirs, hydra or
    ``+``/``~`` overrides, values Hydra's parser must read, no value override) or an update fails
    (an unknown key, a type): the caller then composes, and Hydra gives its own error."""
    if h.config_dirs or h.config_name != HydraArgs().config_name:
        return None
    split = _value_overrides(overrides)
    if split is None or not split[1]:
        return None
    base = compose(split[0], h, cached=True)
    return base if _apply_values(base, split[1]) else None


def _hydra_compose(h: HydraArgs, overrides: list[str], with_hydra: bool) -> DictConfig:
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from sphere_track.yaml_memo import yaml_memo

    GlobalHydra.instance().clear()
    try:
        if primary_from_config_dirs(h):
            return _compose_from_config_dirs(h, overrides, with_hydra)
        # each config file parsed once per process (sphere_track.yaml_memo): a process composing
        # many configs (tests, the Gymnasium environment, calibrate) reads the YAML once
        with initialize_config_module(config_module=CONF_PACKAGE, version_base="1.3"), yaml_memo():
            return hydra_compose(config_name=h.config_name, overrides=overrides,
                                 return_hydra_config=with_hydra)
    except (HydraException, OmegaConfBaseException, ValueError) as exc:
        raise UserError(one_line(exc, h.config_dirs)) from None


def primary_from_config_dirs(h: HydraArgs) -> bool:
    """``-cn NAME`` names no packaged config, and ``-cd`` dirs are given: hydra.main looks for it
    in those dirs (they are on its search path from the start), e.g. a lab's ``myexp.yaml`` whose
    defaults list starts with ``config`` (the packaged one) and changes what it wants."""
    return bool(h.config_dirs) and not conf_root().joinpath(f"{h.config_name}.yaml").is_file()


def _compose_from_config_dirs(h: HydraArgs, overrides: list[str], with_hydra: bool) -> DictConfig:
    """Hydra's compose API finds the primary config on the search path it was initialised with
    only: a ``hydra.searchpath`` override (how ``-cd`` dirs reach the other composes) is not
    searched for it.  So this composes as ``hydra.compose`` does, in a Hydra set up as hydra.main
    sets one up with the ``-cd`` dirs (``run_hydra``)."""
    from hydra.core.global_hydra import GlobalHydra
    from hydra.types import RunMode
    from omegaconf import open_dict, read_write

    from sphere_track.yaml_memo import yaml_memo

    try:
        hydra = run_hydra(h.config_dirs)
        with yaml_memo():
            cfg = hydra.compose_config(config_name=h.config_name, overrides=overrides, run_mode=RunMode.RUN,
                                       from_shell=False, with_log_configuration=False)
    finally:
        GlobalHydra.instance().clear()  # as the compose API's context leaves it: hydra.main sets up its own
    if not with_hydra and "hydra" in cfg:
        with read_write(cfg), open_dict(cfg):
            del cfg["hydra"]
    return cfg


# --- one run's config, composed once -------------------------------------------------------

# The job name hydra.main gives the CLI's task (a function of sphere_track.cli.main): hydra.job.name.
RUN_TASK_NAME = "main"


def run_hydra(config_dirs: tuple[str, ...] = ()):
    """A Hydra instance set up as hydra.main sets one up for the CLI (the packaged configs on the
    search path, then ``-cd`` dirs in front of them as the command line puts them, the
    search-path plugins, Hydra's resolvers); it becomes the global Hydra."""
    import os

    from hydra import version
    from hydra._internal.hydra import Hydra
    from hydra._internal.utils import create_automatic_config_search_path
    from hydra.core.config_search_path import SearchPathQuery

    version.setbase("1.3")  # hydra.main(version_base="1.3")
    search = create_automatic_config_search_path(None, None, PRIMARY_CONFIG)
    for d in config_dirs:
        search.prepend(provider="command-line", path=f"file://{os.path.abspath(d)}",
                       anchor=SearchPathQuery(provider="schema"))
    return Hydra.create_main_hydra2(task_name=RUN_TASK_NAME, config_search_path=search)


def run_overrides(overrides: list[str]) -> list[str]:
    """The overrides hydra.main runs one job with: ours, and the mode it adds when the config
    leaves ``hydra.mode`` unset (ours always do)."""
    return [*overrides, "hydra.mode=RUN"]


def compose_run(overrides: list[str], cached: bool = False) -> DictConfig:
    """The config (``hydra`` node included) that Hydra's run mode composes for one job of these
    overrides, exactly as ``hydra.main`` would compose it before running the job: the CLI composes
    it once, checks it and hands this same config to the job (sphere_track.cli.main), instead of
    composing three times (our check, hydra.main's mode probe, its run). ``cached``: from and to
    the on-disk cache (sphere_track.config_cache). UserError naming what is wrong."""
    full = run_overrides(overrides)
    if not cached:
        return _compose_run(full)
    from sphere_track import config_cache

    # A run dir of its own per run (scripts, benches, tests) would make every run a new key: the
    # config is cached without it and the one override applied as Hydra applies it.
    run_dirs = [o for o in full if o.startswith("hydra.run.dir=")]
    base = [o for o in full if o not in run_dirs] if len(run_dirs) == 1 else full
    applied = ["<hydra.run.dir applied>"] if base is not full else []
    key = config_cache.compose_key(conf_root(), "run:config", base + applied, True)
    cfg = _cached_run(base, key)
    if base is not full:
        cfg = _with_run_dir(cfg, full, run_dirs[0])
    return cfg


def _cached_run(lines: list[str], key: str | None) -> DictConfig:
    """``_compose_run(lines)`` from the disk cache under ``key``, or composed (by ``_run_with_values``
    where it applies) and left there."""
    from sphere_track import config_cache

    cfg = config_cache.load_composed(key)
    if cfg is None:
        cfg = _run_with_values(lines) if key is not None else None  # the cache off: Hydra's own compose
        if cfg is None:
            cfg = _compose_run(lines)
        if not cfg.hydra.job.env_copy:  # values copied from the environment are not the config's
            config_cache.store_composed(key, cfg)
    return cfg


def _is_hydra_line(line: str) -> bool:
    key = line.lstrip("+~").partition("=")[0]
    return key.startswith(("hydra.", "hydra/"))  # Override.is_hydra_override


def _run_with_values(lines: list[str]) -> DictConfig | None:
    """``_compose_run(lines)`` as the run compose of its group and hydra overrides alone (from the
    disk cache, or composed and left there) with its plain value overrides applied as Hydra
    applies them (``_with_values``), and the two things Hydra's run compose derives from the task
    overrides set as it sets them: ``hydra.overrides.task`` (every task line, in order) and
    ``hydra.job.override_dirname`` (``get_overrides_dirname``: the lines not excluded, sorted,
    joined). None when that does not apply or an update fails."""
    if any(line.lstrip("+~").startswith("hydra.searchpath") for line in lines):
        return None  # groups of the user's config dirs: Hydra's to tell apart from keys
    task = [line for line in lines if not _is_hydra_line(line)]
    split = _value_overrides(task)
    if split is None or not split[1]:
        return None
    groups = set(split[0])
    base_lines = [line for line in lines if _is_hydra_line(line) or line in groups]
    from omegaconf import open_dict

    from sphere_track import config_cache

    cfg = _cached_run(base_lines, config_cache.compose_key(conf_root(), "run:config", base_lines, True))
    if not _apply_values(cfg, split[1]):
        return None
    job = cfg.hydra.job
    dirname = job.config.override_dirname
    excluded = set(dirname.exclude_keys)
    shown = sorted(line for line in task if line.partition("=")[0] not in excluded)
    with open_dict(cfg.hydra):
        cfg.hydra.overrides.task = task
        job.override_dirname = re.sub("[=]", dirname.kv_sep, dirname.item_sep.join(shown))
    return cfg


def _compose_run(overrides: list[str]) -> DictConfig:
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from hydra.types import RunMode
    from omegaconf.errors import OmegaConfBaseException

    from sphere_track.yaml_memo import yaml_memo

    try:
        with yaml_memo():
            return run_hydra().compose_config(config_name="config", overrides=overrides, run_mode=RunMode.RUN)
    except (HydraException, OmegaConfBaseException, ValueError) as exc:
        raise UserError(one_line(exc)) from None
    finally:
        GlobalHydra.instance().clear()


def _with_run_dir(cfg: DictConfig, full: list[str], line: str) -> DictConfig:
    """``cfg`` (composed without the override ``line``, ``hydra.run.dir=...``) as composed with
    it: the value set as Hydra's override parser reads it, and the line recorded among the hydra
    overrides in the order given. Anything but a plain string value is composed afresh."""
    return with_hydra_value(cfg, full, line, lambda: _compose_run(full))


def with_hydra_value(cfg: DictConfig, full: list[str], line: str, recompose) -> DictConfig:
    """``cfg``, composed from ``full`` less the one hydra override ``line`` (a plain value such
    as ``hydra.run.dir=DIR`` or ``hydra.sweep.dir=DIR``), as Hydra composes it from ``full``:
    the value set where the line sets it (Hydra applies value overrides after merging, the same
    ``OmegaConf.update``) and the line recorded among ``hydra.overrides.hydra`` in the order
    given. A value that is not a plain string (a sweep, a list, a dict) goes to ``recompose()``,
    the compose of ``full`` itself. Plain lines are read without Hydra's parser
    (``_simple_hydra_lines``), anything else with it. Another line that sets the same key or a
    node above it (``++hydra.run.dir=``, ``hydra.run={...}``) is recomposed too: which one wins
    is the order Hydra applies them in."""
    key = line.partition("=")[0]
    above = {".".join(key.split(".")[:i]) for i in range(1, key.count(".") + 2)}
    if any(o != line and o.lstrip("+~").partition("=")[0].partition("@")[0] in above for o in full):
        return recompose()
    simple = _simple_hydra_lines(full, line)
    if simple is not None:
        key, value, hydra_lines = simple
    else:
        from hydra.core.override_parser.overrides_parser import OverridesParser
        from hydra.errors import HydraException

        try:
            parser = OverridesParser.create()
            override = parser.parse_override(line)
            value = override.value()
            if (override.is_sweep_override() or not isinstance(value, str) or not override.is_hydra_override()
                    or override.package is not None or override.is_delete() or override.is_add()
                    or override.is_force_add()):
                return recompose()
            hydra_lines = [o.input_line for o in parser.parse_overrides(full) if o.is_hydra_override()]
        except HydraException:
            return recompose()  # reports the mistake as a compose would
        key = override.key_or_group
    OmegaConf.update(cfg, key, value, merge=True)
    cfg.hydra.overrides.hydra = hydra_lines
    return cfg


# What Hydra's override grammar reads as the same text without its parser: keys of plain
# characters, and a line ``hydra.<key>=<value>`` (no prefix, no package) whose value is a plain
# path (letters, digits, ``_ . / -``, at least one ``/``: never a number, a bool, null, a list, a
# sweep or an interpolation). Anything else goes through the parser (~50 ms for a run's
# overrides, most of it ANTLR's set-up), as before.
_SIMPLE_KEY = re.compile(r"[~+]{0,2}[A-Za-z_][A-Za-z0-9_.@/\-]*(=|$)")  # ``~key`` deletes: no value
_SIMPLE_HYDRA_KEY = re.compile(r"hydra(\.[A-Za-z_][A-Za-z0-9_]*)+")
_SIMPLE_PATH = re.compile(r"[A-Za-z0-9_./\-]*/[A-Za-z0-9_./\-]*")


def _simple_hydra_lines(full: list[str], line: str) -> tuple[str, str, list[str]] | None:
    """(the line's key and value, the hydra overrides of ``full`` in order) as the parser would
    give them, when every line is simple enough to read without it; else None."""
    key, _, value = line.partition("=")
    if (not _SIMPLE_HYDRA_KEY.fullmatch(key) or not _SIMPLE_PATH.fullmatch(value)
            or not all(_SIMPLE_KEY.match(o) for o in full)):
        return None
    return key, value, [o for o in full if _is_hydra_line(o)]


def to_plain(cfg: DictConfig) -> dict:
    from omegaconf.errors import OmegaConfBaseException

    try:
        if "hydra" not in cfg:
            return OmegaConf.to_container(cfg, resolve=True)
        # composed with the hydra node: the job's config is the rest, key by key (a copy of the
        # whole config without it costs ~40 ms); values resolve against the whole config as before
        plain = {}
        for key in cfg:
            if key == "hydra":
                continue
            if OmegaConf.is_missing(cfg, key):
                plain[key] = "???"  # as to_container leaves a missing value
                continue
            value = cfg[key]
            plain[key] = OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value
        return plain
    except OmegaConfBaseException as exc:
        raise UserError(one_line(exc)) from None


def validate(overrides: list[str], hydra_args: HydraArgs | None = None, cached: bool = False) -> dict:
    """Compose and check against the typed schema (sphere_track.schema): UserError naming the
    key on any bad value. Builds nothing. ``cached``: as for compose and validate_composed."""
    return validate_composed(compose(overrides, hydra_args, cached=cached), cached=cached)


def validate_composed(cfg: DictConfig, cached: bool = False, checker=None) -> dict:
    """A composed config checked against the typed schema; its plain form. ``cached``: a config
    that passed before (same config, same code; sphere_track.config_cache) is not checked again.
    ``checker``: that cached check done another way (sphere_track.forked_check), raising UserError."""
    plain = to_plain(cfg)
    try:
        if checker is not None:
            checker(plain)
        elif cached:
            from sphere_track import config_cache

            config_cache.checked(plain)
        else:
            from sphere_track.schema import check

            check(plain)
    except UserError:
        raise
    except Exception as exc:
        # the schema's error class imported only now: importing it builds every model (~60 ms)
        from sphere_track.schema.errors import ConfigError

        if isinstance(exc, ConfigError):
            raise UserError(str(exc)) from None
        raise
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
        raise UserError(one_line(exc)) from None
    return [job for batch in batches for job in batch]
