"""The adaptive step as one CasADi function (planners/adaptive_law.py) against the same equations
evaluated on numbers, piece by piece (rbfnn.py and adaptive.py's numpy branches, stepped the
way Algorithms 1–2 order them): AN-MPC and VAN-MPC, the robust options on and off, the windowed
normaliser, and non-finite measurements."""

from __future__ import annotations

import numpy as np
import pytest

from sphere_track.model.kinematics import f_adaptive, f_hat_u
from sphere_track.planners import rbfnn
from sphere_track.planners.adaptive import (
    AdaptiveSettings,
    ConstantStepSize,
    VariableStepSize,
    ZetaBuffer,
    composite_error,
    du_bounds,
    integrate_weights,
    pose_error,
    project_with_anti_windup,
    variable_step_size,
    weight_rate,
)
from sphere_track.cache import key_of
from sphere_track.planners.adaptive_law import AdaptiveLaw, law_key

R, DT = 0.4, 0.1
VAN = VariableStepSize(np.array([8.0, 0.3]), np.array([0.3, 0.06]), np.array([1.5, 0.15]))
AN = ConstantStepSize(np.array([1.0, 0.1]))


def settings(robust: bool, window_s: float = 0.0) -> AdaptiveSettings:
    return AdaptiveSettings.from_cfg({
        "m": 5, "o0": 0.5, "o1": 0.5, "b": 0.3, "gamma": 0.8, "K": [1.0, 1.0, 1.0],
        "norm_floor": [0.01, 0.05, 0.01, 0.02], "W_clip": 10.0, "buffer_length": 4, "clf": True,
        "clf_slack_weight": 100.0,
        "robust": {"enabled": robust, "project_du": True, "clip_command": True, "normaliser_window_s": window_s,
                   "physical_u_min": [0.0, -0.45], "physical_u_max": [1.2, 0.45]},
    })


class NumericStep:
    """Algorithms 1–2 before the solve, on numbers: what the planner computed before the law
    became one function."""

    def __init__(self, a: AdaptiveSettings, step_size, du_box, window: int, Gamma0) -> None:
        self.a, self.step_size, self.du_box = a, step_size, du_box
        self.C, self.O = rbfnn.centres(a.m), rbfnn.metric_diagonals(a.o0, a.o1)
        self.normaliser = (rbfnn.WindowedMaxAbsNormaliser(a.norm_floor, window=window) if window
                           else rbfnn.MaxAbsNormaliser(a.norm_floor))
        self.buffer = ZetaBuffer(a.buffer_length)
        self.W, self.du, self.Gamma, self.zeta_bar = np.zeros((2 * a.m + 1, 2)), np.zeros(2), np.array(Gamma0), np.zeros(2)

    def advance(self, x_A, x_i, x_C, u_i, u0, u1, x_ref, xdot_ref):
        a, clipped = self.a, 0
        du_prev = self.du
        before = self.normaliser.clipped
        chi = self.normaliser(rbfnn.network_input_raw(x_A, x_i, x_C, u_i, u0, du_prev))
        clipped += self.normaliser.clipped - before
        if isinstance(self.step_size, VariableStepSize):
            self.zeta_bar = self.buffer.push(rbfnn.uncertainty_level(chi, self.C, self.O, a.m))
            s = self.step_size
            self.Gamma = variable_step_size(self.zeta_bar, s.a, s.b, s.c)
        h = rbfnn.basis(chi, self.C, self.O, a.b)
        E_e, E_r = pose_error(x_i, x_C), pose_error(x_i, x_ref)
        W_dot = weight_rate(composite_error(E_e, E_r, a.gamma), f_hat_u(x_i, u_i, R), h, self.Gamma)
        W_old = self.W
        self.W, n = integrate_weights(self.W, W_dot, DT, a.W_clip)
        clipped += n
        if a.robust.project_du:
            self.W, du, held = project_with_anti_windup(W_old, self.W, h, self.Gamma, *self.du_box)
            clipped += held
        else:
            du = rbfnn.du_hat(h, self.W, self.Gamma)
        if np.isfinite(du).all():
            self.du = du
        else:
            clipped += 1
        return clipped, E_e, E_r, f_adaptive(x_C, u1, du_prev, R)


def _inputs(rng: np.random.Generator, k: int):
    """A drifting robot with residuals of cm and cm/s, sometimes large (a transient)."""
    scale = 1.0 if k % 7 else 20.0
    x_A = np.array([0.1 * k, 0.05 * k, 0.3 * np.sin(0.2 * k)])
    x_i = x_A + scale * rng.normal(0, [0.02, 0.02, 0.05])
    x_C = x_A + rng.normal(0, [0.02, 0.02, 0.05])
    x_i[2] += 2 * np.pi * (k % 3 == 0)  # headings a full turn apart: the wrapped errors see none of it
    u_i, u0, u1 = rng.uniform([0.0, -0.3], [1.0, 0.3], (3, 2))
    x_ref = x_A + rng.normal(0, 0.05, 3)
    xdot_ref = rng.normal(0, 0.5, 3)
    return x_A, x_i, x_C, u_i, u0, u1, x_ref, xdot_ref


CASES = [(s, r, w, False) for s in (AN, VAN) for r, w in ((False, 0.0), (True, 0.0), (True, 0.5))]
CASES.append((VAN, True, 0.0, True))  # the shipped VAN-MPC's law as compiled C (one library to build)


@pytest.mark.parametrize("step_size,robust,window_s,compiled", CASES,
                         ids=[f"{'van' if s is VAN else 'an'}mpc-{'windowed' if w else 'robust' if r else 'paper'}"
                              f"-{'compiled' if c else 'interpreted'}" for s, r, w, c in CASES])
def test_law_function_equals_the_equations_on_numbers(step_size, robust, window_s, compiled, monkeypatch):
    monkeypatch.setenv("SPHERE_TRACK_COMPILE", "wait")
    a = settings(robust, window_s)
    du_box = du_bounds(np.array([0.0, -0.35]), np.array([1.0, 0.35]), a.robust.physical_u_min, a.robust.physical_u_max)
    window = int(round(a.robust.normaliser_window_s / DT))
    Gamma0 = step_size.Gamma if isinstance(step_size, ConstantStepSize) else variable_step_size(np.zeros(2), VAN.a, VAN.b, VAN.c)
    law = AdaptiveLaw(a, step_size, R, DT, du_box, window, Gamma0, compiled=compiled)
    assert (law._fn.class_name() == "External") == compiled  # compiled C when asked, SX interpreted otherwise
    ref = NumericStep(a, step_size, du_box, window, Gamma0)
    rng = np.random.default_rng(3)
    moved = 0.0
    for k in range(40):
        args = _inputs(rng, k)
        clipped = law.advance(*args)
        want_clipped, E_e, E_r, xdot_prev = ref.advance(*args)
        got = law.clf_inputs()
        np.testing.assert_allclose(got[0], E_e, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got[1], E_r, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got[2], xdot_prev, rtol=0, atol=1e-12)
        np.testing.assert_allclose(law.W_hat, ref.W, rtol=0, atol=1e-10)
        np.testing.assert_allclose(law.du_hat, ref.du, rtol=0, atol=1e-10)
        np.testing.assert_allclose(law.Gamma, ref.Gamma, rtol=0, atol=1e-12)
        np.testing.assert_allclose(law.zeta_bar, ref.zeta_bar, rtol=0, atol=1e-12)
        np.testing.assert_allclose(law.scale, ref.normaliser.scale, rtol=0, atol=1e-12)
        assert clipped == want_clipped
        moved = max(moved, float(np.abs(law.W_hat).max()))
    assert moved > 1e-3  # the weights did learn: the comparison is not one of zeros
    if isinstance(step_size, VariableStepSize):
        assert np.any(law.zeta_bar != 0.0)


def test_law_keeps_its_state_through_nonfinite_measurements():
    a = settings(True)
    du_box = du_bounds(np.array([0.0, -0.35]), np.array([1.0, 0.35]), a.robust.physical_u_min, a.robust.physical_u_max)
    Gamma0 = variable_step_size(np.zeros(2), VAN.a, VAN.b, VAN.c)
    law = AdaptiveLaw(a, VAN, R, DT, du_box, 0, Gamma0, compiled=False)
    ref = NumericStep(a, VAN, du_box, 0, Gamma0)
    rng = np.random.default_rng(1)
    for k in range(5):
        args = _inputs(rng, k)
        law.advance(*args)
        ref.advance(*args)
    W_before = law.W_hat.copy()
    args = list(_inputs(rng, 5))
    args[3] = np.array([np.nan, np.inf])  # the measured input is garbage
    clipped = law.advance(*args)
    with np.errstate(invalid="ignore"):  # the numbers' f̂ᵤ′ of a NaN input is NaN, and says so
        want, *_ = ref.advance(*args)
    assert clipped == want and clipped >= 2 + 4  # two raw inputs replaced, the whole Ŵ̇ dropped
    np.testing.assert_array_equal(law.W_hat, W_before)
    assert np.all(np.isfinite(law.du_hat)) and np.all(np.isfinite(law.scale))
    law.reset()
    assert not law.W_hat.any() and not law.du_hat.any()
    np.testing.assert_array_equal(law.scale, a.norm_floor)
    np.testing.assert_array_equal(law.Gamma, Gamma0)


def test_the_compiled_law_key_holds_every_constant_exactly_and_not_the_box():
    """The settings are constants of the generated C: one differing in the ninth digit gets a
    library of its own (a key printing numbers to 8 digits would have shared one). Δû's plausible
    set is an input of the law (it moves with 16d's bounds, which a calibration varies): it is
    not in the key, and the law reads the box it is given (test above: robust cases)."""
    import dataclasses

    a = settings(True)
    one = key_of(law_key(a, VAN, R, DT, 0))
    assert one == key_of(law_key(dataclasses.replace(a), VAN, R, DT, 0))
    assert one != key_of(law_key(dataclasses.replace(a, gamma=a.gamma * (1 + 1e-9)), VAN, R, DT, 0))
    assert one != key_of(law_key(a, AN, R, DT, 0))
    assert one != key_of(law_key(a, VAN, R, DT, 5))
