"""How a run's greedy (noise-free) MPE policies act: read back from its bags (for the
baselines' credibility probes). For the last greedy test round of each run directory, per agent over its
episodes: the mean force |u| (mpe2: u = (a[2] - a[1], a[4] - a[3]) of the Box(0, 1, (5,))
action), how constant its direction is within an episode (|mean_t u| / mean_t |u|: 1 for a fixed
drift whatever the state, about 0.2 for independent uniform actions over 25 steps), the share of
action elements within 0.01 of the box's edges, the action's std within an episode and across
episodes, and the mean action.

    .venv/bin/python benches/greedy_actions.py runs/<grid>/<task>/<method>/seed0 [RUN_DIR ...]
"""

from __future__ import annotations

import argparse
import glob
import os
import sys

import numpy as np
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

ACT_DIM = 5  # mpe2's (no-op, -x, +x, -y, +y)


def last_greedy_bag(run_dir: str) -> str | None:
    """The newest bag of `run_dir` whose command is a greedy test round."""
    for path in sorted(glob.glob(os.path.join(run_dir, "bags", "run_*.mcap")), reverse=True):
        with open(path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages():
                if channel.topic.endswith("macfn/command") and b'"mode":"greedy"' in message.data:
                    return path
    return None


def actions(path: str) -> dict[int, np.ndarray]:
    """Per agent, its recorded actions in order (JointState.effort)."""
    per: dict[int, list[list[float]]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.topic.endswith("/action") and "agent_" in channel.topic:
                agent = int(channel.topic.split("agent_")[1].split("/")[0])
                per.setdefault(agent, []).append(list(deserialize_message(message.data, JointState).effort))
    return {i: np.array(v) for i, v in per.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dirs", nargs="+")
    ap.add_argument("--episode-len", type=int, default=25, help="steps per episode (MPE: 25)")
    a = ap.parse_args()
    failed = False
    for run_dir in a.run_dirs:
        bag = last_greedy_bag(run_dir)
        if bag is None:
            print(f"{run_dir}: no bag with a greedy test round under {run_dir}/bags", file=sys.stderr)
            failed = True
            continue
        print(f"{run_dir} ({os.path.basename(bag)})")
        for agent, acts in sorted(actions(bag).items()):
            if acts.ndim != 2 or acts.shape[1] != ACT_DIM or len(acts) < a.episode_len:
                print(f"  agent {agent}: {acts.shape} actions, not {ACT_DIM}-dimensional MPE episodes of {a.episode_len} steps", file=sys.stderr)
                failed = True
                continue
            eps = acts[: len(acts) // a.episode_len * a.episode_len].reshape(-1, a.episode_len, ACT_DIM)
            u = np.stack([eps[..., 2] - eps[..., 1], eps[..., 4] - eps[..., 3]], -1)
            norm = np.linalg.norm(u, axis=-1)
            constancy = np.linalg.norm(u.mean(1), axis=-1) / np.maximum(norm.mean(1), 1e-12)
            edges = ((eps < 0.01) | (eps > 0.99)).mean()
            print(
                f"  agent {agent}: {len(eps)} episodes, |u| {norm.mean():.2f}, direction constancy {constancy.mean():.2f}, "
                f"at the box's edges {edges:.2f}, std within an episode {eps.std(1).mean():.3f}, across episodes "
                f"{eps.mean(1).std(0).mean():.3f}, mean action {np.round(eps.reshape(-1, ACT_DIM).mean(0), 2).tolist()}"
            )
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
