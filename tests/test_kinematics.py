"""The nominal kinematics f̂ (eq. 2), its Jacobians f̂ₓ′, f̂ᵤ′ (eq. 15) and eq. 17."""

import casadi as ca
import numpy as np

from sphere_track.model.kinematics import f_adaptive, f_hat, f_hat_u, f_hat_x

R = 0.4


def _fd(fun, z, h=1e-6):
    cols = []
    for i in range(z.size):
        dz = np.zeros_like(z)
        dz[i] = h
        cols.append((fun(z + dz) - fun(z - dz)) / (2 * h))
    return np.stack(cols, axis=1)


def test_jacobians_against_finite_differences():
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.uniform([-5, -5, -np.pi], [5, 5, np.pi])
        u = rng.uniform([0.0, -0.4], [1.0, 0.4])
        np.testing.assert_allclose(f_hat_x(x, u, R), _fd(lambda z: f_hat(z, u, R), x), atol=1e-7)
        np.testing.assert_allclose(f_hat_u(x, u, R), _fd(lambda z: f_hat(x, z, R), u), atol=1e-7)


def test_casadi_and_numpy_forms_agree():
    xs, us, dus = ca.SX.sym("x", 3), ca.SX.sym("u", 2), ca.SX.sym("du", 2)
    fun = ca.Function("f", [xs, us, dus], [f_adaptive(xs, us, dus, R), f_hat_u(xs, us, R)])
    x, u, du = np.array([1.0, 2.0, 0.3]), np.array([0.6, 0.2]), np.array([0.1, -0.02])
    f_sym, J_sym = fun(x, u, du)
    np.testing.assert_allclose(np.array(f_sym).ravel(), f_adaptive(x, u, du, R), atol=1e-12)
    np.testing.assert_allclose(np.array(J_sym), f_hat_u(x, u, R), atol=1e-12)


def test_eq17_is_first_order_in_the_compensation():
    """ẋ = f̂(x,u) − f̂ᵤ′Δu agrees with f̂(x, u − Δu) to first order (eq. 15–17)."""
    x, u = np.array([0.0, 0.0, 0.7]), np.array([0.5, 0.1])
    for scale in (1e-2, 1e-3):
        du = scale * np.array([1.0, 0.5])
        err = np.linalg.norm(f_adaptive(x, u, du, R) - f_hat(x, u - du, R))
        assert err < 10 * scale**2
