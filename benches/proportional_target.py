"""What exact reward-proportional sampling would collect on a task: whether the task can measure
a GFlowNet at all, decided from uniform-action episodes alone, before any method runs.

A GFlowNet samples whole trajectories with probability proportional to R(tau) times their
probability under the uniform policy (the flows integrate over uniform actions), so its mean
collected return is E_u[R^2] / E_u[R]; trained on R^beta it is E_u[R^(beta+1)] / E_u[R^beta];
its share of valid episodes (return >= the task's `valid_return`) is E_u[R^beta 1{R >= v}] /
E_u[R^beta], E_u over uniform-action episodes. This draws EPISODES uniform-action episodes in
the simulator (no ROS) and prints, per task, the uniform policy's mean return, the R^beta
samplers' (beta = 1, 2, 4, 10), the best return found, and the valid shares, each mean with a
95 % bootstrap interval over the episodes (1000 resamples). A task where the samplers return
about what uniform does gives a reward-proportional method nothing to show. For the forward
tasks (swimmer, hopper) it also prints the distance travelled to the right (dx) that each
sampler would reach under the task's reward and under two unbounded forms of it (growing with
dx without a cap), measured on the same episodes.

    .venv/bin/python benches/proportional_target.py predator-prey-sparse --agents 3 --episodes 4096
    .venv/bin/python benches/proportional_target.py --all --episodes 2048     # the paper's six tasks, a table
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "sim_bridge"))
from macfn_bridge.envs import make_env, task_names  # noqa: E402

PAPER_TASKS = ["robot-navigation-sparse", "food-collection-sparse", "predator-prey-sparse", "reacher-2x1-sparse", "swimmer-2x1-sparse", "hopper-3x1-sparse"]
BETAS = [1.0, 2.0, 4.0, 10.0]
RESAMPLES = 1000


def uniform_episodes(task: str, agents: int | None, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray | None, float | None]:
    """Returns, the distance travelled to the right (forward tasks; else None), the valid return."""
    env = make_env(task, agents)
    spec = env.spec
    rng = np.random.default_rng(seed)
    forward = hasattr(env, "x") and str(getattr(getattr(env, "cfg", None), "reward", "")).startswith("forward")
    returns, dx = np.empty(episodes), np.empty(episodes)
    for e in range(episodes):
        env.reset(seed=seed + e)
        ret, done = 0.0, False
        while not done:
            step = env.step([rng.uniform(spec.action_low[i], spec.action_high[i]) for i in range(spec.n_agents)])
            ret += step.reward
            done = step.done
        returns[e] = ret
        if forward:
            dx[e] = env.x() - env.x0  # type: ignore[attr-defined]
    return returns, (dx if forward else None), spec.diversity.valid_return if spec.diversity else None


def tilted(weights: np.ndarray, values: np.ndarray) -> float:
    """E_u[w v] / E_u[w]: the mean of `values` under the sampler that weights episodes by `weights`."""
    return float((weights * values).sum() / weights.sum())


def interval(stat: Callable[[np.ndarray], float], n: int, rng: np.random.Generator) -> tuple[float, float]:
    """95 % bootstrap interval of stat(index sample) over the n episodes."""
    draws = [stat(rng.integers(0, n, n)) for _ in range(RESAMPLES)]
    lo, hi = np.percentile(draws, [2.5, 97.5])
    return float(lo), float(hi)


def shown(stat: Callable[[np.ndarray], float], n: int, rng: np.random.Generator) -> str:
    lo, hi = interval(stat, n, rng)
    return f"{stat(np.arange(n)):.3f} [{lo:.3f}, {hi:.3f}]"


def measure(task: str, agents: int | None, episodes: int, seed: int) -> dict[str, str]:
    r, dx, valid = uniform_episodes(task, agents, episodes, seed)
    if not np.all(np.isfinite(r)) or r.min() < 0 or r.sum() <= 0:
        sys.exit(f"{task}: returns must be finite and non-negative with a positive sum (min {r.min()}, sum {r.sum()})")
    rng = np.random.default_rng(seed + 1)
    n = len(r)
    row = {"task": task, "uniform": shown(lambda i: float(r[i].mean()), n, rng)}
    for b in BETAS:
        row[f"R^{b:g}"] = shown(lambda i, b=b: tilted(r[i] ** b, r[i]), n, rng)
    row["best"] = f"{r.max():.3f}"
    if valid is not None:
        ok = (r >= valid).astype(float)
        row["valid share uniform"] = shown(lambda i: float(ok[i].mean()), n, rng)
        row["valid share R^1"] = shown(lambda i: tilted(r[i], ok[i]), n, rng)
    if dx is not None:
        width = float(dx.std())
        row["dx uniform"] = shown(lambda i: float(dx[i].mean()), n, rng)
        row["dx R^1 (task's)"] = shown(lambda i: tilted(r[i], dx[i]), n, rng)
        row["dx R^10 (task's)"] = shown(lambda i: tilted(r[i] ** 10, dx[i]), n, rng)
        # Unbounded forms, scaled by the uniform episodes' spread of dx (sd = `width`):
        lin = 1.0 + np.maximum(dx, 0.0) / width
        row[f"dx R^1, R = 1 + max(dx, 0) / {width:.3f}"] = shown(lambda i: tilted(lin[i], dx[i]), n, rng)
        ex = np.exp((dx - dx.max()) / width)  # exp(dx / sd), shifted for range (a constant factor)
        row[f"dx R^1, R = exp(dx / {width:.3f})"] = shown(lambda i: tilted(ex[i], dx[i]), n, rng)
        row["dx best"] = f"{dx.max():.3f}"
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("task", nargs="?", choices=task_names(), help="one task (or --all)")
    ap.add_argument("--all", action="store_true", help="the paper's six tasks at their default N, one markdown row each")
    ap.add_argument("--agents", type=int, default=None, help="number of agents (default: the task's)")
    ap.add_argument("--episodes", type=int, default=4096, help="uniform-action episodes per task (default 4096)")
    ap.add_argument("--seed", type=int, default=100000, help="first episode seed; the actions' generator too (default 100000)")
    a = ap.parse_args()
    if a.episodes < 2:
        ap.error("--episodes must be at least 2")
    if a.all == (a.task is not None):
        ap.error("give one task or --all")
    tasks = PAPER_TASKS if a.all else [a.task]
    print(f"# {a.episodes} uniform-action episodes per task (seeds {a.seed}..{a.seed + a.episodes - 1}); mean [95 % bootstrap interval]")
    rows = [measure(t, None if a.all else a.agents, a.episodes, a.seed) for t in tasks]
    keys = ["task", "uniform", *[f"R^{b:g}" for b in BETAS], "best"]
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for row in rows:
        print("| " + " | ".join(row[k] for k in keys) + " |")
    for row in rows:
        extra = [(k, v) for k, v in row.items() if k not in keys]
        if extra:
            print(f"\n{row['task']}: " + "; ".join(f"{k} {v}" for k, v in extra))


if __name__ == "__main__":
    main()
