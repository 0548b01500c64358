"""Test-only fault injection, loaded by Python's site module from PYTHONPATH: with
SPHERE_TRACK_TEST_FAULT_PLANNER=NAME, the run of planner NAME raises inside its job (validation
has passed), in whichever process the launcher runs it. Production code knows nothing of it."""

import os

_want = os.environ.get("SPHERE_TRACK_TEST_FAULT_PLANNER")
if _want:
    import sphere_track.experiment as _experiment

    _real_run = _experiment.run

    def _run(components, *args, **kwargs):
        if components.labels["planner"] == _want:
            raise RuntimeError(f"injected fault (planner {_want})")
        return _real_run(components, *args, **kwargs)

    _experiment.run = _run
