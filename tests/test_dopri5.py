"""The plant's direct call of SciPy's DOPRI5 (sphere_track/plant/dopri5.py) against
scipy.integrate.ode("dopri5"): the same states bit for bit, the fallback when the extension reads
differently, and a run that never imports scipy.integrate."""

from __future__ import annotations

import subprocess
import sys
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
