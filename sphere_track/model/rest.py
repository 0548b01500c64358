"""The model at rest (q = 0, q̇ = 0): what the config's physics cross-checks need, without
building the full Euler–Lagrange model (only T's Hessian at one point)."""

from __future__ import annotations

import functools

from sphere_track.model.params import RobotParams


@functools.lru_cache(maxsize=8)
def mass_matrix_at_rest(params: RobotParams):
    """M(0) = ∂²T/∂q̇² at q = 0 (eq. 3), from the same Lagrangian as the plant."""
    import casadi as ca
    import numpy as np

    from sphere_track.model.dynamics import lagrangian_terms

    q, qdot = ca.SX.sym("q", 4), ca.SX.sym("qdot", 4)
    T, _ = lagrangian_terms(params, q, qdot)
    M = ca.hessian(T, qdot)[0]
    return np.asarray(ca.Function("M0", [q], [M])(np.zeros(4)), dtype=float)


_MODEL_SOURCES = ("dynamics.py", "rest.py", "params.py")  # what roll_gain_ratio's value is computed by


@functools.lru_cache(maxsize=8)
def roll_gain_ratio(params: RobotParams) -> float:
    """b_β/b_r of B = M(0)⁻¹E at rest: the HTSMC's second-layer weight μ must stay below it, or
    its control gain b_S = b_β − μ b_r can vanish (the HTSMC docstring's condition).

    Cached on disk, keyed by the parameters and the model's source (the Lagrangian, this module's
    mass matrix and the parameters' own code), so that checking a config does not import CasADi
    once the value is known."""
    from dataclasses import asdict
    from pathlib import Path

    from sphere_track.cache import cached_json, key_of

    here = Path(__file__)
    source = b"".join(here.with_name(n).read_bytes() for n in _MODEL_SOURCES)

    def compute() -> float:
        import numpy as np

        from sphere_track.model.dynamics import E

        B = np.linalg.solve(mass_matrix_at_rest(params), E)
        return float(B[3, 1] / B[2, 1]) if B[2, 1] > 0 else float("inf")

    return float(cached_json("roll-gain-ratio", key_of(asdict(params), source), compute))
