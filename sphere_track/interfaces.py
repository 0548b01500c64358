"""Typed interfaces between trajectory, planner, bottom controllers and backends.

The experiment loop (``experiment.py``) is the only module that knows the two rates; everything
else talks through these small types. Arrays are numpy ``float64``.

Conventions
-----------
pose ``x``      [X, Y, phi]: world position (m) and yaw (rad), the planner's state (eq. 2).
inputs ``u``    [v, q_r]: forward speed (m/s) and body lean / roll angle (rad), the planner's input.
joints ``q``    [theta, alpha, q_r, beta]: shell rolling angle, pendulum (frame) pitch, body lean,
                pendulum roll relative to the frame (rad); ``qdot`` their rates.
torques ``tau`` [tau_v, tau_r]: drive torque shell<->pendulum in pitch, roll torque
                frame<->pendulum (N m).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Observation:
    """What a backend reports after each control interval (the planner's ``x_i``, ``u_i``)."""

    t_s: float
    x: np.ndarray  # (3,) pose [X, Y, phi]
    q: np.ndarray  # (4,) joints
    qdot: np.ndarray  # (4,) joint rates
    u: np.ndarray  # (2,) measured inputs [v, q_r] (v = R * theta_dot)
    region: str = ""  # terrain region the robot is in (the terrain name when it has one region)


@dataclass
class SolverStats:
    status: str = "not_solved"
    success: bool = False
    iterations: int = 0
    solve_ms: float = 0.0
    clf_slack: float = 0.0  # value of the CLF slack (0 when the constraint holds or is off)


@dataclass
class PlannerOutput:
    """One planner step (10 Hz). ``command`` is what the planner sends down: [v_d, q_rd]."""

    command: np.ndarray  # (2,)
    prediction: np.ndarray  # (N+1, 3) predicted poses x(i|k)
    du_hat: np.ndarray = field(default_factory=lambda: np.zeros(2))  # estimated Δu (eq. 16f)
    Gamma: np.ndarray = field(default_factory=lambda: np.zeros(2))  # step size (eq. 30)
    zeta_bar: np.ndarray = field(default_factory=lambda: np.zeros(2))  # eq. 29
    solver: SolverStats = field(default_factory=SolverStats)
    fallback: bool = False  # True when the command came from the shifted previous plan
    clipped: int = 0  # adaptive-state clip events in this step (Ŵ, normaliser)


class LinkLost(RuntimeError):
    """The backend lost its link to the robot (no valid state frame within the timeout)."""


class Planner(Protocol):
    dt_s: float

    def reset(self, obs: Observation) -> None: ...

    def step(self, obs: Observation, k: int) -> PlannerOutput: ...


class BottomController(Protocol):
    def torque(self, q: np.ndarray, qdot: np.ndarray, command: np.ndarray) -> np.ndarray: ...


class Backend(Protocol):
    def reset(self, pose: np.ndarray) -> Observation: ...

    def apply(self, tau: np.ndarray, dt_s: float) -> Observation: ...

    def close(self) -> None: ...

    def stats(self) -> dict[str, float]:
        """Counters worth logging (e.g. link statistics); an empty dict when there are none."""
        ...
