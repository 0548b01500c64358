"""HSMC: the hierarchical sliding-mode velocity controller F_vel(q, q̇, v_d) of paper eq. 4."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from sphere_track.model.dynamics import EulerLagrangeModel, nominal_model
from sphere_track.model.params import RobotParams


@dataclass(frozen=True)
class HSMCGains:
    lambda_v: float  # weight of the velocity (control) surface in the second layer, > 0
    c_alpha: float  # slope of the pendulum-pitch (stability) surface, > 0
    k: float  # proportional reaching gain, > 0
    eta: float  # switching gain, > 0 (exceeds the coupling bound, see HSMC)
    boundary_layer: float  # φ of sat(S/φ), > 0
    error_limit: float  # e_max (m/s): the velocity error the surface sees is clipped to ±e_max, > 0


class HSMC:
    r"""Velocity controller over the pitch subsystem (θ, α); τ_v is its only input.

    Model. The nominal eq. 3 in control-affine form, q̈ = a(q, q̇) + B(q) τ with a = −M⁻¹N,
    B = M⁻¹E. The pitch rows are θ̈ = a_θ + b_θv τ_v + b_θr τ_r and α̈ = a_α + b_αv τ_v + b_αr τ_r;
    τ_r (the roll controller's torque) is a coupling treated as a bounded disturbance, so F_vel
    depends on v_d alone as eq. 4 states.

    Surfaces (first layer).
      control surface    s_v = sat_e(v − v_d),          v = R θ̇   (relative degree 1 in τ_v)
      stability surface  s_α = α̇ + c_α (α − α*(v_d))    (relative degree 1 in τ_v)
    α*(v_d) is the pendulum pitch that holds v_d against the *nominal* dissipation (the sum of
    the θ and α rows of eq. 3 does not contain τ_v; its zero at θ̇ = v_d/R, α̇ = 0 gives α*). It
    makes the nominal plant track v_d without a steady deficit; dissipation the nominal model
    does not know (terrain) leaves one, which is the Δu_D of eq. 13 that the planner learns.

    sat_e clips the error to ±e_max: a large step then asks the pendulum for at most
    |α − α*| ≈ λ_v e_max / c_α, a pitch the drive can hold within τ_v_max, so the loop stays on the
    surface instead of running into the torque limit (which otherwise lets the pendulum swing
    back freely and stalls the speed). Inside |v − v_d| < e_max the surface is linear.

    Second layer.  S = s_α − λ_v s_v.

    Control law. Ṡ = f_S + b_S τ_v + d with f_S = a_α + c_α α̇ − λ_v R a_θ,
    b_S = b_αv − λ_v R b_θv (≈ b_αv < 0: the drive reaction swings the pendulum, never zero for
    the Rotunbot numbers) and d = (b_αr − λ_v R b_θr) τ_r the coupling. With
        τ_v = (−f_S − k S − η sat(S/φ)) / b_S,    clipped to ±τ_v_max,
    the reaching dynamics are Ṡ = −k S − η sat(S/φ) + d.

    (While the error is clipped, ṡ_v = 0 and the λ_v R terms drop out of f_S and b_S.)

    Lyapunov. V = ½ S², V̇ = S Ṡ = −k S² − η |S| + S d ≤ −k S² − (η − |d|_max) |S| outside the
    boundary layer (|S| > φ), wherever τ_v is not clipped. With η > |d|_max =
    max |b_αr − λ_v R b_θr| τ_r_max (≈ 0.05 rad/s² for |q_r| ≤ 0.45 rad; the shipped η is 0.3)
    S reaches the layer in finite time and stays; inside it the law is the linear
    Ṡ = −(k + η/φ) S (no chattering). Torque clipping only happens in the first fraction of a
    large step, where it slows the reach but not its sign.

    Sliding dynamics. On S = 0, α̇ = −c_α(α − α*) + λ_v s_v. Linearising about rolling at v_d,
    the τ_v-free combination of the pitch rows gives v̇ ≈ −g_v (α − α*) with
    g_v = R·g(m_p l_p + m_f l_f)/(m_θθ + m_θα) > 0 (≈ 5.7 m/s² per rad for the Rotunbot), so
        s̈_v + c_α ṡ_v + g_v λ_v s_v = 0,
    which is stable iff c_α > 0 and λ_v > 0 (ω_n² = g_v λ_v, 2ζω_n = c_α). The shipped gains are
    checked on the full 4-DOF model by the tests.
    """

    def __init__(self, model: EulerLagrangeModel | RobotParams, gains: HSMCGains, tau_max: float) -> None:
        """``model``: the nominal model, or its parameters (the model is then derived on first use:
        a compiled controller whose library is cached never needs it)."""
        self._model = model if isinstance(model, EulerLagrangeModel) else None
        self.params = model.params if isinstance(model, EulerLagrangeModel) else model
        self.gains = gains
        self.tau_max = float(tau_max)
        self.R = self.params.R
        self._alpha_star: ca.Function | None = None

    @property
    def model(self) -> EulerLagrangeModel:
        if self._model is None:
            self._model = nominal_model(self.params)
        return self._model

    def alpha_star(self, v_d):
        """Pendulum pitch (rad) that balances the nominal dissipation at speed v_d (a number or a
        CasADi symbol)."""
        if self._alpha_star is None:
            self._alpha_star = _alpha_star_function(self.model)
        return self._alpha_star(v_d)

    def sliding_variable(self, q, qdot, v_d):
        """S = s_α − λ_v s_v (numbers or CasADi symbols)."""
        g = self.gains
        s_v = ca.fmin(ca.fmax(self.R * qdot[0] - v_d, -g.error_limit), g.error_limit)
        s_alpha = qdot[1] + g.c_alpha * (q[1] - self.alpha_star(v_d))
        return s_alpha - g.lambda_v * s_v

    def law(self, q, qdot, v_d, a, B):
        """τ_v of the control law above as a CasADi expression of q, q̇, v_d and the affine form
        (a, B) (symbols or numbers): the one definition the numeric and compiled paths evaluate."""
        g = self.gains
        e = self.R * qdot[0] - v_d
        S = self.sliding_variable(q, qdot, v_d)
        # While the error is clipped, s_v is constant and drops out of Ṡ.
        w = ca.if_else(ca.fabs(e) < g.error_limit, g.lambda_v * self.R, 0.0)
        f_S = a[1] + g.c_alpha * qdot[1] - w * a[0]
        b_S = B[1, 0] - w * B[0, 0]
        tau = (-f_S - g.k * S - g.eta * sat(S / g.boundary_layer)) / b_S
        return ca.fmin(ca.fmax(tau, -self.tau_max), self.tau_max)


def sat(x):
    """sat(x) = clip(x, −1, 1), as a CasADi expression (or a number)."""
    return ca.fmin(1.0, ca.fmax(-1.0, x))


def _alpha_star_function(model: EulerLagrangeModel) -> ca.Function:
    """α*(v_d): one Newton step from α = 0 on n(α) = N_θ + N_α at q̇ = (v_d/R, 0, 0, 0).

    n is gravity (≈ K sin α) plus the nominal dissipation, so one step is exact to O(α³);
    α* is a few milliradians for the shipped damping.
    """
    v_d = ca.SX.sym("v_d")
    alpha = ca.SX.sym("alpha")
    q = ca.vertcat(0, alpha, 0, 0)
    qdot = ca.vertcat(v_d / model.params.R, 0, 0, 0)
    N = model.N_fn(q, qdot)
    n = N[0] + N[1]
    n0 = ca.substitute(n, alpha, 0)
    dn0 = ca.substitute(ca.jacobian(n, alpha), alpha, 0)
    return ca.Function("alpha_star", [v_d], [-n0 / dn0])
