#!/usr/bin/env python3
"""The untrained networks' greedy test return, beside the grid's before and after figures.

A grid run's "before training" return is the uniform policy (the agents hold no weights at that
test). What the networks do before any update is a different figure: an untrained actor is a
near-constant action, an untrained Q_i's CEM argmax and an untrained flow's greedy pick are
whatever their initialisation prefers. Every run keeps its untrained networks in `untrained/`;
this script runs `macfn eval` on each (the real bridge and one agent node per agent, noise-free,
the run's task, agent count and bridge seed) and prints one table row per run:

    run | uniform before (the run's 16 test episodes) | untrained (EPISODES episodes) | after (16)

    . scripts/env.sh && .venv/bin/python benches/untrained.py [--runs runs/small] [--episodes 64]
        [--domain-id 85] [--only GLOB]

The test episodes differ between the three columns (the bridge's RNG has moved on), so they are
three draws from one task's start distribution, not the same episodes.
"""

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=Path, default=Path("runs/small"), help="grid run directories (default: runs/small)")
    ap.add_argument("--episodes", type=int, default=64, help="greedy episodes per untrained evaluation (default: 64)")
    ap.add_argument("--domain-id", type=int, default=85, help="ROS domain of the evaluations (benches: 80-99)")
    ap.add_argument("--only", default="*/*/seed*", help="run directories under --runs, as a glob (default: every run)")
    ap.add_argument("--macfn", default="target/release/macfn", help="the macfn binary")
    args = ap.parse_args()

    runs = sorted(p.parent for p in args.runs.glob(f"{args.only}/untrained") if (p.parent / "summary.json").exists())
    if not runs:
        print(f"no finished run with an untrained/ directory under {args.runs}/{args.only}", file=sys.stderr)
        return 1
    print("| run | uniform before (16) | untrained networks | after (16) |")
    print("|---|---|---|---|")
    for run in runs:
        spec = json.loads((run / "experiment.json").read_text())
        summary = json.loads((run / "summary.json").read_text())
        out = run / "untrained_eval"
        cmd = [
            args.macfn, "eval",
            "--weights", str(run / "untrained"),
            "--task", spec["task"],
            "--episodes", str(args.episodes),
            "--sampled", "0",
            "--seeds", str(spec["seed"]),
            "--domain-id", str(args.domain_id),
            "--out", str(out),
        ]  # fmt: skip
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            print(f"{run}: macfn eval failed ({done.returncode}):\n{done.stderr[-2000:]}", file=sys.stderr)
            return 1
        ev = json.loads((out / "eval.json").read_text())
        before = summary["greedy_returns_before"]
        print(
            f"| {spec['id']} | {statistics.fmean(before):.3f} ± {statistics.pstdev(before):.3f} "
            f"| {ev['greedy_return_mean']:.3f} ± {ev['greedy_return_std']:.3f} ({ev['greedy_episodes']}) "
            f"| {summary['greedy_return_after']:.3f} |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
