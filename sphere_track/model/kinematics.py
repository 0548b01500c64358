"""The nominal kinematic model of the sphere, f̂ (paper eq. 2), its Jacobians, and eq. 17.

Pure functions over numpy and CasADi values: the same expressions serve the planner's NLP
(CasADi symbols) and the adaptive law (numbers).
"""

from __future__ import annotations

import casadi as ca
import numpy as np


def f_hat(x, u, R: float):
    """Eq. 2: ẋ = [v cos φ, v sin φ, v tan(q_r) / R] for x = [X, Y, φ], u = [v, q_r].

    Works on CasADi symbols (returns a 3×1 expression) and on numpy arrays (returns (3,)).
    """
    if isinstance(x, (ca.SX, ca.MX)) or isinstance(u, (ca.SX, ca.MX)):
        return ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[0] * ca.tan(u[1]) / R)
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    return np.array([u[0] * np.cos(x[2]), u[0] * np.sin(x[2]), u[0] * np.tan(u[1]) / R])


def f_hat_x(x, u, R: float) -> np.ndarray:
    """∂f̂/∂x (3×3) at (x, u): the f̂ₓ′ of eq. 15."""
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    v, phi = u[0], x[2]
    return np.array([[0.0, 0.0, -v * np.sin(phi)], [0.0, 0.0, v * np.cos(phi)], [0.0, 0.0, 0.0]])


def f_hat_u(x, u, R: float):
    """∂f̂/∂u (3×2) at (x, u): the f̂ᵤ′ of eq. 15–17 (numpy or CasADi)."""
    if isinstance(x, (ca.SX, ca.MX)) or isinstance(u, (ca.SX, ca.MX)):
        v, qr, phi = u[0], u[1], x[2]
        return ca.vertcat(
            ca.horzcat(ca.cos(phi), 0),
            ca.horzcat(ca.sin(phi), 0),
            ca.horzcat(ca.tan(qr) / R, v / (R * ca.cos(qr) ** 2)),
        )
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    v, qr, phi = u[0], u[1], x[2]
    return np.array(
        [[np.cos(phi), 0.0], [np.sin(phi), 0.0], [np.tan(qr) / R, v / (R * np.cos(qr) ** 2)]]
    )


def f_adaptive(x, u, du, R: float):
    """Eq. 17: the real kinematics with all uncertainty folded into an input compensation,
    ẋ = f̂(x, u) − f̂ᵤ′(x, u) Δu."""
    if isinstance(x, (ca.SX, ca.MX)) or isinstance(u, (ca.SX, ca.MX)):
        return f_hat(x, u, R) - ca.mtimes(f_hat_u(x, u, R), du)
    return f_hat(x, u, R) - f_hat_u(x, u, R) @ np.asarray(du, dtype=float)
