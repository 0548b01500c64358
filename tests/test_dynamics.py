"""The Euler–Lagrange sphere (eq. 3), its parameters, and the simulated plant."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sphere_track.model.dynamics import E, EulerLagrangeModel
from sphere_track.model.params import RobotParams
from sphere_track.plant import SpherePlant

NOMINAL = RobotParams()
CONSERVATIVE = dataclasses.replace(
    NOMINAL, rolling_damping=0.0, drive_bearing_damping=0.0, roll_bearing_damping=0.0, lean_damping=0.0
)


@pytest.fixture(scope="module")
def model() -> EulerLagrangeModel:
    return EulerLagrangeModel(NOMINAL)


def test_mass_matrix_symmetric_positive_definite(model):
    rng = np.random.default_rng(7)
    for _ in range(200):
        q = rng.uniform([-np.pi, -1.2, -0.8, -0.5236], [np.pi, 1.2, 0.8, 0.5236])
        M = model.M(q)
        assert np.allclose(M, M.T, atol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 0.1  # kg m²: well away from singular


def test_theta_is_cyclic(model):
    rng = np.random.default_rng(3)
    q, qdot = rng.normal(size=4) * 0.3, rng.normal(size=4)
    shifted = q + np.array([2.0, 0.0, 0.0, 0.0])
    assert np.allclose(model.M(q), model.M(shifted))
    assert np.allclose(model.N(q, qdot), model.N(shifted, qdot))


@pytest.mark.parametrize("theta", [0.0, 1.0, -2.5, 10.0])
def test_pendulum_down_is_an_equilibrium(model, theta):
    q = np.array([theta, 0.0, 0.0, 0.0])
    assert np.allclose(model.qddot(q, np.zeros(4), np.zeros(2)), 0.0, atol=1e-12)


def test_qddot_solves_eq3(model):
    rng = np.random.default_rng(11)
    q, qdot, tau, extra = rng.normal(size=4) * 0.3, rng.normal(size=4), rng.normal(size=2) * 5, rng.normal(size=4)
    qddot = model.qddot(q, qdot, tau, extra_force=extra)
    assert np.allclose(model.M(q) @ qddot + model.N(q, qdot), E @ tau + extra, atol=1e-10)
    a, B = model.affine(q, qdot)
    assert np.allclose(a + B @ tau, model.qddot(q, qdot, tau), atol=1e-10)


def test_lateral_equilibrium_has_the_pendulum_near_vertical(model):
    """Holding β, the lean settles where m_f l_f sin q_r + m_p l_p sin(q_r + β) = 0."""
    p = NOMINAL
    beta = -0.2
    ratio = p.pendulum_mass * p.pendulum_com_offset
    q_r = math.atan2(-ratio * math.sin(beta), p.frame_mass * p.frame_com_offset + ratio * math.cos(beta))
    assert q_r == pytest.approx(-beta * ratio / (ratio + p.frame_mass * p.frame_com_offset), rel=0.01)
    N = model.N(np.array([0.0, 0.0, q_r, beta]), np.zeros(4))
    assert abs(N[2]) < 1e-10  # the unactuated lean row is balanced; τ_r = N[3] holds β


def test_energy_is_conserved_without_torque_or_dissipation():
    plant = SpherePlant(CONSERVATIVE, rtol=1e-10, atol=1e-12, method="DOP853")
    q0 = np.array([0.0, 0.2, 0.05, -0.05])
    qdot0 = np.array([1.0, -0.5, 0.0, 0.0])
    s = plant.reset(np.zeros(3), q0, qdot0)
    e0 = plant.model.energy(s.q, s.qdot)
    assert e0 > 1.0
    drift = 0.0
    for _ in range(500):  # 10 s at 20 ms
        s = plant.step(np.zeros(2), 0.02)
        drift = max(drift, abs(plant.model.energy(s.q, s.qdot) - e0) / e0)
    assert s.t_s == pytest.approx(10.0)
    assert np.abs(s.qdot[1:]).max() > 0.01  # the pendulum is still swinging: not a trivial run
    assert drift < 1e-6


def test_dissipation_only_removes_energy():
    plant = SpherePlant(NOMINAL, rtol=1e-9, atol=1e-11)
    s = plant.reset(np.zeros(3), np.array([0.0, 0.2, 0.05, -0.05]), np.array([1.0, -0.5, 0.1, 0.2]))
    energies = [plant.model.energy(s.q, s.qdot)]
    for _ in range(100):
        s = plant.step(np.zeros(2), 0.02)
        energies.append(plant.model.energy(s.q, s.qdot))
    assert np.all(np.diff(energies) <= 1e-9)
    assert energies[-1] < 0.9 * energies[0]


def test_pose_follows_eq2_and_positive_lean_turns_left():
    plant = SpherePlant(NOMINAL, rtol=1e-9, atol=1e-11)
    R = NOMINAL.R
    q_r = 0.1
    s = plant.reset(np.array([1.0, 2.0, 0.3]), np.array([0.0, 0.0, q_r, -q_r]), np.array([0.5 / R, 0.0, 0.0, 0.0]))
    assert s.v == pytest.approx(0.5)
    s = plant.step(np.zeros(2), 0.01)
    assert s.pose[2] - 0.3 == pytest.approx(0.5 * math.tan(q_r) / R * 0.01, rel=1e-2)
    assert s.pose[0] - 1.0 == pytest.approx(0.5 * math.cos(0.3) * 0.01, rel=1e-2)
    assert s.pose[1] - 2.0 == pytest.approx(0.5 * math.sin(0.3) * 0.01, rel=1e-2)


def test_generalized_force_hook_is_applied():
    calls = []

    def resist(t, pose, q, qdot, tau):
        calls.append(t)
        return np.array([-5.0, 0.0, 0.0, 0.0])  # a rolling-resistance torque on θ

    qdot0 = np.array([1.25, 0.0, 0.0, 0.0])
    free = SpherePlant(NOMINAL)
    free.reset(np.zeros(3), qdot0=qdot0)
    hooked = SpherePlant(NOMINAL, generalized_force=resist)
    hooked.reset(np.zeros(3), qdot0=qdot0)
    for _ in range(10):
        a = free.step(np.zeros(2), 0.02)
        b = hooked.step(np.zeros(2), 0.02)
    assert calls and b.v < a.v - 0.01


def test_plant_rejects_non_finite_values():
    plant = SpherePlant(NOMINAL)
    plant.reset(np.zeros(3))
    with pytest.raises(FloatingPointError, match="torque"):
        plant.step(np.array([np.nan, 0.0]), 0.02)
    bad = SpherePlant(NOMINAL, generalized_force=lambda t, pose, q, qdot, tau: np.full(4, np.inf))
    bad.reset(np.zeros(3))
    with pytest.raises(FloatingPointError):
        bad.step(np.zeros(2), 0.02)
    with pytest.raises(ValueError, match="shape"):
        plant.step(np.zeros(3), 0.02)


def test_reset_state_and_defaults():
    plant = SpherePlant(NOMINAL)
    s = plant.reset(np.array([1.0, -1.0, 0.5]))
    assert s.t_s == 0.0 and np.allclose(s.pose, [1.0, -1.0, 0.5])
    assert np.allclose(s.q, 0.0) and np.allclose(s.qdot, 0.0)
    s = plant.step(np.zeros(2), 0.02)
    assert plant.state.t_s == pytest.approx(0.02) and np.allclose(s.q, 0.0, atol=1e-12)


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("shell_mass", -1.0, "robot.shell_mass: input should be greater than 0 (got -1.0)"),
        ("R", 0.0, "robot.R"),
        ("pendulum_inertia_y", float("nan"), "robot.pendulum_inertia_y"),
        ("tau_v_max", float("inf"), "robot.tau_v_max"),
        ("rolling_damping", -0.1, "robot.rolling_damping"),
        ("frame_mass", "heavy", "robot.frame_mass: input should be a valid number"),
        ("shel_mass", 1.0, "unknown key 'robot.shel_mass'"),
    ],
)
def test_bad_parameters_name_the_key(key, value, message):
    from conftest import plain_config, schema_error

    plain = plain_config()
    plain["robot"][key] = value
    assert message in schema_error(plain)


def test_zero_damping_is_accepted_and_config_round_trips():
    d = {f.name: getattr(CONSERVATIVE, f.name) for f in dataclasses.fields(RobotParams)}
    assert RobotParams.from_config(d) == CONSERVATIVE


def test_the_roll_gain_ratio_on_disk_is_computed_again_after_an_edit_of_any_module_it_comes_from(tmp_path, monkeypatch):
    """roll_gain_ratio (the schema's μ < b_β/b_r check) is kept on disk so that a config check
    needs no CasADi; its key holds the code that computes it.  An edit of rest.py (its mass
    matrix at rest) or params.py, not only of dynamics.py, must be a miss: here each file's text
    is changed as an edit would change it, and the value is computed again."""
    from pathlib import Path

    from sphere_track.model import rest

    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(tmp_path))
    computed = []
    real = rest.mass_matrix_at_rest
    monkeypatch.setattr(rest, "mass_matrix_at_rest", lambda p: computed.append(1) or real(p))
    read = Path.read_bytes
    edited: set[str] = set()
    monkeypatch.setattr(Path, "read_bytes",
                        lambda self: read(self) + (b"\n# edited" if self.name in edited else b""))
    params = RobotParams()
    ratios = []
    for name in (None, None, "dynamics.py", "rest.py", "params.py"):
        if name:
            edited.add(name)
        rest.roll_gain_ratio.cache_clear()  # a new process: only the disk remembers
        ratios.append(rest.roll_gain_ratio(params))
    assert len(computed) == 4  # the first, then one per edited module; the second call read the disk
    assert len(set(ratios)) == 1 and 0 < ratios[0] < math.inf
