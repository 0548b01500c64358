"""Reference trajectories (eq. 35, 36) and the reference inputs consistent with eq. 2."""

import numpy as np
import pytest

from sphere_track.model.kinematics import f_hat
from sphere_track.trajectories import gerono, make_trajectory, sine

R = 0.4


def test_sine_matches_eq35():
    tr = sine(0.5, 2.0, 0.25, 12 * np.pi, R)
    t = np.linspace(0, 12 * np.pi, 97)
    x = tr.x_ref(t)
    np.testing.assert_allclose(x[:, 0], 0.5 * t, atol=1e-9)
    np.testing.assert_allclose(x[:, 1], 2 * np.sin(0.25 * t), atol=1e-6)
    np.testing.assert_allclose(x[:, 2], np.arctan(np.cos(0.25 * t)), atol=1e-6)


def test_gerono_heading_equals_paper_atan2_form():
    tr = gerono(8.0, 1 / 16, 32 * np.pi, R)
    t = np.linspace(0.1, 32 * np.pi - 0.1, 211)
    t = t[np.abs(np.cos(t / 16)) > 1e-3]
    x = tr.x_ref(t)
    sgn = np.sign(np.cos(t / 16))
    paper = np.arctan2(np.cos(t / 8) / np.cos(t / 16) * sgn, sgn)
    np.testing.assert_allclose(np.angle(np.exp(1j * (x[:, 2] - paper))), 0.0, atol=1e-5)
    np.testing.assert_allclose(x[:, 0], 8 * np.sin(t / 16), atol=1e-6)
    np.testing.assert_allclose(x[:, 1], 8 * np.sin(t / 16) * np.cos(t / 16), atol=1e-6)


@pytest.mark.parametrize("name", ["sine", "gerono"])
def test_reference_inputs_reproduce_reference_motion(name):
    """Feeding u_ref through eq. 2 gives back ẋ_ref: u_ref is consistent with the kinematics."""
    cfg = {"name": "sine", "speed": 0.5, "amplitude": 2.0, "omega": 0.25, "t_end": 30.0}
    if name == "gerono":
        cfg = {"name": "gerono", "scale": 8.0, "rate": 1 / 16, "t_end": 60.0}
    tr = make_trajectory(cfg, R)
    for t in np.linspace(0.5, cfg["t_end"] - 0.5, 23):
        xdot = f_hat(tr.x_ref(t), tr.u_ref(t), R)
        np.testing.assert_allclose(xdot, tr.xdot_ref(t), atol=1e-6)


def test_heading_is_continuous():
    tr = gerono(8.0, 1 / 16, 32 * np.pi, R)
    assert np.max(np.abs(np.diff(tr.phi))) < 0.05


def test_after_end_reference_holds_still():
    tr = sine(0.5, 2.0, 0.25, 10.0, R)
    np.testing.assert_allclose(tr.x_ref(12.0), tr.x_ref(10.0))
    np.testing.assert_allclose(tr.u_ref(12.0), [0.0, 0.0])


@pytest.mark.parametrize("traj", [sine(0.5, 2.0, 0.25, 12 * np.pi, 0.4), gerono(8.0, 1 / 16, 32 * np.pi, 0.4)],
                         ids=["sine", "gerono"])
def test_tick_rows_are_the_scalar_query_bit_for_bit(traj):
    """The closed loop reads x_ref at its ticks from one vectorised evaluation (experiment.py):
    each row must be what the 50 Hz scalar call gives at that time, past t_end too."""
    t, times = 0.0, []
    while t <= traj.t_end + 1.0:  # the plant's clock: t + dt per 20 ms interval
        times.append(t)
        t = t + 0.02
    rows = traj.x_ref_ticks(np.array(times))
    np.testing.assert_array_equal(rows, np.array([traj.x_ref(s) for s in times]))
