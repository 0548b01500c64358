"""The NLP solver behind every planner: which CasADi nlpsol plugin, and its options.

IPOPT is the paper's solver. ``sqpmethod`` (an SQP over a dense active-set QP, ``qrqp``) suits
this problem better: ~80 variables, a warm start one sample old, so a handful of small QPs reach
the same KKT point that IPOPT's interior-point path reaches in more, costlier iterations. The
two are interchangeable only where they give the same closed-loop indicators (docs/bench.md).
When the SQP fails (far from the path its local model can stall) TrackingNLP re-solves the same
problem with IPOPT before falling back to the previous plan.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

NAMES = ("ipopt", "sqpmethod")
QP_SOLVERS = ("qrqp", "osqp")
KEYS = {"name", "max_iter", "tol", "jit", "qpsol"}


@dataclass(frozen=True)
class SolverSettings:
    """conf/planner/shared/mpc.yaml → solver."""

    name: str = "ipopt"
    max_iter: int = 100
    tol: float = 1e-6
    jit: bool = False  # compile the NLP's functions with gcc once per planner (≈ seconds at build)
    qpsol: str = "qrqp"  # sqpmethod's QP solver

    @staticmethod
    def from_cfg(cfg: Mapping) -> "SolverSettings":
        return SolverSettings(
            name=str(cfg.get("name", "ipopt")),
            max_iter=int(cfg["max_iter"]),
            tol=float(cfg["tol"]),
            jit=bool(cfg.get("jit", False)),
            qpsol=str(cfg.get("qpsol", "qrqp")),
        )


def nlpsol_options(s: SolverSettings) -> dict:
    """CasADi options for ``nlpsol(name, s.name, ...)``; nothing printed, nothing checked per call."""
    opts: dict = {"print_time": False, "error_on_fail": False}
    if s.jit:
        # the derivative functions are generated as C and compiled once; -O1 compiles 3x faster
        # than -O3 and runs as fast at this size
        opts.update({"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"], "verbose": False}})
    if s.name == "ipopt":
        opts.update({
            "ipopt.max_iter": s.max_iter,
            "ipopt.tol": s.tol,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
        })
    elif s.name == "sqpmethod":
        opts.update({
            "max_iter": s.max_iter,
            "tol_pr": s.tol,
            "tol_du": s.tol,
            "qpsol": s.qpsol,
            # exact Hessian of the Lagrangian; the constraint curvature can make it indefinite,
            # clipping each Hessian block's negative eigenvalues keeps every QP convex
            # for the active-set solver while leaving the curvature where it is positive; a
            # uniform shift ("regularize") took 50+ iterations per solve in the start transient
            "convexify_strategy": "eigen-clip",
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "qpsol_options": _qp_options(s.qpsol),
        })
    else:
        raise ValueError(f"planner.solver.name must be one of {', '.join(NAMES)} (got {s.name!r})")
    return opts


def _qp_options(qpsol: str) -> dict:
    if qpsol == "qrqp":
        return {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False}
    if qpsol == "osqp":
        return {"osqp": {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9}, "error_on_fail": False}
    raise ValueError(f"planner.solver.qpsol must be one of {', '.join(QP_SOLVERS)} (got {qpsol!r})")
