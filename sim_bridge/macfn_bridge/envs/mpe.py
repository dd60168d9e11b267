"""MPE tasks on mpe2 (PettingZoo's particle environments): the physics, layouts and
action semantics are mpe2's; observations, state and the sparse reward are ours.

Common: continuous actions Box(0, 1, (5,)) per agent, mpe2's (no-op, -x, +x, -y, +y)
forces (mpe2 sets u = (a[2] - a[1], a[4] - a[3]) * accel); 25 steps, no early end;
mpe2's dense per-step reward is discarded. Every observation and the state end with
t/25 (t = steps taken), so the terminal observation differs from earlier ones.

`food-collection-sparse` (simple_spread core, N agents, N foods). Agent i sees its own
velocity and position, and a slot (visible, dx, dy) per food j (slot j) and per other
agent k (ascending k, skipping i): visible = 1 and (dx, dy) = entity - self when
|entity - self| <= `view_radius` (default 1.0), else (0, 0, 0). At step 25

    R = sum_j 1 / ((min_i |p_i - f_j| / 0.3)^2 + 0.5)          (each food at most 2)

`predator-prey-sparse` (simple_tag core, N predators, 1 prey, 2 landmarks of radius 0.2).
The prey is part of the environment: a scripted policy flees from the nearest predator
and is pushed back towards the centre near the edge (`prey_action`). Predator i sees
simple_tag's adversary observation: own velocity, own position, the landmarks relative,
the other predators and the prey relative, the prey's velocity. At step 25

    R = (1/N) sum_i 1 / (|p_i - q|^2 + 0.5)                    (q: the prey; at most 2)

Both are `closeness((d / scale)^2, exponent)` of the point robots (`Sharpness`): food
collection with exponent 1 and distance unit 0.3, predator-prey with exponent 1 and unit 1.
They replaced an earlier form, exponent 0.3 and unit 1 (the CFlowNets reference's), that
was too flat: sd(log R) 0.14 and 0.12 under uniform actions (sim_bridge/README.md).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from macfn_bridge.envs.base import StepResult, TaskSpec, Vec
from macfn_bridge.envs.point import closeness
from macfn_bridge.payload import Diversity

EPISODE_LEN = 25
ACTION_LABELS = ["noop", "-x", "+x", "-y", "+y"]  # mpe2: u = (a[2] - a[1], a[4] - a[3])
VIEW_RADIUS = 1.0


class Sharpness(NamedTuple):
    """A terminal closeness term 1 / ((d / scale)^(2 exponent) + 0.5): 2 at distance 0,
    with the task's distinctive-trajectory rule for that reward (`Diversity`)."""

    exponent: float
    scale: float
    diversity: Diversity

    def closeness(self, d2: np.ndarray) -> np.ndarray:
        return closeness(d2 / self.scale**2, self.exponent)


# sim_bridge/README.md, "Why exponent 1 ...": sd(log R) under uniform actions near the
# 0.66 of robot-navigation-sparse (food) while rewards stay well above the loss's eps (prey).
# Diversity (README, "Distinctive trajectories"): valid = return at least the uniform
# policy's 90th percentile (500 episodes); distance 2.0, below the 1st percentile of the
# distances between two uniform-policy episodes (2.04 food, 2.15 prey: random layouts).
MPE_DISTANCE = 2.0
FOOD_SHARPNESS = Sharpness(1.0, 0.3, Diversity(valid_return=2.0, distance=MPE_DISTANCE))
PREY_SHARPNESS = Sharpness(1.0, 1.0, Diversity(valid_return=0.7, distance=MPE_DISTANCE))


class _Mpe:
    """An mpe2 env stepped with validated actions; subclasses add the observation, the
    state, the reward and any scripted entities.

    Hot path: a step calls mpe2's own `_set_action` for every agent (continuous actions)
    and `World.step()` (the physics), as mpe2's `_execute_world_step` does, but without
    PettingZoo's wrappers and mpe2's dense rewards and observations, which these tasks
    discard (3x faster; `test_mpe_fast_step_matches_the_parallel_env` pins the equivalence).
    Reset goes through mpe2's `reset(seed)`, so layouts are mpe2's for that seed."""

    task = ""
    sharpness: Sharpness

    def __init__(self, env: Any, learners: list[str]):
        self.env = env  # the PettingZoo parallel env (kept for reference and tests)
        self.raw = env.unwrapped  # mpe2 SimpleEnv
        self.raw.reset(seed=0)
        self.world = self.raw.world
        self.learners = learners
        self.n = len(learners)
        self.t = 0
        self._spaces = [self.raw.action_spaces[a.name] for a in self.world.agents]

    def _make_spec(self, obs_labels: list[str], state_labels: list[str]) -> TaskSpec:
        n = self.n
        return TaskSpec(
            task=self.task,
            n_agents=n,
            obs_dims=[len(obs_labels)] * n,
            action_dims=[5] * n,
            action_low=[[0.0] * 5 for _ in range(n)],
            action_high=[[1.0] * 5 for _ in range(n)],
            state_dim=len(state_labels),
            episode_len=EPISODE_LEN,
            obs_labels=[list(obs_labels) for _ in range(n)],
            action_labels=[list(ACTION_LABELS) for _ in range(n)],
            state_labels=state_labels,
            diversity=self.sharpness.diversity,
        )

    def reset(self, seed: int) -> list[Vec]:
        self.raw.reset(seed=seed)
        self.t = 0
        return self.observations()

    def scripted(self) -> list[np.ndarray]:
        """Actions of the entities after the agents in mpe2's agent list (none by default)."""
        return []

    def step(self, actions: list[Vec]) -> StepResult:
        if self.t >= EPISODE_LEN:
            raise RuntimeError(f"{self.task}: step after the end of the episode")
        if len(actions) != self.n:
            raise ValueError(f"{self.task}: {len(actions)} actions for {self.n} agents")
        for agent, space, a in zip(self.world.agents, self._spaces, list(actions) + self.scripted()):
            self.raw._set_action([a], agent, space)
        self.world.step()
        self.raw.steps += 1
        self.t += 1
        done = self.t == EPISODE_LEN
        return StepResult(self.observations(), self.reward() if done else 0.0, done)

    def observations(self) -> list[Vec]:
        raise NotImplementedError

    def reward(self) -> float:
        raise NotImplementedError


class FoodCollectionSparse(_Mpe):
    task = "food-collection-sparse"
    sharpness = FOOD_SHARPNESS

    def __init__(self, n_agents: int = 3, view_radius: float = VIEW_RADIUS):
        from mpe2 import simple_spread_v3

        if n_agents < 1:
            raise ValueError(f"{self.task}: need at least one agent, got {n_agents}")
        if not view_radius > 0:
            raise ValueError(f"{self.task}: view radius must be positive, got {view_radius}")
        env = simple_spread_v3.parallel_env(N=n_agents, max_cycles=EPISODE_LEN, continuous_actions=True)
        super().__init__(env, [f"agent_{i}" for i in range(n_agents)])
        self.view_radius = view_radius
        n = n_agents
        # row i: the other agents k != i in ascending order, as indices into an (N, N) array
        self._others = ~np.eye(n, dtype=bool)
        obs = ["vx", "vy", "x", "y"]
        obs += [f"food{j}_{c}" for j in range(n) for c in ("seen", "dx", "dy")]
        obs += [f"other{k}_{c}" for k in range(n - 1) for c in ("seen", "dx", "dy")]
        state = [f"{c}_{i}" for i in range(n) for c in ("x", "y", "vx", "vy")]
        state += [f"food{j}_{c}" for j in range(n) for c in ("x", "y")] + ["t"]
        self._spec = self._make_spec(obs + ["t"], state)

    @property
    def spec(self) -> TaskSpec:
        return self._spec

    def positions(self) -> tuple[np.ndarray, np.ndarray]:
        """(agent positions (N, 2), food positions (N, 2))."""
        return (np.array([a.state.p_pos for a in self.world.agents]),
                np.array([lm.state.p_pos for lm in self.world.landmarks]))  # fmt: skip

    def observations(self) -> list[Vec]:
        pos, foods = self.positions()
        vel = np.array([a.state.p_vel for a in self.world.agents])
        n = self.n
        rel = np.concatenate([foods[None] - pos[:, None], (pos[None] - pos[:, None])[self._others].reshape(n, n - 1, 2)], axis=1)
        seen = (rel**2).sum(axis=2) <= self.view_radius**2  # (N, 2N - 1)
        slots = np.concatenate([seen[..., None], rel * seen[..., None]], axis=2)  # hidden -> (0, 0, 0)
        obs = np.concatenate([vel, pos, slots.reshape(n, -1), np.full((n, 1), self.t / EPISODE_LEN)], axis=1)
        return list(obs)

    def state(self) -> Vec:
        a = np.concatenate([np.concatenate([x.state.p_pos, x.state.p_vel]) for x in self.world.agents])
        _, foods = self.positions()
        return np.concatenate([a, foods.reshape(-1), [self.t / EPISODE_LEN]]).astype(np.float64)

    def reward(self) -> float:
        pos, foods = self.positions()
        d2 = ((pos[:, None, :] - foods[None, :, :]) ** 2).sum(axis=-1)  # (agents, foods)
        return float(self.sharpness.closeness(d2.min(axis=0)).sum())


def prey_action(prey: np.ndarray, predators: np.ndarray) -> np.ndarray:
    """The scripted prey: unit vector away from the nearest predator, plus a push towards
    the centre growing linearly from 0 at |q|_inf = 0.8 to 2 at 1.0 (and beyond), per axis;
    the sum as mpe2's 5-dim force (0, max(-u_x, 0), max(u_x, 0), max(-u_y, 0), max(u_y, 0))
    after scaling its largest component to 1."""
    away = prey - predators[int(np.argmin(((predators - prey) ** 2).sum(axis=1)))]
    u = away / max(float(np.linalg.norm(away)), 1e-9)
    u = u - np.sign(prey) * np.clip((np.abs(prey) - 0.8) / 0.1, 0.0, 2.0)
    u = u / max(float(np.abs(u).max()), 1e-9)
    return np.array([0.0, max(-u[0], 0.0), max(u[0], 0.0), max(-u[1], 0.0), max(u[1], 0.0)], dtype=np.float32)


class PredatorPreySparse(_Mpe):
    task = "predator-prey-sparse"
    sharpness = PREY_SHARPNESS

    def __init__(self, n_agents: int = 3):
        from mpe2 import simple_tag_v3

        if n_agents < 1:
            raise ValueError(f"{self.task}: need at least one predator, got {n_agents}")
        env = simple_tag_v3.parallel_env(
            num_good=1, num_adversaries=n_agents, num_obstacles=2, max_cycles=EPISODE_LEN, continuous_actions=True
        )
        super().__init__(env, [f"adversary_{i}" for i in range(n_agents)])  # the prey is "agent_0", last
        n = n_agents
        obs = ["vx", "vy", "x", "y"] + [f"landmark{j}_{c}" for j in range(2) for c in ("dx", "dy")]
        obs += [f"other{k}_{c}" for k in range(n - 1) for c in ("dx", "dy")]
        obs += ["prey_dx", "prey_dy", "prey_vx", "prey_vy", "t"]
        state = [f"{c}_{i}" for i in range(n) for c in ("x", "y", "vx", "vy")]
        state += ["prey_x", "prey_y", "prey_vx", "prey_vy"]
        state += [f"landmark{j}_{c}" for j in range(2) for c in ("x", "y")] + ["t"]
        self._spec = self._make_spec(obs, state)

    @property
    def spec(self) -> TaskSpec:
        return self._spec

    def predators_and_prey(self) -> tuple[np.ndarray, np.ndarray]:
        """(predator positions (N, 2), prey position (2,))."""
        ag = self.world.agents  # simple_tag: adversaries first, then the prey
        return np.array([a.state.p_pos for a in ag[: self.n]]), np.array(ag[self.n].state.p_pos)

    def scripted(self) -> list[np.ndarray]:
        pred, prey = self.predators_and_prey()
        return [prey_action(prey, pred)]

    def observations(self) -> list[Vec]:
        sc, tau = self.env.unwrapped.scenario, [self.t / EPISODE_LEN]
        return [np.concatenate([sc.observation(a, self.world), tau]).astype(np.float64) for a in self.world.agents[: self.n]]

    def state(self) -> Vec:
        parts = [np.concatenate([a.state.p_pos, a.state.p_vel]) for a in self.world.agents]
        parts += [lm.state.p_pos for lm in self.world.landmarks] + [np.array([self.t / EPISODE_LEN])]
        return np.concatenate(parts).astype(np.float64)

    def reward(self) -> float:
        pred, prey = self.predators_and_prey()
        return float(self.sharpness.closeness(((pred - prey) ** 2).sum(axis=1)).mean())
