"""The uncertainty group (conf/uncertainty): the artificial Δu = [xi_v·v_d, dq_r] of Fig. 12."""

from __future__ import annotations

from typing import Annotated, Union

from pydantic import Discriminator, Tag

from sphere_track.schema.component import UserUncertainty
from sphere_track.schema.types import Finite, Fraction, Name, Schema


class Artificial(Schema):
    name: Name
    xi_v: Fraction  # a loss of all of the commanded speed (1) or more would reverse the robot
    dq_r: Finite


def _which(v) -> str:
    if isinstance(v, dict):
        return "user" if "_target_" in v else "artificial"
    return "user" if isinstance(v, UserUncertainty) else "artificial"


Uncertainty = Annotated[
    Union[Annotated[Artificial, Tag("artificial")], Annotated[UserUncertainty, Tag("user")]],
    Discriminator(_which),
]
