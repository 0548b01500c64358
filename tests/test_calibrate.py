"""`sphere-track calibrate`: the objective, the YAML writer, and the command on a tiny budget."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest

from sphere_track.calibration import objective as O
from sphere_track.calibration.provenance import MARK, set_yaml_value
from sphere_track.calibration.spec import STAGES

ROOT = Path(__file__).resolve().parents[1]


def test_residual_is_log_ratio_plus_t_r_penalty():
    paper = {"d_m": 0.5, "d_fp": 1.0, "t_r": None}
    ours = O.reduce_runs([{"d_m": 1.0, "d_fp": 1.0, "t_r": 3.0}, {"d_m": 1.0, "d_fp": 1.0, "t_r": None}])
    r = O.residual(ours, paper)
    assert r.log_dm == pytest.approx(math.log(2.0))
    assert r.log_fp == pytest.approx(0.0)
    assert r.t_r_miss == pytest.approx(0.5)  # one seed of two converges where the paper's MPC never does
    assert r.value == pytest.approx(O.W_DM * math.log(2.0) ** 2 + O.W_TR * 0.5)
    # a factor 2 too short costs what a factor 2 too long does
    short = O.residual(O.reduce_runs([{"d_m": 0.25, "d_fp": 1.0, "t_r": None}]), paper)
    assert short.value == pytest.approx(O.W_DM * math.log(2.0) ** 2)


def test_stages_fit_only_mpc_cells_and_robot_first():
    assert STAGES[0].name == "robot"
    for s in STAGES:
        for c in s.cells:
            assert not any(o.startswith("planner=") for o in c.overrides)  # the planner is BASE_OVERRIDES' mpc
    assert {c.condition for s in STAGES for c in s.cells} == {
        ("flat", "sine", "none"), ("flat", "sine", "dv02"), ("flat", "sine", "dv04"),
        ("rubber", "sine", "none"), ("hollow_tiles", "sine", "none"), ("grass", "sine", "none")}


def test_set_yaml_value_keeps_layout_and_marks_the_line():
    text = "a: 1\nsurfaces:\n  rubber:\n    slip: 0.1   # why\n  grass:\n    slip: 0.2   # other\nu: [1.0, 0.35]  # box\n"
    out = set_yaml_value(text, ("surfaces", "grass", "slip"), 0.3)
    assert "    slip: 0.3   # " + MARK + "; was 0.2: other\n" in out
    assert "    slip: 0.1   # why\n" in out  # the other surface's key is not touched
    out = set_yaml_value(out, ("u", 0), 0.7)
    assert out.endswith(f"u: [0.7, 0.35]  # {MARK}; was [1.0, 0.35]: box\n")
    with pytest.raises(KeyError):
        set_yaml_value(text, ("surfaces", "sand", "slip"), 0.3)


@pytest.mark.timeout(240)
def test_calibrate_tiny_budget_writes_provenance_and_applies_to_a_conf_copy(cli, tmp_path):
    """The command end to end, in this process (conftest.run_cli: the console script's own exit
    codes are tests/test_cli.py's) and with --jobs 1, joblib's in-process path: the same
    evaluations, records and files as on worker processes, without two workers' imports (~4 s of
    CPU); the stage fit's pool is joblib's, not ours to test."""
    conf = tmp_path / "conf"
    shutil.copytree(ROOT / "conf", conf)
    out = tmp_path / "cal"
    code, _, err = cli("calibrate", "--stages", "rubber", "--budget", "3", "--seeds", "2", "--jobs", "1",
                       "--out", str(out), "trajectory.t_end=4")
    assert code == 0, err
    prov = json.loads((out / "calibration.json").read_text())
    assert prov["commit"] and prov["date"] and prov["seeds"] == [0, 1]
    (stage,) = prov["stages"]
    assert stage["stage"] == "rubber" and 1 <= stage["evaluations"] <= 3
    assert stage["objective"] <= stage["objective_start"]  # the best evaluation is kept, the start among them
    (cell,) = stage["cells"]
    assert cell["paper"]["d_m"] == pytest.approx(0.2093)
    assert cell["ours"]["n"] == 2 and cell["residual"]["value"] >= 0
    assert (out / "calibration.png").stat().st_size > 1000
    assert "Table II, rubber" in (out / "calibration.md").read_text()
    assert (conf / "terrain" / "rubber.yaml").read_text() == (ROOT / "conf" / "terrain" / "rubber.yaml").read_text()
    # --from --apply writes the recorded values into conf/ (the copy), both rubber files alike
    code, _, err = cli("calibrate", "--from", str(out / "calibration.json"), "--apply", "--into", str(tmp_path))
    assert code == 0, err
    for p in stage["parameters"]:
        key = p["name"].split(".")[-1]
        assert f"{key}: {p['best']!r}" in (conf / "terrain" / "rubber.yaml").read_text()
        assert f"{key}: {p['best']!r}" in (conf / "terrain" / "varied.yaml").read_text()
    assert (tmp_path / "docs" / "calibration" / "calibration.json").is_file()


def test_calibrate_bad_input_is_one_line_exit_2(cli, tmp_path):
    # in-process (the console script's own exit codes: tests/test_cli.py)
    code, _, err = cli("calibrate", "--stages", "sand", "--out", str(tmp_path))
    assert code == 2 and "unknown stage 'sand'" in err and "Traceback" not in err
    bad = tmp_path / "x.json"
    bad.write_text("{}")
    code, _, err = cli("calibrate", "--from", str(bad))
    assert code == 2 and "not a calibration record" in err
    code, _, err = cli("calibrate", "--budget", "0", "--out", str(tmp_path))  # Typer's min=1, the only check
    assert code == 2 and "--budget" in err and not (tmp_path / "docs").exists()
