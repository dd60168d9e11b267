"""macfn simulation bridge: simulators behind the topic contract of msgs/topics.toml."""

from macfn_bridge.contract import Contract, load_contract
from macfn_bridge.envs import MultiAgentEnv, StepResult, TaskSpec, make_env, task_names

__all__ = ["Contract", "load_contract", "MultiAgentEnv", "StepResult", "TaskSpec", "make_env", "task_names"]
