"""The robust options of the adaptive planners (planner.adaptive.robust) and their switches."""

from __future__ import annotations

import numpy as np
import pytest

from sphere_track.planners import rbfnn
from sphere_track.planners.adaptive import AdaptiveSettings, du_bounds, project_with_anti_windup
from sphere_track.planners.mpc import MPCSettings, TrackingNLP

from test_mpc import R_SPHERE, planner_cfg


def test_du_bounds_follow_from_the_limits():
    lo, hi = du_bounds([0.0, -0.35], [0.697, 0.35], [0.0, -0.45], [1.2, 0.45])
    np.testing.assert_allclose(lo, [0.0, -0.1])
    np.testing.assert_allclose(hi, [0.503, 0.1])


def test_projection_rejects_outward_updates_only():
    m = 1
    C, O = rbfnn.centres(m), rbfnn.metric_diagonals(0.5, 0.5)
    h = rbfnn.basis(np.zeros(4), C, O, np.full(2 * m + 1, 0.3))
    Gamma = np.array([1.0, 0.1])
    lo, hi = np.array([0.0, -0.1]), np.array([0.5, 0.1])
    W_old = np.zeros((3, 2))
    W_old[:, 0] = 0.45 / (h[0].sum())  # Δv̂ = 0.45: inside
    W_up = W_old.copy()
    W_up[:, 0] *= 2.0  # would give 0.9 > 0.5: outward, rejected
    W, du, held = project_with_anti_windup(W_old, W_up, h, Gamma, lo, hi)
    assert held == 1 and np.allclose(W[:, 0], W_old[:, 0]) and du[0] == pytest.approx(0.45)
    W_down = W_old.copy()
    W_down[:, 0] *= 0.5  # back towards the set: accepted
    W, du, held = project_with_anti_windup(W_old, W_down, h, Gamma, lo, hi)
    assert held == 0 and du[0] == pytest.approx(0.225)
    # a Γ change alone can put Δû outside: it is clipped, the weights kept
    W, du, held = project_with_anti_windup(W_old, W_old, h, np.array([3.0, 0.1]), lo, hi)
    assert held == 0 and du[0] == pytest.approx(0.5)


def test_windowed_normaliser_forgets_the_start_up_transient():
    n = rbfnn.WindowedMaxAbsNormaliser(np.full(4, 0.01), window=3)
    n(np.array([2.0, 0, 0, 0]))  # the start-up transient
    for _ in range(3):
        out = n(np.array([0.1, 0, 0, 0]))
    assert out[0] == pytest.approx(1.0)  # the transient is out of the window
    whole = rbfnn.MaxAbsNormaliser(np.full(4, 0.01))
    whole(np.array([2.0, 0, 0, 0]))
    assert whole(np.array([0.1, 0, 0, 0]))[0] == pytest.approx(0.05)


def test_command_box_is_the_intersection_with_the_physical_limits():
    s = MPCSettings.from_cfg(planner_cfg("mpc"))
    nlp = TrackingNLP(s, R_SPHERE, command_box=(np.array([0.0, -0.45]), np.array([1.2, 0.45])))
    lo, hi = nlp.input_box(np.array([0.9, 0.2]), 0.0)
    np.testing.assert_allclose(hi, [1.2, 0.45])  # 16d alone would allow u_max + 0.9, 0.35 + 0.2
    np.testing.assert_allclose(lo, [s.u_min[0] + 0.9, s.u_min[1] + 0.2])
    lo, hi = nlp.input_box(np.array([3.0, 0.0]), 0.0)  # even a huge Δû never leaves an empty box
    assert np.all(lo <= hi) and hi[0] == pytest.approx(1.2)


def _robust(**kw):
    base = {"enabled": True, "project_du": True, "clip_command": True, "normaliser_window_s": 0.0,
            "physical_u_min": [0.0, -0.45], "physical_u_max": [1.2, 0.45]}
    return {**base, **kw}


def test_master_switch_turns_every_option_off():
    cfg = planner_cfg("vanmpc")
    on = AdaptiveSettings.from_cfg({**cfg["adaptive"], "robust": _robust(normaliser_window_s=5.0)}).robust
    off = AdaptiveSettings.from_cfg({**cfg["adaptive"], "robust": _robust(enabled=False, normaliser_window_s=5.0)}).robust
    assert on.project_du and on.clip_command and on.normaliser_window_s == 5.0
    assert not (off.project_du or off.clip_command or off.normaliser_window_s)


@pytest.mark.parametrize("key,value,needle", [
    ("project_du", 1, "planner.adaptive.robust.project_du: input should be a valid boolean"),
    ("normaliser_window_s", -1.0, "planner.adaptive.robust.normaliser_window_s: input should be greater than or equal to 0"),
    ("physical_u_max", [1.2], "planner.adaptive.robust.physical_u_max: list should have at least 2 items"),
    ("speed", 1.0, "unknown key 'planner.adaptive.robust.speed'"),
])
def test_bad_robust_settings_are_one_line_errors(key, value, needle):
    from conftest import plain_config, schema_error

    plain = plain_config("planner=vanmpc")
    plain["planner"]["adaptive"]["robust"] = _robust(**{key: value})
    assert needle in schema_error(plain)
