"""The controller group (conf/controller): HSMC and HTSMC gains (eq. 4)."""

from __future__ import annotations

from pydantic import model_validator

from sphere_track.schema.types import Name, NonNegative, OpenUnit, Positive, Schema


class HSMC(Schema):
    lambda_v: Positive
    c_alpha: Positive
    k: Positive
    eta: Positive
    boundary_layer: Positive
    error_limit: Positive


class HTSMC(Schema):
    c_r: Positive
    c_beta: Positive
    mu: Positive
    k1: Positive
    k2: Positive
    rho: OpenUnit  # terminal exponent: finite-time reach needs 0 < rho < 1
    boundary_layer: Positive
    beta_margin: NonNegative

    @model_validator(mode="after")
    def _hurwitz(self):
        if self.c_beta <= self.c_r:
            raise ValueError(f"c_beta must be > c_r for a stable sliding motion (got c_beta={self.c_beta}, c_r={self.c_r})")
        return self


class Controller(Schema):
    name: Name
    dt_s: Positive = 0.02
    compiled: bool = True
    hsmc: HSMC
    htsmc: HTSMC
