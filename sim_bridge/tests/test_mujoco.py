"""MaMuJoCo tasks (gymnasium-robotics) without ROS: shapes and bounds as in the README,
the sparse reward and its formula, the hopper's early end, seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from macfn_bridge.envs import check_action, make_env
from macfn_bridge.envs.mujoco import EPISODE_LEN, MujocoSparse, forward_exp_reward, forward_reward, reach_reward

pytest.importorskip("gymnasium_robotics")

T = 50
DIMS = {  # task: (obs dims (MaMuJoCo's + t), state dim (env.state() [+ dx] + t))
    "reacher-2x1-sparse": ([8, 11], 11),
    "swimmer-2x1-sparse": ([7, 7], 10),
    "hopper-3x1-sparse": ([9, 10, 9], 13),
}


def rollout(env, seed: int, policy=None, rng_seed: int = 0):
    rng = np.random.default_rng(rng_seed)
    n = env.spec.n_agents
    policy = policy or (lambda t: [rng.uniform(-1, 1, 1) for _ in range(n)])
    obs, states, rewards, dones = [env.reset(seed)], [env.state()], [], []
    while not (dones and dones[-1]):
        res = env.step(policy(len(rewards)))
        obs.append(res.observations)
        states.append(env.state())
        rewards.append(res.reward)
        dones.append(res.done)
    return obs, states, rewards, dones


@pytest.mark.parametrize("task", list(DIMS))
def test_shapes_bounds_and_sparse_reward(task: str) -> None:
    env = make_env(task)
    s = env.spec
    obs_dims, state_dim = DIMS[task]
    n = len(obs_dims)
    assert s.n_agents == n and s.episode_len == EPISODE_LEN == T
    assert s.obs_dims == obs_dims and s.state_dim == state_dim
    assert s.action_dims == [1] * n and s.action_low == [[-1.0]] * n and s.action_high == [[1.0]] * n
    assert check_action(s, 0, np.array([1.0])) is None and check_action(s, 0, np.array([1.5])) is not None
    obs, states, rewards, dones = rollout(env, seed=0, policy=lambda t: [np.zeros(1)] * n)
    steps = len(rewards)
    assert steps == T  # doing nothing: the hopper stands for 50 steps
    for t, (o, st) in enumerate(zip(obs, states)):
        assert [x.shape for x in o] == [(d,) for d in obs_dims] and st.shape == (state_dim,)
        assert all(x[-1] == pytest.approx(t / T) for x in o) and st[-1] == pytest.approx(t / T)
    assert rewards[:-1] == [0.0] * (steps - 1) and dones == [False] * (steps - 1) + [True]
    assert 0 < rewards[-1] <= 2
    with pytest.raises(RuntimeError):
        env.step([np.zeros(1)] * n)


def test_observations_and_state_are_mamujocos() -> None:
    env = make_env("reacher-2x1-sparse")
    assert isinstance(env, MujocoSparse)
    obs = env.reset(5)
    ref = make_env("reacher-2x1-sparse")
    ref_obs, _ = ref.env.reset(seed=5)  # type: ignore[attr-defined]
    assert all(np.array_equal(o[:-1], ref_obs[a]) for o, a in zip(obs, ref.names))  # type: ignore[attr-defined]
    assert np.array_equal(env.state()[:-1], np.asarray(ref.env.state(), dtype=np.float64))  # type: ignore[attr-defined]


def test_reacher_reward_from_the_fingertip_distance() -> None:
    env = make_env("reacher-2x1-sparse")
    _, states, rewards, _ = rollout(env, seed=3)
    # Reacher's state ends with fingertip - target (x, y), then our t
    d = float(np.hypot(*states[-1][8:10]))
    assert rewards[-1] == pytest.approx(1 / ((d / 0.1) ** 0.6 + 0.5))
    assert reach_reward(0.0) == 2.0 and reach_reward(0.1) == pytest.approx(1 / 1.5)
    # the target is random from the seed: target (x, y) = state[4:6]
    targets = set()
    for seed in range(4):
        env.reset(seed)
        targets.add(tuple(env.state()[4:6]))
    assert len(targets) == 4


@pytest.mark.parametrize("task,width", [("swimmer-2x1-sparse", 0.2), ("hopper-3x1-sparse", 0.1)])
def test_forward_reward_from_the_distance_travelled(task: str, width: float) -> None:
    env = make_env(task)
    assert isinstance(env, MujocoSparse)
    env.reset(2)
    x0 = float(env.sim.data.qpos[0])
    rng = np.random.default_rng(4)
    res = None
    for _ in range(T):
        res = env.step([rng.uniform(-1, 1, 1) for _ in range(env.spec.n_agents)])
        if res.done:
            break
    assert res is not None and res.done
    dx = float(env.sim.data.qpos[0]) - x0
    assert env.state()[-2] == pytest.approx(dx)  # the state carries dx
    assert res.reward == pytest.approx(2 / (1 + math.exp(-dx / width)))
    assert forward_reward(0.0, width) == 1.0 and forward_reward(10.0, width) == pytest.approx(2.0)


@pytest.mark.parametrize("task,scale", [("swimmer-2x1-sparse-exp", 0.178), ("hopper-3x1-sparse-exp", 0.054)])
def test_exp_forms_grow_with_the_distance_without_a_cap(task: str, scale: float) -> None:
    env = make_env(task)
    logistic = make_env(task.removesuffix("-exp"))
    assert isinstance(env, MujocoSparse) and isinstance(logistic, MujocoSparse)
    assert env.spec.obs_dims == logistic.spec.obs_dims and env.spec.state_dim == logistic.spec.state_dim
    # The same episode (seed, actions) in both: the same distance, the exponential's reward.
    _, states, rewards, _ = rollout(env, seed=2, rng_seed=4)
    _, states_l, rewards_l, _ = rollout(logistic, seed=2, rng_seed=4)
    dx = float(states[-1][-2])
    assert dx == pytest.approx(float(states_l[-1][-2]))
    assert rewards[-1] == pytest.approx(math.exp(dx / scale))
    assert rewards_l[-1] == pytest.approx(forward_reward(dx, 0.2 if "swimmer" in task else 0.1))
    assert forward_exp_reward(0.0, scale) == 1.0 and forward_exp_reward(10 * scale, scale) == pytest.approx(math.exp(10))
    assert math.isfinite(forward_exp_reward(1e9, scale))


def test_hopper_may_end_early() -> None:
    env = make_env("hopper-3x1-sparse")
    _, _, rewards, dones = rollout(env, seed=0, rng_seed=1)  # random actions: it falls
    k = len(rewards)
    assert 1 <= k < T and dones[-1] and rewards[:-1] == [0.0] * (k - 1) and rewards[-1] > 0
    with pytest.raises(RuntimeError):
        env.step([np.zeros(1)] * 3)


@pytest.mark.parametrize("task", list(DIMS))
def test_seeds_reproduce(task: str) -> None:
    a = rollout(make_env(task), seed=7)
    b = rollout(make_env(task), seed=7)
    c = rollout(make_env(task), seed=8)
    assert a[2] == b[2] and a[2] != c[2]
    assert all(np.array_equal(x, y) for sa, sb in zip(a[0], b[0]) for x, y in zip(sa, sb))
    assert all(np.array_equal(x, y) for x, y in zip(a[1], b[1]))


def test_wrong_agent_count_is_refused() -> None:
    with pytest.raises(ValueError, match="exactly 3 agents"):
        make_env("hopper-3x1-sparse", 2)
