"""Environment adapters without ROS: shapes, bounds, rewards, seeds, locality of observations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from macfn_bridge.envs import check_action, make_env
from macfn_bridge.envs.point import EPISODE_LEN, destinations, terminal_reward


def straight_actions(goals: np.ndarray) -> list[np.ndarray]:
    """Heading a with (a + 1) * 45 deg pointing at each goal."""
    return [np.array([math.degrees(math.atan2(g[1], g[0])) / 45.0 - 1.0]) for g in goals]


def rollout(env, policy, seed: int = 0) -> tuple[list[list[np.ndarray]], list[float], list[bool]]:
    obs = env.reset(seed)
    all_obs, rewards, dones = [obs], [], []
    for t in range(env.spec.episode_len):
        res = env.step(policy(t, obs))
        all_obs.append(res.observations)
        rewards.append(res.reward)
        dones.append(res.done)
        obs = res.observations
    return all_obs, rewards, dones


@pytest.mark.parametrize("task,n", [("point-robot", 1), ("robot-navigation-sparse", 2), ("robot-navigation-sparse", 3)])
def test_shapes_and_bounds_match_the_readme(task: str, n: int) -> None:
    env = make_env(task, n)
    s = env.spec
    assert s.n_agents == n and s.episode_len == EPISODE_LEN == 12
    obs_dim = 2 if task == "point-robot" else 3
    assert s.obs_dims == [obs_dim] * n and s.action_dims == [1] * n
    assert s.action_low == [[-1.0]] * n and s.action_high == [[1.0]] * n
    assert s.state_dim == (2 if task == "point-robot" else 2 * n + 1)
    rng = np.random.default_rng(1)
    all_obs, _, dones = rollout(env, lambda t, o: [rng.uniform(-1, 1, 1) for _ in range(n)])
    for t, obs in enumerate(all_obs):
        assert [o.shape for o in obs] == [(obs_dim,)] * n
        for o in obs:
            assert np.all(o[:2] >= -1e-12) and np.linalg.norm(o[:2]) <= t + 1e-9  # first quadrant, unit steps
            if obs_dim == 3:
                assert o[2] == pytest.approx(t / 12)
    assert env.state().shape == (s.state_dim,)
    assert dones == [False] * 11 + [True]


def test_action_validation() -> None:
    s = make_env("robot-navigation-sparse").spec
    assert check_action(s, 0, np.array([0.3])) is None
    assert check_action(s, 0, np.array([-1.0])) is None and check_action(s, 1, np.array([1.0])) is None
    assert "wrong length" in str(check_action(s, 0, np.array([0.1, 0.2])))
    assert "non-finite" in str(check_action(s, 1, np.array([math.nan])))
    assert "non-finite" in str(check_action(s, 1, np.array([math.inf])))
    assert "outside" in str(check_action(s, 0, np.array([1.0001])))


def test_point_robot_is_the_reference() -> None:
    env = make_env("point-robot")
    # a = 0 -> 45 degrees for 12 steps -> (12/sqrt2, 12/sqrt2)
    all_obs, rewards, _ = rollout(env, lambda t, o: [np.array([0.0])])
    p = all_obs[-1][0]
    assert p == pytest.approx([12 / math.sqrt(2)] * 2)
    # hand: d^2 to (5,10) = (8.4853-5)^2 + (8.4853-10)^2 = 12.1472 + 2.2944 = 14.4416, same to (10,5)
    d2 = (12 / math.sqrt(2) - 5) ** 2 + (12 / math.sqrt(2) - 10) ** 2
    assert d2 == pytest.approx(14.4416, abs=1e-3)
    assert rewards[-1] == pytest.approx(2 / (d2**0.3 + 0.5))
    assert rewards[:-1] == [0.0] * 11
    # a = -1 -> 0 degrees: (12, 0)
    all_obs, _, _ = rollout(env, lambda t, o: [np.array([-1.0])])
    assert all_obs[-1][0] == pytest.approx([12.0, 0.0])


def test_navigation_reward_zero_before_end_and_formula_at_end() -> None:
    env = make_env("robot-navigation-sparse", 2)
    rng = np.random.default_rng(7)
    acts = [[rng.uniform(-1, 1, 1) for _ in range(2)] for _ in range(12)]
    all_obs, rewards, _ = rollout(env, lambda t, o: acts[t])
    assert rewards[:-1] == [0.0] * 11
    pos = np.array([o[:2] for o in all_obs[-1]])
    goals = [(5.0, 10.0), (10.0, 5.0)]
    # exponent 1 on the squared distance (point-robot keeps the reference's 0.3)
    expected = sum(1 / (min(float(np.sum((p - g) ** 2)) for p in pos) + 0.5) for g in np.array(goals))
    assert rewards[-1] == pytest.approx(expected)
    assert env.state() == pytest.approx(list(pos.reshape(-1)) + [1.0])


def test_destinations() -> None:
    assert destinations(2).tolist() == [[5.0, 10.0], [10.0, 5.0]]
    for n in (1, 3, 5):
        g = destinations(n)
        assert g.shape == (n, 2) and np.linalg.norm(g, axis=1) == pytest.approx([math.sqrt(125)] * n)
    assert destinations(3)[0] == pytest.approx([5, 10]) and destinations(3)[-1] == pytest.approx([10, 5])


def zigzag_actions(goals: np.ndarray, t: int) -> list[np.ndarray]:
    """Alternate headings theta +- delta with 12 cos(delta) = |g|: lands exactly on g at step 12."""
    out = []
    for g in goals:
        theta = math.atan2(g[1], g[0])
        delta = math.acos(float(np.linalg.norm(g)) / 12.0)
        angle = theta + (delta if t % 2 == 0 else -delta)
        out.append(np.array([math.degrees(angle) / 45.0 - 1.0]))
    return out


@pytest.mark.parametrize("n", [1, 2, 3])
def test_going_to_the_destinations_beats_random(n: int) -> None:
    env = make_env("robot-navigation-sparse", n)
    goals = destinations(n)
    all_obs, rewards, _ = rollout(env, lambda t, o: zigzag_actions(goals, t))
    assert np.array([o[:2] for o in all_obs[-1]]) == pytest.approx(goals)
    best = rewards[-1]
    assert best == pytest.approx(2.0 * n)  # every term 1 / (0 + 0.5): the maximum
    # heading straight overshoots radius 11.18 by 0.82: n / (0.82^2 + 0.5)
    _, straight, _ = rollout(env, lambda t, o: straight_actions(goals))
    assert straight[-1] == pytest.approx(n / ((12 - math.sqrt(125)) ** 2 + 0.5))
    rng = np.random.default_rng(0)
    rand = [rollout(env, lambda t, o: [rng.uniform(-1, 1, 1) for _ in range(n)])[1][-1] for _ in range(200)]
    assert best > max(rand) and straight[-1] > float(np.mean(rand))


def test_seeds_reproduce() -> None:
    for task in ("point-robot", "robot-navigation-sparse"):
        runs = []
        for _ in range(2):
            env = make_env(task)
            rng = np.random.default_rng(3)
            runs.append(rollout(env, lambda t, o: [rng.uniform(-1, 1, 1) for _ in range(env.spec.n_agents)], seed=42))
        assert runs[0][1] == runs[1][1]
        assert all(np.array_equal(a, b) for x, y in zip(runs[0][0], runs[1][0]) for a, b in zip(x, y))


def test_observation_contains_nothing_of_the_others() -> None:
    env = make_env("robot-navigation-sparse", 3)
    env.reset(0)
    base = None
    for other in (-1.0, 0.0, 1.0):  # agents 1 and 2 vary, agent 0 fixed
        env.reset(0)
        for _ in range(5):
            res = env.step([np.array([0.25]), np.array([other]), np.array([-other])])
        if base is None:
            base = res.observations[0]
        assert np.array_equal(res.observations[0], base)
    assert terminal_reward(np.zeros((1, 2)), np.array([[3.0, 4.0]]), 0.3) == pytest.approx(1 / (25**0.3 + 0.5))
    assert terminal_reward(np.zeros((1, 2)), np.array([[3.0, 4.0]]), 1.0) == pytest.approx(1 / 25.5)


def test_robot_modes_translation_and_product_reward() -> None:
    from macfn_bridge.envs.point import MODES_CENTRES, MODES_EPISODE_LEN, mode_closeness

    env = make_env("robot-modes-sparse", 2)
    s = env.spec
    assert s.episode_len == MODES_EPISODE_LEN == 4 and s.action_dims == [2, 2] and s.obs_dims == [3, 3] and s.state_dim == 5
    assert s.arena is not None and s.arena.proportional_target
    # Both robots straight onto two different modes: R = (0.1 + 3)^2 up to the other bumps.
    plans = [np.array([0.375, 0.375]), np.array([-0.375, 0.375])]
    all_obs, rewards, dones = rollout(env, lambda t, o: plans)
    assert dones == [False] * 3 + [True] and rewards[:3] == [0.0] * 3
    assert np.allclose(all_obs[-1][0], [1.5, 1.5, 1.0]) and np.allclose(all_obs[-1][1], [-1.5, 1.5, 1.0])
    assert rewards[-1] == pytest.approx(3.1**2, rel=1e-6)
    # The reward is the product of the robots' factors, each 0.1 far from every mode.
    assert float(mode_closeness(np.array([0.0, 0.0]))) == pytest.approx(0.1 + 3 * 4 * math.exp(-4.5 / 0.18), rel=1e-9)
    assert len(MODES_CENTRES) == 4
    rng = np.random.default_rng(0)
    rand = [rollout(env, lambda t, o: [rng.uniform(-1, 1, 2) for _ in range(2)])[1][-1] for _ in range(200)]
    assert float(np.mean(rand)) < 0.5 < rewards[-1]
