"""Whether the runs one table cell averages were made alike: the cell names a condition and a
planner, and averages over seeds, but a directory may hold runs of that cell made otherwise —
two sweeps kept under one dir (another horizon, robot parameter or run length), a run resumed
across a code change.  Averaged together they give one number that looks like the others.

A cell's runs are alike when their resolved configs (the "run" metadata of each log) are equal
but for the seed and the keys that only show a run; and when their git commit and versions are.
Where they are not, the table says in what, with the values; where a seed repeats, that it is
counted more than once.
"""

from __future__ import annotations

import functools
import json
from collections import Counter
from collections.abc import Sequence

from sphere_track.config_digest import SHOWS_ONLY
from sphere_track.report.collect import Run, config_of

IGNORED = SHOWS_ONLY | {"seed"}  # what only shows a run (as the config digest), and what a cell averages over
MAX_KEYS = 4  # keys named in one warning; the rest counted


def _flat(node, prefix: str = "") -> dict[str, str]:
    if isinstance(node, dict) and node:
        out: dict[str, str] = {}
        for k, v in node.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: json.dumps(node, sort_keys=True, default=str)}


def settings(run: Run) -> dict[str, str]:
    """A run's settings as dotted key → value text: its config less ``IGNORED``, and its provenance
    (read only: shared between the runs of one config)."""
    return _settings(run.config_yaml, tuple(sorted(run.provenance.items())))


@functools.lru_cache(maxsize=4096)
def _settings(config_yaml: str, provenance: tuple[tuple[str, str], ...]) -> dict[str, str]:
    # ~2.4 ms of YAML a run, and the tables, the seed statistics and the claims each ask (a
    # cell's runs, then its condition's): parsed once per text
    try:
        cfg = config_of(config_yaml) or {}
    except Exception:  # noqa: BLE001 - collect read this text already; unreadable here means no settings
        cfg = {}
    cfg = {k: v for k, v in cfg.items() if k not in IGNORED} if isinstance(cfg, dict) else {}
    return {**_flat(cfg), **{k: json.dumps(v) for k, v in provenance}}


def differences(runs: Sequence[Run]) -> dict[str, list[str]]:
    """The settings in which the runs differ: key → its distinct values (a key a run lacks counts as
    its own value, "absent"), in key order."""
    each = [settings(r) for r in runs]
    keys = sorted(set().union(*each)) if each else []
    out = {}
    for k in keys:
        values = {s.get(k, "absent") for s in each}
        if len(values) > 1:
            out[k] = sorted(values, key=_order)
    return out


def _order(text: str) -> tuple:
    try:
        value = json.loads(text)
    except ValueError:
        return (1, text)
    return (0, float(value), text) if isinstance(value, (int, float)) and not isinstance(value, bool) else (1, text)


def repeated_seeds(runs: Sequence[Run]) -> dict[int, int]:
    """Seed → number of runs, for the seeds that more than one run has."""
    return {s: n for s, n in sorted(Counter(int(r.labels["seed"]) for r in runs).items()) if n > 1}


def _value(text: str) -> str:
    return text[1:-1] if len(text) >= 2 and text[0] == text[-1] == '"' else text


def warnings(label: str, runs: Sequence[Run], seed_once: bool = False) -> list[str]:
    """What a table says of one cell's runs (``label``: the planner's name): the settings they
    differ in, and the seeds counted more than once (``seed_once``: by the seed statistics, which
    keep one run of a seed); empty for seeds of one setting."""
    if len(runs) < 2:
        return []
    out = []
    diff = differences(runs)
    if diff:
        named = [f"{k} ({', '.join(_value(v) for v in vals)})" for k, vals in list(diff.items())[:MAX_KEYS]]
        more = f" and {len(diff) - MAX_KEYS} more" if len(diff) > MAX_KEYS else ""
        out.append(f"{label}'s {len(runs)} runs differ in {'; '.join(named)}{more}: the row's mean mixes "
                   "settings, not only seeds (report each setting from its own directory).")
    for seed, n in repeated_seeds(runs).items():
        counted = "the statistics keep one, the last found" if seed_once else f"the row's mean counts that seed {n} times"
        out.append(f"{label} has {n} runs of seed {seed}: {counted}.")
    return out


def between_planners(cells: Sequence[tuple[str, Sequence[Run]]]) -> list[str]:
    """What a table says of one condition's cells (``(planner label, runs)``, one per planner):
    the settings outside the planner's own group in which the planners' runs differ, those that
    no cell differs in within itself (``warnings`` names those).  The bold, and any claim, compares
    the planners: on runs of another length or robot it compares more than the planners."""
    cells = [(label, runs) for label, runs in cells if runs]
    if len(cells) < 2:
        return []
    within = set().union(*(differences(runs) for _, runs in cells))
    per_cell = [(label, settings(runs[0])) for label, runs in cells]
    keys = sorted({k for _, s in per_cell for k in s if not k.startswith("planner.")} - within)
    apart = {k: [(label, s.get(k, "absent")) for label, s in per_cell] for k in keys}
    apart = {k: v for k, v in apart.items() if len({x for _, x in v}) > 1}
    if not apart:
        return []
    named = [f"{k} ({', '.join(f'{label} {_value(v)}' for label, v in vals)})"
             for k, vals in list(apart.items())[:MAX_KEYS]]
    more = f" and {len(apart) - MAX_KEYS} more" if len(apart) > MAX_KEYS else ""
    return [f"The planners' runs differ in {'; '.join(named)}{more}: the bold compares more than the planners."]


def condition_warnings(cells: Sequence[tuple[str, Sequence[Run]]], seed_once: bool = False) -> list[str]:
    """Everything said of one condition's cells (``(planner label, runs)``): each cell's
    ``warnings``, then ``between_planners``."""
    return [w for label, runs in cells for w in warnings(label, runs, seed_once)] + between_planners(cells)
