"""Lockstep steps/s of the bridge with markers off and on (`--markers --markers-hz HZ`), the
same trivial agents as benches/bridge_lockstep.py (one process, CDR bytes in and out),
the configurations interleaved over `--repeat` rounds so that a load change on the host
hits them all alike.

    flock /tmp/macfn-dds.lock .venv/bin/python sim_bridge/bench_markers.py [--task robot-navigation-sparse]
        [--agents 2] [--episodes 200] [--hz 10 100 1000] [--repeat 3]

Domains: the bench_bridge_lockstep block of tests/domains.toml (one id per configuration).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "sim_bridge"))
sys.path.insert(0, str(ROOT / "tests" / "py"))
sys.path.insert(0, str(ROOT / "benches"))
import player  # noqa: E402  (the domain table)
from bridge_lockstep import TrivialAgents  # noqa: E402


def run(task: str, n: int, episodes: int, domain: int, hz: float | None) -> tuple[float, float]:
    """(lockstep steps/s from the first start event to command_done, the bridge's own
    publishing time per step in seconds: its `timing.publish_s`, which includes the markers)."""
    agents = TrivialAgents(domain, task, n)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "sim_bridge"), env.get("PYTHONPATH", "")])
    extra = [] if hz is None else ["--markers", "--markers-hz", str(hz)]
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "macfn_bridge", "--task", task, "--agents", str(n), "--episodes", str(episodes),
             "--action-timeout", "10", *extra],
            env=env, stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        try:
            if not agents.serve_until_done(180):
                raise TimeoutError(f"{task} N = {n} hz {hz}: no command_done within 180 s")
            proc.wait(30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            agents.close()
    evs = agents.events
    t0 = next(t for t, e in evs if e["event"] == "start")
    t1 = next(t for t, e in evs if e["event"] == "command_done")
    steps = sum(e["steps"] for _, e in evs if e["event"] == "end")
    done = next(e for _, e in evs if e["event"] == "command_done")
    return steps / (t1 - t0), done["timing"]["publish_s"] / max(done["timing"]["steps"], 1)


def paint_cost(task: str, n: int, steps: int = 2000) -> float:
    """Seconds per marker publish without DDS: `Painter.paint` and rclpy's serialisation of
    the MarkerArray and the N poses (what `Publisher.publish` does before handing bytes to DDS)."""
    import time

    import numpy as np
    from rclpy.serialization import serialize_message

    from macfn_bridge.envs import make_env
    from macfn_bridge.markers import Painter
    from macfn_bridge.scene import Scene, layout_of

    env = make_env(task, n)
    layout = layout_of(env)
    assert layout is not None
    scene = Scene.of(layout)
    painter = Painter(scene)
    s = env.spec
    acts = [(np.asarray(lo) + np.asarray(hi)) / 2 for lo, hi in zip(s.action_low, s.action_high)]
    env.reset(0)
    scene.add(env.state())
    total = 0.0
    for k in range(steps):
        if k % s.episode_len == 0:
            env.reset(k)
            scene.reset()
        else:
            env.step(acts)
        scene.add(env.state())
        t0 = time.perf_counter()
        markers, poses = painter.paint(k)
        serialize_message(markers)
        for m in poses:
            serialize_message(m)
        total += time.perf_counter() - t0
    return total / steps


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="robot-navigation-sparse")
    p.add_argument("--agents", type=int, default=2)
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--hz", type=float, nargs="+", default=[10.0, 100.0, 1000.0])
    p.add_argument("--repeat", type=int, default=3)
    a = p.parse_args()
    cost = paint_cost(a.task, a.agents)
    print(f"one marker publish (paint + serialise, no DDS): {cost * 1e6:.0f} us, i.e. {cost * 10:.2%} of a second at 10 Hz")
    configs: list[float | None] = [None, *a.hz]
    if len(configs) > player.domain_count("bench_bridge_lockstep"):
        p.error(f"at most {player.domain_count('bench_bridge_lockstep') - 1} rates (one domain each)")
    rates: dict[float | None, list[float]] = {c: [] for c in configs}
    publish: dict[float | None, list[float]] = {c: [] for c in configs}
    for _ in range(a.repeat):
        for k, c in enumerate(configs):
            sps, pub = run(a.task, a.agents, a.episodes, player.domain("bench_bridge_lockstep", k), c)
            rates[c].append(sps)
            publish[c].append(pub)
    print(f"task {a.task}, N = {a.agents}, {a.episodes} episodes per run, {a.repeat} interleaved runs each")
    print("| markers | lockstep steps/s, median | runs | vs off | bridge publish time per step, median (us) |")
    print("| --- | --- | --- | --- | --- |")
    off = statistics.median(rates[None])
    for c in configs:
        med = statistics.median(rates[c])
        name = "off" if c is None else f"on, at most {c:g} Hz"
        pub = statistics.median(publish[c]) * 1e6
        print(f"| {name} | {med:.0f} | {', '.join(f'{x:.0f}' for x in rates[c])} | {med / off - 1:+.1%} | {pub:.0f} |")


if __name__ == "__main__":
    main()
