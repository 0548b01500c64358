"""``SphereTrackEnv``: one run of the closed loop (Fig. 6) with the instruction planner replaced by
the agent.

**Action** ``[v_d, q_rd]`` (m/s, rad), float64, once per planner period (0.1 s, 10 Hz): the
planner's command. The Box is the planner config's input box ``[u_min, u_max]`` (16d, shared by
every planner: ``[0, -0.35]`` to ``[0.697, 0.35]``, conf/planner/shared/mpc.yaml), the range a
policy should command; a planner config without a box (a ``_target_`` planner, e.g.
``pure_pursuit``) gets that shared box.
The environment does not clip: AN-MPC and VAN-MPC bound the *effective* input u − Δû, so their
commands leave the box by their estimate, and ``sphere-track run`` passes them on as they are;
the bottom controllers' torque limits and HTSMC's reachable lean bound what the plant gets.
Wrap the environment in ``gymnasium.wrappers.ClipAction`` to clip a learner's actions; a
non-finite action is a ValueError. The artificial Δu of the ``uncertainty`` config (Fig. 12) is
applied to the action, then HSMC and HTSMC turn it into torques at 50 Hz for ``n_sub = 5`` plant
intervals of 20 ms, exactly as in ``sphere-track run`` (the same
:class:`sphere_track.experiment.ClosedLoop`).

**Observation**, float64, ``13 + 5·W`` values (``W = reference_window``, default 16 — the
MPC's N + 1 = 16 reference poses over its 1.5 s horizon), at the planner tick t_k = 0.1 k:

=================  ==========================================================================
index              content
=================  ==========================================================================
0:3                pose x = [X, Y, φ] (m, m, rad; φ continuous, not wrapped)
3:5                measured inputs u = [v, q_r] (m/s, rad; v = R θ̇)
5:9                joints q = [θ, α, q_r, β] (rad)
9:13               joint rates q̇ (rad/s)
13:13+3W           reference poses x_ref(t_k + j·0.1 s), j = 0..W−1, as [X_0, Y_0, φ_0, X_1, …]
13+3W:13+5W        reference inputs u_ref(t_k + j·0.1 s) = [v_ref, q_ref], j = 0..W−1
=================  ==========================================================================

Past the trajectory's end the reference holds its last pose with zero reference speed (as the
planners see it). :class:`ObsLayout` gives these slices by name.

**Reward** of step k: minus the mean tracking distance d = ‖(X, Y) − (X_ref, Y_ref)‖ (m) over the
step's five 50 Hz samples, t_k + 0.02 j, j = 0..4 — the very samples the paper's d_m averages
(``metrics.json``), so the undiscounted return of an episode is exactly ``−n_steps · d_m``
(the sample at t_k does not depend on the action; it belongs to the step that starts there).

**Episode**: ``n_steps = ceil(t_end / 0.1 s)`` steps (30 for ``trajectory.t_end=3``); the last one
returns ``truncated=True`` (a time limit) and ``info["metrics"]``, the run's ``metrics.json``
content (the eight indicators). A policy's action is a command and nothing else, so the
indicators of an estimate Δû (e_rmsv, e_rmsq, t_re, e_rmser) are None. ``step`` also takes a
planner's whole :class:`~sphere_track.interfaces.PlannerOutput` (``PlannerPolicy.output``): its
command is the action, and its Δû, Γ, prediction and solver stats are recorded as a run records
them, so an adaptive planner's episode has every indicator of ``sphere-track run``.
``terminated`` is always False.

**Seeding**: the seed of an episode is the config's ``seed`` (the terrain's disturbance, the
only stochastic element of a run). ``reset(seed=s)`` uses s; a reset without a seed uses the
config's ``seed`` on the first episode and then seeds drawn from the environment's
``np_random`` (so a seeded first reset fixes every later episode). ``info["seed"]`` says which.
The initial state is the config's ``initial_pose`` at rest, the same for every seed.

**Config**: ``overrides`` are Hydra overrides of ``conf/`` (as on the command line) and
``config_dirs`` a user's config dirs (``-cd``). A sweep experiment (packaged, or a user's in
``config_dirs``) is one of its runs:
``experiment=varied planner=mpc`` (its terrain, varied, applied), and a swept key left open
(``experiment=table2`` alone: which terrain, which planner?) is an error. A bad override or value
raises :class:`sphere_track.schema.ConfigError` (a ValueError) with the same one line as the CLI.
``progress`` and ``log_mcap`` are ignored: logging is ``log_dir``.

**Logging** (``log_dir``): each episode is a run dir ``log_dir/episode-NNNN/`` (the first number
not taken, so environments sharing the log dir never overwrite each other) with ``run.mcap``
(the same topics as a run's, Foxglove-ready) and ``metrics.json``; its config metadata names the
planner ``policy_name`` (never a packaged planner's name: ConfigError), so ``sphere-track report
log_dir`` never passes a policy off as the config's planner. An episode cut short (reset or
close before its end) is marked incomplete.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import gymnasium
import numpy as np
from gymnasium import spaces

from sphere_track.experiment import ClosedLoop, Components, build, summarize, write_metrics
from sphere_track.interfaces import Observation, PlannerOutput, SolverStats
from sphere_track.schema import ConfigError, check

ENV_ID = "SphereTrack-v0"
DEFAULT_WINDOW = 16  # the MPC's N + 1 reference poses (conf/planner/shared/mpc.yaml horizon 15)
_N_STATE = 13


@dataclass(frozen=True)
class ObsLayout:
    """Slices of the observation vector (see the module docstring)."""

    window: int

    pose = slice(0, 3)
    u = slice(3, 5)
    q = slice(5, 9)
    qdot = slice(9, 13)

    @property
    def size(self) -> int:
        return _N_STATE + 5 * self.window

    @property
    def ref_poses(self) -> slice:
        return slice(_N_STATE, _N_STATE + 3 * self.window)

    @property
    def ref_inputs(self) -> slice:
        return slice(_N_STATE + 3 * self.window, self.size)


def observation_of(obs: np.ndarray, info: dict) -> Observation:
    """The loop's :class:`~sphere_track.interfaces.Observation` behind an observation vector and
    its info (what a sphere_track planner takes); exact, as the vector is float64."""
    L = ObsLayout
    obs = np.asarray(obs, dtype=float)
    return Observation(t_s=float(info["t_s"]), x=obs[L.pose].copy(), q=obs[L.q].copy(),
                       qdot=obs[L.qdot].copy(), u=obs[L.u].copy(), region=str(info["region"]))


def compose_config(overrides: Sequence[str] = (), config_dirs: Sequence[str | Path] = ()) -> dict:
    """The composed config of ``overrides`` as plain data, or ConfigError with one line."""
    from sphere_track.compose import HydraArgs, UserError, compose, to_plain

    if isinstance(overrides, str):
        raise ConfigError(f"overrides must be a list of strings such as ['terrain=grass'] (got {overrides!r})")
    dirs = [str(config_dirs)] if isinstance(config_dirs, (str, Path)) else [str(d) for d in config_dirs]
    for d in dirs:
        if not Path(d).is_dir():
            raise ConfigError(f"config dir {d}: no such directory")
    overrides = [str(o) for o in overrides]
    try:
        return to_plain(compose(overrides + _sweep_choices(overrides, dirs), HydraArgs(config_dirs=dirs)))
    except UserError as exc:
        raise ConfigError(str(exc)) from None


def _sweep_choices(overrides: list[str], config_dirs: Sequence[str] = ()) -> list[str]:
    """The overrides that make a sweep experiment (``experiment=varied``, or a user's in
    ``config_dirs``) one run: its
    ``hydra.sweeper.params`` choose its terrain and planners, and a compose applies none of them
    (``experiment=varied`` alone is the default terrain, grass). A parameter of one value is
    applied; one of several the overrides do not choose is a ConfigError."""
    from sphere_track.compose import experiment_sweep, sweep_jobs

    pairs = [o.split("=", 1) for o in overrides if "=" in o]
    chosen = {k.lstrip("+~"): v for k, v in pairs}
    name = chosen.get("experiment")
    if not name or name == "null":
        return []
    try:
        params = experiment_sweep(name, config_dirs)
    except OSError:  # no such experiment file: the compose names it
        return []
    one, several = [], []
    for key, values in params.items():
        if key in chosen:
            continue
        if len(sweep_jobs([f"{key}={values}"])) > 1:  # a,b or range(): Hydra's parser says
            several.append((key, values))
        else:
            one.append(f"{key}={values}")
    if several:
        listed = ", ".join(f"{k} ({v})" for k, v in several)
        example = " ".join(f"{k}={v.split(',')[0]}" for k, v in several)
        raise ConfigError(f"experiment={name} sweeps {listed}: an environment is one run of it, "
                          f"so choose one of each, e.g. {example}")
    return one


def action_box(planner_cfg: dict) -> tuple[list, list]:
    """[u_min, u_max] of the action Box: the planner config's input box, or, for a planner config
    without one (a ``_target_`` planner such as ``pure_pursuit``, whose keys are its own), the
    paper's planners' box (the packaged ``conf/planner/shared/mpc.yaml``)."""
    if "u_min" in planner_cfg and "u_max" in planner_cfg:
        return list(planner_cfg["u_min"]), list(planner_cfg["u_max"])
    from importlib.resources import files

    from omegaconf import OmegaConf

    shared = OmegaConf.create((files("sphere_track.conf") / "planner" / "shared" / "mpc.yaml").read_text())
    return list(shared["u_min"]), list(shared["u_max"])


class SphereTrackEnv(gymnasium.Env):
    """The tracking task of ``sphere-track run`` with the agent as its 10 Hz planner."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        overrides: Sequence[str] = (),
        config_dirs: Sequence[str | Path] = (),
        reference_window: int = DEFAULT_WINDOW,
        log_dir: str | Path | None = None,
        policy_name: str = "gym",
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r}: SphereTrack-v0 has no renderer (log to MCAP and open Foxglove)")
        if isinstance(reference_window, bool) or not isinstance(reference_window, (int, np.integer)) \
                or reference_window < 1:
            raise ValueError(f"reference_window must be a whole number >= 1 (got {reference_window!r})")
        self.config = compose_config(overrides, config_dirs)
        checked = check(self.config)  # ConfigError (one line) before anything is built
        self._checked = checked.model_dump(by_alias=True)  # a user's component keeps its `_target_` key
        self.components: Components = build(checked)
        u_min, u_max = action_box(self._checked["planner"])
        self.layout = ObsLayout(int(reference_window))
        self.action_space = spaces.Box(np.asarray(u_min, dtype=np.float64), np.asarray(u_max, dtype=np.float64),
                                       dtype=np.float64)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(self.layout.size,), dtype=np.float64)
        self.render_mode = None
        self.policy_name = str(policy_name)
        self.log_dir = None if log_dir is None else Path(log_dir)
        self._seed = int(self.config["seed"])
        self._set_labels(self._seed)
        self._loop: ClosedLoop | None = None
        self._writer = None
        self._episodes = 0
        self._next_dir = 0  # the next episode-NNNN of log_dir to try (_new_run_dir)
        self._wall0 = 0.0

    # -- the config's planner, for using it as a policy ------------------------------------

    @property
    def planner(self):
        """The config's planner (built once, like a run's): wrap it in
        :class:`sphere_track.gym.PlannerPolicy` to drive the environment with it."""
        return self.components.planner

    @property
    def planner_dt_s(self) -> float:
        return float(self.components.planner.dt_s)

    # -- gymnasium API -----------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._end_episode()
        if seed is not None:
            episode_seed = int(seed)
        elif self._episodes == 0:
            episode_seed = int(self.config["seed"])
        else:
            episode_seed = int(self.np_random.integers(0, 2**31 - 1))
        if episode_seed != self._seed:
            self._rebuild_backend(episode_seed)
        self._set_labels(episode_seed)  # policy_name may have changed between episodes
        writer = self._open_log(episode_seed) if self.log_dir is not None else None
        self._loop = ClosedLoop(self.components, log=writer)
        self._writer = writer
        self._episodes += 1
        self._wall0 = time.perf_counter()
        obs = self._loop.reset()
        return self._vector(obs), self._info(obs)

    def step(self, action):
        loop = self._loop
        if loop is None:
            raise RuntimeError("SphereTrack-v0: call reset() before step()")
        if loop.done:
            raise RuntimeError("SphereTrack-v0: the episode is over (truncated); call reset()")
        planned = action if isinstance(action, PlannerOutput) else None  # PlannerPolicy.output
        command = np.array(action if planned is None else planned.command, dtype=np.float64).reshape(2)  # a copy
        if not np.all(np.isfinite(command)):
            raise ValueError(f"SphereTrack-v0: the action must be finite (got {command.tolist()})")
        out = self._external(command, loop.obs) if planned is None else dataclasses.replace(planned, command=command)
        obs = loop.step(out)
        rec = loop.records
        pose = np.asarray(rec.pose[-loop.n_sub:])[:, :2]
        ref = np.asarray(rec.ref[-loop.n_sub:])[:, :2]
        reward = -float(np.mean(np.hypot(*(pose - ref).T)))
        truncated = loop.done
        info = self._info(obs)
        if truncated:
            info["metrics"] = self._finish(complete=True)
        return self._vector(obs), reward, False, truncated, info

    def close(self) -> None:
        self._end_episode()
        self.components.backend.close()
        super().close()

    # -- the episode's pieces ----------------------------------------------------------------

    def metrics(self) -> dict:
        """The current episode's metrics.json content (indicators over the samples so far)."""
        if self._loop is None:
            raise RuntimeError("SphereTrack-v0: no episode yet; call reset()")
        return summarize(self.components, self._loop.records, time.perf_counter() - self._wall0, self._loop.done)

    def _set_labels(self, seed: int) -> None:
        from sphere_track.targets import check_name

        name = str(self.policy_name)
        check_name({"name": name}, "planner", key="policy_name")  # the report tells planners apart by it alone
        labels = dict(self.components.labels, planner=name, seed=seed)
        self.components = dataclasses.replace(self.components, labels=labels)

    def _rebuild_backend(self, seed: int) -> None:
        """The backend of another seed: the terrain's disturbance is drawn from the seed when the
        backend is built (sphere_track.terrain.disturbance), so a new seed is a new backend."""
        from sphere_track.backends import make_backend

        self.components.backend.close()
        d = self._checked
        backend = make_backend(d["backend"], self.components.robot, terrain=d["terrain"], seed=seed)
        self.components = dataclasses.replace(self.components, backend=backend)
        self._seed = seed

    @staticmethod
    def _external(command: np.ndarray, obs: Observation) -> PlannerOutput:
        """A policy's command as the loop records a planner step: no prediction beyond the
        current pose, no Δu estimate, and no solver (so no solver failure is counted)."""
        return PlannerOutput(command=command, prediction=np.asarray(obs.x, dtype=float)[None, :].copy(),
                             solver=SolverStats(status="policy", success=True))

    def _vector(self, obs: Observation) -> np.ndarray:
        L, traj = self.layout, self.components.trajectory
        t = obs.t_s + self.planner_dt_s * np.arange(L.window)
        return np.concatenate([obs.x, obs.u, obs.q, obs.qdot, traj.x_ref(t).ravel(),
                               traj.u_ref(t).ravel()]).astype(np.float64)

    def _info(self, obs: Observation) -> dict:
        ref = self.components.trajectory.x_ref(float(obs.t_s))
        return {"t_s": float(obs.t_s), "k": int(self._loop.k), "seed": int(self._seed), "region": str(obs.region),
                "distance": float(np.hypot(*(obs.x[:2] - ref[:2])))}

    def _open_log(self, seed: int):
        from omegaconf import OmegaConf

        from sphere_track import __version__
        from sphere_track.log import RunLogWriter

        run_dir = self._new_run_dir()
        cfg = dict(self.config, seed=seed)
        cfg["planner"] = dict(cfg["planner"], name=self.policy_name)  # the rows are the policy's
        writer = RunLogWriter(run_dir / "run.mcap")
        writer.metadata("run", {"config": OmegaConf.to_yaml(OmegaConf.create(cfg)), "source": ENV_ID,
                                "episode": str(self._episodes), "version.sphere-track": __version__})
        return writer

    def _new_run_dir(self) -> Path:
        """The first free ``episode-NNNN`` of the log dir, claimed by creating it: the envs of a
        vector env, or another script run, that share the log dir never write into one run dir."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        while True:
            run_dir = self.log_dir / f"episode-{self._next_dir:04d}"
            self._next_dir += 1
            try:
                run_dir.mkdir()
                return run_dir
            except FileExistsError:
                continue

    def _finish(self, complete: bool) -> dict:
        """The episode's metrics; with logging on, written beside its run.mcap and the log closed."""
        m = summarize(self.components, self._loop.records, time.perf_counter() - self._wall0, complete)
        if self._writer is not None:
            write_metrics(self._writer.path.parent / "metrics.json", m)
            self._writer.close()
            self._writer = None
        return m

    def _end_episode(self) -> None:
        """Close the log of an episode left before its end (marked incomplete)."""
        if self._writer is not None and self._loop is not None:
            self._finish(complete=self._loop.done)
