"""Walking a directory tree through its symbolic links to directories, each real directory once.

``os.walk`` and ``Path.rglob`` (Python < 3.13) do not enter a linked directory unless told to, and
told to, they walk a link loop forever and a directory linked from two places twice. A dir of
links to the runs one compares, or a config group folder linked from a shared one, is a usual
layout: both the report's search for run logs and the config cache's stamps walk it so."""

from __future__ import annotations

import os
from collections.abc import Iterator


def walk_linked(root, skip: frozenset[str] = frozenset()) -> Iterator[tuple[str, str, list[str]]]:
    """(directory as reached, its real path, its file names sorted) for each directory under
    ``root``, subdirectories in name order, those named in ``skip`` left out; a directory
    reached again (a link to one also under root, a link loop) is not walked again."""
    walked: set[str] = set()
    for here, dirs, files in os.walk(root, followlinks=True):
        real = os.path.realpath(here)
        if real in walked:
            dirs[:] = []
            continue
        walked.add(real)
        dirs[:] = sorted(d for d in dirs if d not in skip)
        yield here, real, sorted(files)
