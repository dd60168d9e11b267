"""What exact reward-proportional sampling would collect on a task (the ceiling for reading the valid distinctive count).

A GFlowNet samples whole trajectories with probability proportional to R(tau) times their
probability under the uniform policy (the flows integrate over uniform actions), so its mean
collected return is E_u[R^2] / E_u[R] and its share of valid episodes (return >= the task's
`valid_return`) is E_u[R 1{R >= v}] / E_u[R], E_u over uniform-action episodes. This draws
EPISODES uniform-action episodes in the simulator (no ROS) and prints both, beside the uniform
policy's own figures, so a method's collected return (`rounds.csv` `sample_return_mean`) and
valid share can be read against the ceiling of what the method is meant to do.

    .venv/bin/python benches/proportional_target.py predator-prey-sparse --agents 3 --episodes 4096
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "sim_bridge"))
from macfn_bridge.envs import make_env, task_names  # noqa: E402


def uniform_returns(task: str, agents: int | None, episodes: int, seed: int) -> tuple[np.ndarray, float | None]:
    env = make_env(task, agents)
    spec = env.spec
    rng = np.random.default_rng(seed)
    returns = np.empty(episodes)
    for e in range(episodes):
        env.reset(seed=seed + e)
        ret, done = 0.0, False
        while not done:
            step = env.step([rng.uniform(spec.action_low[i], spec.action_high[i]) for i in range(spec.n_agents)])
            ret += step.reward
            done = step.done
        returns[e] = ret
    return returns, spec.diversity.valid_return if spec.diversity else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("task", choices=task_names())
    ap.add_argument("--agents", type=int, default=None, help="number of agents (default: the task's)")
    ap.add_argument("--episodes", type=int, default=4096, help="uniform-action episodes (default 4096)")
    ap.add_argument("--seed", type=int, default=100000, help="first episode seed; the actions' generator too (default 100000)")
    a = ap.parse_args()
    if a.episodes < 2:
        ap.error("--episodes must be at least 2")
    r, valid = uniform_returns(a.task, a.agents, a.episodes, a.seed)
    if not np.all(np.isfinite(r)) or r.min() < 0 or r.sum() <= 0:
        sys.exit(f"{a.task}: returns must be finite and non-negative with a positive sum (min {r.min()}, sum {r.sum()})")
    w = r / r.sum()
    print(f"{a.task}, {a.episodes} uniform-action episodes (seeds {a.seed}..{a.seed + a.episodes - 1})")
    print(f"  uniform policy:        mean return {r.mean():.3f} (sd {r.std():.3f}, sd of log R {np.log(np.maximum(r, 1e-12)).std():.2f})")
    print(f"  reward-proportional:   mean return {(w * r).sum():.3f}")
    if valid is not None:
        print(f"  valid share (return >= {valid}): uniform {(r >= valid).mean():.3f}, reward-proportional {(w * (r >= valid)).sum():.3f}")
    else:
        print("  the task has no validity rule (every episode is valid)")


if __name__ == "__main__":
    main()
