"""Which code ran (sphere_track/source_commit.py): one rule for a run's log, a calibration's
record and ablation --reuse."""

from __future__ import annotations

import subprocess

from sphere_track.source_commit import INSTALLED, git_commit, this_code


def _git(repo, *args):
    return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, check=True,
                          timeout=30).stdout.strip()


def test_a_checkouts_commit_says_when_tracked_files_were_edited(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / "a.py").write_text("x = 1\n")
    _git(repo, "add", "a.py")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "one")
    head = _git(repo, "rev-parse", "HEAD")
    assert git_commit(repo) == head
    (repo / "untracked.txt").write_text("not code\n")
    assert git_commit(repo) == head  # an untracked file is no edit of the code
    (repo / "a.py").write_text("x = 2\n")  # a run's log said HEAD alone for this (a second copy of the rule)
    assert git_commit(repo) == head + "+dirty"
    assert git_commit(tmp_path / "not-a-repo") == "unknown"
    assert git_commit(None) == INSTALLED


def test_this_code_is_this_checkouts_commit():
    from sphere_track.compose import source_checkout

    assert this_code() == git_commit(source_checkout())
