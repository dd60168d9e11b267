"""What a planar task looks like from above, read from the global state the bridge publishes:
the agents' positions (and the things they chase) are entries of s_t, found by their state
labels; what never moves (the point robots' destinations) and the sizes come from the env
once. No ROS here: `markers.py` turns a `Scene` into messages.

- point-robot, robot-navigation-sparse: agents at `x, y` / `x_<i>, y_<i>`, the fixed
  destinations (env.goals), sizes as render.py draws them;
- food-collection-sparse: agents at `x_<i>, y_<i>`, foods at `food<j>_{x,y}`, every agent's
  view radius (env.view_radius), mpe2's entity sizes;
- predator-prey-sparse: predators at `x_<i>, y_<i>`, the prey at `prey_{x,y}`, the
  landmarks at `landmark<j>_{x,y}`, mpe2's sizes.

MuJoCo tasks have no layout (`layout_of` returns None).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from macfn_bridge.envs import MultiAgentEnv, Vec

# Sizes of the point robots' discs (world units: one step of a robot is 1), as render.py.
POINT_AGENT_RADIUS, POINT_GOAL_RADIUS = 0.3, 0.35


@dataclass(frozen=True)
class Group:
    """Entities of one kind: their positions are state entries (`xy`: indices of x and y)
    or, for things that never move, fixed (`fixed`)."""

    name: str  # the marker namespace: "destinations", "foods", "prey", "landmarks"
    radius: float
    xy: tuple[tuple[int, int], ...] = ()
    fixed: tuple[tuple[float, float], ...] = ()

    def positions(self, state: Vec) -> list[tuple[float, float]]:
        return list(self.fixed) + [(float(state[i]), float(state[j])) for i, j in self.xy]


@dataclass(frozen=True)
class Layout:
    """Where each agent's x and y are in the state, the agents' radius, the other entities and
    the view radius (None where the task has none)."""

    task: str
    agent_xy: tuple[tuple[int, int], ...]
    agent_radius: float
    groups: tuple[Group, ...]
    view_radius: float | None = None

    @property
    def n_agents(self) -> int:
        return len(self.agent_xy)

    def agents(self, state: Vec) -> list[tuple[float, float]]:
        return [(float(state[i]), float(state[j])) for i, j in self.agent_xy]


def _pairs(labels: list[str], names: list[tuple[str, str]]) -> tuple[tuple[int, int], ...]:
    """The state indices of each (x label, y label) pair; KeyError names a missing label."""
    at = {s: k for k, s in enumerate(labels)}
    try:
        return tuple((at[x], at[y]) for x, y in names)
    except KeyError as e:
        raise KeyError(f"state label {e.args[0]!r} not in {labels}") from None


def layout_of(env: MultiAgentEnv) -> Layout | None:
    """The task's layout, or None for a task that is not planar (MuJoCo). The concrete env is
    read for its static parts only (goals, sizes, view radius)."""
    spec, e = env.spec, cast(Any, env)
    labels, n, task = spec.state_labels, spec.n_agents, spec.task
    if task in ("point-robot", "robot-navigation-sparse"):
        agents = _pairs(labels, [("x", "y")] if task == "point-robot" else [(f"x_{i}", f"y_{i}") for i in range(n)])
        goals = tuple((float(x), float(y)) for x, y in e.goals)
        return Layout(task, agents, POINT_AGENT_RADIUS, (Group("destinations", POINT_GOAL_RADIUS, fixed=goals),))
    if task not in ("food-collection-sparse", "predator-prey-sparse"):
        return None
    world = e.world
    agents = _pairs(labels, [(f"x_{i}", f"y_{i}") for i in range(n)])
    size = float(world.agents[0].size)
    if task == "food-collection-sparse":
        foods = _pairs(labels, [(f"food{j}_x", f"food{j}_y") for j in range(len(world.landmarks))])
        return Layout(task, agents, size, (Group("foods", float(world.landmarks[0].size), foods),), float(e.view_radius))
    prey = Group("prey", float(world.agents[n].size), _pairs(labels, [("prey_x", "prey_y")]))
    marks = _pairs(labels, [(f"landmark{j}_x", f"landmark{j}_y") for j in range(len(world.landmarks))])
    return Layout(task, agents, size, (prey, Group("landmarks", float(world.landmarks[0].size), marks)))


@dataclass
class Scene:
    """The layout, the last state and the agents' trails over the current episode (positions
    at every step so far, the current one last)."""

    layout: Layout
    trails: list[list[tuple[float, float]]]
    last: Vec | None = None

    @classmethod
    def of(cls, layout: Layout) -> Scene:
        return cls(layout, [[] for _ in range(layout.n_agents)])

    def reset(self) -> None:
        for t in self.trails:
            t.clear()
        self.last = None

    def add(self, state: Vec) -> None:
        """The state of the next step: every agent's position joins its trail."""
        for trail, p in zip(self.trails, self.layout.agents(state)):
            trail.append(p)
        self.last = state

    def entities(self) -> list[list[tuple[float, float]]]:
        """The positions of every group's entities in the last state (fixed ones only before any)."""
        if self.last is None:
            return [list(g.fixed) for g in self.layout.groups]
        return [g.positions(self.last) for g in self.layout.groups]

    def headings(self) -> list[float]:
        """Each agent's yaw (radians) along its last move; 0 before it has moved."""
        out = []
        for t in self.trails:
            if len(t) < 2 or t[-1] == t[-2]:
                out.append(0.0)
            else:
                (x0, y0), (x1, y1) = t[-2], t[-1]
                out.append(float(np.arctan2(y1 - y0, x1 - x0)))
        return out
