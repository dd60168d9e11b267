"""MPE tasks (mpe2) without ROS: shapes and bounds as in the README, the sparse reward,
seeds, what partial observation hides, the scripted prey, the fast step."""

from __future__ import annotations

import numpy as np
import pytest

from macfn_bridge.envs import check_action, make_env
from macfn_bridge.envs.mpe import EPISODE_LEN, VIEW_RADIUS, FoodCollectionSparse, PredatorPreySparse, prey_action

T = 25


def rollout(env, seed: int, rng_seed: int = 0):
    rng = np.random.default_rng(rng_seed)
    obs = [env.reset(seed)]
    states, rewards, dones = [env.state()], [], []
    for _ in range(env.spec.episode_len):
        res = env.step([rng.uniform(0, 1, 5) for _ in range(env.spec.n_agents)])
        obs.append(res.observations)
        states.append(env.state())
        rewards.append(res.reward)
        dones.append(res.done)
    return obs, states, rewards, dones


def closeness(d2, k=0.3, unit=1.0):
    """The oracle: 1 / ((d / unit)^(2k) + 0.5), written out (README, MPE tasks)."""
    return 1.0 / ((np.sqrt(d2) / unit) ** (2 * k) + 0.5)


# task -> (k, distance unit) of its reward, as sim_bridge/README.md states them
FORMS = {
    "food-collection-sparse": (1.0, 0.3),
    "predator-prey-sparse": (1.0, 1.0),
}


@pytest.mark.parametrize("task,n,obs_dim,state_dim", [
    ("food-collection-sparse", 3, 20, 19), ("food-collection-sparse", 4, 26, 25), ("food-collection-sparse", 5, 32, 31),
    ("predator-prey-sparse", 3, 17, 21), ("predator-prey-sparse", 4, 19, 25), ("predator-prey-sparse", 5, 21, 29),
])  # fmt: skip
def test_shapes_bounds_and_sparse_reward(task: str, n: int, obs_dim: int, state_dim: int) -> None:
    # README: food obs 6N + 2, state 6N + 1; prey obs 2N + 11, state 4N + 9; actions [0, 1]^5
    env = make_env(task, n)
    s = env.spec
    assert s.n_agents == n and s.episode_len == EPISODE_LEN == T
    assert s.obs_dims == [obs_dim] * n and s.state_dim == state_dim
    assert s.action_dims == [5] * n and s.action_low == [[0.0] * 5] * n and s.action_high == [[1.0] * 5] * n
    assert s.action_labels[0] == ["noop", "-x", "+x", "-y", "+y"]
    assert check_action(s, 0, np.array([0.0, 1.0, 0.5, 0.0, 1.0])) is None
    assert check_action(s, 0, np.array([0.0, 1.1, 0.5, 0.0, 1.0])) is not None
    obs, states, rewards, dones = rollout(env, seed=3)
    for t, (o, st) in enumerate(zip(obs, states)):
        assert [x.shape for x in o] == [(obs_dim,)] * n and st.shape == (state_dim,)
        assert all(x[-1] == pytest.approx(t / T) for x in o) and st[-1] == pytest.approx(t / T)
    assert rewards[:-1] == [0.0] * (T - 1) and dones == [False] * (T - 1) + [True]
    assert rewards[-1] > 0
    with pytest.raises(RuntimeError):
        env.step([np.zeros(5)] * n)


@pytest.mark.parametrize("n", [3, 5])
def test_food_reward_is_the_documented_formula(n: int) -> None:
    task = "food-collection-sparse"
    env = make_env(task, n)
    assert env.spec.task == task
    k, unit = FORMS[task]
    _, states, rewards, _ = rollout(env, seed=5)
    st = states[-1]  # (x, y, vx, vy) per agent, then foods (x, y), then t
    pos = st[: 4 * n].reshape(n, 4)[:, :2]
    foods = st[4 * n : 6 * n].reshape(n, 2)
    d2 = ((pos[:, None] - foods[None]) ** 2).sum(axis=2)  # (agents, foods)
    assert rewards[-1] == pytest.approx(float(closeness(d2.min(axis=0), k, unit).sum()))
    # more foods covered, more reward: one agent on each food beats all agents on one food
    w = env.world  # type: ignore[attr-defined]
    for i, a in enumerate(w.agents):
        a.state.p_pos = foods[i].copy()
    spread = env.reward()  # type: ignore[attr-defined]
    for a in w.agents:
        a.state.p_pos = foods[0].copy()
    assert spread == pytest.approx(2.0 * n) and env.reward() < spread  # type: ignore[attr-defined]


def place(env: FoodCollectionSparse, agents, foods) -> list[np.ndarray]:
    for a, p in zip(env.world.agents, agents):
        a.state.p_pos = np.array(p, dtype=float)
        a.state.p_vel = np.array([0.1, -0.2])
    for lm, p in zip(env.world.landmarks, foods):
        lm.state.p_pos = np.array(p, dtype=float)
    return env.observations()


def test_food_partial_observation_layout_by_hand() -> None:
    env = make_env("food-collection-sparse", 3)
    assert isinstance(env, FoodCollectionSparse) and VIEW_RADIUS == 1.0
    env.reset(0)
    # agent 0 at the origin; food 0 at distance 0.5 (seen), food 1 at exactly 1.0 (seen:
    # bound inclusive), food 2 at 1.5 (hidden); agent 1 at 0.8 (seen), agent 2 at 2.0 (hidden)
    obs = place(env, [(0, 0), (0, 0.8), (2, 0)], [(0.5, 0), (0, -1.0), (1.5, 0)])
    o0 = obs[0]
    assert o0[:4].tolist() == pytest.approx([0.1, -0.2, 0.0, 0.0])
    slots = o0[4:-1].reshape(5, 3)  # food 0, 1, 2, other agents 1, 2
    assert np.allclose(slots, [[1, 0.5, 0], [1, 0, -1.0], [0, 0, 0], [1, 0, 0.8], [0, 0, 0]], atol=1e-12)
    # agent 2 at (2, 0) sees food 2 at (-0.5, 0) and nothing else; its others are agents 0, 1
    slots2 = obs[2][4:-1].reshape(5, 3)
    assert np.allclose(slots2, [[0, 0, 0], [0, 0, 0], [1, -0.5, 0], [0, 0, 0], [0, 0, 0]], atol=1e-12)


def test_food_hidden_entities_leave_no_trace() -> None:
    """Moving what agent 0 cannot see (beyond the radius) changes nothing of its observation,
    while the global state does change."""
    env = make_env("food-collection-sparse", 4)
    env.reset(0)
    rng = np.random.default_rng(0)
    base_agents = [(0, 0), (0.3, 0.3), (2.0, 2.0), (-2, 1)]
    base_foods = [(0.2, -0.4), (1.5, 1.5), (-1.2, -0.5), (0, 3)]
    ref = place(env, base_agents, base_foods)[0]
    ref_state = env.state()
    for _ in range(20):
        agents, foods = list(base_agents), list(base_foods)
        for k in (2, 3):  # hidden agents: anywhere beyond the radius
            ang, r = rng.uniform(0, 2 * np.pi), rng.uniform(1.01, 3)
            agents[k] = (r * np.cos(ang), r * np.sin(ang))
        for j in (1, 2, 3):  # hidden foods
            ang, r = rng.uniform(0, 2 * np.pi), rng.uniform(1.01, 3)
            foods[j] = (r * np.cos(ang), r * np.sin(ang))
        assert np.array_equal(place(env, agents, foods)[0], ref)
        assert not np.array_equal(env.state(), ref_state)
    # and the visible ones do show: moving food 0 changes the observation
    foods = list(base_foods)
    foods[0] = (0.25, -0.4)
    assert not np.array_equal(place(env, base_agents, foods)[0], ref)


def test_food_random_episodes_hide_something() -> None:
    env = make_env("food-collection-sparse", 5)
    obs, _, _, _ = rollout(env, seed=2)
    flags = np.array([o[4:-1].reshape(-1, 3)[:, 0] for step in obs for o in step])
    assert set(np.unique(flags)) <= {0.0, 1.0} and 0.1 < flags.mean() < 0.9


def test_mpe_action_semantics() -> None:
    """Action index 2 pushes +x and 4 pushes +y (mpe2: u = (a2 - a1, a4 - a3)). mpe2 moves
    the position with the velocity *before* the force acts, so the action of step t shows
    in the velocity at t + 1 and in the position from t + 2 on."""
    env = make_env("food-collection-sparse", 3)
    env.reset(0)
    p0 = env.world.agents[0].state.p_pos.copy()  # type: ignore[attr-defined]
    push = [np.array([0, 0, 1.0, 0, 1.0]), np.zeros(5), np.zeros(5)]
    o = env.step(push).observations[0]
    assert o[0] > 0 and o[1] > 0 and np.array_equal(o[2:4], p0)
    o = env.step(push).observations[0]
    assert np.all(o[2:4] > p0)


@pytest.mark.parametrize("task", ["food-collection-sparse", "predator-prey-sparse"])
def test_seeds_reproduce(task: str) -> None:
    a = rollout(make_env(task, 3), seed=11)
    b = rollout(make_env(task, 3), seed=11)
    c = rollout(make_env(task, 3), seed=12)
    assert a[2] == b[2] and a[2] != c[2]
    assert all(np.array_equal(x, y) for sa, sb in zip(a[0], b[0]) for x, y in zip(sa, sb))
    assert all(np.array_equal(x, y) for x, y in zip(a[1], b[1]))


@pytest.mark.parametrize("task", ["food-collection-sparse", "predator-prey-sparse"])
def test_mpe_fast_step_matches_the_parallel_env(task: str) -> None:
    """The hot path (mpe2's _set_action + World.step) moves the world exactly as the
    PettingZoo parallel env does with the same actions."""
    env = make_env(task, 3)
    ref = make_env(task, 3)
    env.reset(4)
    ref.env.reset(seed=4)  # type: ignore[attr-defined]
    rng = np.random.default_rng(1)
    for _ in range(T):
        acts = [rng.uniform(0, 1, 5).astype(np.float32) for _ in range(3)]
        scripted = ref.scripted()  # type: ignore[attr-defined]
        names = ref.env.possible_agents  # type: ignore[attr-defined]
        ref.env.step(dict(zip(names, acts + scripted)))  # type: ignore[attr-defined]
        env.step(acts)
        for a, b in zip(env.world.agents, ref.world.agents):  # type: ignore[attr-defined]
            assert np.array_equal(a.state.p_pos, b.state.p_pos) and np.array_equal(a.state.p_vel, b.state.p_vel)


def test_prey_reward_is_the_documented_formula() -> None:
    task = "predator-prey-sparse"
    k, unit = FORMS[task]
    for n in (3, 4):
        env = make_env(task, n)
        assert env.spec.task == task
        _, states, rewards, _ = rollout(env, seed=8)
        st = states[-1]  # (x, y, vx, vy) per predator, prey (x, y, vx, vy), landmarks, t
        pred = st[: 4 * n].reshape(n, 4)[:, :2]
        prey = st[4 * n : 4 * n + 2]
        assert rewards[-1] == pytest.approx(float(np.mean(closeness(((pred - prey) ** 2).sum(axis=1), k, unit))))


def final_positions(task: str, st: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(agents (n, 2), foods (n, 2) or the prey (2,)) from a task's final state."""
    pos = st[: 4 * n].reshape(n, 4)[:, :2]
    return pos, (st[4 * n : 6 * n].reshape(n, 2) if task == "food-collection-sparse" else st[4 * n : 4 * n + 2])


def earlier_form(task: str, pos: np.ndarray, target: np.ndarray) -> float:
    """The reward form the tasks replaced (README, "Why k = 1"): exponent 0.3, unit 1."""
    if task == "food-collection-sparse":
        return float(closeness(((pos[:, None] - target[None]) ** 2).sum(axis=2).min(axis=0), 0.3, 1.0).sum())
    return float(np.mean(closeness(((pos - target) ** 2).sum(axis=1), 0.3, 1.0)))


@pytest.mark.parametrize("task,ratio,floor", [("food-collection-sparse", 3, 0.5), ("predator-prey-sparse", 2, 0.3)])
def test_the_sharper_rewards_spread_more_than_the_earlier_form(task: str, ratio: float, floor: float) -> None:
    """Why the tasks use k = 1 (README): under uniform actions their sd(log R) is several
    times that of the k = 0.3 form on the same final positions (measured 0.73 vs 0.14 food,
    0.43 vs 0.12 prey)."""
    env = make_env(task, 3)
    ours, earlier = [], []
    for s in range(40):
        _, states, rewards, _ = rollout(env, seed=s, rng_seed=s)
        ours.append(rewards[-1])
        earlier.append(earlier_form(task, *final_positions(task, states[-1], 3)))
    sd, sd_earlier = float(np.std(np.log(ours))), float(np.std(np.log(earlier)))
    assert sd > ratio * sd_earlier and sd > floor, (sd, sd_earlier)


@pytest.mark.parametrize("task", list(FORMS))
def test_the_diversity_rule_is_published_and_fits_the_uniform_policy(task: str) -> None:
    """valid_return: about the uniform policy's 90th percentile return; distance: below the
    distance between two uniform-policy episodes (random layouts), so validity decides."""
    env = make_env(task, 3)
    d = env.spec.diversity
    assert d is not None and env.spec.task_info(0).diversity == d
    runs = [rollout(env, seed=100 + s, rng_seed=s) for s in range(60)]
    returns = np.array([r[2][-1] for r in runs])
    assert 0.02 <= (returns >= d.valid_return).mean() <= 0.25, (returns.mean(), d)
    states = [np.array(r[1]) for r in runs]
    pair = [np.linalg.norm(states[i] - states[i + 1], axis=1).mean() for i in range(0, 60, 2)]
    assert min(pair) > d.distance, (min(pair), d)


def test_prey_is_scripted_and_flees() -> None:
    env = make_env("predator-prey-sparse", 3)
    assert isinstance(env, PredatorPreySparse)
    assert env.spec.n_agents == 3 and len(env.world.agents) == 4 and not env.world.agents[3].adversary
    assert [lm.size for lm in env.world.landmarks] == [0.2, 0.2]
    # flee: predator to the left -> push +x; near the right edge the centre wins
    assert prey_action(np.array([0.0, 0.0]), np.array([[-0.5, 0.0], [0.0, 0.9]])).tolist() == [0, 0, 1, 0, 0]
    assert prey_action(np.array([0.98, 0.0]), np.array([[0.5, 0.0]]))[1] == 1.0  # -x at full force
    # predators that do not move: the prey gets away from the nearest one, stays near the box
    env.reset(1)
    pred, prey = env.predators_and_prey()
    d0 = np.sqrt(((pred - prey) ** 2).sum(axis=1)).min()
    far = []
    for _ in range(T):
        env.step([np.zeros(5)] * 3)
        pred, prey = env.predators_and_prey()
        far.append(np.abs(prey).max())
    assert np.sqrt(((pred - prey) ** 2).sum(axis=1)).min() > d0
    assert max(far) < 1.3
    # the prey is in the state but is no agent: observations are the predators' only
    obs = env.observations()
    assert len(obs) == 3 and env.state()[12:14].tolist() == prey.tolist()
    # predator 0's observation: the prey relative and its velocity, as in simple_tag
    assert obs[0][12:14] == pytest.approx(prey - pred[0])
