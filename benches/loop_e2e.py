#!/usr/bin/env python3
"""End-to-end loop-mode throughput: runs `macfn launch` on a task with a
fixed budget (paper ratio: one update per two environment steps) and reports,
from the trainer's rounds.csv, environment steps per second while collecting,
updates per second while training, and the share of wall time per phase.

    .venv/bin/python benches/loop_e2e.py                 # both tasks
    .venv/bin/python benches/loop_e2e.py --rounds 2 --episodes 16 --tasks robot-navigation-sparse

Needs scripts/setup.sh to have run (target/release/macfn, .venv).
"""
from __future__ import annotations

import argparse
import csv
import glob
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests", "py"))
import player  # noqa: E402  (the domain table)

LAUNCH = {"robot-navigation-sparse": ("launch/demo.toml", 2), "food-collection-sparse": ("launch/food-collection-sparse.toml", 3)}


def run(task: str, rounds: int, episodes: int, domain: int) -> dict[str, float]:
    launch, n = LAUNCH[task]
    run_dir = os.path.join(ROOT, "target", "bench-runs", f"{task}-{int(time.time())}")
    env = dict(os.environ, MACFN_PYTHON=os.environ.get("MACFN_PYTHON", os.path.join(ROOT, ".venv/bin/python")))
    steps = 12 if task == "robot-navigation-sparse" else 25
    updates = episodes * steps // 2
    cmd = [os.path.join(ROOT, "target/release/macfn"), "launch", launch, "--domain-id", str(domain), "--run-dir", run_dir,
           "--set", f"rounds={rounds}", "--set", f"episodes_per_round={episodes}", "--set", f"first_round_episodes={episodes}", "--set", f"updates_per_round={updates}",
           "--set", "eval_episodes=4"]
    t0 = time.time()
    out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.time() - t0
    if out.returncode != 0:
        sys.exit(f"{task}: macfn launch failed ({out.returncode}):\n{out.stderr[-3000:]}")
    rows = list(csv.DictReader(open(os.path.join(run_dir, "rounds.csv"))))
    f = lambda k: sum(float(r[k]) for r in rows)
    collect, read, train, deploy = f("collect_s"), f("read_s"), f("train_s"), f("deploy_s")
    loop = collect + read + train + deploy
    env_steps = sum(float(r["env_steps_per_s"]) * float(r["collect_s"]) for r in rows)
    return {
        "task": task, "agents": n, "rounds": rounds, "episodes": episodes, "updates": updates, "wall_s": wall,
        "env_steps_per_s": env_steps / collect, "updates_per_s": f("updates") / train,
        "collect": collect / loop, "read": read / loop, "train": train / loop, "deploy": deploy / loop,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="+", default=list(LAUNCH))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=32, help="flow-sampled episodes per round")
    ap.add_argument("--domain", type=int, help="task k runs in ROS domain DOMAIN + k (default: the bench_loop_e2e block of tests/domains.toml)")
    a = ap.parse_args()
    print("| task | N | rounds x episodes | updates/round | env steps/s (collecting) | updates/s (training) | collect | read bag | train | deploy | wall s |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    if a.domain is None and len(a.tasks) > player.domain_count("bench_loop_e2e"):
        sys.exit("more tasks than ids in the bench_loop_e2e block of tests/domains.toml")
    for k, t in enumerate(a.tasks):
        r = run(t, a.rounds, a.episodes, a.domain + k if a.domain is not None else player.domain("bench_loop_e2e", k))
        print(f"| {t} | {r['agents']} | {a.rounds} x {a.episodes} | {r['updates']} | {r['env_steps_per_s']:.0f} | {r['updates_per_s']:.1f} | "
              f"{100*r['collect']:.0f}% | {100*r['read']:.1f}% | {100*r['train']:.0f}% | {100*r['deploy']:.1f}% | {r['wall_s']:.0f} |")


if __name__ == "__main__":
    main()
