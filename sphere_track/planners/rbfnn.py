"""The modified RBF neural network of the adaptive planners (paper eq. 18–21, 23, 28).

Pure functions over small arrays, each written once for numbers (numpy) and for CasADi symbols
(the planner evaluates the whole adaptive step as one CasADi function, ``adaptive_law.py``),
plus the max-abs normaliser of eq. 23 as a stateful wrapper of its pure update. Shapes follow
the paper: ``chi`` (4,), centres ``C`` (2m+1, 4), metric diagonals ``O`` (2, 4), basis ``h``
(2, 2m+1) with rows h_1 (velocity sub-network, metric O_0) and h_2 (roll sub-network, metric
O_1), weights ``W_hat`` (2m+1, 2) with columns W_1, W_2 (symbols: column vectors and the same
matrix shapes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np


def symbolic(*xs) -> bool:
    """Whether any argument is a CasADi symbol (the function then builds an expression)."""
    return any(isinstance(x, (ca.SX, ca.MX)) for x in xs)


def centres(m: int) -> np.ndarray:
    """c_j = (j − m)/m · [1, 1, 1, 1], j = 0…2m (eq. 20): 2m+1 centres on the diagonal of [−1, 1]⁴."""
    levels = (np.arange(2 * m + 1, dtype=float) - m) / m
    return np.repeat(levels[:, None], 4, axis=1)


def metric_diagonals(o0: float, o1: float) -> np.ndarray:
    """Diagonals of O_0 = diag(o0, 1−o0, 0, 0) and O_1 = diag(0, 0, o1, 1−o1) (eq. 21), shape (2, 4).

    O_0 sees the distance and speed residuals (∂d̂, ∂v̂), O_1 the heading and roll residuals
    (∂φ̂, ∂q̂_r): each sub-network only looks at the part of χ its uncertainty shows up in.
    """
    return np.array([[o0, 1.0 - o0, 0.0, 0.0], [0.0, 0.0, o1, 1.0 - o1]])


def weighted_sq_distances(chi: np.ndarray, C: np.ndarray, O: np.ndarray) -> np.ndarray:
    """‖χ − c_j‖²_{O_k} for k = 0, 1 and every centre j: shape (2, 2m+1)."""
    if symbolic(chi):
        diff2 = (ca.repmat(ca.reshape(chi, 1, 4), C.shape[0], 1) - ca.DM(C)) ** 2
        return ca.mtimes(ca.DM(O), diff2.T)
    diff2 = (np.asarray(chi, dtype=float)[None, :] - C) ** 2  # (2m+1, 4)
    return O @ diff2.T


def basis(chi: np.ndarray, C: np.ndarray, O: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Gaussian basis h_kj(χ) = exp(−‖χ − c_j‖²_{O_k} / b_j²) (eq. 20), shape (2, 2m+1)."""
    if symbolic(chi):
        b2 = ca.DM(np.asarray(b, dtype=float) ** 2).T
        return ca.exp(-weighted_sq_distances(chi, C, O) / ca.repmat(b2, 2, 1))
    return np.exp(-weighted_sq_distances(chi, C, O) / np.asarray(b, dtype=float) ** 2)


def d2m(A: np.ndarray) -> np.ndarray:
    """Eq. 19: diag(1,0)·A·[1,0]ᵀ + diag(0,1)·A·[0,1]ᵀ = [A₀₀, A₁₁] for a 2×2 matrix A.

    Applied to h(χ)Ŵ (2×2) it keeps h_1Ŵ_1 and h_2Ŵ_2 and drops the cross terms, so each
    sub-network drives only its own input channel.
    """
    if symbolic(A):
        return ca.vertcat(A[0, 0], A[1, 1])
    A = np.asarray(A, dtype=float)
    return np.array([A[0, 0], A[1, 1]])  # the two selections of eq. 19, without the 2×2 products


def du_hat(h: np.ndarray, W_hat: np.ndarray, Gamma: np.ndarray) -> np.ndarray:
    """Estimated input compensation Δû = Γ · d2m(h(χ) Ŵ) (eq. 18 / 16f), shape (2,) = [Δv̂, Δq̂_r]."""
    if symbolic(h, W_hat, Gamma):
        return Gamma * d2m(ca.mtimes(h, W_hat))
    return np.asarray(Gamma, dtype=float) * d2m(h @ W_hat)


def uncertainty_level(chi: np.ndarray, C: np.ndarray, O: np.ndarray, m: int) -> np.ndarray:
    """ζ_k = [(argmin_j ‖χ − c_j‖²_{O_0} − m)/m, (argmin_j ‖χ − c_j‖²_{O_1} − m)/m] (eq. 28).

    The index of the nearest centre quantises the uncompensated uncertainty into 2m+1 levels in
    [−1, 1]; ties go to the lower index (numpy's argmin).
    """
    if symbolic(chi):
        d = weighted_sq_distances(chi, C, O)
        levels = []
        for k in range(2):  # argmin by a running minimum: a strict < keeps the lower index on ties
            best, idx = d[k, 0], ca.SX(0)
            for j in range(1, 2 * m + 1):
                closer = d[k, j] < best
                idx = ca.if_else(closer, j, idx)
                best = ca.if_else(closer, d[k, j], best)
            levels.append((idx - m) / m)
        return ca.vertcat(*levels)
    nearest = np.argmin(weighted_sq_distances(chi, C, O), axis=1)
    return (nearest.astype(float) - m) / m


def network_input_raw(
    x_A: np.ndarray,
    x_B: np.ndarray,
    x_C: np.ndarray,
    u_meas: np.ndarray,
    u_cmd: np.ndarray,
    du_hat_prev: np.ndarray,
) -> np.ndarray:
    """The un-normalised network input of eq. 23: [∂d̂_k, ∂v̂_k, ∂φ̂_k, ∂q̂_rk].

    A = x_k (pose measured when the last plan was made), B = x_{k+1} (pose measured now),
    C = x(1|k) (the pose that plan predicted for now), Fig. 8:
      ∂d̂ = d_AB − d_AC, ∂φ̂ = φ_{k+1} − φ(1|k) (wrapped to (−π, π]).
    The input residuals use the plan's FIRST input u[0] as the command (Algorithm 1 passes
    u[0] to GetRBFNNState; the paper's v(1|k) notation is read as "the input applied over the
    interval"):  ∂v̂ = v_meas,k+1 − v_cmd + Δv̂_k,  ∂q̂_r = q_r,meas,k+1 − q_r,cmd + Δq̂_rk.
    Since the planner's model applies u − Δû, a measured input lagging the command by the true
    Δu makes these terms the uncompensated uncertainty Δv̂ − Δv (resp. Δq̂_r − Δq_r).
    """
    if symbolic(x_A, x_B, x_C, u_meas, u_cmd, du_hat_prev):
        d_AB = ca.sqrt((x_B[0] - x_A[0]) ** 2 + (x_B[1] - x_A[1]) ** 2)
        d_AC = ca.sqrt((x_C[0] - x_A[0]) ** 2 + (x_C[1] - x_A[1]) ** 2)
        return ca.vertcat(d_AB - d_AC, u_meas[0] - u_cmd[0] + du_hat_prev[0],
                          wrap_angle(x_B[2] - x_C[2]), u_meas[1] - u_cmd[1] + du_hat_prev[1])
    d_AB = math.hypot(float(x_B[0]) - float(x_A[0]), float(x_B[1]) - float(x_A[1]))
    d_AC = math.hypot(float(x_C[0]) - float(x_A[0]), float(x_C[1]) - float(x_A[1]))
    dphi = wrap_angle(float(x_B[2]) - float(x_C[2]))
    dv = float(u_meas[0]) - float(u_cmd[0]) + float(du_hat_prev[0])
    dq = float(u_meas[1]) - float(u_cmd[1]) + float(du_hat_prev[1])
    return np.array([d_AB - d_AC, dv, dphi, dq])


def wrap_angle(a):
    """Wrap angle(s) to (−π, π] (π − mod(π − a, 2π) maps −π to +π; mod is the floored one)."""
    if symbolic(a):
        r = math.pi - a
        return math.pi - (r - 2.0 * math.pi * ca.floor(r / (2.0 * math.pi)))
    if isinstance(a, float):  # the planner's per-step scalars: the same formula without numpy
        return math.pi - (math.pi - a) % (2.0 * math.pi)
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)
    return float(w) if np.ndim(w) == 0 else w


def finite_or_zero(raw):
    """``raw`` with non-finite entries replaced by 0, and how many were (numbers or symbols)."""
    if symbolic(raw):
        ok = ca.fabs(raw) < ca.inf  # false for ±inf and NaN
        return ca.if_else(ok, raw, 0.0), ca.sum1(1 - ok)
    raw = np.asarray(raw, dtype=float)
    bad = ~np.isfinite(raw)
    if bad.any():
        return np.where(bad, 0.0, raw), int(bad.sum())
    return raw, 0


def maxabs(raw, scale):
    """Eq. 23's MaxAbs step: the new per-component scale max(scale, |raw|) and raw / that scale
    (in [−1, 1], the span of the centres). Returns (χ, new scale)."""
    if symbolic(raw, scale):
        new = ca.fmax(scale, ca.fabs(raw))
    else:
        new = np.maximum(scale, np.abs(raw))
    return raw / new, new


def ring_push(ring, n, value):
    """A ring of the last ``len(ring)`` rows: ``value`` overwrites the oldest row (slot n mod l).
    Returns (new ring, n + 1). The filled rows are the first min(n + 1, l)."""
    if symbolic(ring, n, value):
        l = ring.shape[0]
        slot = n - l * ca.floor(n / l)
        rows = [ca.if_else(slot == i, ca.reshape(value, 1, ring.shape[1]), ring[i, :]) for i in range(l)]
        return ca.vertcat(*rows), n + 1
    ring = np.array(ring, dtype=float, copy=True)
    ring[int(n) % len(ring)] = value
    return ring, n + 1


def ring_mean(ring, n):
    """Mean of the filled rows (the first min(n, l)) of a ring, zeros while it is empty."""
    if symbolic(ring, n):
        l = ring.shape[0]
        count = ca.fmin(n, l)
        total = 0
        for i in range(l):
            total = total + ca.if_else(i < count, ring[i, :], 0.0)
        return ca.if_else(count > 0, total.T / ca.fmax(count, 1), 0.0)
    count = min(int(n), len(ring))
    return ring[:count].sum(axis=0) / count if count else np.zeros(ring.shape[1])  # np.mean's arithmetic, without its wrapper


def windowed_scale(recent, floor):
    """Eq. 23's MaxAbs over a window: max(floor, the largest |raw| of the ring ``recent``) per
    component (unfilled rows are zero, below any floor)."""
    if symbolic(recent):
        top = recent[0, :]
        for i in range(1, recent.shape[0]):
            top = ca.fmax(top, recent[i, :])
        return ca.fmax(ca.DM(np.asarray(floor, dtype=float)), top.T)
    return np.maximum(floor, np.max(recent, axis=0))


@dataclass
class MaxAbsNormaliser:
    """MaxAbs(·) of eq. 23, per component over the run so far.

    The paper does not say over what set the max-abs is taken; we use each component's running
    maximum of |value| since the last reset, never below ``floor`` (so the first, tiny residuals
    are not blown up to ±1 and a zero history never divides by zero). The output lies in [−1, 1],
    the span of the centres c_j. Non-finite inputs are replaced by 0 and counted in ``clipped``.
    """

    floor: np.ndarray
    scale: np.ndarray = field(init=False)
    clipped: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self.floor = np.asarray(self.floor, dtype=float)
        self.reset()

    def reset(self) -> None:
        self.scale = self.floor.copy()
        self.clipped = 0

    def _finite(self, raw: np.ndarray) -> np.ndarray:
        raw, bad = finite_or_zero(raw)
        self.clipped += bad
        return raw

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        chi, self.scale = maxabs(self._finite(raw), self.scale)
        return chi


@dataclass
class WindowedMaxAbsNormaliser(MaxAbsNormaliser):
    """MaxAbs(·) of eq. 23 over a sliding window of the last ``window`` inputs (robust option).

    Over the whole run (``MaxAbsNormaliser``) the start-up transient — residuals of metres while
    the torque-limited robot gets going — sets the scale for good, so later residuals map to
    χ ≈ 0, ζ ≈ 0 and VAN-MPC's Γ sits at b. A window lets the scale follow the residuals the
    network sees now; the floor still keeps sensor-level noise from being blown up to ±1.
    """

    window: int = 50  # >= 1 step: the planner makes a positive normaliser_window_s one step at least

    def reset(self) -> None:
        super().reset()
        self._recent, self._n = np.zeros((int(self.window), 4)), 0

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        raw = self._finite(raw)
        self._recent, self._n = ring_push(self._recent, self._n, np.abs(raw))
        self.scale = windowed_scale(self._recent, self.floor)
        return raw / self.scale
