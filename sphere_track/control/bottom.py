"""The two bottom controllers behind the ``BottomController`` interface (paper eq. 4)."""

from __future__ import annotations

import math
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


# Gain keys and their constraint: "pos" > 0, "nonneg" >= 0, "unit" in (0, 1).
_HSMC_KEYS = {"lambda_v": "pos", "c_alpha": "pos", "k": "pos", "eta": "pos", "boundary_layer": "pos", "error_limit": "pos"}
_HTSMC_KEYS = {
    "c_r": "pos",
    "c_beta": "pos",
    "mu": "pos",
    "k1": "pos",
    "k2": "pos",
    "rho": "unit",
    "boundary_layer": "pos",
    "beta_margin": "nonneg",
}
_TOP_KEYS = {"dt_s", "hsmc", "htsmc", "name", "_target_"}


def make_bottom_controllers(params: RobotParams, cfg: Mapping, prefix: str = "controller") -> BottomControllers:
    """Build HSMC + HTSMC from the controller group (a plain mapping, see conf/controller/smc.yaml).

    Every gain is checked (finite, and > 0, >= 0 or in (0, 1) as the design needs), as are the
    surface conditions of the Lyapunov argument (c_β > c_r; μ below b_β/b_r at rest so the
    roll control gain b_S cannot vanish); a bad value raises one ValueError naming the key.
    """
    for key in cfg:
        if key not in _TOP_KEYS:
            raise ValueError(f"{prefix}.{key} is not a controller key (known: {', '.join(sorted(_TOP_KEYS))})")
    dt_s = _number(cfg, "dt_s", f"{prefix}.dt_s", "pos", default=0.02)
    hs = _section(cfg, "hsmc", _HSMC_KEYS, prefix)
    ht = _section(cfg, "htsmc", _HTSMC_KEYS, prefix)

    if ht["c_beta"] <= ht["c_r"]:
        raise ValueError(
            f"{prefix}.htsmc.c_beta must be > htsmc.c_r for a stable sliding motion "
            f"(got c_beta={ht['c_beta']}, c_r={ht['c_r']})"
        )
    if ht["beta_margin"] >= params.beta_max:
        raise ValueError(f"{prefix}.htsmc.beta_margin must be < robot.beta_max = {params.beta_max} (got {ht['beta_margin']})")

    model = nominal_model(params)
    _, B = model.affine(np.zeros(4), np.zeros(4))
    mu_max = B[3, 1] / B[2, 1] if B[2, 1] > 0 else math.inf
    if ht["mu"] >= mu_max:
        raise ValueError(f"{prefix}.htsmc.mu must be < b_beta/b_r = {mu_max:.3g} so the roll gain cannot vanish (got {ht['mu']})")

    hsmc = HSMC(model, HSMCGains(**hs), params.tau_v_max)
    htsmc = HTSMC(model, HTSMCGains(**ht), params.tau_r_max, params.beta_max)
    return BottomControllers(hsmc, htsmc, dt_s)


def _section(cfg: Mapping, name: str, spec: dict[str, str], prefix: str) -> dict[str, float]:
    sub = cfg.get(name)
    if not isinstance(sub, Mapping):
        raise ValueError(f"{prefix}.{name} must be a mapping of gains (got {sub!r})")
    for key in sub:
        if key not in spec:
            raise ValueError(f"{prefix}.{name}.{key} is not a {name} gain (known: {', '.join(spec)})")
    return {key: _number(sub, key, f"{prefix}.{name}.{key}", rule) for key, rule in spec.items()}


def _number(d: Mapping, key: str, where: str, rule: str, default: float | None = None) -> float:
    if key not in d:
        if default is None:
            raise ValueError(f"{where} is missing")
        return float(default)
    value = d[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{where} must be a finite number (got {value!r})")
    value = float(value)
    if rule == "pos" and value <= 0:
        raise ValueError(f"{where} must be > 0 (got {value!r})")
    if rule == "nonneg" and value < 0:
        raise ValueError(f"{where} must be >= 0 (got {value!r})")
    if rule == "unit" and not 0 < value < 1:
        raise ValueError(f"{where} must be in (0, 1) (got {value!r})")
    return value
