"""The calibrated values with their provenance, and their place in conf/.

``provenance(...)`` is what `sphere-track calibrate` records (calibration.json): when, from which
commit, the objective, seeds and budget, and for every stage its optimiser, the start and best
values and the residual of each cell. ``apply(...)`` writes the best values into the YAML files of
conf/ in place, keeping every comment, and marks each line "calibrated" so a reader of the config
sees which values were fitted and where the record is (docs/calibration/).
"""

from __future__ import annotations

import datetime as dt
import re
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

from sphere_track.calibration import objective as O
from sphere_track.calibration.driver import StageResult, round_value
from sphere_track.calibration.spec import STAGES
from sphere_track.report.published import published
from sphere_track.source_commit import git_commit  # noqa: F401 - part of this module's interface (__all__)

MARK = "calibrated (docs/calibration/)"


def provenance(results: Sequence[StageResult], seeds: Sequence[int], budget: int, jobs: int,
               repo: Path | None) -> dict:
    from sphere_track import __version__

    stages = []
    for r in results:
        spec = next(s for s in STAGES if s.name == r.stage)
        cells = []
        for c in spec.cells:
            paper = published(c.condition, "mpc")
            ours, res = r.best.cells[c.label], r.best.residuals[c.label]
            start_res = r.history[0].residuals[c.label]
            cells.append({
                "cell": c.label, "condition": list(c.condition),
                "paper": {k: paper.get(k) for k in ("t_r", "d_m", "d_fp")},
                "ours": asdict(ours), "residual": asdict(res), "residual_at_start": asdict(start_res),
                "d_m_ratio": ours.d_m / float(paper["d_m"]),
            })
        stages.append({
            "stage": r.stage, "method": r.method, "message": r.message, "evaluations": len(r.history),
            "parameters": [{"name": p.name, "low": p.low, "high": p.high, "why": p.why,
                            "start": r.start[p.name],
                            "best": round_value(r.best.values[p.name], p.low, p.high),
                            "targets": [{"file": t.file, "keys": list(t.keys)} for t in p.targets]}
                           for p in spec.parameters],
            "objective_start": r.history[0].objective, "objective": r.best.objective, "cells": cells,
        })
    return {
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "commit": git_commit(repo),
        "version": __version__,
        "objective": {"formula": "w_m*ln(d_m/d_m*)^2 + w_fp*ln(d_fp/d_fp*)^2 + w_t*|p_tr - p_tr*| per MPC cell, summed",
                      "w_m": O.W_DM, "w_fp": O.W_FP, "w_t": O.W_TR,
                      "total": sum(s["objective"] for s in stages)},
        "seeds": list(seeds), "budget_per_stage": budget, "jobs": jobs,
        "fitted_against": "the paper's MPC rows only (Table I none/0.2v/0.4v, Table II rubber/hollow tiles/grass)",
        "stages": stages,
    }


_KEY = re.compile(r"^(?P<indent>\s*)(?P<key>[A-Za-z_][\w]*):(?P<rest>.*)$")


def _format(v: float) -> str:
    text = repr(float(v))
    return text if "e" not in text else f"{v:.6f}".rstrip("0")


def set_yaml_value(text: str, keys: Sequence[str | int], value: float) -> str:
    """Replace the value at a key path (mappings by key; a final int indexes a flow list
    ``[a, b]``) in YAML text, keeping the layout and the comment, which gets the MARK and the
    value it replaced (the first time; later calibrations keep the first record)."""
    path = [k for k in keys if not isinstance(k, int)]
    index = keys[-1] if isinstance(keys[-1], int) else None
    lines = text.splitlines(keepends=True)
    depth, parent_indent = 0, -1
    for i, line in enumerate(lines):
        m = _KEY.match(line.rstrip("\n"))
        if not m:
            continue
        indent = len(m["indent"])
        if depth > 0 and indent <= parent_indent:
            break  # left the parent mapping without finding the key
        if m["key"] != path[depth]:
            continue
        if depth < len(path) - 1:
            depth, parent_indent = depth + 1, indent
            continue
        body, _, comment = m["rest"].partition("#")
        body, comment = body.strip(), comment.strip()
        if index is None:
            new_body = _format(value)
        else:
            items = [s.strip() for s in body.strip("[]").split(",")]
            items[index] = _format(value)
            new_body = "[" + ", ".join(items) + "]"
        if MARK not in comment:
            comment = f"{MARK}; was {body}" + (f": {comment}" if comment else "")
        head = f"{m['indent']}{m['key']}: {new_body}"
        gap = " " * max(2, _comment_col(line) - len(head))
        lines[i] = f"{head}{gap}# {comment}\n"
        return "".join(lines)
    raise KeyError(f"{'.'.join(map(str, keys))} not found")


def _comment_col(line: str) -> int:
    pos = line.find("#")
    return pos if pos >= 0 else len(line.rstrip("\n")) + 2


def apply(prov: dict, conf: Path) -> list[str]:
    """Write every stage's calibrated value of a provenance record into conf/; returns the files changed."""
    changed: dict[str, str] = {}
    for st in prov["stages"]:
        for p in st["parameters"]:
            for t in p["targets"]:
                text = changed.get(t["file"]) or (conf / t["file"]).read_text()
                changed[t["file"]] = set_yaml_value(text, t["keys"], float(p["best"]))
    for file, text in changed.items():
        (conf / file).write_text(text)
    return sorted(changed)


def with_kept_stages(prov: dict, previous: dict | None) -> dict:
    """The record docs/calibration/ holds after applying ``prov``: its stages, and every stage of
    the ``previous`` record that ``prov`` does not fit again (in the order of STAGES), each kept one
    saying which record it comes from (``kept_from``: date, commit, command, seeds, budget). A
    partial ``--apply`` (``--stages grass``) would otherwise drop the record of values conf/
    still holds, on lines that point to docs/calibration/."""
    if not previous:
        return prov
    fitted = {st["stage"] for st in prov["stages"]}
    origin = {k: previous.get(k) for k in ("date", "commit", "command", "seeds", "budget_per_stage", "overrides")}
    kept = {st["stage"]: {**st, "kept_from": st.get("kept_from", origin)}
            for st in previous.get("stages", []) if st["stage"] not in fitted}
    if not kept:
        return prov
    own = {st["stage"]: st for st in prov["stages"]}
    order = [s.name for s in STAGES]
    order += [n for n in [*own, *kept] if n not in order]  # a stage this code does not know: kept too
    stages = [own.get(n) or kept[n] for n in order if n in own or n in kept]
    objective = {**prov["objective"], "total": sum(st["objective"] for st in stages)}
    return {**prov, "objective": objective, "stages": stages}


__all__ = ["provenance", "apply", "set_yaml_value", "git_commit", "with_kept_stages", "MARK"]
