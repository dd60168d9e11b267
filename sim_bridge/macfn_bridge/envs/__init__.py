"""Simulator adapters, one module per family, behind the `MultiAgentEnv` protocol."""

from __future__ import annotations

from collections.abc import Callable

from macfn_bridge.envs.base import MultiAgentEnv, StepResult, TaskSpec, Vec, check_action
from macfn_bridge.envs.point import PointRobot, RobotModesSparse, RobotNavigationSparse


def _food(n: int) -> MultiAgentEnv:
    from macfn_bridge.envs.mpe import FoodCollectionSparse  # imports mpe2 only when asked

    return FoodCollectionSparse(n_agents=n)


def _prey(n: int) -> MultiAgentEnv:
    from macfn_bridge.envs.mpe import PredatorPreySparse

    return PredatorPreySparse(n_agents=n)


def _mujoco(task: str) -> Callable[[int], MultiAgentEnv]:
    def make(n: int) -> MultiAgentEnv:
        from macfn_bridge.envs.mujoco import MujocoSparse  # imports gymnasium-robotics only when asked

        return MujocoSparse(task, n_agents=n)

    return make


# task name -> (factory from the number of agents, default number of agents)
TASKS: dict[str, tuple[Callable[[int], MultiAgentEnv], int]] = {
    "point-robot": (lambda n: PointRobot(n_agents=n), 1),
    "robot-navigation-sparse": (lambda n: RobotNavigationSparse(n_agents=n), 2),
    "robot-modes-sparse": (lambda n: RobotModesSparse(n_agents=n), 2),
    "food-collection-sparse": (_food, 3),
    "predator-prey-sparse": (_prey, 3),
    "reacher-2x1-sparse": (_mujoco("reacher-2x1-sparse"), 2),
    "swimmer-2x1-sparse": (_mujoco("swimmer-2x1-sparse"), 2),
    "hopper-3x1-sparse": (_mujoco("hopper-3x1-sparse"), 3),
    "swimmer-2x1-sparse-exp": (_mujoco("swimmer-2x1-sparse-exp"), 2),
    "hopper-3x1-sparse-exp": (_mujoco("hopper-3x1-sparse-exp"), 3),
}


def task_names() -> list[str]:
    return list(TASKS)


def make_env(task: str, n_agents: int | None = None) -> MultiAgentEnv:
    try:
        factory, default_n = TASKS[task]
    except KeyError:
        raise ValueError(f"unknown task {task!r}; known: {', '.join(TASKS)}") from None
    return factory(default_n if n_agents is None else n_agents)


__all__ = ["MultiAgentEnv", "StepResult", "TaskSpec", "Vec", "check_action", "make_env", "task_names", "TASKS"]
