"""The constrained value types every group schema is written in (one definition each, so "a
fraction" means the same interval everywhere)."""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field


class Schema(BaseModel):
    """Base of every group schema: unknown keys are errors, no silent coercion (a bool is not a
    number, "1" is not an int; an int is accepted where a float is asked for), NaN and inf are
    rejected unless a field says otherwise."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
OpenUnit = Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)]
"""In (0, 1): an exponent or a weight that must stay strictly between its limits."""
Fraction = Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)]
"""In [0, 1): a share of something (a slip ratio, a speed loss): zero allowed, all of it not."""
Bound = Annotated[float, Field(ge=-math.inf, allow_inf_nan=True)]
"""A box bound: ±inf means unbounded; NaN is never a bound (it fails every comparison, ``>= -inf``
included)."""
PositiveInt = Annotated[int, Field(gt=0)]
NonNegativeInt = Annotated[int, Field(ge=0)]
Name = Annotated[str, Field(min_length=1)]
Port = Annotated[int, Field(ge=1, le=65535)]
"""A UDP/TCP port to send to."""
PortOrAny = Annotated[int, Field(ge=0, le=65535)]
"""A port to bind: 0 is any free one (the system picks)."""


def vec(item, n: int):
    """A list of exactly n items of type ``item``."""
    return Annotated[list[item], Field(min_length=n, max_length=n)]
