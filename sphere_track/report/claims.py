"""The paper's qualitative claims as data, each scored held or not held from the rebuilt tables.

Every claim is taken from the paper's text — the discussion of Table I (Section IV.A), of Table II
(Section IV.B) and Section IV.C — or from what its tables bold, and names its source. A claim is
scored on the MEAN tables over seeds (``seed_stats.GroupStats``):

* an indicator's value is its mean over the seeds in which it exists; a planner in which it
  exists in no seed counts as +∞ for "smallest" and as missing for "largest";
* "has a t_r" holds only if every seed has one, "never gets within 0.2 m" only if no seed does
  (both strict: the paper's words are "can effectively work" and "cannot work / unable to manage");
* "smallest"/"largest" is strict: ties do not hold; every planner compared must have run.

A *variant* maps the paper's planner names to the planners whose runs stand for them, so the same
claims score the robust default (identity) and the paper-exact planners (``*_paper``).
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

Condition = tuple[str, str, str]

NONE = ("flat", "sine", "none")
DV02 = ("flat", "sine", "dv02")
DV04 = ("flat", "sine", "dv04")
RUBBER = ("rubber", "sine", "none")
HOLLOW = ("hollow_tiles", "sine", "none")
GRASS = ("grass", "sine", "none")
VARIED = ("varied", "gerono", "none")
SEVEN = (NONE, DV02, DV04, RUBBER, HOLLOW, GRASS, VARIED)
LABEL = {NONE: "flat, none", DV02: "flat, 0.2v", DV04: "flat, 0.4v", RUBBER: "rubber",
         HOLLOW: "hollow tiles", GRASS: "grass", VARIED: "varied (Gerono)"}
FOUR = ("mpc", "anmpc_small", "anmpc_large", "vanmpc")
ADAPTIVE = ("anmpc_small", "anmpc_large", "vanmpc")
NAMES = {"mpc": "MPC", "anmpc_small": "AN-MPC (small)", "anmpc_large": "AN-MPC (large)", "vanmpc": "VAN-MPC"}


@dataclass(frozen=True)
class Cell:
    """One condition × planner of a mean table."""

    n: int  # seeds
    t_r_exists: int  # seeds with a t_r
    means: Mapping[str, float | None]


Table = Mapping[tuple[Condition, str], Cell]


@dataclass(frozen=True)
class Claim:
    id: str
    text: str
    source: str
    kind: str  # smallest | largest | t_r_all | t_r_none | less
    condition: Condition
    indicator: str = "d_m"
    planner: str = "vanmpc"
    among: tuple[str, ...] = FOUR  # for smallest/largest; for less: the planners that must exceed `planner`'s value


@dataclass(frozen=True)
class Score:
    claim: Claim
    held: bool | None  # None: not scorable (a planner or condition has no runs)
    detail: str


def _claims() -> tuple[Claim, ...]:
    out: list[Claim] = []
    for c in SEVEN:
        src = "Table I/II bold, Section IV.A-C text" if c != VARIED else "Section IV.C: 'VAN-MPC has the best tracking performance'"
        out.append(Claim(f"dm-lowest-{c[0]}-{c[2]}", f"VAN-MPC has the lowest d_m of the four planners on {LABEL[c]}",
                         src, "smallest", c))
    for c, why in ((DV02, "IV.A: 'MPC cannot work in such situations'"), (DV04, "IV.A: 'MPC cannot work in such situations'"),
                   (HOLLOW, "IV.B: 'MPC is unable to manage ... hollow tiles and grass'"),
                   (GRASS, "IV.B: 'MPC is unable to manage ... hollow tiles and grass'")):
        out.append(Claim(f"mpc-no-tr-{c[0]}-{c[2]}", f"MPC never gets within 0.2 m on {LABEL[c]} (no t_r)", why,
                         "t_r_none", c, planner="mpc"))
    out.append(Claim("mpc-tr-flat", "MPC gets within 0.2 m on the flat floor without Δu (t_r exists)",
                     "IV.A: 'each of the four frameworks can effectively work'", "t_r_all", NONE, planner="mpc"))
    out.append(Claim("mpc-tr-rubber", "MPC gets within 0.2 m on rubber (t_r exists)",
                     "IV.B: 'MPC can help progressively reduce the distance'", "t_r_all", RUBBER, planner="mpc"))
    for p in ADAPTIVE:
        out.append(Claim(f"tr-flat-{p}", f"{NAMES[p]} gets within 0.2 m on the flat floor without Δu",
                         "IV.A: 'each of the four frameworks can effectively work'", "t_r_all", NONE, planner=p))
    for p in ADAPTIVE:
        out.append(Claim(f"dfp-below-mpc-{p}", f"{NAMES[p]}'s first peak d_fp is below MPC's on the flat floor without Δu",
                         "IV.A: 'VAN-MPC and AN-MPC can slow the increase in distance'", "less", NONE,
                         indicator="d_fp", planner=p, among=("mpc",)))
    for c in (DV02, DV04):
        out.append(Claim(f"mpc-largest-dm-{c[2]}", f"MPC has the largest d_m under {LABEL[c]}",
                         "IV.A: 'MPC cannot work in such situations with the largest distances'", "largest", c,
                         planner="mpc"))
    for c in (DV02, DV04, RUBBER, HOLLOW, GRASS):
        src = ("IV.A: 'VAN-MPC has the best tracking effect with small t_r, d_m, d_mr and d_fp'" if c[0] == "flat"
               else "IV.B: 'the smallest d_fp on all three terrains'")
        out.append(Claim(f"dfp-lowest-{c[0]}-{c[2]}", f"VAN-MPC has the smallest first peak d_fp on {LABEL[c]}",
                         src, "smallest", c, indicator="d_fp"))
    for c in (DV02, DV04):
        out.append(Claim(f"tre-smallest-{c[2]}", f"VAN-MPC's estimate converges first (smallest t_re) under {LABEL[c]}",
                         "IV.A: 'converge quickly to the zero line ... with the smallest t_re'", "smallest", c,
                         indicator="t_re", among=ADAPTIVE))
        out.append(Claim(f"ermser-smallest-{c[2]}", f"VAN-MPC has the smallest e_rmser under {LABEL[c]}",
                         "IV.A: 'maintain stability with the smallest e_rmser'", "smallest", c,
                         indicator="e_rmser", among=ADAPTIVE))
    for c in (RUBBER, HOLLOW, GRASS):
        out.append(Claim(f"ermsv-large-above-small-{c[0]}",
                         f"AN-MPC (large)'s estimate fluctuates more than AN-MPC (small)'s on {LABEL[c]} (e_rmsv)",
                         "IV.B: 'AN-MPC (large) ... fluctuate violently', '(small) ... small e_rmsv and e_rmsq'",
                         "less", c, indicator="e_rmsv", planner="anmpc_small", among=("anmpc_large",)))
    return tuple(out)


CLAIMS = _claims()
HEADLINE = tuple(c.id for c in CLAIMS if c.id.startswith(("dm-lowest-", "mpc-no-tr-")))  # the 11


def _value(cell: Cell, key: str) -> float | None:
    v = cell.means.get(key)
    return None if v is None or not math.isfinite(float(v)) else float(v)


def _fmt(v: float | None) -> str:
    return "None" if v is None else f"{v:.4g}"


def score(claim: Claim, table: Table, variant: Mapping[str, str] | None = None) -> Score:
    """Held, not held, or not scorable, with the numbers that decided it."""
    name = lambda p: (variant or {}).get(p, p)  # noqa: E731
    c = claim.condition
    if claim.kind in ("t_r_all", "t_r_none"):
        cell = table.get((c, name(claim.planner)))
        if cell is None or cell.n == 0:
            return Score(claim, None, f"no runs of {name(claim.planner)} on {LABEL.get(c, c)}")
        held = cell.t_r_exists == cell.n if claim.kind == "t_r_all" else cell.t_r_exists == 0
        return Score(claim, held, f"t_r in {cell.t_r_exists}/{cell.n} seeds")
    planners = (claim.planner, *claim.among) if claim.kind == "less" else claim.among
    cells = {p: table.get((c, name(p))) for p in dict.fromkeys(planners)}
    missing = [name(p) for p, cell in cells.items() if cell is None or cell.n == 0]
    if missing:
        return Score(claim, None, f"no runs of {', '.join(missing)} on {LABEL.get(c, c)}")
    vals = {p: _value(cell, claim.indicator) for p, cell in cells.items()}
    detail = ", ".join(f"{NAMES.get(p, p)} {_fmt(v)}" for p, v in vals.items())
    mine = vals[claim.planner]
    others = [v for p, v in vals.items() if p != claim.planner]
    if claim.kind == "smallest":
        held = mine is not None and all(o is None or mine < o for o in others)
    elif claim.kind == "largest":
        held = mine is not None and all(o is not None and mine > o for o in others)
    elif claim.kind == "less":
        held = mine is not None and all(o is not None and mine < o for o in others)
    else:
        raise ValueError(f"unknown claim kind {claim.kind!r}")
    return Score(claim, held, f"{claim.indicator}: {detail}")


@dataclass(frozen=True)
class Scoreboard:
    variant: str
    scores: tuple[Score, ...]
    caveats: tuple[str, ...] = ()  # where the runs scored are not the paper's experiment (``caveats``)

    @property
    def held(self) -> int:
        return sum(s.held is True for s in self.scores)

    @property
    def scored(self) -> int:
        return sum(s.held is not None for s in self.scores)

    @property
    def total(self) -> int:
        return len(self.scores)

    def headline(self) -> tuple[int, int]:
        sub = [s for s in self.scores if s.claim.id in HEADLINE and s.held is not None]
        return sum(s.held for s in sub), len(sub)

    def summary(self) -> str:
        h, n = self.headline()
        unscored = self.total - self.scored
        return (f"claims held {self.held}/{self.scored} ({self.variant}" + (f"; {unscored} not scorable: no runs" if unscored else "")
                + f"; headline VAN-MPC lowest d_m + MPC no t_r: {h}/{n})"
                + (f" ⚠ not the paper's experiment: {'; '.join(self.caveats)}" if self.caveats else ""))


PAPER_EXACT = {p: f"{p}_paper" for p in ADAPTIVE}
VARIANTS = (("robust default", {}), ("paper-exact", PAPER_EXACT))


def table_from_groups(groups: Sequence) -> dict[tuple[Condition, str], Cell]:
    """Mean table from ``seed_stats.GroupStats``."""
    return {(tuple(g.condition), g.planner): Cell(g.n_seeds, g.t_r_exists, {k: iv.mean for k, iv in g.values.items()})
            for g in groups}


def scoreboards(table: Table, caveats: Sequence[str] = ()) -> list[Scoreboard]:
    """The robust default always; the paper-exact variant when its planners ran.  ``caveats``:
    what the runs behind ``table`` do otherwise than the paper's experiment (``caveats``)."""
    planners = {p for _, p in table}
    out = []
    for label, variant in VARIANTS:
        if variant and not any(v in planners for v in variant.values()):
            continue
        out.append(Scoreboard(label, tuple(score(c, table, variant) for c in CLAIMS), tuple(caveats)))
    return out


def caveats(runs: Sequence) -> tuple[str, ...]:
    """Where the runs of the claims' conditions (``collect.Run``) are not the paper's experiment,
    so that a claim scored on them is not the paper's claim checked: runs of another length than
    the paper's, runs of one condition that differ in more than the planner and the seed
    (``cell_settings``), and incomplete runs the mean tables leave out.  Empty for the paper's set."""
    from sphere_track.report import cell_settings
    from sphere_track.report.tables import PAPER_DURATION_S, _s, _t_end, uncertainty_departures

    out = []
    lengths: dict[str, list[str]] = {}
    mixed, incomplete, departed = [], 0, []
    for c in SEVEN:
        here = [r for r in runs if r.condition == c]
        incomplete += sum(not r.complete for r in here)
        here = [r for r in here if r.complete]
        if not here:
            continue
        paper_t = PAPER_DURATION_S.get(c[1])
        short = sorted({round(t, 3) for t in map(_t_end, here) if t is not None and paper_t is not None
                        and abs(t - paper_t) > 1e-3})
        if short:
            lengths.setdefault(f"{', '.join(_s(t) for t in short)} s against the paper's {_s(paper_t)} s",
                               []).append(LABEL[c])
        if uncertainty_departures(c, here):
            departed.append(LABEL[c])
        cells = [(p, [r for r in here if r.labels["planner"] == p]) for p in sorted({r.labels["planner"] for r in here})]
        if cell_settings.condition_warnings(cells):
            mixed.append(LABEL[c])
    out += [f"runs of {what} ({' / '.join(where)})" for what, where in lengths.items()]
    if mixed:
        out.append(f"runs that differ in more than the planner and the seed, or repeat a seed ({' / '.join(mixed)}; "
                   "the tables' ⚠ rows say in what)")
    if departed:
        out.append(f"runs of another Δu than the condition's ({' / '.join(departed)}; the tables' ⚠ rows say which)")
    if incomplete:
        out.append(f"{incomplete} incomplete run(s) left out")
    return tuple(out)


def _mark(held: bool | None) -> str:
    return "held" if held else ("not held" if held is False else "not scorable")


def to_markdown(boards: Sequence[Scoreboard]) -> str:
    if not boards:
        return ""
    lines = ["## The paper's claims, scored", "",
             "Each claim from the paper's text (Tables I, II, their discussion, Section IV.C), scored on the mean "
             "tables over seeds (sphere_track/report/claims.py says how).", ""]
    for b in boards:
        lines.append(f"- **{b.variant}**: {b.summary()}")
    head = "| claim | source | " + " | ".join(b.variant for b in boards) + " |"
    lines += ["", head, "|:--|:--|" + ":--|" * len(boards)]
    for i, claim in enumerate(CLAIMS):
        cells = [f"{_mark(b.scores[i].held)} ({b.scores[i].detail})" for b in boards]
        lines.append(f"| {claim.text} | {claim.source} | " + " | ".join(c.replace('|', '/') for c in cells) + " |")
    return "\n".join(lines) + "\n"


def to_html(boards: Sequence[Scoreboard]) -> str:
    if not boards:
        return ""
    parts = ["<h2>The paper's claims, scored</h2><ul>"]
    parts += [f"<li><b>{html.escape(b.variant)}</b>: {html.escape(b.summary())}</li>" for b in boards]
    parts.append("</ul><table><tr><th>claim</th><th>source</th>" +
                 "".join(f"<th>{html.escape(b.variant)}</th>" for b in boards) + "</tr>")
    for i, claim in enumerate(CLAIMS):
        tds = "".join(f'<td class="l">{html.escape(_mark(b.scores[i].held))} ({html.escape(b.scores[i].detail)})</td>'
                      for b in boards)
        parts.append(f'<tr><td class="l">{html.escape(claim.text)}</td><td class="l">{html.escape(claim.source)}</td>{tds}</tr>')
    parts.append("</table>")
    return "\n".join(parts)
