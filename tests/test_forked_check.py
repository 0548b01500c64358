"""`sphere-track config` checks the schema in a child forked before the compose
(sphere_track/forked_check.py): the same output, the same one-line errors and the same remembered
checks as the check in-process, and the check in-process whenever the child cannot give them."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

from conftest import ENV, REPO, run_cli

# The command in a process of its own that forks, as a notebook or a batch script calls the library
# (a pytest worker has the schema imported: it never forks): exit code (or the exception the
# command itself raised), stdout, stderr, whether a child was left behind and whether the parent
# imported the schema (if not, the child did the check). tests/test_forked_check_review.py too.
PRELUDE = textwrap.dedent("""
    import io, json, os, sys, time
    from contextlib import redirect_stdout, redirect_stderr
    from sphere_track.cli.main import main
    from sphere_track import config_cache, forked_check

    def config(*args):
        out, err = io.StringIO(), io.StringIO()
        with redirect_stdout(out), redirect_stderr(err):
            try:
                main(["config", *args])
                code = 0
            except SystemExit as exc:
                code = exc.code or 0
            except Exception as exc:  # the command itself failed: never what the check in-process does
                code = repr(exc)
        try:
            children = "left" if os.waitpid(-1, os.WNOHANG) else "none"
        except ChildProcessError:
            children = "none"
        return {"code": code, "out": out.getvalue(), "err": err.getvalue(), "children": children,
                "schema_here": "sphere_track.schema.run" in sys.modules}
""")

# One process, four cases in the order the parent's modules allow: the schema must stay out of the
# parent for the first three to show that the child did the check.
SCRIPT = PRELUDE + textwrap.dedent("""
    from sphere_track.compose import compose, to_plain

    def checked(*args):
        res = config(*args)
        res["remembered"] = res["code"] == 0 and config_cache.passed_before(config_cache.check_key(to_plain(compose(list(args), cached=True))))
        return res

    import threading
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    res = {"beside_a_thread": forked_check._forkable()}
    stop.set()
    other.join()
    for _ in range(500):  # join() returns before the kernel has let the thread go (/proc/self/task)
        if len(os.listdir("/proc/self/task")) == 1:
            break
        time.sleep(0.01)
    res["forkable"] = forked_check._forkable()
    res["valid"] = checked("planner=anmpc_large", "terrain=rubber", "seed=11")
    res["bad"] = checked("planner=mpc", "planner.horizon=-1")
    res["again"] = checked("planner=anmpc_large", "terrain=rubber", "seed=11")
    res["pursuit"] = checked("planner=pure_pursuit", "terrain=rubber")  # a packaged _target_: the child's
    forked_check._child_main = lambda requests, replies: os._exit(3)  # a child that dies unanswered
    res["died_bad"] = checked("planner=vanmpc", "planner.horizon=-2")
    res["died_valid"] = checked("planner=mpc", "terrain=flat", "seed=12")
    print(json.dumps(res))
""")


def test_the_forked_check_is_the_check_in_process(tmp_path):
    env = {**ENV, "SPHERE_TRACK_CACHE": str(tmp_path / "cache")}
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["beside_a_thread"] is False and res["forkable"] is True  # a fork copies no thread

    # the same YAML as the check in this process gives (a pytest worker: no fork), and the schema
    # was never imported into the parent: the child checked it, and left the check remembered
    code, out, err = run_cli("config", "planner=anmpc_large", "terrain=rubber", "seed=11")
    assert (res["valid"]["code"], res["valid"]["out"]) == (0, out) and code == 0
    assert res["valid"]["schema_here"] is False and res["valid"]["remembered"] is True
    assert res["valid"]["children"] == "none"

    # a schema error: exit 2 and the in-process check's one line, from the child
    code, _, err = run_cli("config", "planner=mpc", "planner.horizon=-1")
    assert code == 2 and "planner.horizon" in err
    assert res["bad"]["code"] == 2 and res["bad"]["err"] == err
    assert res["bad"]["schema_here"] is False and res["bad"]["children"] == "none"

    # remembered: the child is stopped unused, and none is left behind
    assert res["again"]["out"] == res["valid"]["out"] and res["again"]["children"] == "none"
    assert res["again"]["schema_here"] is False

    # a packaged _target_ (never remembered: it imports the target) is checked in the child too
    code, out, _ = run_cli("config", "planner=pure_pursuit", "terrain=rubber")
    assert code == 0 and (res["pursuit"]["code"], res["pursuit"]["out"]) == (0, out)
    assert res["pursuit"]["schema_here"] is False and res["pursuit"]["children"] == "none"

    # a child that died unanswered: the check runs in the parent and says what it says
    code, _, err = run_cli("config", "planner=vanmpc", "planner.horizon=-2")
    assert code == 2 and res["died_bad"]["code"] == 2 and res["died_bad"]["err"] == err
    assert res["died_bad"]["schema_here"] is True
    code, out, _ = run_cli("config", "planner=mpc", "terrain=flat", "seed=12")
    assert code == 0 and res["died_valid"]["code"] == 0 and res["died_valid"]["out"] == out
    assert res["died_valid"]["children"] == "none"



def test_a_users_target_is_checked_in_this_process(monkeypatch):
    """User code imported by the check runs (prints, fails) in the command's process, never in the
    child: the child is stopped unasked."""
    import pytest

    from conftest import plain_config
    from sphere_track import forked_check
    from sphere_track.schema import ConfigError

    calls = []

    class Child:
        def ask(self, plain):
            calls.append("ask")

        def close(self):
            calls.append("close")

    monkeypatch.setattr(forked_check, "_forkable", lambda: True)
    monkeypatch.setattr(forked_check, "_Child", Child)
    plain = plain_config("planner=mpc")
    plain["planner"] = {"_target_": "no_such_lab_module.Planner", "name": "mine"}
    assert forked_check._user_code(plain) and not forked_check._user_code(plain_config("planner=pure_pursuit"))
    with forked_check.started() as checker, pytest.raises(ConfigError, match="no_such_lab_module"):
        checker(plain)
    assert calls[0] == "close" and "ask" not in calls
