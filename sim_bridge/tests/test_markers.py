"""`--markers`: the scene as visualization_msgs/MarkerArray on /macfn/markers and a
geometry_msgs/PoseStamped per agent on /agent_<i>/pose, frame world, checked over real DDS
against the global state the bridge published with the same stamp; and offline (no DDS)
against the env (scene.py, markers.py)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from visualization_msgs.msg import Marker, MarkerArray

from fake_agents import NS, Domain, start_run, stop
from macfn_bridge.envs import make_env
from macfn_bridge.markers import Painter, RateLimit
from macfn_bridge.scene import Scene, layout_of

STEP_NS = 10_000_000
HZ = 50.0


def mpe_action(i: int, t: int) -> list[float]:
    return [0.5 + 0.45 * math.sin(1.3 * t + 0.7 * i + k) for k in range(5)]


# task -> (agents, episodes, T, policy, {marker namespace: state labels of its entities} or fixed points)
TASKS: dict[str, tuple[int, int, int, Any]] = {
    "robot-navigation-sparse": (2, 20, 12, lambda i, t: [0.6 if (t + i) % 2 else -0.4]),
    "food-collection-sparse": (3, 6, 25, mpe_action),
    "predator-prey-sparse": (3, 6, 25, mpe_action),
}


def xy(labels: list[str], state: list[float], x: str, y: str) -> tuple[float, float]:
    return state[labels.index(x)], state[labels.index(y)]


def expected_entities(task: str, labels: list[str], state: list[float]) -> dict[str, list[tuple[float, float]]]:
    """The non-agent entities of a task, by marker namespace, straight from the state labels."""
    if task == "robot-navigation-sparse":
        return {"destinations": [(5.0, 10.0), (10.0, 5.0)]}
    if task == "food-collection-sparse":
        return {"foods": [xy(labels, state, f"food{j}_x", f"food{j}_y") for j in range(3)]}
    return {"prey": [xy(labels, state, "prey_x", "prey_y")], "landmarks": [xy(labels, state, f"landmark{j}_x", f"landmark{j}_y") for j in range(2)]}


def by_ns(m: Any) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for x in m.markers:
        out.setdefault(x.ns, []).append(x)
    return out


def test_rate_limit() -> None:
    r = RateLimit(4.0)  # a period of 0.25 s, exact in binary
    assert r.due(1.0) and not r.due(1.2) and r.due(1.25) and not r.due(1.4) and r.due(1.6) and not r.due(1.75)
    with pytest.raises(ValueError, match="rate must be positive"):
        RateLimit(0.0)


def test_painter_offline_matches_the_env() -> None:
    """food-collection-sparse, seed 4: after each step the markers sit on mpe2's own positions."""
    env = make_env("food-collection-sparse", 3)
    lay = layout_of(env)
    assert lay is not None and lay.view_radius == 1.0 and layout_of(make_env("reacher-2x1-sparse")) is None
    scene = Scene.of(lay)
    painter = Painter(scene)
    env.reset(4)
    scene.add(env.state())
    vel = [np.zeros(2)] * 3
    for t in range(1, 6):
        env.step([np.array(mpe_action(i, t)) for i in range(3)])
        scene.add(env.state())
        markers, poses = painter.paint(7 * NS + t * STEP_NS)
        g = by_ns(markers)
        world: Any = env
        agents = [a.state.p_pos for a in world.world.agents]
        foods = [lm.state.p_pos for lm in world.world.landmarks]
        assert [(m.pose.position.x, m.pose.position.y) for m in g["agents"]] == [tuple(p) for p in agents]
        assert [(m.pose.position.x, m.pose.position.y) for m in g["foods"]] == [tuple(p) for p in foods]
        assert [len(m.points) for m in g["trails"]] == [t + 1] * 3
        assert [(m.scale.x, m.type) for m in g["view_radius"]] == [(2.0, Marker.CYLINDER)] * 3
        assert [(p.pose.position.x, p.pose.position.y) for p in poses] == [tuple(p) for p in agents]
        for p, v in zip(poses, vel):  # mpe2 moved each agent by its velocity before the step: that is its heading
            yaw = 2 * math.atan2(p.pose.orientation.z, p.pose.orientation.w)
            assert yaw == pytest.approx(math.atan2(v[1], v[0]) if v.any() else 0.0, abs=1e-9)
        vel = [a.state.p_vel.copy() for a in world.world.agents]
    scene.reset()
    assert all(not t for t in scene.trails)


@pytest.mark.parametrize("task", list(TASKS))
def test_markers_and_poses_follow_the_state(tmp_path: Path, cleanup, domain: Domain, task: str) -> None:
    n, episodes, T, act = TASKS[task]
    ros_domain = domain({"robot-navigation-sparse": "pytest_bridge_markers_nav", "food-collection-sparse": "pytest_bridge_markers_food",
                         "predator-prey-sparse": "pytest_bridge_markers_prey"}[task])  # fmt: skip
    log = tmp_path / "bridge.log"
    listen = [(MarkerArray, "markers", None)] + [(PoseStamped, "pose", i) for i in range(n)]
    agents, bridge = start_run(cleanup, ros_domain, n, lambda i, ns, o: [act(i, (ns % NS) // STEP_NS)], log,
                               "--task", task, "--agents", str(n), "--markers", "--markers-hz", str(HZ), listen=listen)  # fmt: skip
    agents.command({"op": "run", "command": 1, "episodes": episodes, "mode": "sample"})
    agents.wait_for(lambda: len(agents.done_events()) >= 1, 60, "command_done")
    marks, poses = agents.heard["/macfn/markers"], [agents.heard[f"/agent_{i}/pose"] for i in range(n)]
    agents.wait_for(lambda: all(len(p) == len(marks) for p in poses), 5, "a pose per agent with every marker array")
    agents.command({"op": "shutdown", "command": 2})
    assert stop(bridge) == 0, log.read_text()
    assert agents.done_events()[0]["aborted"] == 0

    labels = make_env(task, n).spec.state_labels
    states = agents.state_values
    starts = sorted(ns for ns in states if ns % NS == 0)
    assert len(starts) == episodes and len(marks) >= 2
    for m in marks:
        stamp = m.markers[0].header.stamp
        ns = stamp.sec * NS + stamp.nanosec
        state = states[ns]  # every marker array shows a state the bridge published
        t = (ns % NS) // STEP_NS
        assert all(x.header.frame_id == "world" and x.header.stamp == stamp for x in m.markers)
        g = by_ns(m)
        pos = [xy(labels, state, f"x_{i}", f"y_{i}") for i in range(n)]
        assert [x.id for x in g["agents"]] == list(range(n)) and [x.id for x in g["agent_ids"]] == list(range(n))
        assert [(x.pose.position.x, x.pose.position.y) for x in g["agents"]] == pos
        assert [x.text for x in g["agent_ids"]] == [str(i) for i in range(n)]
        # trails: every position of this episode so far, from the origin state to this one
        base = ns - t * STEP_NS
        trail = [[xy(labels, states[base + k * STEP_NS], f"x_{i}", f"y_{i}") for k in range(t + 1)] for i in range(n)]
        assert [[(p.x, p.y) for p in x.points] for x in g["trails"]] == [tr if t else [] for tr in trail]
        for kind, where in expected_entities(task, labels, state).items():
            assert [x.id for x in g[kind]] == list(range(len(where)))
            assert [(x.pose.position.x, x.pose.position.y) for x in g[kind]] == where
        assert ("view_radius" in g) == (task == "food-collection-sparse")
        if "view_radius" in g:
            assert [(x.pose.position.x, x.pose.position.y, x.scale.x) for x in g["view_radius"]] == [(a, b, 2.0) for a, b in pos]
    mark_stamps = [m.markers[0].header.stamp for m in marks]
    for i in range(n):
        assert [p.header.stamp for p in poses[i]] == mark_stamps and all(p.header.frame_id == "world" for p in poses[i])
        for p in poses[i]:
            ns = p.header.stamp.sec * NS + p.header.stamp.nanosec
            assert (p.pose.position.x, p.pose.position.y) == xy(labels, states[ns], f"x_{i}", f"y_{i}")
    # at most HZ a second of wall time while the episodes ran
    t0, t1 = agents.obs[0][0][2], agents.obs[0][-1][2]
    assert len(marks) <= HZ * (t1 - t0) + 2, (len(marks), t1 - t0)
