"""Point robots on the plane (the CFlowNets reference robot and its multi-agent version).

Every agent starts at (0, 0) and makes `EPISODE_LEN` = 12 unit steps; its action
a in [-1, 1] sets the heading angle = (a + 1) * 45 degrees, so p <- p + (cos, sin)(angle).
Reward is 0 before the last step; at step 12 (and only there)

    R = sum_j 1 / ((min_i |p_i - g_j|^2)^k + 0.5)

over the destinations g_j (the exponent k applies to the squared distance, as in the
reference code). `point-robot` uses the reference's k = 0.3 with one agent and the goals
(5, 10), (10, 5): exactly the single-agent reference reward. `robot-navigation-sparse`
uses k = 1 (R = sum_j 1 / (d_j^2 + 0.5)): our choice following the paper's words ("from
the minimum distances between the N destinations and the agents"), sharper than the
reference so that reaching the destinations shows within a small training budget (with
k = 0.3 the uniform policy's terminal rewards lie within about 20 % of each other;
sim_bridge/README.md, "Point robots").
"""

from __future__ import annotations

import math

import numpy as np

from macfn_bridge.envs.base import StepResult, TaskSpec, Vec
from macfn_bridge.payload import Arena

EPISODE_LEN = 12
# The field of TaskInfo.arena: a robot's x and y stay in [0, EPISODE_LEN] (unit steps,
# headings in [0, 90] degrees, from (0, 0)); one unit of margin each side, the grid that
# `macfn eval` used before TaskInfo carried it.
FIELD = (-1.0, EPISODE_LEN + 1.0)
GOALS_2 = ((5.0, 10.0), (10.0, 5.0))
# The exponent k on the squared distance: the CFlowNets reference's, and robot-navigation-sparse's.
REFERENCE_EXPONENT = 0.3
NAVIGATION_EXPONENT = 1.0


def destinations(n: int) -> np.ndarray:
    """N destinations: (5, 10) and (10, 5) for N = 2; otherwise evenly spaced on the arc of
    radius sqrt(125) ~ 11.18 from the angle of (5, 10) down to the angle of (10, 5)
    (N = 1: the middle of the arc, 45 degrees)."""
    if n < 1:
        raise ValueError(f"need at least one destination, got {n}")
    if n == 2:
        return np.array(GOALS_2, dtype=np.float64)
    r = math.sqrt(125.0)
    hi, lo = math.atan2(10.0, 5.0), math.atan2(5.0, 10.0)
    angles = [0.5 * (hi + lo)] if n == 1 else list(np.linspace(hi, lo, n))
    return np.array([(r * math.cos(a), r * math.sin(a)) for a in angles], dtype=np.float64)


def closeness(d2: np.ndarray, exponent: float) -> np.ndarray:
    """1 / ((d^2)^exponent + 0.5), elementwise: 2 at distance 0, decreasing."""
    return 1.0 / (d2**exponent + 0.5)


def terminal_reward(positions: np.ndarray, goals: np.ndarray, exponent: float) -> float:
    """sum_j closeness(min_i |p_i - g_j|^2); positions (N, 2), goals (M, 2)."""
    d2 = ((positions[:, None, :] - goals[None, :, :]) ** 2).sum(axis=-1)  # (N, M)
    return float(closeness(d2.min(axis=0), exponent).sum())


def heading(action: float) -> np.ndarray:
    angle = math.radians((action + 1.0) * 45.0)
    return np.array([math.cos(angle), math.sin(angle)])


class _PointRobots:
    """N point robots from (0, 0) towards fixed goals; subclasses choose observations."""

    def __init__(self, task: str, n_agents: int, goals: np.ndarray, exponent: float, obs_labels: list[str], state_labels: list[str]):
        if n_agents < 1:
            raise ValueError(f"{task}: need at least one agent, got {n_agents}")
        self.n = n_agents
        self.goals = goals
        self.exponent = exponent
        self.pos = np.zeros((n_agents, 2))
        self.t = 0
        self.seed = 0
        self._spec = TaskSpec(
            task=task,
            n_agents=n_agents,
            obs_dims=[len(obs_labels)] * n_agents,
            action_dims=[1] * n_agents,
            action_low=[[-1.0]] * n_agents,
            action_high=[[1.0]] * n_agents,
            state_dim=len(state_labels),
            episode_len=EPISODE_LEN,
            obs_labels=[list(obs_labels) for _ in range(n_agents)],
            action_labels=[["heading"] for _ in range(n_agents)],
            state_labels=state_labels,
            # x and y by their labels; the reward is a sparse function of the terminal positions
            arena=Arena((obs_labels.index("x"), obs_labels.index("y")), FIELD, proportional_target=True),
        )

    @property
    def spec(self) -> TaskSpec:
        return self._spec

    def reset(self, seed: int) -> list[Vec]:
        # Deterministic task: the seed is kept (and published) but changes nothing.
        self.seed = seed
        self.pos = np.zeros((self.n, 2))
        self.t = 0
        return self.observations()

    def step(self, actions: list[Vec]) -> StepResult:
        if self.t >= EPISODE_LEN:
            raise RuntimeError(f"{self._spec.task}: step after the end of the episode")
        if len(actions) != self.n:
            raise ValueError(f"{self._spec.task}: {len(actions)} actions for {self.n} agents")
        for i, a in enumerate(actions):
            self.pos[i] += heading(float(a[0]))
        self.t += 1
        done = self.t == EPISODE_LEN
        reward = terminal_reward(self.pos, self.goals, self.exponent) if done else 0.0
        return StepResult(self.observations(), reward, done)

    def observations(self) -> list[Vec]:
        raise NotImplementedError

    def state(self) -> Vec:
        raise NotImplementedError


class PointRobot(_PointRobots):
    """`point-robot`: the single-agent reference. Observation (x, y), no step counter;
    state (x, y)."""

    def __init__(self, n_agents: int = 1):
        if n_agents != 1:
            raise ValueError(f"point-robot has exactly one agent, got {n_agents}")
        super().__init__("point-robot", 1, np.array(GOALS_2), REFERENCE_EXPONENT, ["x", "y"], ["x", "y"])

    def observations(self) -> list[Vec]:
        return [np.array(self.pos[0], dtype=np.float64)]

    def state(self) -> Vec:
        return np.array(self.pos[0], dtype=np.float64)


class RobotNavigationSparse(_PointRobots):
    """`robot-navigation-sparse`: N agents, N destinations, reward exponent 1. Observation of agent i:
    (x_i, y_i, t/12), nothing of the others; state (x_0, y_0, ..., x_{N-1}, y_{N-1}, t/12)."""

    def __init__(self, n_agents: int = 2):
        labels = [f"{c}_{i}" for i in range(n_agents) for c in ("x", "y")] + ["t"]
        super().__init__("robot-navigation-sparse", n_agents, destinations(n_agents), NAVIGATION_EXPONENT, ["x", "y", "t"], labels)

    def observations(self) -> list[Vec]:
        tau = self.t / EPISODE_LEN
        return [np.array([p[0], p[1], tau]) for p in self.pos]

    def state(self) -> Vec:
        return np.concatenate([self.pos.reshape(-1), [self.t / EPISODE_LEN]])


# robot-modes-sparse: a sharp, multi-modal target with translation dynamics.
MODES_EPISODE_LEN = 4
MODES_CENTRES = ((1.5, 1.5), (1.5, -1.5), (-1.5, 1.5), (-1.5, -1.5))
MODES_WIDTH = 0.3  # sigma of each bump
MODES_FLOOR = 0.1
MODES_HEIGHT = 3.0


def mode_closeness(p: np.ndarray) -> np.ndarray:
    """r(p) = 0.1 + 3 sum_m exp(-|p - m|^2 / (2 * 0.3^2)) over the four mode centres; p (..., 2)."""
    m = np.array(MODES_CENTRES)
    d2 = ((p[..., None, :] - m) ** 2).sum(axis=-1)
    return np.asarray(MODES_FLOOR + MODES_HEIGHT * np.exp(-d2 / (2.0 * MODES_WIDTH**2)).sum(axis=-1))


class RobotModesSparse:
    """`robot-modes-sparse`: N robots from (0, 0), 4 steps of pure translation p <- p + a with
    a in [-1, 1]^2; observation of agent i (x_i, y_i, t/4); state (x_0, y_0, ..., t/4). At
    step 4 only, R = prod_i r(p_i) with r a floor of 0.1 plus four sharp bumps of height 3
    and width 0.3 at (+-1.5, +-1.5): every robot must end on one of four modes (4^N joint
    modes), R from 0.01 to about 9.6. Translation makes the inverse dynamics exact and the
    reward-proportional target computable (sim_bridge/README.md, "robot-modes-sparse")."""

    def __init__(self, n_agents: int = 2):
        if n_agents < 1:
            raise ValueError(f"robot-modes-sparse: need at least one agent, got {n_agents}")
        self.n = n_agents
        self.pos = np.zeros((n_agents, 2))
        self.t = 0
        obs_labels = ["x", "y", "t"]
        state_labels = [f"{c}_{i}" for i in range(n_agents) for c in ("x", "y")] + ["t"]
        self._spec = TaskSpec(
            task="robot-modes-sparse",
            n_agents=n_agents,
            obs_dims=[3] * n_agents,
            action_dims=[2] * n_agents,
            action_low=[[-1.0, -1.0]] * n_agents,
            action_high=[[1.0, 1.0]] * n_agents,
            state_dim=len(state_labels),
            episode_len=MODES_EPISODE_LEN,
            obs_labels=[list(obs_labels) for _ in range(n_agents)],
            action_labels=[["dx", "dy"] for _ in range(n_agents)],
            state_labels=state_labels,
            arena=Arena((0, 1), (-float(MODES_EPISODE_LEN), float(MODES_EPISODE_LEN)), proportional_target=True),
        )

    @property
    def spec(self) -> TaskSpec:
        return self._spec

    def reset(self, seed: int) -> list[Vec]:
        # Deterministic task: the seed is kept (and published) but changes nothing.
        self.pos = np.zeros((self.n, 2))
        self.t = 0
        return self.observations()

    def step(self, actions: list[Vec]) -> StepResult:
        if self.t >= MODES_EPISODE_LEN:
            raise RuntimeError("robot-modes-sparse: step after the end of the episode")
        if len(actions) != self.n:
            raise ValueError(f"robot-modes-sparse: {len(actions)} actions for {self.n} agents")
        for i, a in enumerate(actions):
            self.pos[i] += np.asarray(a, dtype=np.float64)[:2]
        self.t += 1
        done = self.t == MODES_EPISODE_LEN
        reward = float(np.prod(mode_closeness(self.pos))) if done else 0.0
        return StepResult(self.observations(), reward, done)

    def observations(self) -> list[Vec]:
        tau = self.t / MODES_EPISODE_LEN
        return [np.array([p[0], p[1], tau]) for p in self.pos]

    def state(self) -> Vec:
        return np.concatenate([self.pos.reshape(-1), [self.t / MODES_EPISODE_LEN]])
