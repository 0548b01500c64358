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
fork-safe), with other threads running (a fork copies their held locks but not the threads; on
Linux counted by the kernel, so a C library's threads count too), or with the schema imported
already (the check is then ~10 ms here). A fork or pipe the system refuses (a process or file
limit) is no fork either.

The child is the parent's helper, never a second copy of the program: the caller's own Python
signal handlers (a batch script's graceful SIGTERM) do not run in it, since a signal sent to the
process group reaches it too; such a signal ends it, and the parent, which got the signal as
well, does what its handler says. A child that gives no reply within ``REPLY_TIMEOUT_S`` (stopped,
deadlocked) is killed and the check runs here.
"""

from __future__ import annotations

import os
import pickle
import select
import signal
import sys
import time
from contextlib import contextmanager
from typing import Callable, Iterator

Checker = Callable[[dict], dict]

# The child's reply is normally there ~0.1 s after it is asked (it built the schema during the
# compose); past this it is taken to be stuck, and the check runs here (~0.3 s) instead.
REPLY_TIMEOUT_S = 10.0


def _threads() -> int:
    """Threads of this process: the kernel's count where it gives one (a C library's threads,
    which ``threading`` never sees), else ``threading``'s."""
    import threading

    try:
        return max(len(os.listdir("/proc/self/task")), threading.active_count())
    except OSError:
        return threading.active_count()


def _forkable() -> bool:
    return (hasattr(os, "fork") and sys.platform != "darwin" and _threads() == 1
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


def _handled() -> list[signal.Signals]:
    """The signals this process handles in Python (a handler of ours, of Python's, of the caller's)."""
    return [s for s in signal.valid_signals() if callable(signal.getsignal(s))]


class _Child:
    """Raises OSError where the system refuses the pipes or the fork (nothing is left open)."""

    def __init__(self) -> None:
        self.pid = 0
        self._requests = self._replies = -1
        ends: list[int] = []  # the child's ends, closed here once it has them
        try:
            requests_r, self._requests = os.pipe()
            ends.append(requests_r)
            self._replies, replies_w = os.pipe()
            ends.append(replies_w)
            # blocked across the fork, so none reaches the child before its handlers are reset
            handled = _handled()
            blocked = signal.pthread_sigmask(signal.SIG_BLOCK, handled)
            try:
                self.pid = os.fork()
                if self.pid == 0:
                    self._child(handled, blocked, requests_r, replies_w)
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        except BaseException:  # refused, or interrupted: nothing left open, no child left running
            self.close()
            raise
        finally:
            for fd in ends:
                os.close(fd)

    def _child(self, handled, blocked, requests: int, replies: int) -> None:
        """The child: never returns into the parent's stack, never flushes its buffers."""
        code = 1
        try:
            for s in handled:  # a signal for the program ends the helper; the parent decides
                signal.signal(s, signal.SIG_DFL)
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
            os.close(self._requests)
            os.close(self._replies)
            _child_main(requests, replies)
            code = 0
        except BaseException:  # noqa: BLE001 - whatever it is, the parent checks in-process
            pass
        finally:
            os._exit(code)

    def ask(self, plain: dict) -> tuple[str, object] | None:
        """The child's reply for ``plain``, or None when it has none to give (in time)."""
        try:
            data = self._exchange(pickle.dumps(plain, protocol=pickle.HIGHEST_PROTOCOL),
                                  time.monotonic() + REPLY_TIMEOUT_S)
            reply = pickle.loads(data) if data else None
        except (OSError, pickle.PickleError, EOFError):
            return None
        finally:
            self.close()
        return reply if isinstance(reply, tuple) and len(reply) == 2 else None

    def _exchange(self, request: bytes, deadline: float) -> bytes | None:
        """``request`` written, the reply read to its end; None past ``deadline``. Non-blocking
        and polled: a child that does not read would hold a write larger than the pipe forever."""
        poll = select.poll()  # not select(): a caller may hold descriptors past FD_SETSIZE
        os.set_blocking(self._requests, False)
        poll.register(self._requests, select.POLLOUT)
        view = memoryview(request)
        while view:
            if not poll.poll(max(0.0, deadline - time.monotonic()) * 1000):
                return None
            try:
                view = view[os.write(self._requests, view):]
            except BlockingIOError:
                continue
        poll.unregister(self._requests)
        os.close(self._requests)
        self._requests = -1
        poll.register(self._replies, select.POLLIN)
        chunks = []
        while True:
            if not poll.poll(max(0.0, deadline - time.monotonic()) * 1000):
                return None
            chunk = os.read(self._replies, 1 << 16)
            if not chunk:
                return b"".join(chunks)
            chunks.append(chunk)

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
    """A checker (plain config -> the schema's dump; the schema's one line as UserError from the
    child, as the schema's ConfigError when checked here: ``validate_composed`` takes both) whose
    schema starts loading now in a forked child, where that is safe; the child is gone on exit."""
    from sphere_track import config_cache

    child = None
    if _forkable():
        try:
            child = _Child()
        except OSError:  # EAGAIN (a process limit), EMFILE (the file limit): checked here
            child = None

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
