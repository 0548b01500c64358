"""`run`'s console table shows the paper's published value beside each indicator on a paper cell."""

from __future__ import annotations

import io

import pytest

from rich.console import Console

import sphere_track.cli.main as main  # the installed package's module, not a second copy from the repo's cli/


def _table(metrics: dict, monkeypatch, plain: bool = False) -> str:
    """The table as printed: rich's (a terminal) or the plain one (a pipe)."""
    buf = io.StringIO()
    if plain:
        monkeypatch.setattr(main.sys, "stdout", buf)
    else:
        monkeypatch.setattr(main, "out", Console(file=buf, width=200, color_system=None))
    main._print_indicators(metrics, plain=plain)
    return buf.getvalue()


def _metrics(**labels) -> dict:
    base = {k: None for k, _, _ in main._INDICATOR_ROWS}
    base.update({"d_m": 0.5, "t_r": 12.0, "planner_ms_p50": 20.0, "solver_failures": 0})
    return {**base, "trajectory": "sine", "uncertainty": "none", "seed": 0, **labels}


@pytest.mark.parametrize("plain", [False, True], ids=["terminal", "pipe"])
def test_paper_cell_shows_published_values(monkeypatch, plain):
    text = _table(_metrics(planner="vanmpc", terrain="grass"), monkeypatch, plain)
    assert "paper" in text
    row = next(line for line in text.splitlines() if " d_m " in line or line.startswith("d_m "))
    assert "0.5" in row and "0.2701" in row  # ours beside Table II's VAN-MPC on grass
    # the paper-exact variant is the paper's planner: the same published row
    row = next(line for line in _table(_metrics(planner="vanmpc_paper", terrain="grass"), monkeypatch, plain).splitlines()
               if " d_m " in line or line.startswith("d_m "))
    assert "0.2701" in row


@pytest.mark.parametrize("plain", [False, True], ids=["terminal", "pipe"])
def test_other_conditions_have_no_paper_column(monkeypatch, plain):
    text = _table(_metrics(planner="vanmpc", terrain="grass", trajectory="gerono"), monkeypatch, plain)
    assert "paper" not in text.split("\n", 2)[1] and "0.2701" not in text
