"""The pure math of each terrain effect, one function per term (CasADi SX in, SX out).

Every function is written with ``casadi`` operations so the plant can fold it into its one
compiled right-hand side; they are equally valid for plain floats through ``ca.DM``.
Generalised forces are over q = [θ, α, q_r, β]: the ground acts at the contact, i.e. on the
rolling coordinates θ (forward, centre moves R θ̇) and q_r (sideways, centre moves −R q̇_r).
"""

from __future__ import annotations

import casadi as ca


def smooth_abs(x, eps: float):
    """|x| smoothed over eps (C¹, so the integrator's error control sees no kink)."""
    return ca.sqrt(x * x + eps * eps) - eps


def rolling_resistance(v, normal_n, R: float, c_coulomb, c_viscous, v_eps: float):
    """Moment about the shell centre resisting rolling at contact speed v (N m, on θ or q_r).

    F = N (c_coulomb·tanh(v/v_eps) + c_viscous·v·|v|): a Coulomb term smoothed in sign plus a
    velocity-dependent part, the coefficient rising linearly with speed (Hoffman et al. 2003 found
    wheel rolling resistance velocity dependent). The moment of F about the centre is R·F.
    """
    return -R * normal_n * (c_coulomb * ca.tanh(v / v_eps) + c_viscous * v * ca.sqrt(v * v + 1e-6))


def slope_force(grad_h, phi, weight_n, R: float, advance):
    """Generalised force of gravity on a slope: −∂(m g h)/∂q at the shell centre.

    With ∇h = (h_X, h_Y), the forward unit vector e_f = (cos φ, sin φ) and the left one
    e_l = (−sin φ, cos φ): dθ moves the centre by advance·R·e_f (advance = 1 − slip), dq_r by
    −R·e_l. So Q_θ = −m g R·advance·(∇h·e_f) (downhill ahead speeds the sphere up) and
    Q_qr = +m g R (∇h·e_l) (ground falling to the left makes the sphere roll left, q_r < 0).
    Returns (Q_θ, Q_qr).
    """
    c, s = ca.cos(phi), ca.sin(phi)
    along = grad_h[0] * c + grad_h[1] * s
    across = -grad_h[0] * s + grad_h[1] * c
    return -weight_n * R * advance * along, weight_n * R * across


def edge_loss(theta_dot, window, k_edge):
    """Damping moment while the contact is over a tile edge (N m, on θ).

    Q_θ = −k_edge·ψ·θ̇|θ̇|, ψ ∈ [0, 1] the edge window. Quadratic in θ̇ so the loss per crossing is a
    fixed fraction of the speed, as for an impact: M_θθ Δθ̇ = −k_edge θ̇ ∫ψ dx / R, independent of
    the speed at which the edge is met (see ``HeightField.edge_gain``).
    """
    return -k_edge * window * theta_dot * ca.sqrt(theta_dot * theta_dot + 1e-4)


def slip_ratio(tau_v, normal_n, R: float, slip_base: float, slip_per_traction: float, slip_max: float):
    """Longitudinal slip s with v_ground = (1 − s) R θ̇ (Δδ of eq. 14).

    The traction the drive asks of the ground is F_x ≈ |τ_v|/R; s = s_base + k·F_x/N in the
    linear (small-traction) part of a slip–traction curve, saturated smoothly at s_max.
    """
    if slip_max <= 0:
        return 0.0
    demand = slip_base + slip_per_traction * smooth_abs(tau_v, 0.1) / (R * normal_n)
    return slip_max * ca.tanh(demand / slip_max)


def ground_velocity(v_roll, phi, q_r, R: float, slip, lateral_creep):
    """Realised pose rate (Ẋ, Ẏ, φ̇): eq. 2 with v = (1 − s)·R θ̇ plus a sideways creep.

    On soft ground a leaning, turning shell creeps outward of its turn, like a tyre's side slip:
    v_lat = −c_creep·v·tan(q_r) along e_l (positive q_r turns left, so it creeps right).
    """
    v = (1 - slip) * v_roll
    t = ca.tan(q_r)
    v_lat = -lateral_creep * v * t
    c, s = ca.cos(phi), ca.sin(phi)
    return ca.vertcat(v * c - v_lat * s, v * s + v_lat * c, v * t / R)
