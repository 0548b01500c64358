"""`sphere-track … | head`: the reader of the command's output went away.

Typer (Click) ends a command whose own write to a closed pipe fails quietly, with exit 1. Hydra's
writes are not the command's: `--info` and `--hydra-help` go through ``logging``, whose handlers
catch the error, print ``--- Logging error ---`` with a traceback to stderr and go on
(`sphere-track run --info | head`: some 4,000 lines, exit 0); `--cfg` writes inside Hydra's error
reporter, which printed the BrokenPipeError's traceback.

Within :func:`quiet`, ``sys.stdout`` and ``sys.stderr`` are the streams they were, except that a
write to a closed pipe points the stream at ``/dev/null`` (what follows goes nowhere, as it would
have) and raises nothing, wherever it is made (our commands, Hydra's prints, the logging handlers,
which take ``sys.stdout`` when Hydra configures them). The command finishes what it was doing (a
run still writes its run dir) and exits 1, as Typer does for a failed write.
"""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager
from typing import Iterator

from sphere_track.cli.exit_codes import EXIT_FAILED

EXIT_CLOSED_PIPE = EXIT_FAILED  # Typer's (Click's) code for a write to a closed pipe


def _to_devnull(stream) -> bool:
    """Point ``stream``'s file descriptor at /dev/null; False when it has none."""
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        return False
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
    finally:
        os.close(devnull)
    return True


class _Quiet:
    """``stream`` whose writes to a closed pipe point it at /dev/null and succeed (``closed`` says so)."""

    def __init__(self, stream, closed: list[bool]) -> None:
        self._stream, self._closed = stream, closed

    def _gone(self) -> None:
        if _to_devnull(self._stream):
            self._closed.append(True)
        else:
            raise

    def write(self, text):
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._gone()
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._gone()

    def __getattr__(self, name: str):  # fileno, isatty, encoding, buffer, ...: the stream's own
        return getattr(self._stream, name)


@contextmanager
def quiet() -> Iterator[None]:
    """Output to a closed pipe ends in silence and exit 1 (see the module doc)."""
    closed: list[bool] = []
    streams = sys.stdout, sys.stderr
    # a stream that is None (the process started with it closed) stays None: print() skips it
    sys.stdout, sys.stderr = (None if s is None else _Quiet(s, closed) for s in streams)
    try:
        yield
    except SystemExit as exc:
        if closed and not exc.code:
            raise SystemExit(EXIT_CLOSED_PIPE) from None
        raise
    finally:
        sys.stdout, sys.stderr = streams
    if closed:
        raise SystemExit(EXIT_CLOSED_PIPE)
