"""The ground's height h(X, Y): a planar grade plus a tiled pattern of shallow depressions.

Tiles (ground with hollow tiles, Fig. 11c): squares of side L, each with a smooth depression
of depth d at its centre and level ridges along the joints,

    h_tile(X, Y) = −d · sin²(πX/L) · sin²(πY/L),

so ∇h vanishes on the joints and the steepest grade is d·π/L. The 0.8 m shell bridges a
hollow of width w and sags only w²/(8R) into it, which is why d is a few millimetres even
where the hollows are deeper. The edge window ψ(u) = cos^{2p}(πu/L) is 1 on a joint and falls
off over ≈ edge_width_m either side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca


@dataclass(frozen=True)
class HeightField:
    grade_x: float = 0.0  # ∂h/∂X of the plane (rise over run)
    grade_y: float = 0.0  # ∂h/∂Y of the plane
    tile_size_m: float | None = None
    depression_depth_m: float = 0.0
    edge_width_m: float = 0.03

    @property
    def _p(self) -> int:
        # cos^{2p}(πu/L) ≈ exp(−p π² u²/L²): its 1/e half-width L/(π√p) equals edge_width_m.
        assert self.tile_size_m is not None
        return max(1, round((self.tile_size_m / (math.pi * self.edge_width_m)) ** 2))

    def height(self, X, Y):
        h = self.grade_x * X + self.grade_y * Y
        if self.tile_size_m is not None and self.depression_depth_m > 0:
            k = math.pi / self.tile_size_m
            h = h - self.depression_depth_m * ca.sin(k * X) ** 2 * ca.sin(k * Y) ** 2
        return h

    def gradient(self, X, Y):
        """(∂h/∂X, ∂h/∂Y) in closed form (no AD needed, cheap in the RHS)."""
        gx, gy = self.grade_x, self.grade_y
        if self.tile_size_m is not None and self.depression_depth_m > 0:
            k = math.pi / self.tile_size_m
            d = self.depression_depth_m
            sx2, sy2 = ca.sin(k * X) ** 2, ca.sin(k * Y) ** 2
            gx = gx - d * k * ca.sin(2 * k * X) * sy2
            gy = gy - d * k * ca.sin(2 * k * Y) * sx2
        return gx, gy

    def edge_window(self, X, Y, phi):
        """ψ: how much of the contact is over a joint, weighted by the heading component that
        crosses it (|cos φ| for joints at constant X, |sin φ| for those at constant Y)."""
        if self.tile_size_m is None:
            return 0.0
        k, p = math.pi / self.tile_size_m, self._p
        return ca.cos(k * X) ** (2 * p) * ca.fabs(ca.cos(phi)) + ca.cos(k * Y) ** (2 * p) * ca.fabs(ca.sin(phi))

    def window_integral(self) -> float:
        """∫ψ du over one joint (m) for a crossing at right angles: L·(2p−1)!!/(2p)!!."""
        assert self.tile_size_m is not None
        p = self._p
        ratio = math.exp(math.lgamma(2 * p + 1) - 2 * math.lgamma(p + 1)) / 4**p  # (2p)!/(p!² 4^p)
        return self.tile_size_m * ratio

    def edge_gain(self, speed_loss: float, R: float, M_thth: float) -> float:
        """k_edge of ``effects.edge_loss`` for a fractional speed loss per crossing.

        M_θθ Δθ̇ = −k θ̇ ∫ψ dt·|θ̇| with dt = du/(R|θ̇|) gives Δθ̇/θ̇ = −k ∫ψ du /(R M_θθ).
        (Crossing at an angle the window is met for 1/|cos φ| longer but weighted by |cos φ|.)
        """
        return speed_loss * R * M_thth / self.window_integral()
