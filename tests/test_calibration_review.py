"""Review findings on `sphere-track calibrate`, each a case that was wrong before its fix:

* an extra override could put another planner (``planner=vanmpc``, ``planner.kind=...``) or
  another condition (``uncertainty=dv04``, ``uncertainty.xi_v=...``) against the paper's MPC rows,
  and the record still said "fitted against the paper's MPC rows only";
* the objective was evaluated at the optimiser's raw values, conf/ got them rounded, and the robot
  stage's raw value was carried into the terrain stages: the recorded residuals were those of
  values conf/ never holds;
* from an installed package (no source checkout) the command fitted every stage and then died
  on the provenance's commit look-up, writing nothing;
* the record did not say the command nor (in calibration.md) the overrides it ran with, and
  ``--from`` applied a record fitted on other code without a word;
* a partial ``--apply`` replaced docs/calibration/ with a record of its stages only, and
  ``--from x.json --apply`` needed the .md and .png beside the record;
* a wrong ``--apply`` target was found after the whole fit, ``--into`` alone was ignored, and a
  conf/ without the record's files ended in a traceback.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sphere_track.calibration.driver import StageEvaluator, round_value
from sphere_track.calibration.spec import stage
from sphere_track.report.published import published

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("override", ["planner=vanmpc", "+planner=anmpc_small", "uncertainty=dv04",
                                      "planner.kind=vanmpc", "uncertainty.xi_v=0.3", "terrain=grass"])
def test_an_override_cannot_put_another_planner_or_condition_against_the_mpc_rows(cli, tmp_path, override):
    out = tmp_path / "cal"
    code, _, err = cli("calibrate", "--stages", "robot", "--budget", "1", "--seeds", "1", "--jobs", "1",
                       "--out", str(out), "trajectory.t_end=1", override)
    assert code == 2, err
    assert err.count("\n") == 1 and "MPC" in err and "Traceback" not in err
    assert not (out / "calibration.json").exists()


def test_calibrate_refuses_the_robot_backend(cli, tmp_path):
    # its trials would drive the robot link, --jobs of them at once, and fit "the world" to it
    out = tmp_path / "cal"
    code, _, err = cli("calibrate", "--stages", "robot", "--budget", "1", "--seeds", "1", "--jobs", "1",
                       "--out", str(out), "trajectory.t_end=1", "backend=robot")
    assert code == 2, err
    assert err.strip().splitlines() == ["error: backend=robot: calibrate fits the simulated world (backend=sim), not a robot"]
    assert not (out / "calibration.json").exists()


class _Pool:
    """joblib's pool as StageEvaluator calls it (an iterable of delayed calls); each run returns
    the paper's MPC indicators of its cell, so the objective is 0 exactly when the MPC rows are
    the ones it compares against."""

    def __init__(self, rows: dict) -> None:
        self.rows, self.cfgs = rows, []

    def __call__(self, calls):
        out = []
        for _func, (cfg,), _ in calls:
            self.cfgs.append(cfg)
            out.append({**self.rows[cfg["_cell"]], "seed": cfg["seed"]})
        return out


def _base(st) -> dict:
    return {c.label: {"_cell": c.label, "seed": 0, "terrain": {"nominal": True}, "backend": {},
                      "planner": {"u_max": [1.0, 0.35]}} for c in st.cells}


def test_the_objective_is_evaluated_at_the_value_conf_gets_and_against_the_mpc_rows():
    st = stage("robot")
    rows = {c.label: published(c.condition, "mpc") for c in st.cells}
    pool = _Pool(rows)
    ev = StageEvaluator(st, _base(st), seeds=[0, 1], pool=pool, budget=3)
    raw = 0.8345678
    objective = ev({"planner.u_max.0": raw})
    p = st.parameters[0]
    written = round_value(raw, p.low, p.high)
    assert written != raw
    assert {c["planner"]["u_max"][0] for c in pool.cfgs} == {written}  # the runs held conf/'s value
    assert ev.history[0].values == {"planner.u_max.0": written}
    assert len(pool.cfgs) == len(st.cells)  # the flat floor is deterministic: one seed per cell
    assert objective == pytest.approx(0.0)  # our runs equal to the paper's MPC rows: no residual
    for c in st.cells:  # and not to the adaptive planners' rows, where the paper has them
        for planner in ("anmpc_small", "vanmpc"):
            other = published(c.condition, planner)
            if other.get("d_m") is not None:
                assert other["d_m"] != rows[c.label]["d_m"]


@pytest.mark.timeout(180)
def test_an_installed_package_still_writes_its_record_and_the_record_says_how_it_was_made(
        cli, tmp_path, monkeypatch):
    from sphere_track import compose

    def not_a_checkout():
        raise compose.UserError("the configs are an installed package, not a source checkout")

    monkeypatch.setattr(compose, "source_checkout", not_a_checkout)
    out = tmp_path / "cal"
    code, _, err = cli("calibrate", "--stages", "rubber", "--budget", "1", "--seeds", "1", "--jobs", "1",
                       "--out", str(out), "trajectory.t_end=1")
    assert code == 0, err
    prov = json.loads((out / "calibration.json").read_text())
    assert prov["commit"].startswith("unknown") and prov["version"]
    assert prov["command"] == ("sphere-track calibrate --stages rubber --seeds 1 --budget 1 --jobs 1 "
                               "trajectory.t_end=1")
    md = (out / "calibration.md").read_text()
    assert prov["command"] in md and "`trajectory.t_end=1`" in md
    # --from on that record: it was fitted on other code than this checkout, and says so
    code, stdout, err = cli("calibrate", "--from", str(out / "calibration.json"))
    assert code == 0, err
    assert "note: the record was fitted at commit unknown" in err and "rubber: objective" in stdout


def test_from_a_record_of_another_commit_says_so(cli, tmp_path):
    prov = json.loads((ROOT / "docs" / "calibration" / "calibration.json").read_text())
    prov["commit"] = "0" * 40
    record = tmp_path / "calibration.json"
    record.write_text(json.dumps(prov))
    code, _, err = cli("calibrate", "--from", str(record))
    assert code == 0, err
    assert f"note: the record was fitted at commit {'0' * 40}; this code is at " in err


def test_a_partial_apply_keeps_the_record_of_the_stages_it_did_not_fit(cli, tmp_path):
    """`--apply` of one stage (here a grass-only record) kept in docs/calibration/ only that stage,
    while conf/ still held the other stages' values on lines pointing to docs/calibration/."""
    import shutil

    shutil.copytree(ROOT / "conf", tmp_path / "conf")
    shutil.copytree(ROOT / "docs" / "calibration", tmp_path / "docs" / "calibration")
    shipped = json.loads((ROOT / "docs" / "calibration" / "calibration.json").read_text())
    grass = json.loads(json.dumps(shipped))
    grass["stages"] = [st for st in grass["stages"] if st["stage"] == "grass"]
    grass["stages"][0]["parameters"][1]["best"] = 0.25  # lateral_creep fitted anew
    grass.update(date="2026-12-14T10:00:00+00:00", command="sphere-track calibrate --stages grass")
    record = tmp_path / "new" / "calibration.json"
    record.parent.mkdir()
    record.write_text(json.dumps(grass))
    for name in ("calibration.md", "calibration.png"):  # as `calibrate --out` leaves them beside it
        shutil.copyfile(ROOT / "docs" / "calibration" / name, record.parent / name)
    code, stdout, err = cli("calibrate", "--from", str(record), "--apply", "--into", str(tmp_path))
    assert code == 0, err
    kept = json.loads((tmp_path / "docs" / "calibration" / "calibration.json").read_text())
    assert [st["stage"] for st in kept["stages"]] == ["robot", "rubber", "hollow_tiles", "grass"]
    for st in kept["stages"][:3]:
        assert st["kept_from"]["date"] == shipped["date"] and st["kept_from"]["commit"] == shipped["commit"]
        assert st["parameters"] == next(s for s in shipped["stages"] if s["stage"] == st["stage"])["parameters"]
    assert "kept_from" not in kept["stages"][3] and kept["stages"][3]["parameters"][1]["best"] == 0.25
    assert kept["objective"]["total"] == pytest.approx(sum(st["objective"] for st in kept["stages"]))
    assert "lateral_creep: 0.25 " in (tmp_path / "conf" / "terrain" / "grass.yaml").read_text()
    assert (tmp_path / "conf" / "planner" / "shared" / "mpc.yaml").read_text() == \
        (ROOT / "conf" / "planner" / "shared" / "mpc.yaml").read_text()  # only the applied stage is written
    md = (tmp_path / "docs" / "calibration" / "calibration.md").read_text()
    assert "Stages kept from an earlier record" in md and f"- robot: fitted on {shipped['date']}" in md


def test_from_a_lone_record_applies_and_rebuilds_its_report(cli, tmp_path):
    """`--from x.json --apply` copied calibration.md and .png from beside the record: a record
    alone (mailed, kept in git without them) ended in a FileNotFoundError traceback."""
    import shutil

    shutil.copytree(ROOT / "conf", tmp_path / "conf")
    record = tmp_path / "mailed.json"
    shutil.copyfile(ROOT / "docs" / "calibration" / "calibration.json", record)
    code, _, err = cli("calibrate", "--from", str(record), "--apply", "--into", str(tmp_path))
    assert code == 0, err
    docs = tmp_path / "docs" / "calibration"
    assert json.loads((docs / "calibration.json").read_text()) == json.loads(record.read_text())
    assert "Table II, grass" in (docs / "calibration.md").read_text()
    assert (docs / "calibration.png").stat().st_size > 1000


def test_a_wrong_apply_target_is_refused_before_anything_is_fitted(cli, tmp_path, monkeypatch):
    """`--apply --into DIR` without conf/ there was found only after the whole fit; --into
    without --apply was ignored; a conf/ lacking a target file ended in a traceback."""
    from sphere_track.calibration import driver

    def no_fit(*args, **kwargs):
        raise AssertionError("a stage was fitted")

    monkeypatch.setattr(driver, "calibrate_stage", no_fit)
    out = tmp_path / "cal"
    code, _, err = cli("calibrate", "--stages", "grass", "--apply", "--into", str(tmp_path / "nowhere"),
                       "--out", str(out), "trajectory.t_end=1")
    assert code == 2 and "no conf/config.yaml there" in err and err.count("\n") == 1
    code, _, err = cli("calibrate", "--stages", "grass", "--into", str(tmp_path), "--out", str(out))
    assert code == 2 and "give --apply too" in err
    (tmp_path / "conf").mkdir()
    (tmp_path / "conf" / "config.yaml").write_text("defaults: []\n")  # a conf/ without the files the record writes
    code, _, err = cli("calibrate", "--from", str(ROOT / "docs" / "calibration" / "calibration.json"),
                       "--apply", "--into", str(tmp_path))
    last = err.splitlines()[-1]  # after the note that the record is of another commit
    assert code == 2 and "cannot write the calibrated values" in last and "mpc.yaml" in last
    assert sorted(p.name for p in (tmp_path / "conf").iterdir()) == ["config.yaml"]


def test_kept_stages_in_stage_order_and_none_dropped():
    from sphere_track.calibration.provenance import with_kept_stages

    previous = {"date": "d0", "commit": "c0", "seeds": [0], "budget_per_stage": 4,
                "stages": [{"stage": "robot", "objective": 1.0}, {"stage": "grass", "objective": 9.0},
                           {"stage": "sand", "objective": 2.0}]}  # a stage of some other version
    new = {"objective": {"total": 0.5}, "stages": [{"stage": "grass", "objective": 0.5}]}
    merged = with_kept_stages(new, previous)
    assert [st["stage"] for st in merged["stages"]] == ["robot", "grass", "sand"]
    assert merged["stages"][1] == {"stage": "grass", "objective": 0.5}  # the new fit replaces the old
    assert merged["stages"][0]["kept_from"]["commit"] == "c0" and merged["objective"]["total"] == 3.5
    assert with_kept_stages(new, None) is new and with_kept_stages(new, {"stages": []}) is new
