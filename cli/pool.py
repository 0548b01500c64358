"""A pool of long-lived worker processes, each running many tasks: the engine under `paper`.

Why a pool of our own rather than Hydra's joblib launcher, or joblib's reusable executor:

- ONE pool for everything `paper` does: the jobs of all three sweeps (and every seed) share the
  same workers, and so do the report's log reading and figure rendering afterwards.  A worker pays
  its interpreter start and its imports (CasADi, SciPy, Hydra, matplotlib) once, and whatever a
  library caches in the process (compiled functions, parsed configs, font caches) serves every
  later task.  With the joblib launcher each sweep was a Hydra multirun in a child process of its
  own, so each sweep paid a cold start, Hydra's validation of every job in the parent, and loky's
  worker start.
- A worker that dies (a segfault inside a solver, the OOM killer) costs the one task it was
  running: the parent sees the process's sentinel, reports that task lost and starts a replacement.
  joblib's executor marks every pending task of the batch broken instead.
- Ctrl-C is ours to order: workers ignore SIGINT, and the parent, on the first Ctrl-C, stops
  handing out tasks and sends each busy worker ONE SIGTERM, which the task's own handler turns into
  "stop at the next step" (`cli.task.request_stop`); the tasks in flight then return normally.  A
  second Ctrl-C kills the workers.  During ``run`` the parent's Ctrl-C is an event its wait
  watches, not an exception raised wherever it lands (``_InterruptsAsEvents``).
- The parent always knows which task each worker holds (one pipe per worker), and needs no
  dependency beyond the standard library.

Workers are started with the ``spawn`` method: no state of the parent (threads, open files, a
half-built Rich display) is copied into them, and the behaviour is the same on Linux and macOS.
A pool given ``preload`` modules uses ``forkserver`` instead where the platform has it: one
spawned server process imports those modules (CasADi, SciPy, Hydra, matplotlib: ~2 s of CPU)
once, and each worker is forked from it, with the imports done and none of the parent's state,
instead of paying the interpreter's start and the imports itself.  A worker gets the parent's
environment as it is when the worker starts, as a spawned one does (a forked one would
otherwise have the server's).
A task is a module-level function and its arguments (pickled by reference and by value).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

OK = "ok"            # the task returned; value is its result
ERROR = "error"      # the task raised; value is "Type: first line"
LOST = "lost"        # the worker died while running it; value says how
CANCELLED = "cancelled"  # never started (the pool was interrupted first)


@dataclass(frozen=True)
class Outcome:
    status: str
    value: Any = None
    worker: int = -1        # the worker process's pid
    wall_s: float = 0.0


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _exit_at_once() -> None:
    """A worker told to stop leaves without the interpreter's teardown: finalising CasADi,
    matplotlib, pandas and the rest took 0.3-0.5 s a worker, all of it in the command's wall time
    (``close`` waits for the workers), and does nothing a worker whose tasks are all done needs.
    What it wrote goes out first: Python's buffered streams and any logging handler."""
    import logging
    import sys

    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    logging.shutdown()
    os._exit(0)


def _worker_main(conn: Connection, env: dict[str, str], log_path: str | None,
                 init: Callable[[], None] | None) -> None:
    """A worker's life: set up once, then run tasks until told to stop (None) or the parent goes.
    ``env`` is the whole environment the worker runs with (the parent's and the pool's own)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what a Ctrl-C means
    if os.environ != env:  # a forked worker has its server's environment, not the parent's now
        os.environ.clear()
        os.environ.update(env)
    if log_path:
        # Solvers print to the C-level stdout (IPOPT's banner): both fds go to the pool's log so
        # nothing interleaves with the parent's progress line.
        fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
    if init is not None:
        try:
            init()
        except Exception:  # noqa: BLE001 - a failed warm-up only costs time: the task imports again
            traceback.print_exc()
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        if msg is None:
            _exit_at_once()
        tid, fn, args = msg
        t0 = time.perf_counter()
        try:
            reply = (tid, OK, fn(*args), time.perf_counter() - t0)
        except KeyboardInterrupt:
            conn.send((tid, ERROR, "KeyboardInterrupt: stopped", time.perf_counter() - t0))
            return
        except BaseException as exc:  # noqa: BLE001 - one task's failure is that task's outcome
            traceback.print_exc()
            reply = (tid, ERROR, _first_line(exc), time.perf_counter() - t0)
        try:
            conn.send(reply)
        except (OSError, ValueError):
            return  # the parent is gone
        except Exception as exc:  # noqa: BLE001 - a result that does not pickle is that task's error
            conn.send((tid, ERROR, f"result not sent: {_first_line(exc)}", reply[3]))


def _stop_fork_server(unused: bool = False) -> None:
    """Stop this process's fork server once its workers are gone, and wait for it: its imports
    (~200 MB) are not kept for the rest of the process, and the CPU its workers used is counted
    in this process's children (they are the server's children, which it waited for), as a
    spawned worker's is.  A later pool starts a new one.  (multiprocessing's own stop, which its
    tests use; left alone where it has none.)

    ``unused``: no worker was ever forked from it (a `paper` whose checks failed, or a Ctrl-C
    before the first run).  The server may still be importing then, and asked to stop it would
    first finish its imports (~2 s of CPU) for nothing; it is killed instead, which it can be:
    it has no children and holds nothing but its imports."""
    from multiprocessing import forkserver

    server = getattr(forkserver, "_forkserver", None)
    stop = getattr(server, "_stop", None)
    if stop is None:
        return
    pid = getattr(server, "_forkserver_pid", None)
    if unused and pid is not None:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass  # gone already; _stop reaps it either way
    stop()


class _InterruptsAsEvents:
    """For the length of a ``run``: SIGINT, and SIGTERM where it means the same
    (``signal.default_int_handler``, as `paper` sets it), counted and written to a pipe that the
    run's ``wait`` watches, instead of raised as KeyboardInterrupt wherever the parent happens to
    be.  Raised, an interrupt that landed in the bookkeeping between two waits (receiving a
    result, the caller's ``on_done``, a worker's start) left the pool's loop without telling the
    busy workers: ``close`` then waited 10 s and killed them, their runs with unfinished logs and
    no metrics.json.  Only on the main thread (the only one Python runs signal handlers on);
    elsewhere the KeyboardInterrupt path stays."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.count = 0
        self.waitable: list[int] = []
        self._saved: dict[int, Any] = {}
        self._fds: tuple[int, int] | None = None

    def __enter__(self) -> "_InterruptsAsEvents":
        import threading

        if threading.current_thread() is not threading.main_thread():
            return self
        ours = [s for s in self.SIGNALS if signal.getsignal(s) is signal.default_int_handler]
        if ours:
            r, w = os.pipe()
            os.set_blocking(r, False)
            os.set_blocking(w, False)
            self._fds, self.waitable = (r, w), [r]
            for s in ours:
                self._saved[s] = signal.signal(s, self._on_signal)
        return self

    def _on_signal(self, signum, frame) -> None:
        self.count += 1
        try:
            os.write(self._fds[1], b"\0")
        except OSError:
            pass  # the pipe is full: the wait wakes already

    def drain(self) -> None:
        if self._fds is not None:
            try:
                os.read(self._fds[0], 4096)
            except (BlockingIOError, OSError):
                pass

    def __exit__(self, *exc) -> None:
        for s, h in self._saved.items():
            signal.signal(s, h)
        if self._fds is not None:
            for fd in self._fds:
                os.close(fd)
        self._fds, self.waitable = None, []


class _Worker:
    def __init__(self, ctx, env: dict[str, str], log_path: str | None, init) -> None:
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, env, log_path, init), daemon=True)
        self.proc.start()
        child.close()
        self.task: int | None = None
        self.started = 0.0


class WorkerPool:
    """``jobs`` worker processes, kept for the pool's life (use as a context manager).

    ``env`` is set in each worker before ``init`` runs (e.g. imports that warm it up); their
    stdout and stderr go to ``log_path`` when given.  ``preload``: modules to import once in a
    fork server that the workers are forked from (the module docstring); the server is this
    process's (multiprocessing keeps one per process), started with the pool and stopped when
    it closes, so one pool at a time uses it."""

    def __init__(self, jobs: int, env: dict[str, str] | None = None, log_path: Path | None = None,
                 init: Callable[[], None] | None = None, preload: Sequence[str] = ()) -> None:
        self._env = dict(env or {})
        self._log = str(log_path) if log_path else None
        self._init = init
        self._jobs = max(1, jobs)
        self.workers: list[_Worker] = []
        self._forked = False  # a worker was started (from the fork server, when there is one)
        self.interrupted = False
        if preload and "forkserver" in mp.get_all_start_methods():
            from multiprocessing import forkserver

            self._ctx = mp.get_context("forkserver")
            self._ctx.set_forkserver_preload(list(preload))
            # The server starts now and imports while this process goes on (a `paper`'s checks
            # and composes); a worker's start waits for the server's imports, so the workers
            # start when the first tasks are handed out.
            forkserver.ensure_running()
        else:
            self._ctx = mp.get_context("spawn")
            self._start_workers()  # their interpreters and imports overlap what this process does next

    def _start_workers(self) -> None:
        if not self.workers:
            self._forked = True
            self.workers = [self._start() for _ in range(self._jobs)]

    def _start(self) -> _Worker:
        return _Worker(self._ctx, {**os.environ, **self._env}, self._log, self._init)

    @property
    def size(self) -> int:
        return len(self.workers) or self._jobs

    def run(self, tasks: Sequence[tuple[Callable, tuple]],
            on_done: Callable[[int, Outcome], None] | None = None) -> list[Outcome]:
        """Every task on the first idle worker, in the given order; outcomes in task order.

        A Ctrl-C (KeyboardInterrupt in this process) stops the hand-out: busy workers get one
        SIGTERM each and are waited for, the rest is CANCELLED and ``interrupted`` is set; a second
        Ctrl-C kills the busy workers (their tasks LOST) and returns at once."""
        with _InterruptsAsEvents() as signals:
            return self._run(tasks, on_done, signals)

    def _run(self, tasks, on_done, signals: "_InterruptsAsEvents") -> list[Outcome]:
        if tasks:
            self._start_workers()
        out: list[Outcome | None] = [None] * len(tasks)
        queue = list(range(len(tasks)))
        queue.reverse()  # pop() from the end = the first task first
        seen = 0  # interrupts acted on

        def finish(i: int, o: Outcome) -> None:
            out[i] = o
            if on_done is not None:
                on_done(i, o)

        while True:
            if signals.count > seen:  # an interrupt that came while this process did its bookkeeping
                seen = signals.count
                busy = [w for w in self.workers if w.task is not None]
                if self.interrupted or seen > 1:
                    self.interrupted = True
                    self._kill(busy, finish)
                    break
                self._interrupt(busy)
            if not self.interrupted:
                for k, w in enumerate(self.workers):
                    if w.task is not None or not queue:
                        continue
                    if not w.proc.is_alive():  # died while idle (it had sent its last result)
                        w.proc.join(timeout=1)
                        w = self.workers[k] = self._start()
                    i = queue.pop()
                    fn, args = tasks[i]
                    try:
                        w.conn.send((i, fn, args))
                    except (OSError, ValueError):
                        queue.append(i)  # gone between the check and the send: replaced next round
                        continue
                    w.task, w.started = i, time.perf_counter()
            busy = [w for w in self.workers if w.task is not None]
            if not busy:
                break
            try:
                ready = wait([w.conn for w in busy] + [w.proc.sentinel for w in busy] + signals.waitable)
            except KeyboardInterrupt:  # a handler of someone else's raised (or run() is not on the main thread)
                if self.interrupted:
                    self._kill(busy, finish)
                    break
                self._interrupt(busy)
                continue
            signals.drain()
            for w in busy:
                if w.conn not in ready and w.proc.sentinel not in ready:
                    continue
                msg = None
                if w.conn in ready:
                    try:
                        msg = w.conn.recv()
                    except (EOFError, OSError):
                        msg = None  # the pipe closed without a reply: the worker is gone
                if msg is not None:
                    tid, status, value, wall = msg
                    w.task = None
                    finish(tid, Outcome(status, value, w.proc.pid or -1, wall))
                    continue
                # no reply, and the process (or its end of the pipe) is gone: its task is lost
                w.proc.join(timeout=5)
                finish(w.task, Outcome(LOST, f"worker process died (exit code {w.proc.exitcode})",
                                       w.proc.pid or -1, time.perf_counter() - w.started))
                w.task = None
                w.conn.close()
                self.workers[self.workers.index(w)] = self._start()
        if signals.count > seen:  # pressed as the last task ended: still the caller's interrupt
            self.interrupted = True
        for i, o in enumerate(out):
            if o is None:
                out[i] = Outcome(CANCELLED)
        return out  # type: ignore[return-value]

    def _interrupt(self, busy: list[_Worker]) -> None:
        """The first interrupt: no more hand-out, and each busy worker's task told to stop (SIGTERM)."""
        self.interrupted = True
        for w in busy:
            if w.proc.pid is not None:
                try:
                    os.kill(w.proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass

    def _kill(self, busy: list[_Worker], finish) -> None:
        for w in busy:
            w.proc.kill()
            w.proc.join(timeout=5)
            finish(w.task, Outcome(LOST, "killed (second interrupt)", w.proc.pid or -1,
                                   time.perf_counter() - w.started))
            w.task = None
        self.workers = [w for w in self.workers if w.proc.is_alive()]

    def starmap(self, fn: Callable, items: Sequence[tuple],
                on_each: Callable[[int, int], None] | None = None) -> list:
        """``[fn(*args) for args in items]`` across the workers, results in order, calling
        ``on_each(done, total)`` as tasks finish (``report.collect.Mapper``).  A task a worker
        could not finish (it died) is run again here, so the result is the serial one; a task
        that raised raises here."""
        done = [0]

        def tick(i: int, o: Outcome) -> None:
            done[0] += 1
            if on_each is not None:
                on_each(done[0], len(items))

        outcomes = self.run([(fn, tuple(a)) for a in items], on_done=tick)
        if self.interrupted:
            raise KeyboardInterrupt
        results = []
        for args, o in zip(items, outcomes):
            if o.status == OK:
                results.append(o.value)
            elif o.status == ERROR:
                raise RuntimeError(f"{getattr(fn, '__name__', fn)}: {o.value}")
            else:
                results.append(fn(*args))
        return results

    def close(self) -> None:
        for w in self.workers:
            try:
                w.conn.send(None)
            except (OSError, ValueError):
                pass
        for w in self.workers:
            w.proc.join(timeout=10)
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join(timeout=5)
            w.conn.close()
        self.workers = []
        if self._ctx.get_start_method() == "forkserver":
            _stop_fork_server(unused=not self._forked)

    def __enter__(self) -> "WorkerPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
