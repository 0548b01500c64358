"""Review of `sphere-track config`'s forked schema check (sphere_track/forked_check.py): the ways a
forked child can make the command differ from the check in its own process, each reproduced in a
real process that forks (a pytest worker has the schema imported: it never forks), each with the
answer the check in-process gives (Typer's runner, here) to compare with."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap

from conftest import ENV, REPO, run_cli
from test_forked_check import PRELUDE

HELPERS = PRELUDE + textwrap.dedent("""
    def open_fds():
        return set(map(int, os.listdir("/proc/self/fd")))
""")


def _script(body: str, tmp_path, *args: str, timeout: float = 90) -> dict:
    """``HELPERS + body`` in a process of its own session (its group killed if it outlives
    ``timeout``: a hung child must not outlive the test); the JSON its last line prints."""
    env = {**ENV, "SPHERE_TRACK_CACHE": str(tmp_path / "cache")}
    proc = subprocess.Popen([sys.executable, "-c", HELPERS + textwrap.dedent(body), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=REPO, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise AssertionError(f"the command hung (killed after {timeout} s)") from None
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


def test_a_fork_or_pipe_the_system_refuses_leaves_the_check_in_process(tmp_path):
    """fork() refused (EAGAIN: a user's process limit, a container's pids.max) or a pipe refused
    (EMFILE: the file limit, `ulimit -n 6` from a shell) is no reason for the command to fail:
    it was a traceback and exit 1; the check runs here instead, and no descriptor is left open."""
    res = _script("""
        import errno, resource
        res = {}
        real_fork = os.fork
        def refused():
            raise BlockingIOError(errno.EAGAIN, "Resource temporarily unavailable")
        os.fork = refused
        before = open_fds()
        res["fork_refused"] = config("planner=mpc", "seed=21")
        res["fork_refused_bad"] = config("planner=mpc", "planner.horizon=-1")
        res["fork_fds_left"] = sorted(open_fds() - before)
        os.fork = real_fork

        # a real file limit with three descriptors free: the first pipe gets two, the second none
        soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        probe = os.open(os.devnull, os.O_RDONLY)  # the lowest free number, which listdir's own fd takes
        os.close(probe)
        taken = open_fds() - {probe}
        limit = next(n for n in range(3, soft) if n - len([fd for fd in taken if fd < n]) == 3)
        resource.setrlimit(resource.RLIMIT_NOFILE, (limit, hard))
        res["pipe_refused"] = config("planner=mpc", "seed=22")
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
        res["pipe_fds_left"] = sorted(open_fds() - taken - {probe})
        print(json.dumps(res))
    """, tmp_path)
    code, out, _ = run_cli("config", "planner=mpc", "seed=21")
    assert res["fork_refused"]["code"] == 0 == code and res["fork_refused"]["out"] == out
    code, _, err = run_cli("config", "planner=mpc", "planner.horizon=-1")
    assert res["fork_refused_bad"]["code"] == 2 == code and res["fork_refused_bad"]["err"] == err
    code, out, _ = run_cli("config", "planner=mpc", "seed=22")
    assert res["pipe_refused"]["code"] == 0 == code and res["pipe_refused"]["out"] == out
    assert res["fork_fds_left"] == [] and res["pipe_fds_left"] == []
    assert res["pipe_refused"]["schema_here"] is True  # the check ran here


def test_no_fork_beside_a_thread_that_threading_does_not_know_of(tmp_path):
    """A thread a C library starts (OpenBLAS's pool when NumPy is imported with
    OPENBLAS_NUM_THREADS>1, a Rust runtime's) is not in ``threading.active_count()``; a fork
    beside it copies the locks it holds into a child that may then wait on them forever."""
    res = _script("""
        import _thread, threading, time
        alone = forked_check._forkable()
        held = _thread.allocate_lock()
        held.acquire()
        _thread.start_new_thread(held.acquire, ())  # an OS thread of the process, unknown to threading
        time.sleep(0.05)
        print(json.dumps({"alone": alone, "known": threading.active_count(),
                          "os_threads": len(os.listdir("/proc/self/task")), "beside": forked_check._forkable()}))
    """, tmp_path)
    assert res["alone"] is True and res["known"] == 1 and res["os_threads"] == 2
    assert res["beside"] is False


def test_the_callers_signal_handlers_do_not_run_in_the_child(tmp_path):
    """A batch script's SIGTERM handler (a graceful stop: it logs, saves, sets a flag) that calls
    the library's `config`: a SIGTERM to the process group (scancel, a supervisor's stop) reached
    the child too, which ran the caller's handler as a second copy of the caller. The child ends
    on it instead, and the check gives its answer here."""
    log = tmp_path / "handled"
    res = _script("""
        import signal, time
        def graceful(signum, frame):
            with open(sys.argv[1], "a") as f:
                f.write(f"{os.getpid()}\\n")
        signal.signal(signal.SIGTERM, graceful)

        class Signalled(forked_check._Child):
            def __init__(self):
                super().__init__()
                time.sleep(0.1)  # the child is past the fork (a signal that comes sooner is dropped with it)
                os.kill(self.pid, signal.SIGTERM)  # the group's signal, as it reaches the child
        forked_check._Child = Signalled
        res = {"valid": config("planner=mpc", "seed=23"), "bad": config("planner=mpc", "planner.horizon=-4")}
        res["handled_in"] = open(sys.argv[1]).read().split() if os.path.exists(sys.argv[1]) else []
        print(json.dumps(res))
    """, tmp_path, str(log))
    assert res["handled_in"] == []  # the parent got no SIGTERM; the child ran nobody's handler
    code, out, _ = run_cli("config", "planner=mpc", "seed=23")
    assert res["valid"]["code"] == 0 == code and res["valid"]["out"] == out and res["valid"]["children"] == "none"
    code, _, err = run_cli("config", "planner=mpc", "planner.horizon=-4")
    assert res["bad"]["code"] == 2 == code and res["bad"]["err"] == err


def test_a_child_that_never_answers_does_not_hang_the_command(tmp_path):
    """A child that never reads nor answers (stopped: `kill -STOP`, a debugger; or deadlocked) held
    the command forever: waiting for the reply, or, for a config larger than a pipe holds (64 KiB),
    already writing it. After REPLY_TIMEOUT_S the child is killed and the check runs here."""
    long_name = "x" * 100_000  # the request: > 64 KiB
    res = _script(f"""
        import time
        forked_check.REPLY_TIMEOUT_S = 1.0
        forked_check._child_main = lambda requests, replies: time.sleep(300)
        t0 = time.monotonic()
        res = {{"small": config("planner=mpc", "seed=24"), "large": config("planner=mpc", "planner.name={long_name}")}}
        res["seconds"] = time.monotonic() - t0
        print(json.dumps(res))
    """, tmp_path, timeout=60)
    code, out, _ = run_cli("config", "planner=mpc", "seed=24")
    assert res["small"]["code"] == 0 == code and res["small"]["out"] == out and res["small"]["children"] == "none"
    code, out, err = run_cli("config", "planner=mpc", f"planner.name={long_name}")
    assert (res["large"]["code"], res["large"]["out"], res["large"]["err"]) == (code, out, err)
    assert res["large"]["children"] == "none" and res["seconds"] < 30


# The packaged configs and some mistakes: what the forked check prints is what the check here does,
# byte for byte (stdout, stderr, exit code), and the parent never imported the schema.
CASES = [
    *(f"planner={p}" for p in ("mpc", "mpc_oracle", "anmpc_small", "anmpc_large", "anmpc_small_paper",
                               "anmpc_large_paper", "vanmpc", "vanmpc_paper", "pure_pursuit")),
    *(f"terrain={t}" for t in ("flat", "grass", "hollow_tiles", "rubber", "varied")),
    *(f"experiment={e}" for e in ("paper", "table1", "table2", "varied")),
    "trajectory=gerono trajectory.scale=0", "uncertainty.nope=1", "controller.htsmc.mu=100",
    "planner.dt_s=0.013", "robot.beta_max=0.0001", "backend=robot backend.key_file=/nonexistent",
]


def test_the_forked_check_prints_what_the_check_here_prints(tmp_path):
    res = _script("""
        res = [config(*case.split()) for case in json.loads(sys.argv[1])]
        print(json.dumps({"results": res, "schema_here": "sphere_track.schema.run" in sys.modules}))
    """, tmp_path, json.dumps(CASES), timeout=120)
    assert res["schema_here"] is False  # every check was the child's
    for case, got in zip(CASES, res["results"], strict=True):
        assert (got["code"], got["out"], got["err"]) == run_cli("config", *case.split()), case
        assert got["children"] == "none", case
