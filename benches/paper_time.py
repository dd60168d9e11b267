#!/usr/bin/env python3
"""Time per run of the `paper` preset on this machine, from the rates the `small` grid measured.

A paper run (1M environment steps on MPE, 2M on MaMuJoCo, 100 rounds) takes from hours to more
than a day here, so it is not run whole. Its time is the small grid's measured rates, per task
and method, times the paper preset's budget:

    time = steps x (collect s per step) + updates x (train s per update) + rounds x (rest per round)

- collect s per step: `collect_s / steps` over rounds 2..10 of every seed's `rounds.csv` (the
  policy collects them; round 1 of the MPE tasks is 1,024 uniform-action episodes, which the
  paper preset does not have);
- train s per update: `train_s / updates` over every round (the update's cost does not depend on
  the buffer's size: the batch is 32 episodes in every preset);
- rest per round: the wall time of the run (`experiment_attempts.json`, where it survives) less
  collection, reading, training and deployment, over its rounds: start-up, the 16 greedy test
  episodes of each round, stop (the median over the task's other methods where no run of the
  method has its wall on record: the MPE runs rebuilt from CSV);
- steps of a paper run: its episodes times the mean episode length measured in small (the hopper
  ends early when it falls).

Only the small grid's agent count is measured (N = 2 or 3); the paper's food-collection and
predator-prey runs at N = 4 and 5 are scaled by N / 3 in collection and training (an assumption,
marked `~`). The machine's load during the small runs is in BENCHMARKS.md.

    .venv/bin/python benches/paper_time.py [--results results] [--paper experiments/paper.toml]
"""

import argparse
import csv
import json
import statistics
import sys
import tomllib
from pathlib import Path


def run_rates(run: Path):
    """(collect s, steps collected, train s, updates, rest s, rounds, episodes, steps) of one run,
    rest None where the wall time is not on record."""
    rows = list(csv.DictReader((run / "rounds.csv").open()))
    if not rows:
        return None
    collect = steps = 0.0
    prev_steps = 0.0
    for i, r in enumerate(rows):
        s = float(r["env_steps"])
        if i > 0:
            collect += float(r["collect_s"])
            steps += s - prev_steps
        prev_steps = s
    train = sum(float(r["train_s"]) for r in rows)
    updates = sum(float(r["updates"]) for r in rows)
    phases = sum(float(r[k]) for r in rows for k in ("collect_s", "read_s", "train_s", "deploy_s"))
    rest = None
    attempts = run / "experiment_attempts.json"
    if attempts.exists():
        walls = [a.get("wall_s") for a in json.loads(attempts.read_text())]
        if walls and all(isinstance(w, (int, float)) for w in walls):
            rest = max(sum(walls) - phases, 0.0)
    last = rows[-1]
    return collect, steps, train, updates, rest, len(rows), float(last["episodes_seen"]), float(last["env_steps"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--results", default="results", help="the report's folder with the small grid's run copies")
    ap.add_argument("--paper", default="experiments/paper.toml", help="the paper preset")
    args = ap.parse_args()
    paper = tomllib.loads(Path(args.paper).read_text())
    small = Path(args.results) / "small"
    rounds = paper["budget"]["rounds"]
    seeds = len(paper["seeds"])
    print("| task | N | method | seeds measured | train s/update | collect ms/step | rest s/round | paper run (h) |")
    print("|---|---:|---|---:|---:|---:|---:|---:|")
    grid_h = 0.0
    by_method = dict.fromkeys(paper["methods"], 0.0)
    hours = {}  # (task, N) -> {method: "h"}
    missing = []
    for task in paper["task"]:
        sets = task["set"]
        per_round = sets["episodes_per_round"]
        episodes = sets.get("first_round_episodes", per_round) + (rounds - 1) * per_round
        updates = rounds * sets["updates_per_round"]
        folders = sorted(small.glob(f"{task['task']}-n*"))
        folders = [f for f in folders if f.is_dir()]
        if not folders:
            missing.append(task["task"])
            continue
        measured_n = int(folders[0].name.rsplit("-n", 1)[1])
        per_method = {m: [r for r in (run_rates(d) for d in sorted((folders[0] / m).glob("seed*"))) if r] for m in paper["methods"]}
        task_rests = [r[4] / r[5] for runs in per_method.values() for r in runs if r[4] is not None]
        for method in paper["methods"]:
            runs = per_method[method]
            if not runs:
                missing.append(f"{task['task']} {method}")
                continue
            c = sum(r[0] for r in runs) / sum(r[1] for r in runs)
            t = sum(r[2] for r in runs) / sum(r[3] for r in runs)
            rests = [r[4] / r[5] for r in runs if r[4] is not None]
            rest = statistics.median(rests) if rests else statistics.median(task_rests) if task_rests else 0.0
            length = sum(r[7] for r in runs) / sum(r[6] for r in runs)
            for n in task["agents"]:
                scale = n / measured_n
                secs = episodes * length * c * scale + updates * t * scale + rounds * rest
                grid_h += seeds * secs / 3600
                by_method[method] += seeds * secs / 3600
                mark = "" if n == measured_n else "~"
                hours.setdefault((task["task"], n), {})[method] = f"{mark}{secs / 3600:.1f}"
                rest_s = f"{rest:.1f}" if rests else f"{rest:.1f} (the task's median: no wall on record)"
                print(
                    f"| {task['task']} | {n} | {method.upper()} | {len(runs)} | {t:.3f} | {1000 * c:.2f} | {rest_s} | {mark}{secs / 3600:.1f} |"
                )
    print("\nHours per paper run:\n")
    print("| task | N | " + " | ".join(m.upper() for m in paper["methods"]) + " |")
    print("|---|---:|" + "---:|" * len(paper["methods"]))
    for (name, n), row in hours.items():
        print(f"| {name} | {n} | " + " | ".join(row.get(m, "?") for m in paper["methods"]) + " |")
    print(f"\nThe `paper` grid ({seeds} seeds): {grid_h:,.0f} h of runs on this machine, ~{grid_h / 24:,.0f} days;")
    print("by method: " + ", ".join(f"{m.upper()} {h:,.0f} h" for m, h in by_method.items()) + ".")
    if missing:
        print(f"Not measured in {small}: {', '.join(missing)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
