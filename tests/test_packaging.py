"""The wheel works from any directory: conf/ and cli/ install inside the sphere_track namespace,
the YAML files ship as package data, and nothing called `cli` or `conf` lands at the top level."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
from conftest import REPO


def test_every_package_folder_is_listed_in_pyproject():
    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    on_disk = {".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "sphere_track").rglob("__init__.py")}
    on_disk |= {"sphere_track.cli", "sphere_track.conf"}
    # conf/'s group folders (YAML only): unlisted, setuptools warns at each build that each one is
    # "absent from the packages configuration"
    on_disk |= {".".join(("sphere_track", *p.relative_to(REPO).parts)) for p in (REPO / "conf").rglob("*")
                if p.is_dir() and p.name != "__pycache__"}
    assert on_disk == listed


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out),
                    str(REPO)], check=True, capture_output=True, timeout=240)
    [whl] = out.glob("sphere_track-*.whl")
    return whl


def test_wheel_holds_configs_inside_the_package(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"sphere_track"}
    for must in ("sphere_track/conf/config.yaml", "sphere_track/conf/planner/vanmpc.yaml",
                 "sphere_track/conf/planner/shared/mpc.yaml", "sphere_track/conf/hydra/launcher/slurm.yaml",
                 "sphere_track/cli/main.py", "sphere_track/schema/run.py"):
        assert must in names, must
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "sphere-track = sphere_track.cli.entry:main" in zipfile.ZipFile(wheel).read(entry).decode()


def test_installed_wheel_runs_from_another_directory(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {"PYTHONPATH": str(site), "SPHERE_TRACK_NO_PROGRESS": "1", "PATH": "/usr/bin:/bin"}

    def st(*args):
        return subprocess.run([sys.executable, "-m", "sphere_track.cli.main", *args], cwd=work, env=env,
                              capture_output=True, text=True, timeout=240)

    where = subprocess.run([sys.executable, "-c", "import sphere_track; print(sphere_track.__file__)"],
                           cwd=work, env=env, capture_output=True, text=True, timeout=60)
    assert where.stdout.startswith(str(site)), where.stdout + where.stderr
    res = st("run", "--cfg", "job", "planner=mpc")
    assert res.returncode == 0 and "kind: mpc" in res.stdout, res.stderr
    res = st("run", "trajectory.t_end=1", "terrain=flat", "planner=mpc")
    assert res.returncode == 0, res.stderr
    [metrics] = (work / "runs").rglob("metrics.json")
    assert json.loads(metrics.read_text())["complete"] is True
