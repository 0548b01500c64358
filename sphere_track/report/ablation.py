"""The ablation of the robust options (issue #11): variants as data, and their table (pure).

A variant is a set of ``planner.adaptive.robust`` overrides applied to the three adaptive
planners; MPC has no adaptive state and is the same in every variant (it is run once). The
table gives, per condition and planner, the mean d_m over seeds and its 95 % t-interval for
every variant side by side, and each variant's claims scoreboard (report/claims.py).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from sphere_track.report import claims as C
from sphere_track.report.seed_stats import Interval, t_interval

OPTIONS = ("project_du", "clip_command")  # the robust default's options (the window was rejected on flat/sine/dv02)


@dataclass(frozen=True)
class Variant:
    name: str
    label: str
    robust: Mapping[str, object]  # planner.adaptive.robust.<key> values

    def overrides(self) -> list[str]:
        return [f"planner.adaptive.robust.{k}={str(v).lower() if isinstance(v, bool) else v}"
                for k, v in self.robust.items()]


def _only(option: str | None) -> dict[str, object]:
    return {"enabled": True, "project_du": option == "project_du", "clip_command": option == "clip_command",
            "normaliser_window_s": 0.0}


VARIANTS = (
    Variant("paper", "all off (paper-exact)", {"enabled": False}),
    Variant("project", "Δû projection + anti-windup only", _only("project_du")),
    Variant("clip", "command clipped to physical limits only", _only("clip_command")),
    Variant("all", "all on (robust default)", {"enabled": True, "project_du": True, "clip_command": True,
                                                "normaliser_window_s": 0.0}),
)
DEFAULT = "all"  # the variant the shipped config is: `sphere-track paper` runs it
PLANNERS = C.FOUR
CONDITIONS = C.SEVEN


def interval(values: Sequence[float]) -> Interval:
    return t_interval(values)


def _iv_text(iv: Interval) -> str:
    if iv.mean is None:
        return "—"
    return f"{iv.mean:.3f}" + ("" if iv.half is None else f" ± {iv.half:.3f}")


def mean_table(results: Sequence[Mapping], variant: str) -> dict[tuple[C.Condition, str], C.Cell]:
    """A claims table (report/claims.Cell) from one variant's run metrics (MPC's shared runs included)."""
    groups: dict[tuple[C.Condition, str], list[Mapping]] = {}
    for r in results:
        if r["variant"] not in (variant, "shared"):
            continue
        groups.setdefault(((r["terrain"], r["trajectory"], r["uncertainty"]), r["base_planner"]), []).append(r)
    out = {}
    for key, runs in groups.items():
        means = {}
        for k in ("t_r", "d_m", "d_mr", "d_fp", "e_rmsv", "e_rmsq", "t_re", "e_rmser"):
            vals = [float(r[k]) for r in runs if r.get(k) is not None]
            means[k] = sum(vals) / len(vals) if vals else None
        out[key] = C.Cell(len(runs), sum(r.get("t_r") is not None for r in runs), means)
    return out


def to_markdown(results: Sequence[Mapping], seeds: Sequence[int], note: str = "") -> str:
    lines = ["| condition | planner | " + " | ".join(v.label for v in VARIANTS) + " |",
             "|:--|:--|" + "--:|" * len(VARIANTS)]
    for cond in CONDITIONS:
        for p in PLANNERS:
            cells = []
            for v in VARIANTS:
                vals = [float(r["d_m"]) for r in results if (r["terrain"], r["trajectory"], r["uncertainty"]) == cond
                        and r["base_planner"] == p and r["variant"] in (v.name, "shared")]
                cells.append(_iv_text(interval(vals)))
            lines.append(f"| {C.LABEL[cond]} | {C.NAMES[p]} | " + " | ".join(cells) + " |")
    lines += ["", f"Mean d_m (m) ± half-width of the 95 % t-interval over seeds {list(seeds)}. {note}".rstrip(), "",
              "| variant | claims held | headline (VAN-MPC lowest d_m ×7, MPC no t_r ×4) | VAN-MPC lowest d_m in | VAN-MPC below MPC in |",
              "|:--|--:|--:|--:|--:|"]
    for v in VARIANTS:
        table = mean_table(results, v.name)
        board = C.Scoreboard(v.label, tuple(C.score(c, table) for c in C.CLAIMS))
        h, n = board.headline()
        lowest = sum(1 for cond in CONDITIONS if _lowest(table, cond))
        below = sum(1 for cond in CONDITIONS if _below_mpc(table, cond))
        lines.append(f"| {v.label} | {board.held}/{board.scored} | {h}/{n} | {lowest}/7 | {below}/7 |")
    return "\n".join(lines) + "\n"


def _dm(table, cond, p):
    cell = table.get((cond, p))
    return None if cell is None else cell.means.get("d_m")


def _lowest(table, cond) -> bool:
    mine = _dm(table, cond, "vanmpc")
    others = [_dm(table, cond, p) for p in PLANNERS if p != "vanmpc"]
    return mine is not None and all(o is not None and mine < o for o in others)


def _below_mpc(table, cond) -> bool:
    mine, mpc = _dm(table, cond, "vanmpc"), _dm(table, cond, "mpc")
    return mine is not None and mpc is not None and mine < mpc
