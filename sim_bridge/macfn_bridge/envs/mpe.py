"""MPE tasks on mpe2 (PettingZoo's particle environments).

`food-collection-sparse`: simple_spread with N agents and N landmarks ("foods"),
continuous actions Box(0, 1, (5,)) per agent (no-op, +x, -x, +y, -y forces), 25 steps.
mpe2's dense per-step reward is discarded: the reward is 0 before the last step and at
step 25

    R = sum_j 1 / ((min_i |p_i - f_j|^2)^0.3 + 0.5)

over the foods f_j (our choice following the paper's words, the same shape as
robot-navigation-sparse). Observation of agent i: simple_spread's own observation
(own velocity, own position, foods relative, others relative, communication);
state: mpe2's `state()` (all observations concatenated). The seed sets the random layout.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from macfn_bridge.envs.base import StepResult, TaskSpec, Vec
from macfn_bridge.envs.point import terminal_reward

EPISODE_LEN = 25


class FoodCollectionSparse:
    def __init__(self, n_agents: int = 3):
        from mpe2 import simple_spread_v3

        if n_agents < 1:
            raise ValueError(f"food-collection-sparse: need at least one agent, got {n_agents}")
        self.n = n_agents
        self.env: Any = simple_spread_v3.parallel_env(N=n_agents, max_cycles=EPISODE_LEN, continuous_actions=True)
        obs, _ = self.env.reset(seed=0)
        self.names: list[str] = list(self.env.possible_agents)
        dims = [int(obs[a].shape[0]) for a in self.names]
        boxes = [self.env.action_space(a) for a in self.names]
        state_dim = int(np.asarray(self.env.state()).shape[0])
        self.t = 0
        self._spec = TaskSpec(
            task="food-collection-sparse",
            n_agents=n_agents,
            obs_dims=dims,
            action_dims=[int(b.shape[0]) for b in boxes],
            action_low=[[float(x) for x in b.low] for b in boxes],
            action_high=[[float(x) for x in b.high] for b in boxes],
            state_dim=state_dim,
            episode_len=EPISODE_LEN,
            obs_labels=[[f"o{k}" for k in range(d)] for d in dims],
            action_labels=[["noop", "+x", "-x", "+y", "-y"] for _ in range(n_agents)],
            state_labels=[f"s{k}" for k in range(state_dim)],
        )

    @property
    def spec(self) -> TaskSpec:
        return self._spec

    def reset(self, seed: int) -> list[Vec]:
        obs, _ = self.env.reset(seed=seed)
        self.t = 0
        return [np.asarray(obs[a], dtype=np.float64) for a in self.names]

    def step(self, actions: list[Vec]) -> StepResult:
        if self.t >= EPISODE_LEN:
            raise RuntimeError("food-collection-sparse: step after the end of the episode")
        world = self.env.unwrapped.world
        obs, _, _, _, _ = self.env.step({a: np.asarray(x, dtype=np.float32) for a, x in zip(self.names, actions)})
        self.t += 1
        done = self.t == EPISODE_LEN
        reward = 0.0
        if done:
            pos = np.array([a.state.p_pos for a in world.agents])
            foods = np.array([lm.state.p_pos for lm in world.landmarks])
            reward = terminal_reward(pos, foods)
        return StepResult([np.asarray(obs[a], dtype=np.float64) for a in self.names], reward, done)

    def state(self) -> Vec:
        return np.asarray(self.env.state(), dtype=np.float64)
