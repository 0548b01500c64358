"""The trajectory group (conf/trajectory): the sine wave of eq. 35 and the Lemniscate of Gerono of
eq. 36, told apart by ``name``."""

from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import Discriminator, Tag

from sphere_track.schema.component import UserTrajectory, tag_by

from sphere_track.schema.types import Finite, NonNegative, Positive, Schema


class Sine(Schema):
    """X = speed·t, Y = amplitude·sin(omega·t) (eq. 35)."""

    name: Literal["sine"]
    speed: Positive  # a zero forward speed has no heading
    amplitude: Finite
    omega: NonNegative
    t_end: Positive


class Gerono(Schema):
    """X = scale·sin(rate·t), Y = scale·sin(rate·t)·cos(rate·t) (eq. 36)."""

    name: Literal["gerono"]
    scale: Positive  # scale 0 is a point: no path to track
    rate: Positive
    t_end: Positive


Trajectory = Annotated[
    Union[Annotated[Sine, Tag("sine")], Annotated[Gerono, Tag("gerono")], Annotated[UserTrajectory, Tag("user")]],
    Discriminator(tag_by("name")),
]
