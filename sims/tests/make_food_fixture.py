"""Dump food-collection-sparse (and predator-prey-sparse) episodes of the Python env (sim_bridge/macfn_bridge/envs/mpe.py,
mpe2 simple_spread physics) for the Rust re-implementation `macfn_sims::mpe::FoodCollection`
to replay (sims/src/tests/food.rs).

    PYTHONPATH=sim_bridge /work/main/.venv/bin/python sims/tests/make_food_fixture.py

Each case fixes the layout (agent and food positions set after reset, velocities zero) and
an action sequence (25 joint actions, in [0, 1]^5 per agent), and records every observation,
state and reward the env produces. Cases: a spread layout with random actions, agents that
start overlapping (contact forces at every step), agents driven into each other at full
force, foods hidden and seen as agents move, N = 4, and a case with a larger view radius
left out (the task's radius is fixed at 1.0).
"""

from __future__ import annotations

import pathlib

import numpy as np

from macfn_bridge.envs.mpe import EPISODE_LEN, FoodCollectionSparse, PredatorPreySparse


def run(n: int, agents: np.ndarray, foods: np.ndarray, actions: np.ndarray, name: str) -> dict:
    env = FoodCollectionSparse(n_agents=n)
    env.reset(0)
    for a, p in zip(env.world.agents, agents):
        a.state.p_pos = np.array(p, dtype=np.float64)
        a.state.p_vel = np.zeros(2)
    for lm, p in zip(env.world.landmarks, foods):
        lm.state.p_pos = np.array(p, dtype=np.float64)
    obs = [np.asarray(o).tolist() for o in env.observations()]
    out = {"name": name, "n": n, "agents": agents.tolist(), "foods": foods.tolist(), "actions": actions.tolist(),
           "obs": [obs], "states": [env.state().tolist()], "rewards": []}
    for t in range(EPISODE_LEN):
        res = env.step([actions[t, i] for i in range(n)])
        out["obs"].append([np.asarray(o).tolist() for o in res.observations])
        out["states"].append(env.state().tolist())
        out["rewards"].append(float(res.reward))
    return out


def run_prey(n: int, bodies: np.ndarray, landmarks: np.ndarray, actions: np.ndarray, name: str) -> dict:
    """predator-prey-sparse: `bodies` are the N predators then the prey ("agents" in the
    text), `landmarks` the two obstacles ("foods" in the text)."""
    env = PredatorPreySparse(n_agents=n)
    env.reset(0)
    for a, p in zip(env.world.agents, bodies):
        a.state.p_pos = np.array(p, dtype=np.float64)
        a.state.p_vel = np.zeros(2)
    for lm, p in zip(env.world.landmarks, landmarks):
        lm.state.p_pos = np.array(p, dtype=np.float64)
    out = {"name": name, "n": n, "agents": bodies.tolist(), "foods": landmarks.tolist(), "actions": actions.tolist(),
           "obs": [[np.asarray(o).tolist() for o in env.observations()]], "states": [env.state().tolist()], "rewards": []}
    for t in range(EPISODE_LEN):
        res = env.step([actions[t, i] for i in range(n)])
        out["obs"].append([np.asarray(o).tolist() for o in res.observations])
        out["states"].append(env.state().tolist())
        out["rewards"].append(float(res.reward))
    return out


def to_text(cases: list[dict]) -> str:
    """One record a line, `key numbers...` (Python's repr of each float64, so the Rust side
    needs no JSON parser): `case NAME N`, `agents`, `foods` (flattened positions), then per step
    t `obs t i ...`, `state t ...`, and for t < 25 `action t i ...` and `reward t r`."""
    f = lambda xs: " ".join(repr(float(x)) for x in xs)  # noqa: E731
    lines = [f"# {EPISODE_LEN} steps, view radius 1.0; made by sims/tests/make_food_fixture.py"]
    for c in cases:
        lines += [f"case {c['name']} {c['n']}", "agents " + f(np.ravel(c["agents"])), "foods " + f(np.ravel(c["foods"]))]
        for t in range(EPISODE_LEN + 1):
            lines += [f"obs {t} {i} " + f(o) for i, o in enumerate(c["obs"][t])]
            lines.append(f"state {t} " + f(c["states"][t]))
            if t < EPISODE_LEN:
                lines += [f"action {t} {i} " + f(a) for i, a in enumerate(c["actions"][t])]
                lines.append(f"reward {t} {c['rewards'][t]!r}")
    return "\n".join(lines) + "\n"


def main() -> None:
    rng = np.random.default_rng(20261)
    cases = []
    # 1. a spread layout, uniform random actions
    agents = np.array([[-0.6, -0.5], [0.7, 0.2], [0.1, 0.8]])
    foods = np.array([[-0.2, -0.9], [0.9, -0.4], [-0.5, 0.6]])
    cases.append(run(3, agents, foods, rng.uniform(0, 1, (EPISODE_LEN, 3, 5)), "spread-random"))
    # 2. agents overlapping at the start (sizes 0.15: contact below distance 0.3), random actions
    agents = np.array([[0.0, 0.0], [0.1, 0.05], [-0.05, 0.12]])
    foods = np.array([[0.5, 0.5], [-0.8, 0.3], [0.2, -0.95]])
    cases.append(run(3, agents, foods, rng.uniform(0, 1, (EPISODE_LEN, 3, 5)), "overlap-random"))
    # 3. two agents pushed into each other at full force, the third steered in a square
    agents = np.array([[-0.5, 0.0], [0.5, 0.0], [0.0, -0.7]])
    foods = np.array([[0.0, 0.0], [0.95, 0.95], [-0.95, -0.95]])
    acts = np.zeros((EPISODE_LEN, 3, 5))
    acts[:, 0, 2] = 1.0  # +x
    acts[:, 1, 1] = 1.0  # -x
    for t in range(EPISODE_LEN):
        acts[t, 2, [2, 4, 1, 3][(t // 6) % 4]] = 1.0
    acts[:, :, 0] = 0.3  # the no-op entry does nothing
    cases.append(run(3, agents, foods, acts, "head-on"))
    # 4. N = 4, entities near the view radius, random actions
    agents = np.array([[-0.9, -0.9], [0.9, 0.9], [-0.9, 0.9], [0.05, 0.0]])
    foods = np.array([[0.0, 0.0], [0.1, 0.99], [-0.9, -0.1], [1.0, -1.0]])
    cases.append(run(4, agents, foods, rng.uniform(0, 1, (EPISODE_LEN, 4, 5)), "n4-random"))
    # 5. a fresh mpe2 layout (reset seed 7), extreme actions (0 or 1 per entry)
    env = FoodCollectionSparse(n_agents=3)
    env.reset(7)
    agents = np.array([a.state.p_pos for a in env.world.agents])
    foods = np.array([lm.state.p_pos for lm in env.world.landmarks])
    cases.append(run(3, agents, foods, (rng.uniform(0, 1, (EPISODE_LEN, 3, 5)) > 0.5).astype(float), "seed7-bangbang"))
    path = pathlib.Path(__file__).parent / "data" / "food_fixture.txt"
    path.write_text(to_text(cases))
    print(f"wrote {path} ({len(cases)} cases); returns {[round(c['rewards'][-1], 4) for c in cases]}")
    # predator-prey-sparse: predators chasing (full force towards the prey's start), random
    # actions with a predator next to a landmark, and the prey pushed at the wall; N = 4
    prey_cases = []
    bodies = np.array([[-0.5, -0.5], [0.6, -0.4], [0.0, 0.7], [0.1, 0.1]])
    landmarks = np.array([[0.3, 0.0], [-0.4, 0.3]])
    acts = np.zeros((EPISODE_LEN, 3, 5))
    acts[:, 0, [2, 4]] = 1.0
    acts[:, 1, [1, 4]] = 1.0
    acts[:, 2, 3] = 1.0
    prey_cases.append(run_prey(3, bodies, landmarks, acts, "chase"))
    bodies = np.array([[0.35, 0.1], [-0.9, 0.9], [0.9, 0.9], [0.95, -0.85]])
    landmarks = np.array([[0.3, -0.2], [-0.7, -0.7]])
    prey_cases.append(run_prey(3, bodies, landmarks, rng.uniform(0, 1, (EPISODE_LEN, 3, 5)), "random-wall"))
    bodies = np.array([[-0.2, -0.2], [0.2, 0.2], [-0.8, 0.5], [0.5, -0.8], [0.0, 0.0]])
    landmarks = np.array([[0.6, 0.6], [-0.6, -0.6]])
    prey_cases.append(run_prey(4, bodies, landmarks, rng.uniform(0, 1, (EPISODE_LEN, 4, 5)), "n4-surround"))
    path = pathlib.Path(__file__).parent / "data" / "prey_fixture.txt"
    path.write_text(to_text(prey_cases).replace("made by", "predator-prey-sparse (agents: predators then the prey; foods: the landmarks); made by", 1))
    print(f"wrote {path} ({len(prey_cases)} cases); returns {[round(c['rewards'][-1], 4) for c in prey_cases]}")


if __name__ == "__main__":
    main()
