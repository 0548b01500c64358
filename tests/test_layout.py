"""The shipped Foxglove layout against a real run: every topic and field it reads exists."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from sphere_track.log.layout import layout, panels_in_tree, plot_paths, topics_of

EXE = str(Path(sys.executable).with_name("sphere-track"))
ENV = {**os.environ, "SPHERE_TRACK_NO_PROGRESS": "1"}


@pytest.fixture(scope="module")
def real_run(tmp_path_factory) -> dict:
    """A 1.5 s VAN-MPC run with Δv = 0.2v on the varied terrain through the CLI; the first message
    of each channel, decoded."""
    d = tmp_path_factory.mktemp("layout_run")
    res = subprocess.run([EXE, "run", "planner=vanmpc", "uncertainty=dv02", "terrain=varied", "trajectory=gerono",
                          "trajectory.t_end=1.5", "progress=false", f"hydra.run.dir={d}"],
                         capture_output=True, text=True, env=ENV, timeout=240)
    assert res.returncode == 0, res.stderr
    first: dict[str, dict] = {}
    with open(d / "run.mcap", "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            first.setdefault(channel.topic, json.loads(message.data))
    return first


def test_layout_command_writes_the_shipped_layout(cli, tmp_path):
    # in-process (the console script's own exit codes: tests/test_cli.py)
    out = tmp_path / "sub" / "layout.json"
    code, _, err = cli("layout", "--out", str(out))
    assert code == 0, err
    assert json.loads(out.read_text()) == layout()
    code, _, err = cli("layout", "--out", str(tmp_path))
    assert code == 2 and "is a directory" in err and "Traceback" not in err


def test_layout_reads_only_topics_the_run_has(real_run):
    data = layout()
    missing = topics_of(data) - set(real_run)
    assert not missing, f"layout reads topics no run writes: {sorted(missing)}"
    for path in plot_paths(data):  # and each plotted field is in that topic's messages
        topic, field = path.split(".", 1)
        assert field in real_run[topic], path


def test_layout_has_the_panels_the_issue_asks_for(real_run):
    data = layout()
    assert sorted(panels_in_tree(data["layout"])) == sorted(data["configById"])
    (three_d,) = [c for k, c in data["configById"].items() if k.startswith("3D!")]
    for topic in ("/robot/scene", "/reference/path", "/planner/prediction", "/terrain/scene"):
        assert three_d["topics"][topic]["visible"] is True
    # it follows a frame the run's /tf defines
    assert three_d["followTf"] == real_run["/tf"]["child_frame_id"]
    paths = set(plot_paths(data))
    assert {"/tracking/distance.distance", "/planner/command.v_d", "/plant/state.v",
            "/planner/uncertainty.dv_hat", "/planner/uncertainty.dv_true", "/planner/uncertainty.Gamma1",
            "/planner/solver.solve_ms"} <= paths


def test_varied_ground_is_drawn_as_two_regions(real_run):
    surfaces = [dict((kv["key"], kv["value"]) for kv in e["metadata"])["surface"]
                for e in real_run["/terrain/scene"]["entities"]]
    assert surfaces == ["rubber", "grass"]
