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

A write that fails for want of room (a full disk, a quota, ``> /dev/full``) or an I/O error ends
the same way, but is said, in one line on stderr: the output the user asked for is not there
(before, a traceback; from Hydra's logging, a ``--- Logging error ---`` per line and exit 0).
"""

from __future__ import annotations

import errno
import os
import sys
from contextlib import contextmanager
from typing import Iterator

from sphere_track.cli.exit_codes import EXIT_FAILED

EXIT_CLOSED_PIPE = EXIT_FAILED  # Typer's (Click's) code for a write to a closed pipe
# a write that cannot succeed later: the reader gone, no room, the device failing (not EAGAIN, EINTR)
_LOST = frozenset({errno.EPIPE, errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO})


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
    """``stream`` whose writes to a closed pipe (or a full disk) point it at /dev/null and succeed
    (``lost`` says so: the stream's name and the error)."""

    def __init__(self, stream, name: str, lost: list[tuple[str, OSError]]) -> None:
        self._stream, self._name, self._lost = stream, name, lost

    def _gone(self, exc: OSError) -> None:
        if exc.errno not in _LOST or not _to_devnull(self._stream):
            raise exc
        self._lost.append((self._name, exc))

    def write(self, text):
        try:
            return self._stream.write(text)
        except OSError as exc:
            self._gone(exc)
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except OSError as exc:
            self._gone(exc)

    def __getattr__(self, name: str):  # fileno, isatty, encoding, buffer, ...: the stream's own
        return getattr(self._stream, name)


class _Nowhere:
    """A stream the process started without (``cmd >&-``: sys.stdout is None), where print()
    dropped what was written without a word and the command exited 0. A write to it is output
    lost, as one to a closed pipe is (``cat >&-`` exits 1)."""

    encoding, errors = "utf-8", "strict"

    def __init__(self, name: str, lost: list[tuple[str, OSError]]) -> None:
        self._name, self._lost = name, lost

    def write(self, text):
        if text:
            self._lost.append((self._name, OSError(errno.EBADF, f"{self._name} is closed")))
        return len(text)

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return False


@contextmanager
def quiet() -> Iterator[None]:
    """Output to a closed pipe ends in silence and exit 1 (see the module doc)."""
    lost: list[tuple[str, OSError]] = []
    streams = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = (_Nowhere(name, lost) if s is None else _Quiet(s, name, lost)
                              for s, name in zip(streams, ("stdout", "stderr")))
    try:
        yield
    except SystemExit as exc:
        if exc.code or not lost:  # an error's own code stands; a success whose output was lost is 1
            raise
    finally:
        sys.stdout, sys.stderr = streams
    if lost:
        _say(lost, streams[1])
        raise SystemExit(EXIT_CLOSED_PIPE)


def _say(lost: list[tuple[str, OSError]], stderr) -> None:
    """One line on stderr for the first write that failed for another reason than a reader gone."""
    failed = next(((name, exc) for name, exc in lost if exc.errno != errno.EPIPE and name != "stderr"), None)
    if failed is None or stderr is None:
        return
    try:
        stderr.write(f"error: could not write to {failed[0]}: {failed[1].strerror or failed[1]}\n")
        stderr.flush()
    except (OSError, ValueError):
        pass
