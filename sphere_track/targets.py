"""Components built from a ``_target_``: a class or function in the user's own module, named in
their own YAML file, standing in for a built-in planner, terrain, trajectory, uncertainty or
backend (the lightning-hydra-template way, with the checks of this project's schema).

A target is called with the config's keys as keyword arguments (all but ``_target_``, ``name`` and
``description``) plus, by name, whichever of its group's context objects its signature asks for:

=============  ==========================================================================
group          context arguments a target may declare
=============  ==========================================================================
planner        ``trajectory`` (Trajectory), ``robot`` (RobotParams), ``uncertainty`` (mapping),
               ``seed`` (the run's seed: a stochastic planner follows ``seed=0,1,...``)
trajectory     ``robot``
terrain        ``robot``, ``seed``
uncertainty    (none)
backend        ``robot``, ``terrain`` (the terrain group, a mapping), ``seed``
=============  ==========================================================================

What each must return is the group's interface in :mod:`sphere_track.interfaces` (a planner: a
``Planner`` with ``dt_s``, ``reset`` and ``step``), a ``sphere_track.trajectories.Trajectory``, a
``sphere_track.terrain.Terrain``, an object with ``true_du``/``apply`` like
``sphere_track.uncertainty.ArtificialUncertainty``, or a ``Backend``; None is an error.

A target may not take the ``name`` of a packaged built-in config of its group (``mpc``,
``grass``, ``sine``, …): the report tells runs apart by those names alone.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import math
import typing
from collections.abc import Callable, Mapping

CONTEXT: dict[str, tuple[str, ...]] = {
    "planner": ("trajectory", "robot", "uncertainty", "seed"),
    "trajectory": ("robot",),
    "terrain": ("robot", "seed"),
    "uncertainty": (),
    "backend": ("robot", "terrain", "seed"),
}
NOT_ARGUMENTS = ("_target_", "name", "description")


def resolve(path: str) -> Callable:
    """The callable ``package.module.Name`` names; ValueError (one line) if it cannot be had."""
    module, _, attr = str(path).rpartition(".")
    if not module:
        raise ValueError(f"_target_ {path!r} must be a dotted path, e.g. my_module.MyPlanner")
    try:
        found = importlib.import_module(module)
    except ImportError as exc:
        raise ValueError(f"_target_ {path!r}: cannot import {module!r} ({exc}); is its folder on PYTHONPATH?") from None
    except Exception as exc:  # noqa: BLE001 - the user's module fails as it loads: say where, in one line
        raise ValueError(f"_target_ {path!r}: cannot import {module!r} ({_where(exc)})") from None
    try:
        obj = getattr(found, attr)
    except AttributeError:
        raise ValueError(f"_target_ {path!r}: {module!r} has no {attr!r}") from None
    if not callable(obj):
        raise ValueError(f"_target_ {path!r} is not a class or function")
    return obj


def _where(exc: BaseException) -> str:
    """An exception raised while a module loads, with the line that raised it (a SyntaxError
    names its file and line itself)."""
    import traceback

    text = f"{type(exc).__name__}: {exc}"
    frames = traceback.extract_tb(exc.__traceback__)
    if isinstance(exc, SyntaxError) or not frames:
        return text
    return f"{text}, at {frames[-1].filename}:{frames[-1].lineno}"


def arguments(cfg: Mapping) -> dict:
    """The config's keys that are the target's arguments."""
    return {k: v for k, v in cfg.items() if k not in NOT_ARGUMENTS}


def check_arguments(target: Callable, given: Mapping, group: str) -> None:
    """The config's keys against the target's signature: ValueError starting with the key for an
    argument it does not take, one it needs and is not given, or a value of the wrong type."""
    from pydantic import PydanticUserError, TypeAdapter, ValidationError

    name = getattr(target, "__qualname__", repr(target))
    sig = inspect.signature(target)
    params = {p.name: p for p in sig.parameters.values()
              if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) and p.name != "self"}
    open_kwargs = any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values())
    context = set(CONTEXT[group])
    takes = sorted(set(params) - context)
    for key in given:
        if key in context:
            raise ValueError(f"{key} is given by the loop to a {group} (a context argument), not set in the config")
        if key not in params and not open_kwargs:
            raise ValueError(f"{key} is not an argument of {name} (it takes: {', '.join(takes) or 'none'})")
    for p in params.values():
        if p.name not in given and p.name not in context and p.default is p.empty:
            raise ValueError(f"{p.name} is missing (an argument of {name})")
    try:
        hints = typing.get_type_hints(target.__init__ if inspect.isclass(target) else target)
    except Exception:  # noqa: BLE001 - unresolvable annotations: the names were checked, types are the target's business
        hints = {}
    for key, value in given.items():
        if key in hints:
            try:
                adapter = TypeAdapter(hints[key])
            except PydanticUserError:  # e.g. np.ndarray: a type pydantic cannot check a YAML value against,
                adapter = None         # which the target converts itself (a list for an array)
            try:
                if adapter is not None:
                    _validate(adapter, value)
            except ValidationError as exc:
                e = exc.errors(include_url=False)[0]
                raise ValueError(f"{key}: {e['msg'][:1].lower()}{e['msg'][1:]} for {name} (got {value!r})") from None
        if _has_nan(value):  # never a parameter's value (the built-in schema refuses it too)
            raise ValueError(f"{key}: NaN is not a value for {name} (got {value!r})")


def _validate(adapter, value) -> None:
    """``value`` against an annotation by the built-in schema's rule (schema.types.Schema):
    strict, so the target gets a value of its annotated type as it is given (lax pydantic passes
    True for a float, '3' for an int and 'false' for a bool, and the target would be called with
    those). An int stands for a float, and a YAML list for a tuple, at any depth (a config holds
    no tuples)."""
    from pydantic import ValidationError

    while True:
        try:
            adapter.validate_python(value, strict=True)
            return
        except ValidationError as exc:
            errors = exc.errors(include_url=False)
            if not all(e["type"] == "tuple_type" for e in errors):
                raise
            as_tuples = _lists_as_tuples(value, [tuple(e["loc"]) for e in errors])
            if as_tuples == value and type(as_tuples) is type(value):  # nothing was a list there
                raise
            value = as_tuples


def _lists_as_tuples(value, locs: list[tuple]):
    """``value`` with the lists at the paths ``locs`` (pydantic error locations) made tuples."""
    if () in locs and isinstance(value, list):
        value = tuple(value)
    inner: dict = {}
    for loc in locs:
        if loc:
            inner.setdefault(loc[0], []).append(loc[1:])
    if isinstance(value, (list, tuple)):
        return type(value)(_lists_as_tuples(v, inner[i]) if i in inner else v for i, v in enumerate(value))
    if isinstance(value, dict):
        return {k: _lists_as_tuples(v, inner[k]) if k in inner else v for k, v in value.items()}
    return value


def _has_nan(value) -> bool:
    if isinstance(value, float):
        return math.isnan(value)
    if isinstance(value, (list, tuple)):
        return any(_has_nan(v) for v in value)
    if isinstance(value, Mapping):
        return any(_has_nan(v) for v in value.values())
    return False


LABELLED = ("planner", "terrain", "trajectory", "uncertainty")  # the groups a run's metrics and report rows name


def built_in_names(group: str) -> dict[str, str]:
    """The ``name`` of each packaged config of ``group`` that is not itself a ``_target_``
    (conf/<group>/*.yaml: the paper's planners, terrains, trajectories), by that name: the
    labels the report reads as those components'. Read once per process (package data)."""
    return dict(_built_in_names(group))


@functools.lru_cache(maxsize=None)
def _built_in_names(group: str) -> tuple[tuple[str, str], ...]:
    from importlib.resources import files

    import yaml

    names: dict[str, str] = {}
    folder = files("sphere_track.conf") / group
    for f in folder.iterdir():
        if f.name.endswith(".yaml"):
            data = yaml.safe_load(f.read_text()) or {}
            if isinstance(data, dict) and "_target_" not in data and data.get("name"):
                names[str(data["name"])] = f.name
    return tuple(sorted(names.items()))


def check_name(cfg: Mapping, group: str, key: str | None = None) -> None:
    """A user's component may not carry a built-in config's name: the report tells the runs apart
    by their names alone, so a target named ``vanmpc`` would be averaged, bolded and scored as the
    paper's VAN-MPC. ``key``: how the message names the key (the schema adds the group itself)."""
    from sphere_track.schema.errors import ConfigError

    name = str(cfg.get("name", ""))
    if group in LABELLED and name in built_in_names(group):
        raise ConfigError(f"{key or group + '.name'}: {name!r} is the name of the packaged {group} config "
                          f"{built_in_names(group)[name]} (the report would count these runs as its): "
                          f"give your {group} a name of its own")


# What the loop calls on a group's object, where a missing one is worth naming before the run
# (a planner is the group users write most; the others fail on their first call anyway).
INTERFACE: dict[str, tuple[str, tuple[str, ...]]] = {
    "planner": ("sphere_track.interfaces.Planner", ("dt_s", "reset", "step")),
}


def instantiate(cfg: Mapping, group: str, **context):
    """Call the config's target with its arguments and the context objects it declares.
    TypeError (one line) when it returns None (for a terrain, None would be taken for the
    nominal flat floor, and the run would go on under the user's terrain name), or an object
    that lacks what the group's interface calls. A planner comes back as a :class:`UserPlanner`."""
    check_name(cfg, group)
    target = resolve(cfg["_target_"])
    sig = inspect.signature(target)
    wanted = {k: v for k, v in context.items()
              if k in sig.parameters or any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values())}
    built = target(**arguments(cfg), **{k: wanted[k] for k in CONTEXT[group] if k in wanted})
    where = f"{group}._target_ {cfg['_target_']!r}"
    if built is None:
        raise TypeError(f"{where} returned None, not a {group} (a return missing?)")
    if group == "terrain" and getattr(built, "cache_key", None) is not None:
        # A terrain of make_terrain's carries its config as the key of its compiled plant RHS; a
        # user's target may change the terrain after building it (a surface replaced), and that
        # key would load the RHS of the unchanged config. Keyed by its generated code instead.
        built.cache_key = None
    if group in INTERFACE:
        protocol, names = INTERFACE[group]
        missing = [n for n in names if not hasattr(built, n)]
        if missing:
            raise TypeError(f"{where} built a {type(built).__name__} without {', '.join(missing)} ({protocol})")
    if group == "planner":
        return UserPlanner(built, str(cfg["_target_"]))
    return built


class UserPlanner:
    """A user's planner as the loop holds it. It is handed observations of its own: a simulated
    backend's ``obs.x``, ``obs.q`` and ``obs.qdot`` are views of the plant's state, so a planner
    writing into them (``x = obs.x; x[:2] -= origin``) would move the simulated robot. And what
    its ``step`` returns is checked (a PlannerOutput, a command of two finite numbers, poses
    (n, 3)), so a mistake is named at the step that made it, not by the bottom controllers.
    Every other attribute is the planner's own (``dt_s``, its parameters)."""

    def __init__(self, planner, target: str) -> None:
        object.__setattr__(self, "planner", planner)
        object.__setattr__(self, "_target", target)

    def __getattr__(self, name: str):
        if name in ("planner", "_target"):  # not set yet (a copy being made): no recursion
            raise AttributeError(name)
        return getattr(self.planner, name)

    def __setattr__(self, name: str, value) -> None:
        setattr(self.planner, name, value)

    def reset(self, obs) -> None:
        self.planner.reset(_own(obs))

    def step(self, obs, k: int):
        import numpy as np

        from sphere_track.interfaces import PlannerOutput

        out = self.planner.step(_own(obs), k)
        if not isinstance(out, PlannerOutput):
            raise TypeError(f"{self._said(k)} a {type(out).__name__}, not a PlannerOutput")
        command = np.asarray(out.command, dtype=float)
        if command.shape != (2,):
            raise ValueError(f"{self._said(k)} a command of shape {command.shape}, not (2,) [v_d, q_rd]")
        if not np.all(np.isfinite(command)):
            raise FloatingPointError(f"{self._said(k)} a non-finite command {command.tolist()}")
        prediction = np.asarray(out.prediction, dtype=float)
        if prediction.ndim != 2 or prediction.shape[1] != 3:
            raise ValueError(f"{self._said(k)} a prediction of shape {prediction.shape}, not (n, 3) poses")
        return out

    def _said(self, k: int) -> str:
        return f"planner {self._target!r}: step(k={k}) returned"


def _own(obs):
    """``obs`` with arrays of its own."""
    import dataclasses

    return dataclasses.replace(obs, x=obs.x.copy(), q=obs.q.copy(), qdot=obs.qdot.copy(), u=obs.u.copy())
