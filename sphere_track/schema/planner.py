"""The planner group (conf/planner): MPC (eq. 24), AN-MPC (eq. 25–28), VAN-MPC (eq. 29–30) and the
oracle MPC, told apart by ``kind``."""

from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import Discriminator, Field, Tag, model_validator

from sphere_track.schema.component import UserPlanner, tag_by

from sphere_track.schema.types import Bound, Finite, NonNegative, OpenUnit, Positive, PositiveInt, Schema, vec


class Solver(Schema):
    """``planner.solver``: the NLP solver the planner's one NLP is built with."""

    name: Literal["sqpmethod", "ipopt"] = "sqpmethod"
    qpsol: Literal["qrqp", "osqp"] = "qrqp"
    jit: bool = False
    compiled: bool = True
    rti: bool = False
    max_iter: PositiveInt = 100
    tol: Positive = 1e-6


class _MPC(Schema):
    """Settings all planners share (conf/planner/shared/mpc.yaml): eq. 24's horizon, weights and
    boxes 16c–16d."""

    name: str
    dt_s: Positive
    horizon: PositiveInt
    substeps: PositiveInt
    Q: vec(NonNegative, 3)
    R: vec(Positive, 2)
    x_min: vec(Bound, 3)
    x_max: vec(Bound, 3)
    u_min: vec(Bound, 2)
    u_max: vec(Bound, 2)
    solver: Solver = Solver()

    @model_validator(mode="after")
    def _boxes_not_empty(self):
        for lo, hi in (("x_min", "x_max"), ("u_min", "u_max")):
            a, b = getattr(self, lo), getattr(self, hi)
            if any(x >= y for x, y in zip(a, b)):
                raise ValueError(f"{lo} must be below {hi} in every component ({a} vs {b})")
        return self


class Robust(Schema):
    """``planner.adaptive.robust``: our departures from the paper where it is open or misbehaves
    (docs/model-and-choices.md); ``enabled: false`` is the paper-exact planner."""

    enabled: bool = False
    project_du: bool = False
    clip_command: bool = False
    normaliser_window_s: NonNegative = 0.0  # 0: χ's MaxAbs over the whole run (the paper's reading)
    physical_u_min: vec(Finite, 2) = [0.0, -0.45]
    physical_u_max: vec(Finite, 2) = [1.2, 0.45]

    @model_validator(mode="after")
    def _limits_not_empty(self):
        if any(a >= b for a, b in zip(self.physical_u_min, self.physical_u_max)):
            raise ValueError(f"physical_u_min must be below physical_u_max ({self.physical_u_min} vs {self.physical_u_max})")
        return self


class Adaptive(Schema):
    """``planner.adaptive``: the RBFNN (eq. 18–23) and its adaptive law (eq. 25–28)."""

    m: PositiveInt
    o0: OpenUnit
    o1: OpenUnit
    b: Union[Positive, list[Positive]]
    gamma: Annotated[float, Field(gt=0.5, lt=1.0)]
    K: vec(Positive, 3)
    norm_floor: vec(Positive, 4)
    W_clip: Positive
    buffer_length: PositiveInt
    clf: bool
    clf_slack_weight: Positive
    robust: Robust = Robust()

    @model_validator(mode="after")
    def _one_width_per_centre(self):
        if isinstance(self.b, list) and len(self.b) != 2 * self.m + 1:
            raise ValueError(f"b must be one number or 2m+1 = {2 * self.m + 1} widths (got {len(self.b)})")
        return self


class ConstantStep(Schema):
    """AN-MPC's constant step size Γ = (Γ_v, Γ_qr)."""

    Gamma: vec(Positive, 2)


class VariableStep(Schema):
    """VAN-MPC's Γ_i = min(a_i ζ̄_i² + b_i, c_i) (eq. 30)."""

    a: vec(Positive, 2)
    b: vec(Positive, 2)
    c: vec(Positive, 2)


class MPCPlanner(_MPC):
    kind: Literal["mpc"]


class OraclePlanner(_MPC):
    kind: Literal["oracle"]


class ANMPCPlanner(_MPC):
    kind: Literal["anmpc"]
    adaptive: Adaptive
    step_size: ConstantStep


class VANMPCPlanner(_MPC):
    kind: Literal["vanmpc"]
    adaptive: Adaptive
    step_size: VariableStep


KINDS = ("mpc", "oracle", "anmpc", "vanmpc")


Planner = Annotated[
    Union[Annotated[MPCPlanner, Tag("mpc")], Annotated[OraclePlanner, Tag("oracle")],
          Annotated[ANMPCPlanner, Tag("anmpc")], Annotated[VANMPCPlanner, Tag("vanmpc")],
          Annotated[UserPlanner, Tag("user")]],
    Discriminator(tag_by("kind")),
]
