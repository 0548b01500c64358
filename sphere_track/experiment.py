"""The closed loop of Fig. 6: reference → planner (10 Hz) → Δu module → bottom controllers
(50 Hz) → backend, and back through the observation.

This module is the only place that knows the two rates. It builds every component once per run
from the composed config (plain mappings), runs the loop, and returns the indicators; the CLI
decides where files go.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sphere_track import metrics
from sphere_track.backends import make_backend
from sphere_track.control import make_bottom_controllers
from sphere_track.interfaces import Backend, BottomController, LinkLost, Observation, Planner, PlannerOutput
from sphere_track.model.params import RobotParams
from sphere_track.planners import make_planner
from sphere_track.records import Records
from sphere_track.trajectories import Trajectory, make_trajectory
from sphere_track.uncertainty import ArtificialUncertainty

# metrics.json keys in the order a reader expects them (issue #2 item 10, plus overruns/clip events).
METRIC_KEYS = (
    "planner", "terrain", "trajectory", "uncertainty", "seed",
    *metrics.INDICATORS,
    "planner_ms_p50", "planner_ms_p95", "planner_ms_max", "solver_failures", "overruns",
    "clip_events", "sim_time_s", "wall_time_s", "complete",
)


@dataclass
class Components:
    robot: RobotParams
    trajectory: Trajectory
    planner: Planner
    controllers: BottomController
    du_module: ArtificialUncertainty
    backend: Backend
    metric_params: metrics.MetricParams
    control_dt_s: float
    initial_pose: np.ndarray
    labels: dict = field(default_factory=dict)


def build(cfg: Mapping) -> Components:
    """Every component of a run, built once, from the composed config (a plain mapping). The
    config is checked against the typed schema first: a bad value raises
    :class:`sphere_track.schema.ConfigError` (a ValueError) with one line naming the key."""
    from sphere_track.schema import check

    rc = check(cfg)
    d = rc.model_dump()
    robot = rc.robot.params()
    trajectory = make_trajectory(d["trajectory"], robot.R)
    du_module = ArtificialUncertainty(xi_v=rc.uncertainty.xi_v, dq_r=rc.uncertainty.dq_r)
    planner = make_planner(d["planner"], trajectory, robot.R, uncertainty=d["uncertainty"])
    controllers = make_bottom_controllers(robot, d["controller"])
    backend = make_backend(d["backend"], robot, terrain=d["terrain"], seed=rc.seed)
    if rc.initial_pose is None:
        start = trajectory.x_ref(0.0)
        initial_pose = np.array([start[0], start[1], 0.0])  # at the reference's start, heading 0 (paper figures)
    else:
        initial_pose = np.asarray(rc.initial_pose, dtype=float)
    labels = {
        "planner": rc.planner.name,
        "terrain": rc.terrain.name,
        "trajectory": rc.trajectory.name,
        "uncertainty": rc.uncertainty.name,
        "seed": rc.seed,
    }
    return Components(
        robot=robot,
        trajectory=trajectory,
        planner=planner,
        controllers=controllers,
        du_module=du_module,
        backend=backend,
        metric_params=metrics.MetricParams.from_config(d["metrics"]),
        control_dt_s=rc.controller.dt_s,
        initial_pose=initial_pose,
        labels=labels,
    )


class _NullLog:
    """Stands in for the MCAP writer when logging is off."""

    def __getattr__(self, name):
        return lambda *args, **kwargs: None


def _log_sample(log, obs: Observation, ref: np.ndarray, tau: np.ndarray, last_region: str | None) -> None:
    t = obs.t_s
    if obs.region != last_region:  # region changes matter (varied terrain); log only the changes
        log.scalars("/terrain/region", t, {"region": obs.region})
    log.robot_pose(t, *obs.x)
    log.reference_pose(t, *ref)
    log.scalars("/tracking/distance", t, {"distance": float(np.hypot(*(obs.x[:2] - ref[:2])))})
    names = ("theta", "alpha", "q_r", "beta")
    state = {n: float(v) for n, v in zip(names, obs.q)}
    state.update({f"{n}_dot": float(v) for n, v in zip(names, obs.qdot)})
    state.update({"tau_v": float(tau[0]), "tau_r": float(tau[1]), "v": float(obs.u[0])})
    log.scalars("/plant/state", t, state)


def _log_plan(log, obs: Observation, out: PlannerOutput, du_true: np.ndarray, step_ms: float) -> None:
    t = obs.t_s
    log.transform(t, *obs.x)  # /tf at the planner rate: enough for Foxglove's 3D view to follow
    log.scalars("/planner/command", t, {"v_d": float(out.command[0]), "q_rd": float(out.command[1])})
    log.scalars("/planner/uncertainty", t, {
        "dv_hat": float(out.du_hat[0]), "dqr_hat": float(out.du_hat[1]),
        "Gamma1": float(out.Gamma[0]), "Gamma2": float(out.Gamma[1]),
        "zeta_bar_v": float(out.zeta_bar[0]), "zeta_bar_q": float(out.zeta_bar[1]),
        "dv_true": float(du_true[0]), "dqr_true": float(du_true[1]),
    })
    log.scalars("/planner/solver", t, {
        "status": out.solver.status, "success": int(out.solver.success),
        "iterations": int(out.solver.iterations), "solve_ms": float(out.solver.solve_ms),
        "step_ms": float(step_ms), "clf_slack": float(out.solver.clf_slack),
        "fallback": int(out.fallback),
    })
    log.prediction(t, out.prediction)


@dataclass
class RunResult:
    metrics: dict
    records: Records


def summarize(c: Components, rec: Records, wall_s: float, complete: bool) -> dict:
    """metrics.json content: the labels, the eight indicators, timing and solver counts."""
    if rec.t:
        t = rec.array("t")
        pose, ref = rec.array("pose"), rec.array("ref")
        ind = metrics.run_indicators(
            t, pose[:, :2], ref[:, :2], rec.array("du_hat"), rec.array("du_true"), rec.array("Gamma"),
            params=c.metric_params,
        ).as_dict()
        sim_time = float(t[-1] + c.control_dt_s)
    else:
        ind = {k: None for k in metrics.INDICATORS}
        sim_time = 0.0
    step_ms = np.asarray(rec.step_ms) if rec.step_ms else np.zeros(1)
    out = dict(c.labels)
    out.update(ind)
    out.update({
        "planner_ms_p50": float(np.percentile(step_ms, 50)),
        "planner_ms_p95": float(np.percentile(step_ms, 95)),
        "planner_ms_max": float(np.max(step_ms)),
        "solver_failures": rec.solver_failures,
        "overruns": int(np.sum(step_ms > c.planner.dt_s * 1000.0)),
        "clip_events": rec.clip_events,
        "sim_time_s": sim_time,
        "wall_time_s": float(wall_s),
        "complete": bool(complete),
    })
    return {k: out[k] for k in METRIC_KEYS}


class ClosedLoop:
    """Fig. 6's loop one planner period at a time: :meth:`reset` puts the robot at the initial
    pose, :meth:`step` applies one planner output for a planner period of bottom-controller
    substeps (50 Hz) and returns the observation at the next planner tick. Records and the log
    grow exactly as in :func:`run`, which is this object driven by the config's planner; the
    Gymnasium environment (``sphere_track.gym``) drives it with a policy's command instead.
    The caller owns the backend's lifetime (``c.backend.close()``)."""

    def __init__(self, c: Components, log=None) -> None:
        self.c = c
        self.log = log if log is not None else _NullLog()
        self.n_sub = int(round(c.planner.dt_s / c.control_dt_s))
        self.n_plan = int(math.ceil(c.trajectory.t_end / c.planner.dt_s - 1e-9))
        self.records = Records()
        self.k = 0  # planner steps taken
        self.obs: Observation | None = None

    @property
    def done(self) -> bool:
        """The trajectory's end is reached (n_plan planner periods applied)."""
        return self.k >= self.n_plan

    def reset(self) -> Observation:
        """Fresh records, the reference path logged, the backend at the initial pose."""
        self.records = Records()
        self.k = 0
        self.log.reference_path(0.0, self.c.trajectory.x_ref(np.arange(0.0, self.c.trajectory.t_end, 0.1)))
        self.obs = self.c.backend.reset(self.c.initial_pose)
        return self.obs

    def step(self, out: PlannerOutput, step_ms: float = 0.0) -> Observation:
        """Apply the planner output ``out`` (computed from :attr:`obs` in ``step_ms``) through the
        Δu module and the bottom controllers for one planner period; the next observation."""
        c, log, rec, obs = self.c, self.log, self.records, self.obs
        if obs is None:
            raise RuntimeError("ClosedLoop.step before reset")
        du_true = c.du_module.true_du(out.command)          # Fig. 12: what the planner never sees
        command = c.du_module.apply(out.command)            # u − Δu reaches the bottom controllers
        rec.plan(obs.t_s, out, step_ms)
        _log_plan(log, obs, out, du_true, step_ms)
        for _ in range(self.n_sub):                         # HSMC + HTSMC, 50 Hz
            tau = c.controllers.torque(obs.q, obs.qdot, command)
            ref = c.trajectory.x_ref(obs.t_s)
            _log_sample(log, obs, ref, tau, rec.region[-1] if rec.region else None)
            rec.sample(obs, ref, tau, out, du_true)
            obs = c.backend.apply(tau, c.control_dt_s)      # plant (or robot) over 20 ms
        link = c.backend.stats()
        if link:
            log.scalars("/link/stats", obs.t_s, link)
        self.obs = obs
        self.k += 1
        return obs


def run(
    c: Components,
    log=None,
    progress: Callable[[float], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> RunResult:
    """Run the closed loop to the trajectory's end. On KeyboardInterrupt or LinkLost the partial
    result is attached to the exception (``exc.result``) with ``complete: false`` and the exception
    re-raised, so the caller writes what there is and exits with its code. ``should_stop`` is
    polled once per planner step: a stop request (Ctrl-C, SIGTERM) is honoured between steps,
    because a signal that lands inside IPOPT is swallowed by CasADi as a failed solve."""
    loop = ClosedLoop(c, log)
    wall0 = time.perf_counter()
    try:
        obs = loop.reset()
        c.planner.reset(obs)
        while not loop.done:
            if should_stop is not None and should_stop():
                raise KeyboardInterrupt
            t0 = time.perf_counter()
            out = c.planner.step(obs, loop.k)                  # instruction planner, 10 Hz
            step_ms = (time.perf_counter() - t0) * 1000.0
            obs = loop.step(out, step_ms)
            if progress is not None:
                progress(obs.t_s)
    except (KeyboardInterrupt, LinkLost) as exc:
        exc.result = RunResult(summarize(c, loop.records, time.perf_counter() - wall0, False), loop.records)
        raise
    finally:
        c.backend.close()
    return RunResult(summarize(c, loop.records, time.perf_counter() - wall0, True), loop.records)


def write_metrics(path: Path, result_metrics: dict) -> None:
    """metrics.json with JSON null for None; written atomically so a reader never sees half a file."""
    import json

    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result_metrics, indent=2) + "\n")
    tmp.replace(path)
