"""The claims scoreboard (report/claims.py) on synthetic mean tables."""

from __future__ import annotations

from sphere_track.report import claims as C
from sphere_track.report.published import PUBLISHED


def paper_table() -> dict:
    """The paper's own Tables I and II as a one-seed mean table."""
    return {((t, tr, u), p): C.Cell(1, int(v.get("t_r") is not None), v) for (t, tr, u, p), v in PUBLISHED.items()}


def by_id(board: C.Scoreboard) -> dict[str, C.Score]:
    return {s.claim.id: s for s in board.scores}


def test_the_papers_own_tables_hold_every_scorable_claim():
    (board,) = C.scoreboards(paper_table())
    scores = by_id(board)
    assert board.variant == "robust default"
    # the varied terrain has no table in the paper: its claim cannot be scored
    assert scores["dm-lowest-varied-none"].held is None
    assert board.scored == board.total - 1
    assert board.held == board.scored, [s.claim.id for s in board.scores if s.held is False]
    assert board.headline() == (10, 10)
    assert "claims held 32/32" in board.summary()


def test_vanmpc_worse_on_grass_breaks_exactly_its_claims():
    table = paper_table()
    key = (C.GRASS, "vanmpc")
    table[key] = C.Cell(1, 1, {**table[key].means, "d_m": 2.0})  # above MPC's 1.3654
    scores = by_id(C.scoreboards(table)[0])
    assert scores["dm-lowest-grass-none"].held is False
    assert "VAN-MPC 2" in scores["dm-lowest-grass-none"].detail
    assert scores["dfp-lowest-grass-none"].held is True  # d_fp untouched


def test_t_r_claims_are_strict_over_seeds():
    table = paper_table()
    table[(C.GRASS, "mpc")] = C.Cell(5, 1, table[(C.GRASS, "mpc")].means)  # one seed of five gets within 0.2 m
    table[(C.RUBBER, "mpc")] = C.Cell(5, 4, table[(C.RUBBER, "mpc")].means)  # four of five
    scores = by_id(C.scoreboards(table)[0])
    assert scores["mpc-no-tr-grass-none"].held is False
    assert scores["mpc-no-tr-grass-none"].detail == "t_r in 1/5 seeds"
    assert scores["mpc-tr-rubber"].held is False


def test_ties_and_missing_values():
    table = paper_table()
    key = (C.DV02, "vanmpc")
    table[key] = C.Cell(1, 1, {**table[key].means, "d_m": table[(C.DV02, "anmpc_small")].means["d_m"]})
    table[(C.DV04, "vanmpc")] = C.Cell(1, 1, {**table[(C.DV04, "vanmpc")].means, "t_re": None})
    scores = by_id(C.scoreboards(table)[0])
    assert scores["dm-lowest-flat-dv02"].held is False  # a tie is not "lowest"
    assert scores["tre-smallest-dv04"].held is False  # VAN-MPC's estimate never converged


def test_paper_exact_variant_scores_the_paper_planners():
    table = paper_table()
    for (cond, planner), cell in list(table.items()):
        if planner in C.ADAPTIVE:
            worse = {**cell.means, "d_m": 9.0}
            table[(cond, f"{planner}_paper")] = C.Cell(cell.n, cell.t_r_exists, worse)
    robust, exact = C.scoreboards(table)
    assert (robust.variant, exact.variant) == ("robust default", "paper-exact")
    assert by_id(robust)["dm-lowest-grass-none"].held is True
    assert by_id(exact)["dm-lowest-grass-none"].held is False
    assert by_id(exact)["mpc-largest-dm-dv02"].held is False  # the paper planners' 9 m beat MPC's distance


def test_missing_planner_is_not_scorable_and_markdown_lists_every_claim():
    table = {k: v for k, v in paper_table().items() if k[1] != "anmpc_large"}
    board = C.scoreboards(table)[0]
    s = by_id(board)["dm-lowest-rubber-none"]
    assert s.held is None and "anmpc_large" in s.detail
    md = C.to_markdown([board])
    assert md.count("\n| ") == len(C.CLAIMS) + 1  # header + one row per claim
    assert "not scorable" in md and "claims held" in md
    assert "<table>" in C.to_html([board])
