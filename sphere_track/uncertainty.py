"""The artificial uncertainty module of Fig. 12, inserted between planner and bottom controllers.

The planner sends u = [v_d, q_rd]; the bottom controllers receive u − Δu with the true
Δu = [xi_v · v_d, dq_r] (Section IV.A uses Δu = [ξ·v, 0], ξ ∈ {0.2, 0.4}). The experiment knows
Δu for the relative-error indicators; the adaptive planners never see it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ArtificialUncertainty:
    xi_v: float = 0.0
    dq_r: float = 0.0

    @classmethod
    def from_config(cls, cfg) -> "ArtificialUncertainty":
        return cls(xi_v=float(cfg["xi_v"]), dq_r=float(cfg["dq_r"]))

    def true_du(self, command: np.ndarray) -> np.ndarray:
        """Δu = [xi_v · v_d, dq_r] for the planner's command."""
        return np.array([self.xi_v * command[0], self.dq_r])

    def apply(self, command: np.ndarray) -> np.ndarray:
        """What reaches the bottom controllers: u − Δu."""
        return np.asarray(command, dtype=float) - self.true_du(command)
