"""What `sphere-track calibrate` fits, against which of the paper's MPC cells (data, no I/O).

The world is fitted in decoupled stages, each against its own cells only, in this order:

1. ``robot``: the effective-speed bound of eq. 16d (planner.u_max[0], shared by all four planners:
   the paper gives no value) against Table I's MPC rows on the flat floor (none, 0.2v, 0.4v). The
   flat floor is the nominal plant, so only the robot's limits can explain those three rows.
2. one stage per terrain (rubber, hollow tiles, grass), each against its own Table II MPC cell,
   with the stage-1 value frozen. Two parameters per terrain, the two that the paper's own
   description of the ground points at; every other coefficient keeps its documented value
   (docs/terrains.md).

A parameter is a dotted path into the composed config (``terrain.slip_base``, ``planner.u_max.0``)
plus where its calibrated value is written in conf/ (file, key path); a value also written into
the varied terrain's copy of a surface keeps the two equal (a test checks that).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Target:
    """Where a calibrated value lives in conf/: a YAML file and a key path inside it."""

    file: str  # relative to conf/
    keys: tuple[str | int, ...]


@dataclass(frozen=True)
class Parameter:
    name: str  # dotted path into the composed config; an integer part indexes a list
    low: float
    high: float
    targets: tuple[Target, ...]
    why: str


@dataclass(frozen=True)
class Cell:
    """One MPC cell of the paper: the overrides that select it and its key in report.published."""

    label: str
    overrides: tuple[str, ...]
    condition: tuple[str, str, str]  # (terrain, trajectory, uncertainty)


@dataclass(frozen=True)
class Stage:
    name: str
    cells: tuple[Cell, ...]
    parameters: tuple[Parameter, ...]


BASE_OVERRIDES = ("planner=mpc", "trajectory=sine", "progress=false", "log_mcap=false")

FLAT = (
    Cell("Table I, none", ("terrain=flat", "uncertainty=none"), ("flat", "sine", "none")),
    Cell("Table I, 0.2v", ("terrain=flat", "uncertainty=dv02"), ("flat", "sine", "dv02")),
    Cell("Table I, 0.4v", ("terrain=flat", "uncertainty=dv04"), ("flat", "sine", "dv04")),
)


def _surface(terrain: str, key: str, low: float, high: float, why: str, varied: bool) -> Parameter:
    targets = [Target(f"terrain/{terrain}.yaml", (key,))]
    if varied:
        targets.append(Target("terrain/varied.yaml", ("surfaces", terrain, key)))
    return Parameter(f"terrain.{key}", low, high, tuple(targets), why)


STAGES = (
    Stage("robot", FLAT, (
        Parameter("planner.u_max.0", 0.5, 1.2, (Target("planner/shared/mpc.yaml", ("u_max", 0)),),
                  "effective-speed bound of 16d; at most the 1.2 m/s the main joint's ±3 rad/s action limit allows"),
    )),
    Stage("rubber", (Cell("Table II, rubber", ("terrain=rubber", "uncertainty=none"), ("rubber", "sine", "none")),), (
        _surface("rubber", "rolling_coulomb", 0.0, 0.05, "extra rolling resistance of a soft floor", True),
        _surface("rubber", "slip_per_traction", 0.0, 0.6, "longitudinal compliance of the rubber under drive torque", True),
    )),
    Stage("hollow_tiles", (Cell("Table II, hollow tiles", ("terrain=hollow_tiles", "uncertainty=none"),
                                ("hollow_tiles", "sine", "none")),), (
        _surface("hollow_tiles", "edge_speed_loss", 0.0, 0.2, "speed lost at each tile joint (lips of loose tiles)", False),
        _surface("hollow_tiles", "depression_depth_m", 0.0, 0.03, "depth of the hollows the shell rolls through", False),
    )),
    Stage("grass", (Cell("Table II, grass", ("terrain=grass", "uncertainty=none"), ("grass", "sine", "none")),), (
        _surface("grass", "slip_base", 0.0, 0.4, "sinkage creep: realised speed below R·θ̇ on turf", True),
        _surface("grass", "lateral_creep", 0.0, 0.8, "side creep of a leaning shell on turf", True),
    )),
)

STAGE_NAMES = tuple(s.name for s in STAGES)


def stage(name: str) -> Stage:
    for s in STAGES:
        if s.name == name:
            return s
    raise KeyError(name)
