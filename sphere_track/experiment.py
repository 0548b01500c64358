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
    terrain_cfg: Mapping = field(default_factory=dict)  # drawn on the ground of the 3D view
    realtime: bool = False  # pace a simulation to the wall clock (a robot is paced by its link)


def build(cfg) -> Components:
    """Every component of a run, built once, from the composed config (a plain mapping, or a
    RunConfig already checked). A mapping is checked against the typed schema first: a bad value
    raises :class:`sphere_track.schema.ConfigError` (a ValueError) with one line naming the key.
    What the schema made of a mapping that passed before (same config, same code) is reused
    (``config_cache.checked``): the run then builds no pydantic model at all."""
    from sphere_track.rates import planner_period_error
    from sphere_track.targets import instantiate

    if hasattr(cfg, "model_dump"):  # a RunConfig
        d = cfg.model_dump(by_alias=True)
    else:
        from sphere_track import config_cache

        d = config_cache.checked(dict(cfg))
    user = {g for g in ("planner", "trajectory", "uncertainty") if "_target_" in d[g]}
    robot = RobotParams.from_config(d["robot"])
    trajectory = (instantiate(d["trajectory"], "trajectory", robot=robot) if "trajectory" in user
                  else make_trajectory(d["trajectory"], robot.R))
    du_module = (instantiate(d["uncertainty"], "uncertainty") if "uncertainty" in user
                 else ArtificialUncertainty(xi_v=d["uncertainty"]["xi_v"], dq_r=d["uncertainty"]["dq_r"]))
    if "planner" in user:
        planner = instantiate(d["planner"], "planner", trajectory=trajectory, robot=robot, uncertainty=d["uncertainty"],
                              seed=int(d.get("seed", 0)))
    else:
        planner = make_planner(d["planner"], trajectory, robot.R, uncertainty=d["uncertainty"])
    control_dt_s = float(d["controller"]["dt_s"])
    error = planner_period_error(float(planner.dt_s), control_dt_s)  # a user's planner says its dt_s now
    if error:
        from sphere_track.schema.errors import ConfigError

        raise ConfigError(error)
    controllers = make_bottom_controllers(robot, d["controller"])
    seed = d["seed"]
    backend = make_backend(d["backend"], robot, terrain=d["terrain"], seed=seed)  # a user's _target_ too
    if d["initial_pose"] is None:
        start = trajectory.x_ref(0.0)
        initial_pose = np.array([start[0], start[1], 0.0])  # at the reference's start, heading 0 (paper figures)
    else:
        initial_pose = np.asarray(d["initial_pose"], dtype=float)
    labels = {g: d[g]["name"] for g in ("planner", "terrain", "trajectory", "uncertainty")}
    labels["seed"] = seed
    return Components(
        robot=robot,
        trajectory=trajectory,
        planner=planner,
        controllers=controllers,
        du_module=du_module,
        backend=backend,
        metric_params=metrics.MetricParams.from_config(d["metrics"]),
        control_dt_s=control_dt_s,
        initial_pose=initial_pose,
        labels=labels,
        terrain_cfg=d["terrain"],
        realtime=bool(d["realtime"]),
    )


def open_log(cfg: Mapping, path: Path | None, epoch_ns: int | None = None):
    """The run's log: run.mcap at ``path`` (None: no file) and, with ``live: true``, the live
    Foxglove WebSocket sink on loopback port ``live_port``, both fed by the one writer. None when
    neither is wanted. Raises ``sphere_track.log.live.LiveError`` if the port cannot be served."""
    sinks = []
    if cfg.get("live", False):
        from sphere_track.log.live import LiveSink

        sinks.append(LiveSink(port=int(cfg.get("live_port", 8765))))
    if path is None and not sinks:
        return None  # before the writer's import: a run without a log never imports MCAP, zstd, orjson (~25 ms)
    from sphere_track.log import RunLogWriter

    return RunLogWriter(path, epoch_ns=epoch_ns, sinks=sinks)


class _NullLog:
    """Stands in for the MCAP writer when logging is off."""

    def __getattr__(self, name):
        return lambda *args, **kwargs: None


SCENE_PERIOD_STEPS = 10  # planner steps between re-sends of the shapes (1 s): a late live viewer gets them


class _Scene:
    """The robot's shapes (frame-locked to the joint frames) and the ground's regions and tiles,
    built once per run; the writer encodes each once and re-stamps it at every re-send."""

    def __init__(self, c: Components, path_xy: np.ndarray) -> None:
        from sphere_track.log import scene

        zero = {"sec": 0, "nsec": 0}
        self.robot = scene.robot_entities(zero, c.robot.R, c.robot.pendulum_com_offset)
        extent = scene.ground_extent(path_xy[:, 0], path_xy[:, 1])
        self.ground = scene.terrain_entities(zero, c.terrain_cfg, extent)

    def log(self, log, t: float) -> None:
        from sphere_track.log import TOPIC_ROBOT_SCENE, TOPIC_TERRAIN_SCENE

        log.scene(TOPIC_ROBOT_SCENE, t, self.robot)
        log.scene(TOPIC_TERRAIN_SCENE, t, self.ground)


def _log_sample(log, table, obs: Observation, ref: np.ndarray, tau: np.ndarray, last_region: str | None) -> None:
    """One control tick: six topics from one buffered row of ``table``
    (``sphere_track.log.loop_topics.tick_table``)."""
    if obs.region != last_region:  # region changes matter (varied terrain); log only the changes
        log.scalars("/terrain/region", obs.t_s, {"region": obs.region})
    log.row(table, obs.t_s, obs.x, ref, obs.q, obs.qdot, tau, obs.u[:1])


def _log_plan(log, table, obs: Observation, out: PlannerOutput, du_true: np.ndarray, step_ms: float) -> None:
    """One planner step: four topics from one buffered row of ``table`` (``loop_topics.plan_table``)."""
    s = out.solver
    log.row(table, obs.t_s, out.command, out.du_hat, out.Gamma, out.zeta_bar, du_true,
            (s.success, s.iterations, s.solve_ms, step_ms, s.clf_slack, out.fallback),
            texts=(s.status,), arrays=(out.prediction,))


def _pace(wall0: float, t_s: float) -> None:
    """Sleep until the wall clock has caught up with simulated time (``realtime: true``); a loop
    that is behind does not sleep (it never runs faster than real time, and never waits twice)."""
    ahead = t_s - (time.perf_counter() - wall0)
    if ahead > 0:
        time.sleep(ahead)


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
        "planner_ms_p50": metrics.percentile(step_ms, 50),
        "planner_ms_p95": metrics.percentile(step_ms, 95),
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
        self.shapes: _Scene | None = None
        self.wall0 = time.perf_counter()  # realtime pacing counts from reset()
        self._tables = None  # (tick, plan) row layouts of the log, looked up once per run
        self._refs: dict[float, np.ndarray] = {}  # x_ref by tick time (_tick_references)
        if not isinstance(self.log, _NullLog):
            from sphere_track.log.loop_topics import plan_table, tick_table

            self._tables = (tick_table(c.robot.R), plan_table())

    @property
    def done(self) -> bool:
        """The trajectory's end is reached (n_plan planner periods applied)."""
        return self.k >= self.n_plan

    def _tick_references(self) -> dict[float, np.ndarray]:
        """x_ref at every control tick a simulated run will meet, by its time: one vectorised
        evaluation instead of one scalar call per tick (``Trajectory.x_ref_ticks``: the scalar
        call's arithmetic elementwise, so each row is its bits). The times are accumulated as
        the plant accumulates its clock (t + dt per interval); a time not found (a robot's clock)
        is evaluated as before, and so is every tick of a trajectory without ``x_ref_ticks`` (a
        user's own)."""
        ticks = getattr(self.c.trajectory, "x_ref_ticks", None)
        if ticks is None:
            return {}
        dt, t, times = float(self.c.control_dt_s), 0.0, []
        for _ in range(self.n_plan * self.n_sub + 1):
            times.append(t)
            t = t + dt
        return dict(zip(times, ticks(np.array(times))))

    def reset(self) -> Observation:
        """Fresh records, the reference path logged, the backend at the initial pose."""
        self.records = Records()
        self.k = 0
        self._refs = self._tick_references()
        path = self.c.trajectory.x_ref(np.arange(0.0, self.c.trajectory.t_end, 0.1))
        if not isinstance(self.log, _NullLog):
            from sphere_track.log.loop_topics import path_table

            self.log.row(path_table(), 0.0, arrays=(path,))  # /reference/path, once
        self.shapes = None if isinstance(self.log, _NullLog) else _Scene(self.c, path)
        self.obs = self.c.backend.reset(self.c.initial_pose)
        self.wall0 = time.perf_counter()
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
        if self.k % SCENE_PERIOD_STEPS == 0 and self.shapes is not None:
            self.shapes.log(log, obs.t_s)
        tables = self._tables
        if tables is not None:
            _log_plan(log, tables[1], obs, out, du_true, step_ms)
        # looked up once per period, not once per tick (attribute lookups are a fair share of a tick)
        refs, torque, apply, sample, dt_s = self._refs, c.controllers.torque, c.backend.apply, rec.sample, c.control_dt_s
        tick_table = tables[0] if tables is not None else None
        for _ in range(self.n_sub):                         # HSMC + HTSMC, 50 Hz
            tau = torque(obs.q, obs.qdot, command)
            ref = refs.get(obs.t_s)
            if ref is None:
                ref = c.trajectory.x_ref(obs.t_s)
            if tick_table is not None:
                _log_sample(log, tick_table, obs, ref, tau, rec.region[-1] if rec.region else None)
            sample(obs, ref, tau, out, du_true)
            obs = apply(tau, dt_s)                          # plant (or robot) over 20 ms
            if c.realtime:
                _pace(self.wall0, obs.t_s)
        link = c.backend.stats()
        if link:
            log.scalars("/link/stats", obs.t_s, link)
        log.sync()  # a live viewer gets this period's rows now; a paced run encodes them in small batches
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
        exc.result = _result(c, loop, wall0, False)
        raise
    finally:
        _close_backend(c, loop, wall0)
    return _result(c, loop, wall0, True)


def _result(c: Components, loop: "ClosedLoop", wall0: float, complete: bool) -> RunResult:
    """The run so far: its indicators over the records, and the records."""
    return RunResult(summarize(c, loop.records, time.perf_counter() - wall0, complete), loop.records)


def _close_backend(c: Components, loop: "ClosedLoop", wall0: float) -> None:
    """Close the backend (a robot link sends its STOP burst here), then log its final link stats:
    the per-step rows end before the close, so the STOPs it sent, and a loss that ended the run,
    would be in no row.  A second Ctrl-C during the close (it finishes its STOP burst first) still
    carries the partial result, so metrics.json is written, as for the first."""
    try:
        c.backend.close()
    except KeyboardInterrupt as again:
        again.result = _result(c, loop, wall0, loop.done)
        raise
    finally:
        link = c.backend.stats()
        if link and loop.obs is not None:
            loop.log.scalars("/link/stats", loop.obs.t_s, link)


def write_metrics(path: Path, result_metrics: dict) -> None:
    """metrics.json with JSON null for None; written atomically so a reader never sees half a file."""
    import json

    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result_metrics, indent=2) + "\n")
    tmp.replace(path)
