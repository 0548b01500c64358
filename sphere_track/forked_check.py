"""A config's schema check in a child process forked before the compose.

``sphere-track config`` does two things that need each other only at the end: Hydra composes the
config (importing Hydra and composing: ~0.3 s) and the schema checks it (importing pydantic and
building the models: ~0.2 s). Done one after the other they are most of the command's time. Forked
first, a child imports the schema while this process composes, on the other core; it then checks
the plain config it is sent, exactly as :func:`sphere_track.config_cache.checked` does here
(it is that function, in the child), and sends back the dump or the one-line error.

The child is used only where it gives the same result as the check in this process:
- a config the cache remembers as checked needs no schema at all: the child is stopped unused;
- a config with a ``_target_`` outside this package runs its check here, so user code runs,
  prints and fails in this process as before (a packaged one, the pure-pursuit baseline, is
  checked in the child: its check is never remembered, and imports NumPy);
- anything else the child cannot do (it died, it raised something other than the schema's
  ConfigError) makes the check run here, which then raises what it raises.
No fork where it is unsafe or useless: without ``os.fork``, on macOS (system libraries that are not
fork-safe), with other threads running (a fork copies their held locks but not the threads), or
with the schema imported already (the check is then ~10 ms here).
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
from contextlib import contextmanager
from typing import Callable, Iterator

Checker = Callable[[dict], dict]


def _forkable() -> bool:
    import threading

    return (hasattr(os, "fork") and sys.platform != "darwin" and threading.active_count() == 1
            and "sphere_track.schema.run" not in sys.modules)


def _user_code(value) -> bool:
    """Whether ``value`` names a ``_target_`` outside this package: the check imports it."""
    if isinstance(value, dict):
        target = value.get("_target_")
        if isinstance(target, str) and not target.startswith("sphere_track."):
            return True
        return any(_user_code(v) for v in value.values())
    if isinstance(value, list):
        return any(_user_code(v) for v in value)
    return False


def _read_all(fd: int) -> bytes:
    chunks = []
    while chunk := os.read(fd, 1 << 16):
        chunks.append(chunk)
    return b"".join(chunks)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _child_main(requests: int, replies: int) -> None:
    """The child: the schema imported (its models built) while the parent composes, then one
    plain config read until EOF, checked, and ``("ok", dump)`` or ``("error", line)`` written."""
    from sphere_track import config_cache
    from sphere_track.schema import ConfigError

    plain = pickle.loads(_read_all(requests))
    try:
        reply = ("ok", config_cache.checked(plain))
    except ConfigError as exc:
        reply = ("error", str(exc))
    _write_all(replies, pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL))


class _Child:
    def __init__(self) -> None:
        requests_r, self._requests = os.pipe()
        self._replies, replies_w = os.pipe()
        self.pid = os.fork()
        if self.pid == 0:  # the child: never returns into the parent's stack, never flushes its buffers
            code = 1
            try:
                os.close(self._requests)
                os.close(self._replies)
                _child_main(requests_r, replies_w)
                code = 0
            except BaseException:  # noqa: BLE001 - whatever it is, the parent checks in-process
                pass
            finally:
                os._exit(code)
        os.close(requests_r)
        os.close(replies_w)

    def ask(self, plain: dict) -> tuple[str, object] | None:
        """The child's reply for ``plain``, or None when it has none to give."""
        try:
            _write_all(self._requests, pickle.dumps(plain, protocol=pickle.HIGHEST_PROTOCOL))
            os.close(self._requests)
            self._requests = -1
            data = _read_all(self._replies)
            reply = pickle.loads(data) if data else None
        except (OSError, pickle.PickleError, EOFError):
            return None
        finally:
            self.close()
        return reply if isinstance(reply, tuple) and len(reply) == 2 else None

    def close(self) -> None:
        for fd in (self._requests, self._replies):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._requests = self._replies = -1
        if self.pid:
            try:
                os.kill(self.pid, signal.SIGKILL)  # done with, or not needed: no reason to let it finish
            except ProcessLookupError:
                pass
            try:
                os.waitpid(self.pid, 0)
            except ChildProcessError:
                pass
            self.pid = 0


@contextmanager
def started() -> Iterator[Checker]:
    """A checker (plain config -> the schema's dump; UserError with the schema's one line) whose
    schema starts loading now in a forked child, where that is safe; the child is gone on exit."""
    from sphere_track import config_cache

    child = _Child() if _forkable() else None

    def checker(plain: dict) -> dict:
        from sphere_track.compose import UserError

        key = config_cache.check_key(plain)
        dump = config_cache.checked_dump(key) if key is not None else None
        if child is None or dump is not None or _user_code(plain):
            if child is not None:
                child.close()
            return dump if dump is not None else config_cache.checked(plain)
        reply = child.ask(plain)
        if reply is None:
            return config_cache.checked(plain)
        kind, value = reply
        if kind == "ok" and isinstance(value, dict):
            return value
        if kind == "error" and isinstance(value, str):
            raise UserError(value)
        return config_cache.checked(plain)

    try:
        yield checker
    finally:
        if child is not None:
            child.close()
