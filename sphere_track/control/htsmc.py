"""HTSMC: the hierarchical fast-terminal sliding-mode roll controller F_roll(q, q̇, q_rd), eq. 4."""

from __future__ import annotations

import math
from dataclasses import dataclass


import casadi as ca

from sphere_track.control.hsmc import sat
from sphere_track.model.dynamics import EulerLagrangeModel, nominal_model
from sphere_track.model.params import RobotParams


@dataclass(frozen=True)
class HTSMCGains:
    c_r: float  # slope of the lean-error surface, > 0
    c_beta: float  # slope of the pendulum-roll surface, > c_r
    mu: float  # weight of the lean surface in the second layer, 0 < mu < b_β/b_r
    k1: float  # linear reaching gain, > 0
    k2: float  # terminal reaching gain, > 0
    rho: float  # terminal exponent, 0 < rho < 1
    boundary_layer: float  # φ of sat(S/φ), > 0
    beta_margin: float  # the β reference stays this far (rad) inside the roll-joint limit, >= 0


class HTSMC:
    r"""Roll/direction controller over the lateral subsystem (q_r unactuated, β actuated by τ_r).

    Model. Lateral rows of q̈ = a + B τ (nominal eq. 3): q̈_r = a_r + b_r τ_r + b_rv τ_v,
    β̈ = a_β + b_β τ_r + b_βv τ_v. τ_v (the velocity controller's torque) is a bounded coupling
    disturbance, so F_roll depends on q_rd alone (eq. 4).

    Reference of the actuated joint. At rest the unactuated row balances gravity when
    m_f l_f sin q_r + m_p l_p sin(q_r + β) = 0, i.e. the pendulum hangs near vertical and
        β_ref(q_rd) = −q_rd − asin(m_f l_f sin q_rd / (m_p l_p))   (≈ −q_rd for l_f ≪ l_p),
    saturated to ±(β_max − beta_margin) so the commanded lean never asks the roll joint past
    its limit; a q_rd beyond reach is clipped to the lean that limit holds (``lean_limit``,
    ≈ β_max − beta_margin), so the largest reachable lean is held instead. The margin covers
    the transient overshoot of β (≈ 12 % of a full-range lean step).

    Surfaces (first layer).
      lean surface   s_r = ė_r + c_r e_r,            e_r = q_r − q_rd
      roll surface   s_β = β̇ + c_β (β − β_ref)
    Second layer.    S = s_β − μ s_r.

    Control law (fast-terminal reaching). Ṡ = f_S + b_S τ_r + d with
    f_S = a_β + c_β β̇ − μ (a_r + c_r q̇_r), b_S = b_β − μ b_r, d = (b_βv − μ b_rv) τ_v:
        τ_r = (−f_S − k1 S − k2 |S|^ρ sat(S/φ)) / b_S,   0 < ρ < 1,  clipped to ±τ_r_max.
    b_S > 0 requires μ < b_β/b_r (≈ 7 for the Rotunbot at rest): the design keeps a wide margin.

    Lyapunov. V = ½ S², V̇ = −k1 S² − k2 |S|^{ρ+1} + S d outside the boundary layer while τ_r
    is not clipped. With k2 φ^ρ > |d|_max (|d|_max = max |b_βv − μ b_rv| τ_v_max ≈ 0.09 rad/s²
    for |q_r| ≤ 0.45 rad; the shipped k2 φ^ρ is 0.32), V̇ ≤ −k1 S² − (k2 φ^ρ − |d|_max)|S| < 0:
    the |S|^ρ term makes
    the reach finite-time and faster than the linear term alone near the layer, the k1 term fast
    far from it (the "fast terminal" pair); inside the layer the law is Ṡ = −k1 S − k2|S|^ρ S/φ.

    Sliding dynamics. Writing ψ = q_r + β (absolute pendulum roll), the τ_r-free row gives,
    linearised, q̈_r ≈ −g_r ψ with g_r = g m_p l_p / (M′_qq + M′_qψ) > 0 (≈ 13 s⁻² here). On S = 0
    this is the third-order loop
        s³ + c_β s² + g_r (1 + μ) s + g_r (c_β + μ c_r) = 0   (e_r as output),
    Hurwitz iff c_β (1 + μ) > c_β + μ c_r, i.e. c_β > c_r (with c_r, μ > 0). μ > 0 is what makes
    the loop fast: the pendulum is first swung opposite to the target lean and then brought over,
    like a cart–pendulum moved to a position. The shipped gains put the dominant pair near
    −3.7 ± 3.8j on the full model (one faster real pole near −19).
    """

    def __init__(self, model: EulerLagrangeModel | RobotParams, gains: HTSMCGains, tau_max: float,
                 beta_max: float) -> None:
        """``model``: the nominal model, or its parameters (derived on first use, as in HSMC)."""
        self._model = model if isinstance(model, EulerLagrangeModel) else None
        self.params = model.params if isinstance(model, EulerLagrangeModel) else model
        self.gains = gains
        self.tau_max = float(tau_max)
        self.beta_limit = float(beta_max) - gains.beta_margin
        p = self.params
        self._lateral_ratio = p.frame_mass * p.frame_com_offset / (p.pendulum_mass * p.pendulum_com_offset)
        # The largest lean the roll joint can hold at rest: the balance of beta_ref solved for q_r.
        b = self.beta_limit
        self.lean_limit = float(math.atan2(math.sin(b), self._lateral_ratio + math.cos(b)))

    # The pieces of the law below, written in CasADi operations so that each works on numbers
    # (checks, tests) and on the symbols the law is built from alike.

    def reachable(self, q_rd):
        """q_rd clipped to ±lean_limit: an unreachable command would keep s_r from vanishing and
        drive β past its reference into the joint stop; the nearest reachable lean is held instead."""
        return ca.fmin(ca.fmax(q_rd, -self.lean_limit), self.lean_limit)

    def beta_ref(self, q_rd):
        """Roll-joint angle (rad) that holds the lean q_rd at rest, kept inside the joint limit."""
        s = ca.fmin(1.0, ca.fmax(-1.0, self._lateral_ratio * ca.sin(q_rd)))
        return ca.fmin(ca.fmax(-q_rd - ca.asin(s), -self.beta_limit), self.beta_limit)

    def sliding_variable(self, q, qdot, q_rd):
        """S = s_β − μ s_r for the reachable part of q_rd."""
        g = self.gains
        q_rd = self.reachable(q_rd)
        s_r = qdot[2] + g.c_r * (q[2] - q_rd)
        s_beta = qdot[3] + g.c_beta * (q[3] - self.beta_ref(q_rd))
        return s_beta - g.mu * s_r

    @property
    def model(self) -> EulerLagrangeModel:
        if self._model is None:
            self._model = nominal_model(self.params)
        return self._model

    def law(self, q, qdot, q_rd, a, B):
        """τ_r of the control law above as a CasADi expression of q, q̇, q_rd and the affine form
        (a, B): the one definition the numeric and compiled paths evaluate."""
        g = self.gains
        S = self.sliding_variable(q, qdot, q_rd)
        f_S = a[3] + g.c_beta * qdot[3] - g.mu * (a[2] + g.c_r * qdot[2])
        b_S = B[3, 1] - g.mu * B[2, 1]
        reach = g.k1 * S + g.k2 * ca.fabs(S) ** g.rho * sat(S / g.boundary_layer)
        tau = (-f_S - reach) / b_S
        return ca.fmin(ca.fmax(tau, -self.tau_max), self.tau_max)
