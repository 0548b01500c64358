"""Runs a calibration stage: its MPC cells over seeds on a process pool, scipy.optimize around them.

Each evaluation of the objective runs every (cell, seed) of the stage as one closed-loop run of
``sphere_track.experiment`` in a joblib (loky) worker process — the pool is opened once per stage
and its workers are reused. The seeds are common random numbers: every evaluation sees the same
terrain disturbance sequences, so the objective is a deterministic function of the parameters
and a derivative-free simplex can follow it. A cell on the nominal flat floor has no stochastic
element at all, so its runs are the same at every seed: it is run at the first seed only.

Optimiser: one parameter, bounded Brent (``scipy.optimize.minimize_scalar(method="bounded")``);
more, Nelder–Mead with bounds in coordinates normalised to [0, 1], its first simplex a quarter of
each range wide, so a small budget still explores. Both stop at ``budget`` evaluations.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from sphere_track.calibration.objective import CellResult, Residual, reduce_runs, residual, stage_objective
from sphere_track.calibration.spec import Stage
from sphere_track.report.published import published

Progress = Callable[[int, int, float], None]  # (evaluations done, budget, best objective so far)


def get_path(cfg: Mapping, dotted: str):
    node = cfg
    for part in dotted.split("."):
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


def set_path(cfg: dict, dotted: str, value: float) -> None:
    *head, last = dotted.split(".")
    node = cfg
    for part in head:
        node = node[int(part)] if isinstance(node, list) else node[part]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


def run_metrics(cfg: dict) -> dict:
    """One closed-loop run (no log written): the indicators the objective needs."""
    from sphere_track import experiment

    result = experiment.run(experiment.build(cfg))
    m = result.metrics
    return {"d_m": m["d_m"], "d_fp": m["d_fp"], "t_r": m["t_r"], "seed": m["seed"]}


def is_deterministic(cfg: Mapping) -> bool:
    """The nominal floor adds no disturbance: every seed gives the same run."""
    return bool(cfg["terrain"].get("nominal", False))


class BudgetSpent(Exception):
    """The stage has used its evaluations: the optimiser stops, the best so far stands."""


@dataclass
class Evaluation:
    values: dict[str, float]
    objective: float
    cells: dict[str, CellResult]
    residuals: dict[str, Residual]


@dataclass
class StageResult:
    stage: str
    start: dict[str, float]
    best: Evaluation
    history: list[Evaluation] = field(default_factory=list)
    method: str = ""
    message: str = ""


class StageEvaluator:
    """objective(values) for one stage; every call is one batch of runs on the pool."""

    def __init__(self, stage: Stage, base_cfgs: Mapping[str, dict], seeds: Sequence[int], pool,
                 budget: int, progress: Progress | None = None) -> None:
        self.stage = stage
        self.base = base_cfgs
        self.seeds = list(seeds)
        self.pool = pool
        self.budget = budget
        self.progress = progress
        self.history: list[Evaluation] = []

    def configs(self, values: Mapping[str, float]) -> list[tuple[str, dict]]:
        jobs = []
        for cell in self.stage.cells:
            base = self.base[cell.label]
            for seed in (self.seeds[:1] if is_deterministic(base) else self.seeds):
                cfg = copy.deepcopy(base)
                cfg["seed"] = int(seed)
                for name, v in values.items():
                    set_path(cfg, name, float(v))
                if any(name.startswith("terrain.") for name in values):
                    # every trial holds new terrain constants, i.e. a new plant RHS: compiling each
                    # (~1 s) costs more than it saves on one run, and would fill the cache
                    cfg["backend"]["compiled"] = False
                jobs.append((cell.label, cfg))
        return jobs

    def __call__(self, values: Mapping[str, float]) -> float:
        from joblib import delayed

        if len(self.history) >= self.budget:
            raise BudgetSpent
        # every trial at the value conf/ would hold: the residuals recorded, the value carried into
        # the later stages and the value --apply writes are then one and the same
        bounds = {p.name: (p.low, p.high) for p in self.stage.parameters}
        values = {k: round_value(v, *bounds[k]) if k in bounds else float(v) for k, v in values.items()}
        jobs = self.configs(values)
        results = self.pool(delayed(run_metrics)(cfg) for _, cfg in jobs)
        by_cell: dict[str, list[dict]] = {}
        for (label, _), res in zip(jobs, results):
            by_cell.setdefault(label, []).append(res)
        cells, resid = {}, {}
        for cell in self.stage.cells:
            cells[cell.label] = reduce_runs(by_cell[cell.label])
            resid[cell.label] = residual(cells[cell.label], published(cell.condition, "mpc"))
        ev = Evaluation(dict(values), stage_objective(list(resid.values())), cells, resid)
        self.history.append(ev)
        if self.progress is not None:
            self.progress(len(self.history), self.budget, min(e.objective for e in self.history))
        return ev.objective


def calibrate_stage(stage: Stage, base_cfgs: Mapping[str, dict], seeds: Sequence[int], jobs: int,
                    budget: int, progress: Progress | None = None) -> StageResult:
    """Fit the stage's parameters from their values in the base configs, within ``budget`` >= 1
    evaluations (``calibrate --budget``, whose Typer option has ``min=1``)."""
    from joblib import Parallel

    params = stage.parameters
    first = base_cfgs[stage.cells[0].label]
    start = {p.name: float(get_path(first, p.name)) for p in params}
    lo = np.array([p.low for p in params])
    span = np.array([p.high - p.low for p in params])
    with Parallel(n_jobs=jobs) as pool:
        ev = StageEvaluator(stage, base_cfgs, seeds, pool, budget, progress)

        def values(z: np.ndarray) -> dict[str, float]:
            x = lo + np.clip(z, 0.0, 1.0) * span
            return {p.name: float(v) for p, v in zip(params, x)}

        z0 = np.clip((np.array([start[p.name] for p in params]) - lo) / span, 0.0, 1.0)
        ev(values(z0))  # the start point is always the first evaluation: the residual before
        try:
            method, message = _optimise(ev, values, z0, len(params), budget)
        except BudgetSpent:
            method, message = _METHOD[min(len(params), 2)], f"stopped at the budget of {budget} evaluations"
    best = min(ev.history, key=lambda e: e.objective)
    return StageResult(stage.name, start, best, ev.history, method, message)


_METHOD = {1: "scipy.optimize.minimize_scalar(method='bounded')",
           2: "scipy.optimize.minimize(method='Nelder-Mead', bounds=[0, 1]^n)"}


def _optimise(ev, values, z0: np.ndarray, n: int, budget: int) -> tuple[str, str]:
    from scipy import optimize  # here: ~0.5 s of imports that reading a stage's results (provenance) never needs

    if budget == 1:
        return "none (budget 1: the start point only)", "not optimised"
    if n == 1:
        res = optimize.minimize_scalar(lambda z: ev(values(np.array([z]))), bounds=(0.0, 1.0),
                                       method="bounded", options={"maxiter": budget, "xatol": 0.01})
        return _METHOD[1], str(res.message)
    simplex = np.vstack([z0, *[np.clip(z0 + 0.25 * np.eye(n)[i] * (1 if z0[i] < 0.75 else -1), 0, 1)
                                   for i in range(n)]])
    res = optimize.minimize(lambda z: ev(values(z)), z0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * n,
                            options={"maxfev": budget, "initial_simplex": simplex, "xatol": 0.01, "fatol": 1e-3})
    return _METHOD[2], str(res.message)


def round_value(v: float, low: float, high: float) -> float:
    """A calibrated value as written to conf/: 3 significant digits of the parameter's range."""
    digits = max(0, 3 - int(math.floor(math.log10(high - low))) - 1) if high > low else 4
    return round(float(v), digits)
