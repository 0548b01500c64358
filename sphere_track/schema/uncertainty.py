"""The uncertainty group (conf/uncertainty): the artificial Δu = [xi_v·v_d, dq_r] of Fig. 12."""

from __future__ import annotations

from sphere_track.schema.types import Finite, Fraction, Name, Schema


class Uncertainty(Schema):
    name: Name
    xi_v: Fraction  # a loss of all of the commanded speed (1) or more would reverse the robot
    dq_r: Finite
