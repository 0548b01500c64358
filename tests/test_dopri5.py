"""The plant's direct call of SciPy's DOPRI5 (sphere_track/plant/dopri5.py) against
scipy.integrate.ode("dopri5"): the same states bit for bit, the fallback when the extension reads
differently, and a run that never imports scipy.integrate."""

from __future__ import annotations

import subprocess
import sys
import sysconfig
import types

import numpy as np
import pytest

from sphere_track.model.params import RobotParams
from sphere_track.plant import dopri5
from sphere_track.plant.plant import SpherePlant


@pytest.fixture
def fresh_loader(monkeypatch):
    """dopri5.load() decides again in this test (and the decision is undone after it)."""
    monkeypatch.setattr(dopri5, "_tried", False)
    monkeypatch.setattr(dopri5, "_runner", None)
    return monkeypatch


def _trajectory(plant: SpherePlant, n: int = 60) -> np.ndarray:
    plant.reset(np.array([0.0, 0.0, 0.3]))
    out = []
    for k in range(n):  # a start, a lean and a reversal of both torques
        tau = np.array([2.0 if k < 30 else -1.5, 0.4 * np.sin(0.2 * k)])
        st = plant.step(tau, 0.02)
        out.append(np.concatenate([st.q, st.qdot, st.pose]))
    return np.array(out)


def test_direct_dopri5_is_scipy_ode_bit_for_bit(fresh_loader):
    direct = SpherePlant(RobotParams(), method="RK45")
    assert isinstance(direct._ode, dopri5.Dopri5)
    got = _trajectory(direct)
    fresh_loader.setenv("SPHERE_TRACK_DOPRI5", "ode")
    fresh_loader.setattr(dopri5, "_tried", False)
    via_ode = SpherePlant(RobotParams(), method="RK45")
    assert not isinstance(via_ode._ode, dopri5.Dopri5)
    want = _trajectory(via_ode)
    assert np.abs(got[-1, 8:10]).max() > 0.005  # it rolled (cm): the comparison is not one of rest states
    np.testing.assert_array_equal(got, want)


def test_an_extension_that_reads_differently_gets_scipy_ode(fresh_loader):
    import scipy.integrate._ode  # noqa: F401 - the real runners, bound before the fake below (the fallback runs them)

    fake = types.ModuleType("scipy.integrate._dop")
    fake.dopri5 = types.SimpleNamespace(__doc__="x,y,idid = dopri5(fcn,x,y,xend,rtol,atol,[something_else])")
    fresh_loader.setitem(sys.modules, "scipy.integrate._dop", fake)
    assert dopri5.load() is None
    plant = SpherePlant(RobotParams(), method="RK45")
    assert not isinstance(plant._ode, dopri5.Dopri5)
    assert np.all(np.isfinite(_trajectory(plant, 5)))


def test_a_failed_interval_says_so(fresh_loader):
    plant = SpherePlant(RobotParams(), method="RK45")
    plant._ode._nsteps = 1  # one step allowed per interval: the code gives up (idid −2)
    plant.reset(np.zeros(3))
    with pytest.raises(FloatingPointError, match="status -2"):
        plant.step(np.array([5.0, 1.0]), 0.02)
    assert plant._ode.get_return_code() == -2 and not plant._ode.successful()


def test_a_plant_run_never_imports_scipy_integrate():
    code = (
        "import sys, numpy as np\n"
        "from sphere_track.model.params import RobotParams\n"
        "from sphere_track.plant.plant import SpherePlant\n"
        "p = SpherePlant(RobotParams(), method='RK45')\n"
        "p.reset(np.zeros(3)); p.step(np.array([1.0, 0.0]), 0.02)\n"
        "print('scipy.integrate' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "False"


# --- the right-hand side as a C callable (sphere_track/plant/rhs_shim.py) ----------------------


@pytest.fixture
def compiled_now(monkeypatch):
    """The plant's compiled RHS and the shim, built now (the suite otherwise never compiles)."""
    from sphere_track import compiled
    from sphere_track.plant import rhs_shim

    monkeypatch.setenv(compiled.POLICY_ENV, "wait")
    monkeypatch.setattr(rhs_shim, "EXTENSION", None)  # asked afresh
    return monkeypatch


def _plant(terrain: str | None = None, seed: int = 3) -> SpherePlant:
    from sphere_track.compose import compose, to_plain
    from sphere_track.terrain import make_terrain

    robot = RobotParams()
    model = None if terrain is None else make_terrain(to_plain(compose([f"terrain={terrain}"]))["terrain"], robot, seed)
    return SpherePlant(robot, method="RK45", terrain=model, compiled=True)


@pytest.mark.timeout(300)  # a cold cache compiles the plant's RHS and the shim (a few seconds each)
@pytest.mark.parametrize("terrain", [None, "grass"])
def test_the_c_callable_integrates_as_the_python_callback_bit_for_bit(compiled_now, terrain):
    fast = _plant(terrain)
    assert type(fast._ode._f).__name__ == "Rhs"  # the C callable, not the method
    slow = _plant(terrain)
    slow._ode._f = slow._derivative
    # 84 s on grass: past the disturbance's first grid block (4096 × 20 ms), which the C reader
    # must then have grown through Python, exactly as the Python reader grows it
    n = 4200 if terrain else 200
    got, want = _trajectory(fast, n), _trajectory(slow, n)
    if terrain:
        assert len(fast.terrain.disturbance.table) > 4097
    assert np.abs(got[:, 8:10]).max() > 0.005
    np.testing.assert_array_equal(got, want)


@pytest.mark.timeout(300)
def test_a_hook_a_foreign_disturbance_or_no_headers_keep_the_python_callback(compiled_now):
    from sphere_track.plant import rhs_shim

    hooked = SpherePlant(RobotParams(), method="RK45", compiled=True,
                         generalized_force=lambda t, pose, q, qdot, tau: np.zeros(4))
    assert hooked._ode._f == hooked._derivative  # the hook is Python: called per evaluation
    foreign = _plant("grass")
    foreign.terrain.disturbance = lambda t: (0.0, 0.0)  # a user's own disturbance: not the OU grid
    assert foreign._fast_derivative() is None
    compiled_now.setattr(rhs_shim, "EXTENSION", None)
    compiled_now.setattr(sysconfig, "get_paths", lambda: {"include": "/nonexistent"})
    headless = SpherePlant(RobotParams(), method="RK45", compiled=True)
    assert headless._ode._f == headless._derivative
    assert np.all(np.isfinite(_trajectory(headless, 5)))


@pytest.mark.timeout(300)
def test_a_process_picks_the_c_callable_up_once_its_background_build_lands(compiled_now):
    """A pool worker's first plant may find the extension not built yet (being built in the
    background: ``load_extension`` gives None): a later plant of the same process asks again."""
    from sphere_track import compiled
    from sphere_track.plant import rhs_shim

    load = compiled.load_extension
    compiled_now.setattr(compiled, "load_extension", lambda *args, **kwargs: None)  # still building
    first = _plant()
    assert first._ode._f == first._derivative and rhs_shim.EXTENSION._module is None
    compiled_now.setattr(compiled, "load_extension", load)  # the build has landed
    later = _plant()
    assert type(later._ode._f).__name__ == "Rhs"
