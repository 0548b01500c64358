"""The two bottom controllers behind the ``BottomController`` interface (paper eq. 4)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from sphere_track.control.hsmc import HSMC, HSMCGains
from sphere_track.control.htsmc import HTSMC, HTSMCGains
from sphere_track.model.dynamics import nominal_model
from sphere_track.model.params import RobotParams


class BottomControllers:
    """τ = [F_vel(q, q̇, v_d), F_roll(q, q̇, q_rd)] (eq. 4): each torque depends on its own command."""

    def __init__(self, hsmc: HSMC, htsmc: HTSMC, dt_s: float = 0.02) -> None:
        self.hsmc = hsmc
        self.htsmc = htsmc
        self.dt_s = float(dt_s)  # the rate the gains were tuned for (50 Hz); the loop owns timing

    def torque(self, q: np.ndarray, qdot: np.ndarray, command: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        qdot = np.asarray(qdot, dtype=float)
        command = np.asarray(command, dtype=float).reshape(-1)
        if command.shape != (2,):
            raise ValueError(f"command must be [v_d, q_rd] with shape (2,) (got {command.shape})")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qdot)) and np.all(np.isfinite(command))):
            raise FloatingPointError("bottom controllers got a non-finite state or command")
        v_d, q_rd = float(command[0]), float(command[1])
        return np.array([self.hsmc.torque_v(q, qdot, v_d), self.htsmc.torque_r(q, qdot, q_rd)])


def make_bottom_controllers(params: RobotParams, cfg: Mapping) -> BottomControllers:
    """HSMC + HTSMC from the controller group (conf/controller/smc.yaml), checked by
    sphere_track.schema.controller: gains finite and signed as the design needs, c_β > c_r, μ below
    b_β/b_r at rest (sphere_track.model.rest), so the Lyapunov arguments of both docstrings hold."""
    model = nominal_model(params)
    hs = {k: float(v) for k, v in cfg["hsmc"].items()}
    ht = {k: float(v) for k, v in cfg["htsmc"].items()}
    hsmc = HSMC(model, HSMCGains(**hs), params.tau_v_max)
    htsmc = HTSMC(model, HTSMCGains(**ht), params.tau_r_max, params.beta_max)
    return BottomControllers(hsmc, htsmc, float(cfg.get("dt_s", 0.02)))
