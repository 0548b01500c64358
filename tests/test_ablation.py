"""The ablation's table and scoreboard on synthetic runs, its reuse of a paper dir, its doc section."""

from __future__ import annotations

import json

from sphere_track.cli.ablation_cmd import BEGIN, END, _reusable_digests, reused_runs, write_section
from sphere_track.source_commit import this_code
from sphere_track.config_digest import DIGEST_KEY
from sphere_track.report import ablation as A
from sphere_track.report import claims as C


def _runs():
    out = []
    for cond in C.SEVEN:
        for seed in range(3):
            out.append({"terrain": cond[0], "trajectory": cond[1], "uncertainty": cond[2], "seed": seed,
                        "d_m": 1.0 + 0.1 * seed, "t_r": None, "variant": "shared", "base_planner": "mpc"})
            for v in A.VARIANTS:
                for p in C.ADAPTIVE:
                    # the robust default's VAN-MPC best everywhere; the paper-exact's worst
                    d = {"all": 0.2, "paper": 2.0}.get(v.name, 0.5) if p == "vanmpc" else 0.4
                    out.append({"terrain": cond[0], "trajectory": cond[1], "uncertainty": cond[2], "seed": seed,
                                "d_m": d + 0.01 * seed, "t_r": 5.0, "variant": v.name, "base_planner": p})
    return out


def test_variants_are_all_off_each_alone_all_on():
    names = [v.name for v in A.VARIANTS]
    assert names[0] == "paper" and names[-1] == "all" == A.DEFAULT
    assert A.VARIANTS[0].overrides() == ["planner.adaptive.robust.enabled=false"]
    alone = [v for v in A.VARIANTS[1:-1]]
    assert [sum(bool(v.robust[o]) for o in A.OPTIONS) for v in alone] == [1] * len(A.OPTIONS)
    assert all(A.VARIANTS[-1].robust[o] for o in A.OPTIONS)


def test_table_has_every_cell_with_ci_and_a_scoreboard_per_variant():
    md = A.to_markdown(_runs(), [0, 1, 2], "note.")
    rows = [line for line in md.splitlines() if line.startswith("| ") and "±" in line]
    assert len(rows) == 7 * 4
    assert "| flat, 0.2v | VAN-MPC | 2.010 ± 0.025 | 0.510 ± 0.025 | 0.510 ± 0.025 | 0.210 ± 0.025 |" in md
    assert "| flat, 0.2v | MPC | 1.100 ± 0.248 | 1.100 ± 0.248 | 1.100 ± 0.248 | 1.100 ± 0.248 |" in md
    score_rows = {line.split(" | ")[0][2:]: line for line in md.splitlines() if line.startswith("| all ")}
    assert "7/7 | 7/7 |" in score_rows["all on (robust default)"]
    assert "| 0/7 | 0/7 |" in score_rows["all off (paper-exact)"]


def _log_commit(run_dir, commit: str) -> None:
    """A run.mcap holding only the ``run`` metadata record a run writes (its commit)."""
    from mcap.writer import Writer

    with open(run_dir / "run.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("run", {"git_commit": commit})
        w.finish()


def test_reuse_reads_complete_default_runs_and_section_is_replaced(tmp_path):
    cond = ("grass", "sine", "none")
    ran = {p: sorted(_reusable_digests(cond, p, 0, []))[0] for p in ("vanmpc", "mpc", "anmpc_large")}
    other = sorted(_reusable_digests(cond, "anmpc_large", 0, ["trajectory.t_end=5"]))[0]
    for i, (planner, complete, digest) in enumerate((
            ("vanmpc", True, ran["vanmpc"]), ("mpc", True, ran["mpc"]), ("vanmpc_paper", True, None),
            ("anmpc_small", False, None),
            ("anmpc_large", True, other),   # a paper dir run with trajectory.t_end=5: another experiment
            ("anmpc_small", True, None))):  # no digest (older code): not known to be the same run
        d = tmp_path / f"run{i}"
        d.mkdir()
        (d / "metrics.json").write_text(json.dumps({"planner": planner, "terrain": "grass", "trajectory": "sine",
                                                    "uncertainty": "none", "seed": 0, "d_m": 0.4, "complete": complete,
                                                    **({DIGEST_KEY: digest} if digest else {})}))
        _log_commit(d, this_code())
    got, set_aside = reused_runs(tmp_path, [0])
    assert sorted((r["base_planner"], r["variant"]) for r in got) == [("mpc", "shared"), ("vanmpc", "all")]
    assert set_aside == 2
    # the same runs under the overrides they were made with are the ablation's
    got, _ = reused_runs(tmp_path, [0], ["trajectory.t_end=5"])
    assert [r["base_planner"] for r in got] == ["anmpc_large"]
    # a run of the same config by other code (its log's commit), or without a log, is not
    _log_commit(tmp_path / "run0", "0" * 40)
    (tmp_path / "run1" / "run.mcap").unlink()
    got, set_aside = reused_runs(tmp_path, [0])
    assert got == [] and set_aside == 4
    doc = tmp_path / "reproduction.md"
    doc.write_text("# Reproduction\n\nintro\n")
    write_section(doc, "first")
    write_section(doc, "second")
    text = doc.read_text()
    assert text.count(BEGIN) == 1 and "second" in text and "first" not in text and text.startswith("# Reproduction\n\nintro")
    assert text.index(BEGIN) < text.index(END)
