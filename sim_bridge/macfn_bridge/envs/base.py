"""The environment interface the bridge drives: a `Protocol`, so adapters need no base class."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from macfn_bridge.payload import Arena, Diversity, TaskInfo

Vec = NDArray[np.float64]


@dataclass(frozen=True)
class TaskSpec:
    """Static description of a task; the bridge publishes it as TaskInfo."""

    task: str
    n_agents: int
    obs_dims: list[int]
    action_dims: list[int]
    action_low: list[list[float]]
    action_high: list[list[float]]
    state_dim: int
    episode_len: int
    obs_labels: list[list[str]]
    action_labels: list[list[str]]
    state_labels: list[str]
    # Where the agents are on a planar field (point robots), for `macfn eval`; None elsewhere.
    arena: Arena | None = None
    # The distinctive-trajectory rule (validity and distance thresholds); None: the consumer's
    # defaults (every complete episode valid). MPE tasks: sim_bridge/README.md, "Diversity".
    diversity: Diversity | None = None

    def __post_init__(self) -> None:
        n = self.n_agents
        for name in ("obs_dims", "action_dims", "action_low", "action_high", "obs_labels", "action_labels"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{self.task}: {name} has {len(getattr(self, name))} entries for {n} agents")
        for i in range(n):
            if len(self.obs_labels[i]) != self.obs_dims[i]:
                raise ValueError(f"{self.task}: agent {i} has {len(self.obs_labels[i])} obs labels, dim {self.obs_dims[i]}")
            d = self.action_dims[i]
            if not (len(self.action_low[i]) == len(self.action_high[i]) == len(self.action_labels[i]) == d):
                raise ValueError(f"{self.task}: agent {i} action box/labels do not match dim {d}")
        if len(self.state_labels) != self.state_dim:
            raise ValueError(f"{self.task}: {len(self.state_labels)} state labels, state_dim {self.state_dim}")
        if self.arena is not None:
            lo, hi = self.arena.bounds
            if not all(0 <= j < d for j in self.arena.position for d in self.obs_dims) or not lo < hi:
                raise ValueError(f"{self.task}: arena {self.arena} does not fit obs dims {self.obs_dims}")
        if self.diversity is not None and not (math.isfinite(self.diversity.valid_return) and self.diversity.distance > 0):
            raise ValueError(f"{self.task}: diversity {self.diversity} needs a finite valid_return and a distance > 0")

    def task_info(self, seed: int) -> TaskInfo:
        """What the bridge publishes on the task topic, with its base seed."""
        return TaskInfo(
            task=self.task, n_agents=self.n_agents, obs_dims=self.obs_dims, action_dims=self.action_dims,
            action_low=self.action_low, action_high=self.action_high, state_dim=self.state_dim,
            episode_len=self.episode_len, seed=seed, obs_labels=self.obs_labels, action_labels=self.action_labels,
            arena=self.arena, diversity=self.diversity,
        )  # fmt: skip


@dataclass(frozen=True)
class StepResult:
    observations: list[Vec]
    reward: float
    done: bool


class MultiAgentEnv(Protocol):
    """N agents acting simultaneously; observations are per agent, the state is global."""

    @property
    def spec(self) -> TaskSpec: ...

    def reset(self, seed: int) -> list[Vec]:
        """Starts an episode; returns the agents' first observations."""
        ...

    def step(self, actions: list[Vec]) -> StepResult:
        """Applies one joint action (already validated against the boxes)."""
        ...

    def state(self) -> Vec:
        """Global state s_t (for centralised training)."""
        ...


def check_action(spec: TaskSpec, agent: int, action: Vec | Sequence[float]) -> str | None:
    """Why `action` is not a valid action of `agent`, or None when it is (no clipping).
    Plain Python on the few values (the bridge calls it for every action it receives)."""
    d = spec.action_dims[agent]
    if isinstance(action, np.ndarray):
        if action.ndim != 1:
            return f"wrong length {action.size}, expected {d}"
        values = action.tolist()
    else:
        values = [float(x) for x in action]
    if len(values) != d:
        return f"wrong length {len(values)}, expected {d}"
    if not all(math.isfinite(x) for x in values):
        return f"non-finite value in {values}"
    lo, hi = spec.action_low[agent], spec.action_high[agent]
    if any(x < a or x > b for x, a, b in zip(values, lo, hi)):
        return f"{values} outside the box [{lo}, {hi}]"
    return None
