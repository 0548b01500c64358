"""Drive SphereTrack-v0 with a random policy, then with the config's planner (MPC) as the policy.

    python scripts/gym_example.py                       # MPC, flat floor, sine, 10 s
    python scripts/gym_example.py terrain=grass seed=3  # any `sphere-track run` override
    python scripts/gym_example.py planner=vanmpc        # another planner as the policy
    python scripts/gym_example.py --log-dir runs/gym    # one Foxglove-ready run dir per episode

The planner's episode gives the same d_m as `sphere-track run planner=mpc terrain=flat
trajectory.t_end=10` with the same overrides.
"""

from __future__ import annotations

import argparse
import sys

import gymnasium

import sphere_track.gym  # noqa: F401  (registers SphereTrack-v0)
from sphere_track.gym import PlannerPolicy
from sphere_track.schema import ConfigError


def episode(env: gymnasium.Env, policy, seed: int) -> tuple[float, int, dict]:
    """Undiscounted return, steps, and the episode's metrics (info["metrics"] of the last step)."""
    obs, info = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(obs, info)
    total, steps = 0.0, 0
    while True:
        # a planner's whole output, where the policy has one: its Δû and predictions are logged as in a run
        action = policy.output(obs, info) if hasattr(policy, "output") else policy(obs, info)
        obs, reward, terminated, truncated, info = env.step(action)
        total, steps = total + reward, steps + 1
        if terminated or truncated:
            return total, steps, info["metrics"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("overrides", nargs="*", help="Hydra overrides, as for `sphere-track run`")
    ap.add_argument("--seed", type=int, default=None,
                    help="the episodes' seed (the terrain disturbance; default: the config's `seed`)")
    ap.add_argument("--log-dir", default=None, help="write each episode's run.mcap and metrics.json here")
    args = ap.parse_args()
    overrides = ["planner=mpc", "terrain=flat", "trajectory.t_end=10", *args.overrides]  # the user's win
    try:
        env = gymnasium.make("SphereTrack-v0", overrides=overrides, log_dir=args.log_dir,
                             policy_name="random")
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    # both episodes at the seed of the overrides (`seed=3`), as `sphere-track run` would run them
    seed = int(env.unwrapped.config["seed"]) if args.seed is None else args.seed
    try:
        space = env.action_space
        space.seed(seed)
        ret, n, m = episode(env, lambda obs, info: space.sample(), seed)
        print(f"{'random policy:':14} return {ret:9.3f}   d_m {m['d_m']:.4f} m   (-return / steps = {-ret / n:.4f})")

        name = env.unwrapped.config["planner"]["name"]
        env.unwrapped.policy_name = f"{name}-policy"  # labels the next episode's log
        ret, n, m = episode(env, PlannerPolicy(env.unwrapped.planner), seed)
        print(f"{name + ' policy:':14} return {ret:9.3f}   d_m {m['d_m']:.4f} m   (-return / steps = {-ret / n:.4f})")
    finally:
        env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
