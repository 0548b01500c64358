"""Instruction planners (10 Hz): MPC, AN-MPC, VAN-MPC and the oracle MPC.

``make_planner(cfg, trajectory, R, uncertainty)`` validates a plain mapping composed from
``conf/planner/<name>.yaml`` and builds the planner (its NLP is built here, once).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from sphere_track.interfaces import Planner
from sphere_track.planners import solvers
from sphere_track.planners.adaptive import (
    AdaptivePlanner,
    AdaptiveSettings,
    ConstantStepSize,
    VariableStepSize,
)
from sphere_track.planners.mpc import MPCPlanner, MPCSettings
from sphere_track.trajectories import Trajectory

KINDS = ("mpc", "anmpc", "vanmpc", "oracle")
_MPC_KEYS = {"name", "kind", "dt_s", "horizon", "Q", "R", "x_min", "x_max", "u_min", "u_max", "substeps", "solver"}
_ADAPTIVE_KEYS = {"m", "o0", "o1", "b", "gamma", "K", "norm_floor", "W_clip", "buffer_length", "clf", "clf_slack_weight", "robust"}
_ROBUST_KEYS = {"enabled", "project_du", "clip_command", "normaliser_window_s", "physical_u_min", "physical_u_max"}

__all__ = ["KINDS", "make_planner", "MPCPlanner", "AdaptivePlanner"]


def make_planner(
    cfg: Mapping, trajectory: Trajectory, R: float, uncertainty: Mapping | None = None
) -> Planner:
    """Build the planner named by ``cfg['kind']``; ``uncertainty`` = {xi_v, dq_r} feeds the oracle only.

    Raises ValueError (one line, naming the key) on an invalid config."""
    cfg = _plain(cfg)
    kind = cfg.get("kind")
    if kind not in KINDS:
        raise ValueError(f"planner.kind must be one of {', '.join(KINDS)} (got {kind!r})")
    allowed = set(_MPC_KEYS) | ({"adaptive", "step_size"} if kind in ("anmpc", "vanmpc") else set())
    unknown = sorted(set(cfg) - allowed)
    if unknown:
        raise ValueError(f"planner.{unknown[0]} is not a key of a {kind} planner")
    _check_mpc(cfg)
    settings = MPCSettings.from_cfg(cfg)
    if kind == "mpc":
        return MPCPlanner(settings, trajectory, R)
    if kind == "oracle":
        if uncertainty is None:
            raise ValueError("planner.kind=oracle needs the uncertainty {xi_v, dq_r} (got None)")
        xi_v, dq_r = float(uncertainty["xi_v"]), float(uncertainty["dq_r"])
        if not (math.isfinite(xi_v) and 0.0 <= xi_v < 1.0) or not math.isfinite(dq_r):
            raise ValueError(f"uncertainty.xi_v must be in [0, 1) and dq_r finite (got {xi_v}, {dq_r})")
        return MPCPlanner(settings, trajectory, R, true_du=(xi_v, dq_r))
    ad = _section(cfg, "adaptive")
    _check_adaptive(ad)
    return AdaptivePlanner(settings, AdaptiveSettings.from_cfg(ad), _step_size(cfg, kind), trajectory, R)


def _plain(obj: Any) -> Any:
    """Mappings → dict, sequences → list (accepts OmegaConf containers without importing them)."""
    if isinstance(obj, Mapping) or hasattr(obj, "items"):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)) or (hasattr(obj, "__iter__") and not isinstance(obj, (str, bytes))):
        return [_plain(v) for v in obj]
    return obj


def _section(cfg: dict, key: str) -> dict:
    if not isinstance(cfg.get(key), dict):
        raise ValueError(f"planner.{key} must be a mapping (got {cfg.get(key)!r})")
    return cfg[key]


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _pos_int(cfg: dict, key: str, where: str) -> None:
    v = cfg.get(key)
    if not (isinstance(v, int) and not isinstance(v, bool) and v > 0):
        raise ValueError(f"{where}.{key} must be a positive integer (got {v!r})")


def _num(cfg: dict, key: str, where: str, lo: float | None = None, hi: float | None = None, strict: bool = True) -> None:
    v = cfg.get(key)
    ok = _is_num(v) and math.isfinite(v)
    if ok and lo is not None:
        ok = v > lo if strict else v >= lo
    if ok and hi is not None:
        ok = v < hi
    if not ok:
        rng = f" in ({lo}, {hi})" if lo is not None and hi is not None else (f" > {lo}" if lo is not None else "")
        raise ValueError(f"{where}.{key} must be a finite number{rng} (got {v!r})")


def _vec(cfg: dict, key: str, where: str, n: int, positive: bool = False, nonneg: bool = False, allow_inf: bool = False) -> None:
    v = cfg.get(key)
    if not (isinstance(v, list) and len(v) == n and all(_is_num(e) for e in v)):
        raise ValueError(f"{where}.{key} must be a list of {n} numbers (got {v!r})")
    for e in v:
        if math.isnan(e) or (math.isinf(e) and not allow_inf):
            raise ValueError(f"{where}.{key} must not contain NaN{'' if allow_inf else ' or inf'} (got {v!r})")
        if positive and not e > 0:
            raise ValueError(f"{where}.{key} must be positive (got {v!r})")
        if nonneg and not e >= 0:
            raise ValueError(f"{where}.{key} must be non-negative (got {v!r})")


def _check_mpc(cfg: dict) -> None:
    w = "planner"
    _num(cfg, "dt_s", w, lo=0.0)
    _pos_int(cfg, "horizon", w)
    _pos_int(cfg, "substeps", w)
    _vec(cfg, "Q", w, 3, nonneg=True)
    _vec(cfg, "R", w, 2, positive=True)
    for lo, hi, n in (("x_min", "x_max", 3), ("u_min", "u_max", 2)):
        _vec(cfg, lo, w, n, allow_inf=True)
        _vec(cfg, hi, w, n, allow_inf=True)
        if any(a >= b for a, b in zip(cfg[lo], cfg[hi])):
            raise ValueError(f"planner.{lo} must be below planner.{hi} (got {cfg[lo]} vs {cfg[hi]})")
    solver = _section(cfg, "solver")
    _pos_int(solver, "max_iter", "planner.solver")
    _num(solver, "tol", "planner.solver", lo=0.0)
    extra = sorted(set(solver) - solvers.KEYS)
    if extra:
        raise ValueError(f"planner.solver.{extra[0]} is not a solver setting ({', '.join(sorted(solvers.KEYS))})")
    if solver.get("name", "ipopt") not in solvers.NAMES:
        raise ValueError(f"planner.solver.name must be one of {', '.join(solvers.NAMES)} (got {solver.get('name')!r})")
    if solver.get("qpsol", "qrqp") not in solvers.QP_SOLVERS:
        raise ValueError(
            f"planner.solver.qpsol must be one of {', '.join(solvers.QP_SOLVERS)} (got {solver.get('qpsol')!r})"
        )
    if not isinstance(solver.get("jit", False), bool):
        raise ValueError(f"planner.solver.jit must be true or false (got {solver.get('jit')!r})")


def _check_adaptive(ad: dict) -> None:
    w = "planner.adaptive"
    unknown = sorted(set(ad) - _ADAPTIVE_KEYS)
    if unknown:
        raise ValueError(f"{w}.{unknown[0]} is not an adaptive setting")
    _pos_int(ad, "m", w)
    _num(ad, "o0", w, 0.0, 1.0)
    _num(ad, "o1", w, 0.0, 1.0)
    if _is_num(ad.get("b")):
        _num(ad, "b", w, lo=0.0)
    else:
        _vec(ad, "b", w, 2 * ad["m"] + 1, positive=True)
    _num(ad, "gamma", w, 0.5, 1.0)
    _vec(ad, "K", w, 3, positive=True)
    _vec(ad, "norm_floor", w, 4, positive=True)
    _num(ad, "W_clip", w, lo=0.0)
    _pos_int(ad, "buffer_length", w)
    if not isinstance(ad.get("clf"), bool):
        raise ValueError(f"{w}.clf must be true or false (got {ad.get('clf')!r})")
    _num(ad, "clf_slack_weight", w, lo=0.0)
    if "robust" in ad:
        _check_robust(ad["robust"])


def _check_robust(rb: Any) -> None:
    w = "planner.adaptive.robust"
    if not isinstance(rb, dict):
        raise ValueError(f"{w} must be a mapping (got {rb!r})")
    unknown = sorted(set(rb) - _ROBUST_KEYS)
    if unknown:
        raise ValueError(f"{w}.{unknown[0]} is not a robust setting ({', '.join(sorted(_ROBUST_KEYS))})")
    missing = sorted(_ROBUST_KEYS - set(rb))
    if missing:
        raise ValueError(f"{w}.{missing[0]} is missing")
    for key in ("enabled", "project_du", "clip_command"):
        if not isinstance(rb[key], bool):
            raise ValueError(f"{w}.{key} must be true or false (got {rb[key]!r})")
    _num(rb, "normaliser_window_s", w, lo=0.0, strict=False)
    _vec(rb, "physical_u_min", w, 2)
    _vec(rb, "physical_u_max", w, 2)
    if any(a >= b for a, b in zip(rb["physical_u_min"], rb["physical_u_max"])):
        raise ValueError(f"{w}.physical_u_min must be below physical_u_max (got {rb['physical_u_min']} vs {rb['physical_u_max']})")


def _step_size(cfg: dict, kind: str) -> ConstantStepSize | VariableStepSize:
    import numpy as np

    ss = _section(cfg, "step_size")
    w = "planner.step_size"
    if kind == "anmpc":
        if set(ss) != {"Gamma"}:
            raise ValueError(f"{w} of an anmpc planner must hold exactly Gamma (got {sorted(ss)})")
        _vec(ss, "Gamma", w, 2, positive=True)
        return ConstantStepSize(np.asarray(ss["Gamma"], dtype=float))
    if set(ss) != {"a", "b", "c"}:
        raise ValueError(f"{w} of a vanmpc planner must hold exactly a, b, c (got {sorted(ss)})")
    for key in ("a", "b", "c"):
        _vec(ss, key, w, 2, positive=True)
    return VariableStepSize(*(np.asarray(ss[key], dtype=float) for key in ("a", "b", "c")))
