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


@dataclass(frozen=True)
class SolverSettings:
    """conf/planner/shared/mpc.yaml → solver (its names checked by sphere_track.schema.planner.Solver)."""

    # the schema's defaults (one set: a config's missing keys are filled by the schema, not here)
    name: str = "sqpmethod"  # or "ipopt"
    max_iter: int = 100
    tol: float = 1e-6
    jit: bool = False  # compile the NLP's functions with gcc once per planner (≈ seconds at build)
    qpsol: str = "qrqp"  # sqpmethod's QP solver, or "osqp"
    compiled: bool = True  # sqpmethod: the whole solver as compiled C (sphere_track.compiled)
    rti: bool = False  # sqpmethod: one SQP iteration per sample (real-time iteration), see below

    @staticmethod
    def from_cfg(cfg: Mapping) -> "SolverSettings":
        return SolverSettings(
            name=str(cfg["name"]),
            max_iter=int(cfg["max_iter"]),
            tol=float(cfg["tol"]),
            jit=bool(cfg["jit"]),
            qpsol=str(cfg["qpsol"]),
            compiled=bool(cfg["compiled"]),
            rti=bool(cfg["rti"]),
        )

    @property
    def sqp_iterations(self) -> int:
        return 1 if self.rti else self.max_iter

    def accepts(self, converged: bool, status: str) -> bool:
        """Whether a solve that ended with ``status`` gives a plan to use. The full solve needs
        convergence (the solver's own success flag); a real-time iteration (``rti``) is by design one QP from the shifted
        previous solution, so its iteration cap is its normal end (Diehl et al.'s RTI scheme,
        without the preparation/feedback split: the whole iteration runs after the measurement).
        Its accuracy against the full solve is in docs/bench.md."""
        return converged or (self.rti and self.name == "sqpmethod" and status == "Maximum_Iterations_Exceeded")


def nlpsol_options(s: SolverSettings) -> dict:
    """CasADi options for ``nlpsol(name, s.name, ...)``; nothing printed, nothing checked per call."""
    # lam_p (the parameters' multipliers) is never read: not computing it saves a gradient per solve
    opts: dict = {"print_time": False, "error_on_fail": False, "calc_lam_p": False}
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
    else:  # sqpmethod: the schema (sphere_track.schema.planner.Solver) admits only these two
        opts.update({
            "max_iter": s.sqp_iterations,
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
    return opts


def _qp_options(qpsol: str) -> dict:
    if qpsol == "qrqp":
        return {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False}
    return {"osqp": {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9}, "error_on_fail": False}  # the schema's other one


# --- the compiled SQP (sphere_track.compiled): its exit status -----------------------------------
#
# CasADi generates sqpmethod + qrqp as C (the whole solve in one compiled function), but the
# generated code keeps no statistics: it returns the last iterate whether the loop ended on
# convergence, on the iteration cap or on a vanishing step. ``sqp_status_patch`` marks each of
# those exits (and any QP that did not solve) in one exported array of three integers (status,
# iterations, failed QPs; read in place through ctypes, no call per solve), so a compiled solve
# reports what the interpreted one reports in its ``stats()``: success, iteration count and the
# same return status names. Each pattern must match exactly once, or the
# patch refuses (CompileError) and the planner uses the interpreted solver.

SQP_STATUS = {1: "Solve_Succeeded", 2: "Maximum_Iterations_Exceeded", 3: "Search_Direction_Becomes_Too_Small"}
STATUS_SYMBOL = "sphere_track_sqp_status"


def sqp_status_patch(source: str) -> str:
    import re

    from sphere_track.compiled import CompileError

    def once(pattern: str, repl, text: str) -> str:
        out, n = re.subn(pattern, repl, text, count=2)
        if n != 1:
            raise CompileError(f"the generated SQP does not have the expected shape ({n} matches of {pattern!r})")
        return out

    exits = (  # the three ways out of sqpmethod's main loop, in the order CasADi tests them
        (r"(if \(iter_count >= \d+ && pr_inf < [^&]+ && du_inf < [^)]+\)) break;", 1),
        (r"(if \(iter_count >= \d+\)) break;", 2),
        (r"(if \(iter_count >= 1 && iter_count >= \d+ && dx_norminf <= [^)]+\)) break;", 3),
    )
    for pattern, code in exits:
        source = once(pattern, lambda m, c=code: f"{m.group(1)} {{ st_status = {c}; st_iter = iter_count; break; }}",
                      source)
    # a QP that did not solve (qrqp returns nonzero) is counted: the solve is then not a success
    source = once(r"(\n\s*ret = casadi_f\d+\(d->arg, d->res, d->iw, d->w, 0\);\n)",
                  lambda m: m.group(1) + "    if (ret) st_qp_failures++;\n", source)
    # the exported array (and the three names the exits above write) just before the solver
    # function (the one holding the main loop), which resets them on entry
    header = (
        f"\nCASADI_SYMBOL_EXPORT casadi_int {STATUS_SYMBOL}[3] = {{0, 0, 0}};\n"
        f"#define st_status {STATUS_SYMBOL}[0]\n#define st_iter {STATUS_SYMBOL}[1]\n"
        f"#define st_qp_failures {STATUS_SYMBOL}[2]\n"
    )
    return once(r"\n(static int casadi_f\d+\(const casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, "
                r"casadi_real\* w, int mem\) \{\n  casadi_int iter_count=0, ls_iter=0;\n)",
                lambda m: header + m.group(1) + "  st_status = 0; st_iter = 0; st_qp_failures = 0;\n", source)


class CompiledSqpStatus:
    """Reads the exit status the patched solver leaves after each call: its exported array seen
    in place (ctypes on the same library CasADi loaded: one copy of its statics; reading it is a
    memory read, where a ctypes call cost ~10 µs per solve). ``()`` -> (success, iterations,
    status name)."""

    def __init__(self, library: str) -> None:
        import ctypes

        import numpy as np

        self._lib = ctypes.CDLL(library)
        cells = (ctypes.c_longlong * 3).in_dll(self._lib, STATUS_SYMBOL)
        self._cells = np.frombuffer(cells, dtype=np.int64)  # a view: the solver writes, we read

    @property
    def address(self) -> int:
        """Where the three cells are (for our own C that reads them: planners/step_call.py)."""
        return int(self._cells.ctypes.data)

    def __call__(self) -> tuple[bool, int, str]:
        code, iterations, qp_failures = self._cells.tolist()
        converged, status = self.decode(code, qp_failures)
        return converged, iterations, status

    @staticmethod
    def decode(code: int, qp_failures: int) -> tuple[bool, str]:
        """(success, status name) of the cells' exit code and failed-QP count: the exit's name as
        the interpreted solver gives it (a QP that failed leaves no step, so its loop ends on the
        vanishing step as the interpreted one does); never a success then."""
        return code == 1 and not qp_failures, SQP_STATUS.get(code, "unknown")
