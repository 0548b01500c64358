"""Which code ran: the git commit of this package's checkout, for a run's log, a calibration's
record and an ablation's reuse of paper runs (one rule for all three)."""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

INSTALLED = "unknown (installed package, not a source checkout)"


def git_commit(repo: Path | None) -> str:
    """HEAD of ``repo``, with "+dirty" if a tracked file differs from it; "unknown" outside a
    checkout (None: an installed package, whose version is recorded beside)."""
    if repo is None:
        return INSTALLED
    try:
        out = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if out.returncode != 0:
        return "unknown"
    return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


@functools.cache  # once per process: a pool worker's jobs all run the code it loaded
def this_code() -> str:
    """The commit of the code this process runs: its source checkout's (an editable install), or
    INSTALLED for a wheel (a venv inside some other repository is not that repository's code)."""
    from sphere_track.compose import UserError, source_checkout

    try:
        return git_commit(source_checkout())
    except UserError:
        return git_commit(None)
