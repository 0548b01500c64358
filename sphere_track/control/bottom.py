"""The two bottom controllers behind the ``BottomController`` interface (paper eq. 4)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import casadi as ca
import numpy as np

from sphere_track.control.hsmc import HSMC, HSMCGains
from sphere_track.control.htsmc import HTSMC, HTSMCGains
from sphere_track.model.params import RobotParams


class BottomControllers:
    """τ = [F_vel(q, q̇, v_d), F_roll(q, q̇, q_rd)] (eq. 4): each torque depends on its own command.

    Both laws (``HSMC.law``, ``HTSMC.law``) and the control-affine form they use are one CasADi
    Function of z = [q, q̇, command], evaluated through arrays bound once; with ``compiled`` it is
    compiled C (``sphere_track.compiled``, cached on disk), else CasADi's interpreter.
    """

    def __init__(self, hsmc: HSMC, htsmc: HTSMC, dt_s: float = 0.02, compiled: bool = False) -> None:
        self.hsmc = hsmc
        self.htsmc = htsmc
        self.dt_s = float(dt_s)  # the rate the gains were tuned for (50 Hz); the loop owns timing
        fn = self._compiled() if compiled else None
        self._fn = fn if fn is not None else self._function()
        self._z = np.zeros(10)
        self._tau = np.zeros(2)
        self._buffer, self._eval = self._fn.buffer()  # the buffer must not outlive its Function
        self._buffer.set_arg(0, memoryview(self._z))
        self._buffer.set_res(0, memoryview(self._tau))

    def _function(self) -> ca.Function:
        z = ca.SX.sym("z", 10)
        q, qdot, cmd = z[0:4], z[4:8], z[8:10]
        a, B = self.hsmc.model.affine_fn(q, qdot)
        tau = ca.vertcat(self.hsmc.law(q, qdot, cmd[0], a, B), self.htsmc.law(q, qdot, cmd[1], a, B))
        return ca.Function("bottom_controllers", [z], [tau], ["z"], ["tau"])

    def _compiled(self) -> ca.Function | None:
        from sphere_track import compiled

        h, r = self.hsmc, self.htsmc
        key = {"robot": dataclasses.asdict(h.params), "hsmc": dataclasses.asdict(h.gains), "htsmc": dataclasses.asdict(r.gains),
               "tau_max": [h.tau_max, r.tau_max], "beta_limit": r.beta_limit}
        sources = ("sphere_track.control.bottom", "sphere_track.control.hsmc", "sphere_track.control.htsmc",
                   "sphere_track.model.dynamics")
        got = compiled.load("bottom_controllers", key, sources, self._function)
        return None if got is None else got[0]

    def torque(self, q: np.ndarray, qdot: np.ndarray, command: np.ndarray) -> np.ndarray:
        command = np.asarray(command, dtype=float).reshape(-1)
        if command.shape != (2,):
            raise ValueError(f"command must be [v_d, q_rd] with shape (2,) (got {command.shape})")
        z = self._z
        z[0:4] = q
        z[4:8] = qdot
        z[8:10] = command
        if not math.isfinite(z @ z):  # any NaN/inf makes it non-finite (|z| ≪ 1e150): one cheap reduction
            raise FloatingPointError("bottom controllers got a non-finite state or command")
        self._eval()
        return self._tau.copy()


def make_bottom_controllers(params: RobotParams, cfg: Mapping) -> BottomControllers:
    """HSMC + HTSMC from the controller group (conf/controller/smc.yaml), checked by
    sphere_track.schema.controller: gains finite and signed as the design needs, c_β > c_r, μ below
    b_β/b_r at rest (sphere_track.model.rest), so the Lyapunov arguments of both docstrings hold."""
    hs = {k: float(v) for k, v in cfg["hsmc"].items()}
    ht = {k: float(v) for k, v in cfg["htsmc"].items()}
    hsmc = HSMC(params, HSMCGains(**hs), params.tau_v_max)
    htsmc = HTSMC(params, HTSMCGains(**ht), params.tau_r_max, params.beta_max)
    return BottomControllers(hsmc, htsmc, float(cfg.get("dt_s", 0.02)), compiled=bool(cfg.get("compiled", True)))
