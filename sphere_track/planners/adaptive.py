"""Adaptive instruction planners AN-MPC (Algorithm 1) and VAN-MPC (Algorithm 2).

Math (pure functions): composite error E_c, the adaptive law (eq. 25–26), the CLF constraint
function H_clf (eq. 27), the ζ replay buffer (eq. 29) and the variable step size (eq. 30).
The planner classes wire them around the shared tracking NLP of ``mpc.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import casadi as ca
import numpy as np

from sphere_track.interfaces import Observation, PlannerOutput
from sphere_track.model.kinematics import f_adaptive, f_hat_u
from sphere_track.planners import rbfnn
from sphere_track.planners.mpc import ClfTerms, MPCSettings, RecedingHorizon, TrackingNLP
from sphere_track.trajectories import Trajectory


def composite_error(E_e: np.ndarray, E_r: np.ndarray, gamma: float) -> np.ndarray:
    """E_c = γ E_e + (1 − γ) E_r, 0.5 < γ < 1 (Section III.B)."""
    return gamma * np.asarray(E_e, dtype=float) + (1.0 - gamma) * np.asarray(E_r, dtype=float)


def weight_rate(E_c: np.ndarray, F_u: np.ndarray, h: np.ndarray, Gamma: np.ndarray) -> np.ndarray:
    """Adaptive law (eq. 25): Ŵ̇_j = −Γ_j (E_cᵀ f̂ᵤ′[:, j]) h_jᵀ for j = 1, 2; shape (2m+1, 2).

    E_cᵀ F_u [h_1; 0]ᵀ only sees the first column of F_u for W_1 and the second for W_2, which
    is what this column-wise product computes.
    """
    proj = np.asarray(E_c, dtype=float) @ np.asarray(F_u, dtype=float)  # (2,): E_cᵀ f̂ᵤ′[:, j]
    return -(np.asarray(Gamma, dtype=float) * proj)[None, :] * np.asarray(h, dtype=float).T


def integrate_weights(
    W_hat: np.ndarray, W_dot: np.ndarray, dt_s: float, W_clip: float
) -> tuple[np.ndarray, int]:
    """Ŵ(k) = Ŵ(k−1) + Ŵ̇·dt (eq. 26), kept finite and within ±W_clip.

    Returns the new weights and the number of clip events (entries clipped, or the whole step
    dropped because Ŵ̇ was not finite)."""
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
        self._ring[self._n % len(self._ring)] = zeta
        self._n += 1
        return self.mean()

    def mean(self) -> np.ndarray:
        n = min(self._n, len(self._ring))
        return self._ring[:n].sum(axis=0) / n if n else np.zeros(2)  # np.mean's arithmetic, without its wrapper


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
        nlp = TrackingNLP(
            settings,
            R,
            clf=lambda f0, Ee, Er, xp, xr: clf_value(f0, Ee, Er, xp, xr, g, K),
            clf_slack_weight=adaptive.clf_slack_weight,
            command_box=self._phys,
            clf_key={"H_clf": "eq. 27", "gamma": float(g), "K": [float(k) for k in K]},
        )
        self._rh = RecedingHorizon(nlp, trajectory)
        self.C = rbfnn.centres(adaptive.m)
        self.O = rbfnn.metric_diagonals(adaptive.o0, adaptive.o1)
        if rb.normaliser_window_s > 0:
            window = max(1, int(round(rb.normaliser_window_s / settings.dt_s)))
            self.normaliser = rbfnn.WindowedMaxAbsNormaliser(adaptive.norm_floor, window=window)
        else:
            self.normaliser = rbfnn.MaxAbsNormaliser(adaptive.norm_floor)
        self.buffer = ZetaBuffer(adaptive.buffer_length)
        self.reset(None)

    def _initial_gamma(self) -> np.ndarray:
        if isinstance(self.step_size, ConstantStepSize):
            return np.asarray(self.step_size.Gamma, dtype=float)
        s = self.step_size
        return variable_step_size(np.zeros(2), s.a, s.b, s.c)

    def reset(self, obs: Observation | None) -> None:
        self._rh.reset()
        self.normaliser.reset()
        self.buffer.reset()
        self.W_hat = np.zeros((2 * self.a.m + 1, 2))
        self.Gamma = self._initial_gamma()
        self.du_hat = np.zeros(2)
        self.zeta_bar = np.zeros(2)
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (x_A, X, U)

    def step(self, obs: Observation, k: int) -> PlannerOutput:
        x_i = np.asarray(obs.x, dtype=float)
        u_i = np.asarray(obs.u, dtype=float)
        clipped = 0
        clf_terms = None
        if self._prev is not None:
            x_A, X_prev, U_prev = self._prev
            du_prev = self.du_hat
            # 1. network input from the last interval (eq. 23) and, for VAN-MPC, Γ (eq. 28–30)
            before = self.normaliser.clipped
            chi = self.normaliser(rbfnn.network_input_raw(x_A, x_i, X_prev[1], u_i, U_prev[0], du_prev))
            clipped += self.normaliser.clipped - before
            if isinstance(self.step_size, VariableStepSize):
                zeta = rbfnn.uncertainty_level(chi, self.C, self.O, self.a.m)
                self.zeta_bar = self.buffer.push(zeta)
                s = self.step_size
                self.Gamma = variable_step_size(self.zeta_bar, s.a, s.b, s.c)
            h = rbfnn.basis(chi, self.C, self.O, self.a.b)
            # 2. errors and the weight update BEFORE the estimate (Algorithm 1, line 4)
            x_ref_k = self._rh.reference_at(k, float(x_i[2]))  # heading aligned as the NLP sees it
            E_e = _pose_error(x_i, X_prev[1])
            E_r = _pose_error(x_i, x_ref_k)
            E_c = composite_error(E_e, E_r, self.a.gamma)
            F_u = f_hat_u(x_i, u_i, self.R)
            W_dot = weight_rate(E_c, F_u, h, self.Gamma)
            W_old = self.W_hat
            self.W_hat, n = integrate_weights(self.W_hat, W_dot, self.dt_s, self.a.W_clip)
            clipped += n
            # 3. estimate (projected onto its plausible set, robust option), derivatives for the CLF
            if self.a.robust.project_du:
                self.W_hat, du, held = project_with_anti_windup(W_old, self.W_hat, h, self.Gamma, *self._du_box)
                clipped += held
            else:
                du = rbfnn.du_hat(h, self.W_hat, self.Gamma)
            if np.isfinite(du).all():
                self.du_hat = du
            else:
                clipped += 1
            xdot_prev = f_adaptive(X_prev[1], U_prev[1 if len(U_prev) > 1 else 0], du_prev, self.R)
            xdot_ref = self._rh.table.xdot_at(k)
            clf_terms = ClfTerms(E_e, E_r, xdot_prev, xdot_ref, enabled=self.a.clf)
        # 4. solve
        X, U, stats, fallback = self._rh.plan(x_i, k, self.du_hat, 0.0, clf_terms)
        if clf_terms is None or not self.a.clf:
            stats.clf_slack = 0.0
        self._prev = (x_i.copy(), X, U)
        command = U[0].copy()
        if self._phys is not None:  # a fallback plan may predate the current box
            command = np.clip(command, *self._phys)
        return PlannerOutput(
            command=command,
            prediction=X.copy(),
            du_hat=self.du_hat.copy(),
            Gamma=np.asarray(self.Gamma, dtype=float).copy(),
            zeta_bar=np.asarray(self.zeta_bar, dtype=float).copy(),
            solver=stats,
            fallback=fallback,
            clipped=clipped,
        )


def _pose_error(x: np.ndarray, x_target: np.ndarray) -> np.ndarray:
    """x − x_target with the heading component wrapped to (−π, π]."""
    e = np.asarray(x, dtype=float) - np.asarray(x_target, dtype=float)
    e[2] = rbfnn.wrap_angle(e[2])
    return e
