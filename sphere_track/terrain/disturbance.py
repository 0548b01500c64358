"""Seeded band-limited disturbance: a unit-variance Ornstein–Uhlenbeck process, a function of time.

The process is sampled exactly on a fixed grid t_k = k·Δ,

    n_{k+1} = a n_k + √(1 − a²) ξ_k,   a = exp(−Δ/τ_c),   ξ_k ~ N(0, 1),   n_0 ~ N(0, 1),

(stationary, unit variance, correlation exp(−|t|/τ_c), i.e. a first-order low-pass with corner
1/(2π τ_c)) and read between grid points by linear interpolation. The samples depend only on the
seed and k — never on how often or in which order the integrator asks — so every planner run at
the same seed meets the same ground. The grid grows lazily, in order, in fixed-size blocks.
"""

from __future__ import annotations

import math
from itertools import accumulate

import numpy as np

_BLOCK = 4096
_STREAM = 0x7E22A1  # keeps the terrain's stream apart from any other use of the run seed


class OUDisturbance:
    def __init__(self, seed: int, corr_time_s: float, channels: int = 2, dt_s: float = 0.02) -> None:
        """``corr_time_s`` > 0 (terrain.disturbance_corr_time_s, checked by sphere_track.schema.terrain)."""
        self.seed, self.corr_time_s, self.channels, self.dt_s = int(seed), float(corr_time_s), int(channels), float(dt_s)
        self._rng = np.random.default_rng([self.seed, _STREAM])
        self._a = math.exp(-self.dt_s / self.corr_time_s)
        self._b = math.sqrt(1.0 - self._a * self._a)
        first = self._rng.standard_normal(self.channels)  # n_0 from the stationary law
        self._rows: list[list[float]] = [first.tolist()]
        self.table = np.zeros((0, self.channels))
        self.grow()

    def grow(self) -> None:
        """One more block of the grid (in order: the samples never depend on who asks)."""
        xi = self._rng.standard_normal((_BLOCK, self.channels))
        a, b = self._a, self._b

        def step(n: float, x: float) -> float:
            return a * n + b * x

        # Each channel's recurrence over Python floats: the same double-precision operations in
        # the same order as the vector form n = a n + b ξ_k (tests/test_terrain.py checks the
        # grid bit for bit), in a quarter of the time of 4096 small-array numpy steps (~15 ms of
        # every noisy terrain's start).
        cols = [list(accumulate(col, step, initial=n0))[1:] for n0, col in zip(self._rows[-1], xi.T.tolist())]
        self._rows.extend(map(list, zip(*cols)))
        # the grid as one (k, channels) array: what the plant's compiled right-hand side reads
        # (plant/rhs_shim.py), with the interpolation below written out in C
        self.table = np.array(self._rows)

    def __call__(self, t_s: float) -> tuple[float, ...]:
        """n(t) for t ≥ 0 (t < 0 reads n(0))."""
        x = max(t_s, 0.0) / self.dt_s
        k = int(x)
        while k + 1 >= len(self._rows):
            self.grow()
        w = x - k
        r0, r1 = self._rows[k], self._rows[k + 1]
        return tuple(a + w * (b - a) for a, b in zip(r0, r1))

    def samples(self, t_s: np.ndarray) -> np.ndarray:
        """n at many times, shape (len(t), channels) (tests, plots)."""
        return np.array([self(float(t)) for t in np.asarray(t_s, float).ravel()])
