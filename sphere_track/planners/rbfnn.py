"""The modified RBF neural network of the adaptive planners (paper eq. 18–21, 23, 28).

Pure numpy functions over small arrays plus one stateful helper (the max-abs normaliser of
eq. 23). Shapes follow the paper: ``chi`` (4,), centres ``C`` (2m+1, 4), metric diagonals ``O``
(2, 4), basis ``h`` (2, 2m+1) with rows h_1 (velocity sub-network, metric O_0) and h_2 (roll
sub-network, metric O_1), weights ``W_hat`` (2m+1, 2) with columns W_1, W_2.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np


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
    diff2 = (np.asarray(chi, dtype=float)[None, :] - C) ** 2  # (2m+1, 4)
    return O @ diff2.T


def basis(chi: np.ndarray, C: np.ndarray, O: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Gaussian basis h_kj(χ) = exp(−‖χ − c_j‖²_{O_k} / b_j²) (eq. 20), shape (2, 2m+1)."""
    return np.exp(-weighted_sq_distances(chi, C, O) / np.asarray(b, dtype=float) ** 2)


def d2m(A: np.ndarray) -> np.ndarray:
    """Eq. 19: diag(1,0)·A·[1,0]ᵀ + diag(0,1)·A·[0,1]ᵀ = [A₀₀, A₁₁] for a 2×2 matrix A.

    Applied to h(χ)Ŵ (2×2) it keeps h_1Ŵ_1 and h_2Ŵ_2 and drops the cross terms, so each
    sub-network drives only its own input channel.
    """
    A = np.asarray(A, dtype=float)
    return np.array([A[0, 0], A[1, 1]])  # the two selections of eq. 19, without the 2×2 products


def du_hat(h: np.ndarray, W_hat: np.ndarray, Gamma: np.ndarray) -> np.ndarray:
    """Estimated input compensation Δû = Γ · d2m(h(χ) Ŵ) (eq. 18 / 16f), shape (2,) = [Δv̂, Δq̂_r]."""
    return np.asarray(Gamma, dtype=float) * d2m(h @ W_hat)


def uncertainty_level(chi: np.ndarray, C: np.ndarray, O: np.ndarray, m: int) -> np.ndarray:
    """ζ_k = [(argmin_j ‖χ − c_j‖²_{O_0} − m)/m, (argmin_j ‖χ − c_j‖²_{O_1} − m)/m] (eq. 28).

    The index of the nearest centre quantises the uncompensated uncertainty into 2m+1 levels in
    [−1, 1]; ties go to the lower index (numpy's argmin).
    """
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
    d_AB = math.hypot(float(x_B[0]) - float(x_A[0]), float(x_B[1]) - float(x_A[1]))
    d_AC = math.hypot(float(x_C[0]) - float(x_A[0]), float(x_C[1]) - float(x_A[1]))
    dphi = wrap_angle(float(x_B[2]) - float(x_C[2]))
    dv = float(u_meas[0]) - float(u_cmd[0]) + float(du_hat_prev[0])
    dq = float(u_meas[1]) - float(u_cmd[1]) + float(du_hat_prev[1])
    return np.array([d_AB - d_AC, dv, dphi, dq])


def wrap_angle(a):
    """Wrap angle(s) to (−π, π] (π − mod(π − a, 2π) maps −π to +π)."""
    if isinstance(a, float):  # the planner's per-step scalars: the same formula without numpy
        return math.pi - (math.pi - a) % (2.0 * math.pi)
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)
    return float(w) if np.ndim(w) == 0 else w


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
        """raw with non-finite entries replaced by 0 (and counted)."""
        raw = np.asarray(raw, dtype=float)
        bad = ~np.isfinite(raw)
        if bad.any():
            self.clipped += int(bad.sum())
            raw = np.where(bad, 0.0, raw)
        return raw

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        raw = self._finite(raw)
        self.scale = np.maximum(self.scale, np.abs(raw))
        return raw / self.scale


@dataclass
class WindowedMaxAbsNormaliser(MaxAbsNormaliser):
    """MaxAbs(·) of eq. 23 over a sliding window of the last ``window`` inputs (robust option).

    Over the whole run (``MaxAbsNormaliser``) the start-up transient — residuals of metres while
    the torque-limited robot gets going — sets the scale for good, so later residuals map to
    χ ≈ 0, ζ ≈ 0 and VAN-MPC's Γ sits at b. A window lets the scale follow the residuals the
    network sees now; the floor still keeps sensor-level noise from being blown up to ±1.
    """

    window: int = 50

    def __post_init__(self) -> None:
        if self.window < 1:
            raise ValueError(f"normaliser window must be at least 1 step (got {self.window})")
        super().__post_init__()

    def reset(self) -> None:
        super().reset()
        self._recent: deque[np.ndarray] = deque(maxlen=int(self.window))

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        raw = self._finite(raw)
        self._recent.append(np.abs(raw))
        self.scale = np.maximum(self.floor, np.max(self._recent, axis=0))
        return raw / self.scale
