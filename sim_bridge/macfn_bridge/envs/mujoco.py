"""Multi-Agent MuJoCo tasks on gymnasium-robotics (`mamujoco_v1`, mujoco physics): the
partition into agents, the local observations, the global state `env.state()`, the
physics and the resets (from the seed) are MaMuJoCo's; the sparse reward is ours.

Every agent has one actuator, action Box(-1, 1, (1,)). An episode has 50 steps; the
hopper also ends early when MuJoCo's Hopper becomes unhealthy (falls), so its `end`
event may have steps < 50. MaMuJoCo's dense reward is discarded. Observations are
MaMuJoCo's local observation followed by t/50; the state is `env.state()`, followed for
the swimmer and the hopper by dx = x_t - x_0 (the root's x, which `env.state()` omits),
then t/50. At the last step (50, or the hopper's fall):

    reacher:          R = 1 / ((d / 0.1)^0.6 + 0.5)     d = |fingertip - target| in the plane (m)
    swimmer, hopper:  R = 2 / (1 + exp(-dx / L))        L = 0.2 m (swimmer), 0.1 m (hopper)
    *-sparse-exp:     R = exp(dx / S)                   S = 0.178 m (swimmer), 0.054 m (hopper)

The first two in (0, 2]: the reacher's as the point robots' (distance in units of 0.1 m, its
link length), the others a logistic of the distance travelled to the right (1 for no
progress). The logistic is nearly linear over what uniform actions reach, so a
reward-proportional sampler of it travels hardly farther than uniform actions do; the `-exp`
forms grow with the distance without a cap (log R linear in dx), S the sd of dx over 2,048
uniform-action episodes, and move that sampler one S farther (BENCHMARKS.md, "Tasks that
measure").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from macfn_bridge.envs.base import StepResult, TaskSpec, Vec

EPISODE_LEN = 50


@dataclass(frozen=True)
class MujocoTask:
    scenario: str
    agent_conf: str
    n_agents: int
    reward: str  # "reach", "forward" (the logistic) or "forward-exp"
    scale: float  # metres: the reacher's distance unit, the logistic's width, the exponential's scale


MUJOCO_TASKS = {
    "reacher-2x1-sparse": MujocoTask("Reacher", "2x1", 2, "reach", 0.1),
    "swimmer-2x1-sparse": MujocoTask("Swimmer", "2x1", 2, "forward", 0.2),
    "hopper-3x1-sparse": MujocoTask("Hopper", "3x1", 3, "forward", 0.1),
    "swimmer-2x1-sparse-exp": MujocoTask("Swimmer", "2x1", 2, "forward-exp", 0.178),
    "hopper-3x1-sparse-exp": MujocoTask("Hopper", "3x1", 3, "forward-exp", 0.054),
}


def reach_reward(d: float, unit: float = 0.1) -> float:
    """1 / ((d / unit)^0.6 + 0.5): 2 on the target."""
    return float(1.0 / ((d / unit) ** 0.6 + 0.5))


def forward_reward(dx: float, width: float) -> float:
    """2 / (1 + exp(-dx / width)): 1 for dx = 0, towards 2 far to the right."""
    return 2.0 / (1.0 + math.exp(-dx / width))


def forward_exp_reward(dx: float, scale: float) -> float:
    """exp(dx / scale): 1 for dx = 0, growing without a cap to the right (finite: the exponent is
    limited to 700, a distance no robot here travels in 50 steps)."""
    return math.exp(min(dx / scale, 700.0))


class MujocoSparse:
    def __init__(self, task: str, n_agents: int | None = None):
        from gymnasium_robotics import mamujoco_v1

        try:
            self.cfg = MUJOCO_TASKS[task]
        except KeyError:
            raise ValueError(f"unknown MuJoCo task {task!r}; known: {', '.join(MUJOCO_TASKS)}") from None
        if n_agents is not None and n_agents != self.cfg.n_agents:
            raise ValueError(f"{task} has exactly {self.cfg.n_agents} agents, got {n_agents}")
        self.task, self.n = task, self.cfg.n_agents
        self.env: Any = mamujoco_v1.parallel_env(self.cfg.scenario, self.cfg.agent_conf)
        self.sim: Any = self.env.unwrapped.single_agent_env.unwrapped  # the gymnasium MuJoCo env
        self.names: list[str] = list(self.env.possible_agents)
        obs, _ = self.env.reset(seed=0)
        self.t, self.x0, self.terminated = 0, 0.0, False
        boxes = [self.env.action_space(a) for a in self.names]
        dims = [int(obs[a].shape[0]) + 1 for a in self.names]
        base = int(np.asarray(self.env.state()).shape[0])
        state_labels = [f"s{k}" for k in range(base)] + (["dx"] if self.cfg.reward.startswith("forward") else []) + ["t"]
        self._spec = TaskSpec(
            task=task,
            n_agents=self.n,
            obs_dims=dims,
            action_dims=[int(b.shape[0]) for b in boxes],
            action_low=[[float(x) for x in b.low] for b in boxes],
            action_high=[[float(x) for x in b.high] for b in boxes],
            state_dim=len(state_labels),
            episode_len=EPISODE_LEN,
            obs_labels=[[f"o{k}" for k in range(d - 1)] + ["t"] for d in dims],
            action_labels=[[f"u{i}"] for i in range(self.n)],
            state_labels=state_labels,
        )

    @property
    def spec(self) -> TaskSpec:
        return self._spec

    def _obs(self, obs: dict[str, Any]) -> list[Vec]:
        tau = self.t / EPISODE_LEN
        return [np.append(np.asarray(obs[a], dtype=np.float64), tau) for a in self.names]

    def x(self) -> float:
        """The root's x position (qpos[0]: the slider of the swimmer's and hopper's root)."""
        return float(self.sim.data.qpos[0])

    def fingertip_distance(self) -> float:
        d = self.sim.get_body_com("fingertip") - self.sim.get_body_com("target")
        return float(np.hypot(d[0], d[1]))

    def reset(self, seed: int) -> list[Vec]:
        obs, _ = self.env.reset(seed=seed)
        self.t, self.x0, self.terminated = 0, self.x(), False
        return self._obs(obs)

    def step(self, actions: list[Vec]) -> StepResult:
        if self.t >= EPISODE_LEN or self.terminated:
            raise RuntimeError(f"{self.task}: step after the end of the episode")
        if len(actions) != self.n:
            raise ValueError(f"{self.task}: {len(actions)} actions for {self.n} agents")
        obs, _, term, _, _ = self.env.step({a: np.asarray(x, dtype=np.float64) for a, x in zip(self.names, actions)})
        self.t += 1
        self.terminated = bool(any(term.values()))  # the hopper fell (reacher, swimmer: never)
        done = self.terminated or self.t == EPISODE_LEN
        return StepResult(self._obs(obs), self.reward() if done else 0.0, done)

    def reward(self) -> float:
        if self.cfg.reward == "reach":
            return reach_reward(self.fingertip_distance(), self.cfg.scale)
        if self.cfg.reward == "forward-exp":
            return forward_exp_reward(self.x() - self.x0, self.cfg.scale)
        return forward_reward(self.x() - self.x0, self.cfg.scale)

    def state(self) -> Vec:
        s = np.asarray(self.env.state(), dtype=np.float64)
        extra = [self.x() - self.x0] if self.cfg.reward.startswith("forward") else []
        return np.concatenate([s, extra, [self.t / EPISODE_LEN]])
