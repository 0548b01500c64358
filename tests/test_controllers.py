"""HSMC and HTSMC on the full 4-DOF nominal plant at 50 Hz (20 ms torque hold)."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from sphere_track.control import BottomControllers, make_bottom_controllers
from sphere_track.model.params import RobotParams
from sphere_track.plant import SpherePlant

CONF = Path(__file__).resolve().parents[1] / "conf"
ROBOT_CFG = yaml.safe_load((CONF / "robot" / "rotunbot.yaml").read_text())
SMC_CFG = yaml.safe_load((CONF / "controller" / "smc.yaml").read_text())
DT = SMC_CFG["dt_s"]


@pytest.fixture(scope="module")
def params() -> RobotParams:
    return RobotParams.from_config(ROBOT_CFG)


@pytest.fixture(scope="module")
def controllers(params) -> BottomControllers:
    return make_bottom_controllers(params, SMC_CFG)


def simulate(params, controllers, command_at, T_s):
    """Closed loop on the nominal plant; rows [t, v, α, q_r, β, τ_v, τ_r]."""
    plant = SpherePlant(params)
    s = plant.reset(np.zeros(3))
    rows = []
    for _ in range(round(T_s / DT)):
        tau = controllers.torque(s.q, s.qdot, command_at(s.t_s))
        rows.append([s.t_s, s.v, s.q[1], s.q[2], s.q[3], tau[0], tau[1]])
        s = plant.step(tau, DT)
    return np.array(rows)


def settling_time(t, y, target, band):
    """First time after which |y − target| stays ≤ band to the end of the record."""
    outside = np.nonzero(np.abs(y - target) > band)[0]
    if len(outside) == 0:
        return float(t[0])
    assert outside[-1] + 1 < len(t), "never settled"
    return float(t[outside[-1] + 1])


def test_shipped_configs_load(params, controllers):
    assert controllers.dt_s == pytest.approx(0.02)
    assert params.R == 0.4


def test_hsmc_velocity_step(params, controllers):
    log = simulate(params, controllers, lambda t: np.array([0.5, 0.0]), 6.0)
    t, v = log[:, 0], log[:, 1]
    t_settle = settling_time(t, v, 0.5, 0.05 * 0.5)
    assert t_settle < 1.5
    window = t > t_settle + 0.5
    assert np.all(np.abs(v[window] - 0.5) <= 0.025)
    assert abs(v[-1] - 0.5) < 0.005  # the nominal dissipation is compensated: no steady deficit
    assert np.abs(log[:, 5]).max() <= params.tau_v_max + 1e-12
    assert np.abs(log[:, 3]).max() < 1e-9  # straight run: the roll subsystem stays at rest


def test_htsmc_roll_step_while_rolling(params, controllers):
    t_step = 4.0
    log = simulate(params, controllers, lambda t: np.array([0.5, 0.0 if t < t_step else 0.15]), 7.0)
    after = log[:, 0] >= t_step
    t, v, q_r, beta = log[after, 0] - t_step, log[after, 1], log[after, 3], log[after, 4]
    t_settle = settling_time(t, q_r, 0.15, 0.05 * 0.15)
    assert t_settle < 1.0
    assert np.all(np.abs(q_r[t > t_settle + 0.5] - 0.15) <= 0.0075)
    assert np.abs(v - 0.5).max() < 0.025  # the speed loop rides through the lean step
    assert np.abs(log[:, 6]).max() <= params.tau_r_max + 1e-12
    assert np.abs(beta).max() < params.beta_max


def test_htsmc_roll_step_at_rest_both_signs(params, controllers):
    for q_rd in (0.15, -0.15):
        log = simulate(params, controllers, lambda t: np.array([0.0, q_rd]), 3.0)
        t_settle = settling_time(log[:, 0], log[:, 3], q_rd, 0.05 * 0.15)
        assert t_settle < 1.0
        assert np.sign(log[-1, 4]) == -np.sign(q_rd)  # the pendulum rolls opposite to the lean


def test_beta_reference_respects_the_joint_limit(params, controllers):
    htsmc = controllers.htsmc
    assert abs(htsmc.beta_ref(0.15)) == pytest.approx(0.15, rel=0.01)
    for q_rd in (0.8, -0.8, 3.0):
        assert abs(htsmc.beta_ref(q_rd)) <= params.beta_max - SMC_CFG["htsmc"]["beta_margin"] + 1e-12


def test_torque_interface(controllers):
    tau = controllers.torque(np.zeros(4), np.zeros(4), np.array([0.0, 0.0]))
    assert tau.shape == (2,) and np.allclose(tau, 0.0, atol=1e-9)
    with pytest.raises(ValueError, match="command"):
        controllers.torque(np.zeros(4), np.zeros(4), np.zeros(3))
    with pytest.raises(FloatingPointError):
        controllers.torque(np.zeros(4), np.full(4, np.nan), np.zeros(2))


def _with(path: str, value):
    cfg = copy.deepcopy(SMC_CFG)
    node = cfg
    *parents, leaf = path.split(".")
    for key in parents:
        node = node[key]
    if value is _DELETE:
        del node[leaf]
    else:
        node[leaf] = value
    return cfg


_DELETE = object()


@pytest.mark.parametrize(
    "path, value, key",
    [
        ("hsmc.lambda_v", -1.0, "controller.hsmc.lambda_v"),
        ("hsmc.k", float("nan"), "controller.hsmc.k"),
        ("hsmc.eta", _DELETE, "controller.hsmc.eta is missing"),
        ("hsmc.kk", 1.0, "unknown key 'controller.hsmc.kk'"),
        ("htsmc.rho", 1.5, "controller.htsmc.rho"),
        ("htsmc.c_beta", 0.5, "controller.htsmc.c_beta must be > c_r"),
        ("htsmc.mu", 50.0, "controller.htsmc.mu must be < b_beta/b_r"),
        ("htsmc.beta_margin", -0.1, "controller.htsmc.beta_margin"),
        ("dt_s", 0.0, "controller.dt_s"),
        ("gains", 1.0, "unknown key 'controller.gains'"),
    ],
)
def test_bad_gains_name_the_key(path, value, key):
    from conftest import plain_config, schema_error

    plain = plain_config()
    plain["controller"] = _with(path, value)
    assert key in schema_error(plain)


def test_unreachable_lean_keeps_beta_inside_the_joint_limit(params, controllers):
    log = simulate(params, controllers, lambda t: np.array([0.5, 0.0 if t < 1.0 else 0.9]), 4.0)
    assert np.abs(log[:, 4]).max() < params.beta_max
    assert log[-1, 3] == pytest.approx(controllers.htsmc.lean_limit, abs=0.01)
