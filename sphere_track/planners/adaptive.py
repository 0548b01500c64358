"""Adaptive instruction planners AN-MPC (Algorithm 1) and VAN-MPC (Algorithm 2).

Math (pure functions, each written once for numbers and for CasADi symbols): composite error
E_c, the adaptive law (eq. 25–26), the CLF constraint function H_clf (eq. 27), the ζ replay
buffer (eq. 29) and the variable step size (eq. 30). ``adaptive_law.py`` composes them into one
CasADi function per planner (the whole adaptation of a step); the planner classes wire it around
the shared tracking NLP of ``mpc.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import casadi as ca
import numpy as np

from sphere_track.interfaces import Observation, PlannerOutput
from sphere_track.planners import rbfnn
from sphere_track.planners.adaptive_law import AdaptiveLaw
from sphere_track.planners.mpc import ClfTerms, MPCSettings, RecedingHorizon, TrackingNLP
from sphere_track.trajectories import Trajectory


def composite_error(E_e: np.ndarray, E_r: np.ndarray, gamma: float) -> np.ndarray:
    """E_c = γ E_e + (1 − γ) E_r, 0.5 < γ < 1 (Section III.B)."""
    if rbfnn.symbolic(E_e, E_r):
        return gamma * E_e + (1.0 - gamma) * E_r
    return gamma * np.asarray(E_e, dtype=float) + (1.0 - gamma) * np.asarray(E_r, dtype=float)


def weight_rate(E_c: np.ndarray, F_u: np.ndarray, h: np.ndarray, Gamma: np.ndarray) -> np.ndarray:
    """Adaptive law (eq. 25): Ŵ̇_j = −Γ_j (E_cᵀ f̂ᵤ′[:, j]) h_jᵀ for j = 1, 2; shape (2m+1, 2).

    E_cᵀ F_u [h_1; 0]ᵀ only sees the first column of F_u for W_1 and the second for W_2, which
    is what this column-wise product computes.
    """
    if rbfnn.symbolic(E_c, F_u, h, Gamma):
        proj = ca.mtimes(ca.reshape(E_c, 1, 3), F_u)  # (1, 2)
        return -ca.mtimes(h.T, ca.diag(Gamma * proj.T))
    proj = np.asarray(E_c, dtype=float) @ np.asarray(F_u, dtype=float)  # (2,): E_cᵀ f̂ᵤ′[:, j]
    return -(np.asarray(Gamma, dtype=float) * proj)[None, :] * np.asarray(h, dtype=float).T


def integrate_weights(
    W_hat: np.ndarray, W_dot: np.ndarray, dt_s: float, W_clip: float
) -> tuple[np.ndarray, int]:
    """Ŵ(k) = Ŵ(k−1) + Ŵ̇·dt (eq. 26), kept finite and within ±W_clip.

    Returns the new weights and the number of clip events (entries clipped, or the whole step
    dropped because Ŵ̇ was not finite)."""
    if rbfnn.symbolic(W_hat, W_dot):
        finite = ca.fabs(W_dot) < ca.inf
        bad = ca.sum1(ca.sum2(1 - finite))
        W_new = W_hat + ca.if_else(finite, W_dot, 0.0) * dt_s
        clipped = ca.sum1(ca.sum2(ca.fabs(W_new) > W_clip))
        W_new = ca.fmin(ca.fmax(W_new, -W_clip), W_clip)
        return ca.if_else(bad > 0, W_hat, W_new), ca.if_else(bad > 0, bad, clipped)
    if not np.isfinite(W_dot).all():
        return W_hat, int(np.sum(~np.isfinite(W_dot)))
    W_new = W_hat + W_dot * dt_s
    clipped = int(np.count_nonzero(np.abs(W_new) > W_clip))
    return np.minimum(np.maximum(W_new, -W_clip), W_clip), clipped  # np.clip's result, a third of its cost


def clf_value(f0, E_e, E_r, xdot_prev, xdot_ref, gamma: float, K: np.ndarray):
    """H_clf of eq. 27 (CasADi or numpy):

        −E_cᵀ [f(·) − f̂ᵤ′ Γ d2m(hŴ)] + γ E_eᵀ ẋ̂_[−1] + (1−γ) E_rᵀ ẋ_ref − ½ E_cᵀ K E_c.

    ``f0`` is the bracket, i.e. the adaptive model of eq. 17, f̂(x, u) − f̂ᵤ′Δû, evaluated at the
    first stage x(0|k), u(0|k): eq. 33 derives the bracket from the real ẋ = f̂ − f̂ᵤ′Δu, so the
    compensation enters once. H_clf ≥ 0 ⇔ V̇ ≤ −Q of eq. 31–34.
    """
    E_c = gamma * E_e + (1.0 - gamma) * E_r
    if isinstance(f0, (ca.SX, ca.MX)):
        dot = lambda a, b: ca.dot(a, b)  # noqa: E731
        quad = ca.dot(E_c, ca.diag(ca.DM(K)) @ E_c)
    else:
        dot = lambda a, b: float(np.dot(a, b))  # noqa: E731
        quad = float(E_c @ (np.asarray(K) * E_c))
    return -dot(E_c, f0) + gamma * dot(E_e, xdot_prev) + (1.0 - gamma) * dot(E_r, xdot_ref) - 0.5 * quad


def du_bounds(u_min: np.ndarray, u_max: np.ndarray, phys_min: np.ndarray, phys_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plausible set of Δû (robust option): the command u = u_eff + Δû must stay within the
    robot's physical limits for every effective input u_eff of 16d's box [u_min, u_max], so
    Δû ∈ [phys_min − u_min, phys_max − u_max] (componentwise; empty boxes collapse to a point)."""
    lo = np.asarray(phys_min, dtype=float) - np.asarray(u_min, dtype=float)
    hi = np.asarray(phys_max, dtype=float) - np.asarray(u_max, dtype=float)
    return lo, np.maximum(hi, lo)


def project_with_anti_windup(
    W_old: np.ndarray, W_new: np.ndarray, h: np.ndarray, Gamma: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int]:
    """Δû of eq. 18 projected onto [lo, hi], with conditional integration of Ŵ (robust option).

    A weight update (eq. 26) that moves a channel's Δû further outside its bound is rejected for
    that channel's sub-network (its column of Ŵ keeps the old value): the estimate then cannot
    wind up while the bound holds it, and starts back the moment the error turns. Δû itself is
    clipped to the set (Γ of VAN-MPC changes Δû without a weight update). Returns (Ŵ, Δû, the
    number of channels held)."""
    if rbfnn.symbolic(W_old, W_new, h, Gamma):
        new, old = rbfnn.du_hat(h, W_new, Gamma), rbfnn.du_hat(h, W_old, Gamma)
        cols, held = [], 0
        for i in range(2):
            outward = ca.logic_or(ca.logic_and(new[i] > hi[i], new[i] > old[i]),
                                  ca.logic_and(new[i] < lo[i], new[i] < old[i]))
            cols.append(ca.if_else(outward, W_old[:, i], W_new[:, i]))
            held = held + outward
        W = ca.horzcat(*cols)
        du = rbfnn.du_hat(h, W, Gamma)
        lo, hi = (b if isinstance(b, (ca.SX, ca.MX)) else ca.DM(np.asarray(b, dtype=float)) for b in (lo, hi))
        return W, ca.fmin(ca.fmax(du, lo), hi), held
    W = np.array(W_new, dtype=float, copy=True)
    du_new = rbfnn.du_hat(h, W, Gamma)
    old, new, lo_, hi_ = rbfnn.du_hat(h, W_old, Gamma).tolist(), du_new.tolist(), list(lo), list(hi)
    held = 0
    for i in range(2):
        outward = (new[i] > hi_[i] and new[i] > old[i]) or (new[i] < lo_[i] and new[i] < old[i])
        if outward:
            W[:, i] = W_old[:, i]
            held += 1
    du = rbfnn.du_hat(h, W, Gamma) if held else du_new
    return W, np.minimum(np.maximum(du, lo), hi), held  # np.clip's result (lo <= hi), a third of its cost


def variable_step_size(zeta_bar: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Eq. 30: Γ_i = min(a_i ζ̄_i² + b_i, c_i)."""
    if rbfnn.symbolic(zeta_bar):
        return ca.fmin(ca.DM(np.asarray(a, dtype=float)) * zeta_bar ** 2 + ca.DM(np.asarray(b, dtype=float)),
                       ca.DM(np.asarray(c, dtype=float)))
    return np.minimum(np.asarray(a) * np.asarray(zeta_bar) ** 2 + np.asarray(b), np.asarray(c))


class ZetaBuffer:
    """Replay buffer 𝓑 of the last l uncertainty levels ζ_k and their mean ζ̄_k (eq. 29).

    Averaging over past levels breaks the gradient path from Γ back into the adaptive law."""

    def __init__(self, length: int) -> None:
        self._ring = np.zeros((int(length), 2))  # the last l levels, oldest overwritten first
        self._n = 0  # levels pushed since the reset

    def reset(self) -> None:
        self._n = 0

    def push(self, zeta: np.ndarray) -> np.ndarray:
        self._ring, self._n = rbfnn.ring_push(self._ring, self._n, zeta)
        return self.mean()

    def mean(self) -> np.ndarray:
        return rbfnn.ring_mean(self._ring, self._n)


@dataclass(frozen=True)
class RobustSettings:
    """conf/planner/shared/adaptive.yaml, ``adaptive.robust``: departures from the paper where it
    is open or misbehaves (docs/model-and-choices.md). ``enabled: false`` turns every one off:
    the paper-exact AN-MPC / VAN-MPC (``planner=vanmpc_paper``)."""

    enabled: bool = False
    project_du: bool = False
    clip_command: bool = False
    normaliser_window_s: float = 0.0  # 0: MaxAbs over the whole run (the paper's reading)
    physical_u_min: np.ndarray = field(default_factory=lambda: np.array([0.0, -0.45]))
    physical_u_max: np.ndarray = field(default_factory=lambda: np.array([1.2, 0.45]))

    @staticmethod
    def from_cfg(cfg: Mapping | None) -> "RobustSettings":
        if not cfg:
            return RobustSettings()
        on = bool(cfg["enabled"])
        return RobustSettings(
            enabled=on,
            project_du=on and bool(cfg["project_du"]),
            clip_command=on and bool(cfg["clip_command"]),
            normaliser_window_s=float(cfg["normaliser_window_s"]) if on else 0.0,
            physical_u_min=np.asarray(cfg["physical_u_min"], dtype=float),
            physical_u_max=np.asarray(cfg["physical_u_max"], dtype=float),
        )


@dataclass(frozen=True)
class AdaptiveSettings:
    """conf/planner/shared/adaptive.yaml."""

    m: int
    o0: float
    o1: float
    b: np.ndarray  # (2m+1,) widths b_j
    gamma: float
    K: np.ndarray  # (3,) diagonal of K
    norm_floor: np.ndarray  # (4,)
    W_clip: float
    buffer_length: int
    clf: bool
    clf_slack_weight: float
    robust: RobustSettings = field(default_factory=RobustSettings)

    @staticmethod
    def from_cfg(cfg: Mapping) -> "AdaptiveSettings":
        m = int(cfg["m"])
        b = np.asarray(cfg["b"], dtype=float)
        return AdaptiveSettings(
            m=m,
            o0=float(cfg["o0"]),
            o1=float(cfg["o1"]),
            b=np.full(2 * m + 1, float(b)) if b.ndim == 0 else b,
            gamma=float(cfg["gamma"]),
            K=np.asarray(cfg["K"], dtype=float),
            norm_floor=np.asarray(cfg["norm_floor"], dtype=float),
            W_clip=float(cfg["W_clip"]),
            buffer_length=int(cfg["buffer_length"]),
            clf=bool(cfg["clf"]),
            clf_slack_weight=float(cfg["clf_slack_weight"]),
            robust=RobustSettings.from_cfg(cfg.get("robust")),
        )


@dataclass(frozen=True)
class ConstantStepSize:
    """AN-MPC: Γ fixed (paper: small (0.5, 0.1), large (1.0, 0.1))."""

    Gamma: np.ndarray


@dataclass(frozen=True)
class VariableStepSize:
    """VAN-MPC: Γ from eq. 30 on the buffered mean level ζ̄."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray


class AdaptivePlanner:
    """AN-MPC (constant Γ, Algorithm 1) or VAN-MPC (variable Γ, Algorithm 2).

    Per step k, with x_i, u_i measured now and (x, u) the previous plan:
      1. χ = MaxAbs(eq. 23 residuals of the previous interval); [VAN] ζ_k (eq. 28) → 𝓑 → ζ̄ → Γ (eq. 30)
      2. f̂ᵤ′ at (x_i, u_i); Ŵ ← Ŵ + Ŵ̇ dt with E_c of the current errors (eq. 25–26)
      3. Δû = Γ d2m(h(χ)Ŵ) (eq. 18), ẋ_ref(k), ẋ̂_[−1] = f(x[1], u[1], Δû_prev)
      4. solve eq. 24 with 16a–16g; send u[0]
    with E_e = x_i − x(1|k−1), E_r = x_i − x_ref(k) (Algorithm 1, lines 13–14, evaluated now),
    heading components wrapped to (−π, π]. Nothing adapts at k = 0 (no previous plan).
    """

    def __init__(
        self,
        settings: MPCSettings,
        adaptive: AdaptiveSettings,
        step_size: ConstantStepSize | VariableStepSize,
        trajectory: Trajectory,
        R: float,
    ) -> None:
        self.dt_s = settings.dt_s
        self.a = adaptive
        self.step_size = step_size
        self.R = R
        self.trajectory = trajectory
        g, K = adaptive.gamma, adaptive.K
        rb = adaptive.robust
        self._phys = (rb.physical_u_min, rb.physical_u_max) if rb.clip_command else None
        self._du_box = du_bounds(settings.u_min, settings.u_max, rb.physical_u_min, rb.physical_u_max)
        from sphere_track.planners.horizon_step import StepSpec

        window = max(1, int(round(rb.normaliser_window_s / settings.dt_s))) if rb.normaliser_window_s > 0 else 0
        self._law = AdaptiveLaw(adaptive, step_size, R, settings.dt_s, self._du_box, window, self._initial_gamma(),
                                compiled=settings.solver.compiled)
        nlp = TrackingNLP(
            settings,
            R,
            clf=lambda f0, Ee, Er, xp, xr: clf_value(f0, Ee, Er, xp, xr, g, K),
            clf_slack_weight=adaptive.clf_slack_weight,
            command_box=self._phys,
            clf_key={"H_clf": "eq. 27", "gamma": float(g), "K": [float(k) for k in K]},
            step=StepSpec(np.zeros(2), 0.0, self._law, adaptive.clf),
        )
        self._rh = RecedingHorizon(nlp, trajectory)
        self._fused = nlp.fused  # None: every step in Python
        self.reset(None)

    def _initial_gamma(self) -> np.ndarray:
        if isinstance(self.step_size, ConstantStepSize):
            return np.asarray(self.step_size.Gamma, dtype=float)
        s = self.step_size
        return variable_step_size(np.zeros(2), s.a, s.b, s.c)

    def reset(self, obs: Observation | None) -> None:
        self._rh.reset()
        self._law.reset()
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (x_A, X, U)

    # The adaptive state lives in the law's buffer (views, valid until the next step).
    @property
    def W_hat(self) -> np.ndarray:
        return self._law.W_hat

    @property
    def du_hat(self) -> np.ndarray:
        return self._law.du_hat

    @property
    def Gamma(self) -> np.ndarray:
        return self._law.Gamma

    @property
    def zeta_bar(self) -> np.ndarray:
        return self._law.zeta_bar

    @property
    def normaliser_scale(self) -> np.ndarray:
        """The MaxAbs scale of eq. 23 the last step used."""
        return self._law.scale

    def step(self, obs: Observation, k: int) -> PlannerOutput:
        x_i = np.asarray(obs.x, dtype=float)
        u_i = np.asarray(obs.u, dtype=float)
        if self._fused is not None and self._prev is not None and self._rh.warm:
            # 1.–4. as one compiled call (horizon_step.py); the same numbers as the path below
            X, U, stats, fallback, clipped = self._rh.plan_fused(
                self._fused, k, x_i, self._law.du_hat, 0.0, self.a.clf,
                u_i=u_i, x_A=self._prev[0])
            return self._output(x_i, X, U, stats, fallback, clipped, clf=True)
        clipped = 0
        clf_terms = None
        if self._prev is not None:
            # 1.–3. of the docstring: one evaluation of the law (adaptive_law.py)
            x_A, X_prev, U_prev = self._prev
            xdot_ref = self._rh.table.xdot_at(k)
            clipped = self._law.advance(x_A, x_i, X_prev[1], u_i, U_prev[0], U_prev[1 if len(U_prev) > 1 else 0],
                                        self._rh.reference_at(k, float(x_i[2])), xdot_ref)
            E_e, E_r, xdot_prev = self._law.clf_inputs()
            clf_terms = ClfTerms(E_e, E_r, xdot_prev, xdot_ref, enabled=self.a.clf)
        # 4. solve
        du_hat = self._law.du_hat
        X, U, stats, fallback = self._rh.plan(x_i, k, du_hat, 0.0, clf_terms)
        return self._output(x_i, X, U, stats, fallback, clipped, clf=clf_terms is not None)

    def _output(self, x_i, X, U, stats, fallback: bool, clipped: int, clf: bool) -> PlannerOutput:
        if not clf or not self.a.clf:
            stats.clf_slack = 0.0
        self._prev = (x_i.copy(), X, U)
        if self._phys is not None:  # a fallback plan may predate the current box
            command = np.minimum(np.maximum(U[0], self._phys[0]), self._phys[1])  # np.clip's result, fresh
        else:
            command = U[0].copy()
        du_hat, Gamma, zeta_bar = self._law.reported()
        return PlannerOutput(command, X.copy(), du_hat, Gamma, zeta_bar, stats, fallback, clipped)


def pose_error(x: np.ndarray, x_target: np.ndarray) -> np.ndarray:
    """x − x_target with the heading component wrapped to (−π, π]."""
    if rbfnn.symbolic(x, x_target):
        e = x - x_target
        return ca.vertcat(e[0], e[1], rbfnn.wrap_angle(e[2]))
    e = np.asarray(x, dtype=float) - np.asarray(x_target, dtype=float)
    e[2] = rbfnn.wrap_angle(e[2])
    return e
