#!/usr/bin/env python3
"""Where a grid run's wall time goes: start-up, the greedy test before training,
collection, reading the bags, training, deploying the weights, the greedy tests after
each round, and stopping, per run and as shares of the wall time.

Reads each run directory that `macfn experiment run` made (its last attempt in
`experiment_attempts.json`, the phases of `rounds.csv`, and the trainer's timestamped lines
in `experiment.log` for the phases `rounds.csv` does not time):

    python3 benches/run_time_shares.py RUN_DIR [RUN_DIR ...]
    python3 benches/run_time_shares.py --markdown /tmp/runs/small/*/*/seed0

start-up: from the launch to the trainer's "training" line (the processes start, discover
each other, the task metadata reaches everyone); stopping: from the last round's greedy test
to the end of the attempt (checkpoint, summary, the processes stopped). Only a run finished
in one attempt is read (a resumed run's phases span attempts).
"""

import argparse
import csv
import datetime as dt
import json
import pathlib
import re
import sys

PHASES = ["start-up", "test before", "collect", "read bags", "train", "deploy", "tests", "stopping"]
STAMP = re.compile(r"^(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d+)Z\s+INFO\s+(.*)$")


def trainer_lines(log_text):
    """(unix seconds, message) of the trainer's lines (no process prefix) of the last attempt."""
    last = log_text.rsplit("== macfn experiment:", 1)[-1]
    out = []
    for line in last.splitlines():
        m = STAMP.match(line)
        if m:
            t = dt.datetime.fromisoformat(m.group(1)[:26]).replace(tzinfo=dt.timezone.utc).timestamp()
            out.append((t, m.group(2)))
    return out


def first(lines, prefix):
    for t, msg in lines:
        if msg.startswith(prefix):
            return t
    raise ValueError(f"no trainer line starting {prefix!r}")


def shares(run_dir):
    run_dir = pathlib.Path(run_dir)
    attempts = json.loads((run_dir / "experiment_attempts.json").read_text())
    a = attempts[-1]
    if a["rounds_before"] != 0:
        raise ValueError(f"{run_dir}: its last attempt resumed at round {a['rounds_before']}; only a run made in one attempt is read")
    with open(run_dir / "rounds.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    lines = trainer_lines((run_dir / "experiment.log").read_text())
    start, end = float(a["started"]), float(a["started"]) + float(a["wall_s"])
    training = first(lines, "training method=")
    before = first(lines, "greedy test return before training")
    deployed = [t for t, m in lines if m.startswith("every agent received the new policy")]
    returned = [t for t, m in lines if m.startswith("round returns")]
    if len(deployed) != len(rows) or len(returned) != len(rows):
        raise ValueError(f"{run_dir}: {len(rows)} rounds but {len(deployed)} deployments and {len(returned)} round-return lines in the log")
    col = lambda k: sum(float(r[k]) for r in rows)  # noqa: E731
    p = {
        # `started` is whole seconds: start-up is good to about a second.
        "start-up": max(training - start, 0.0),
        "test before": before - training,
        "collect": col("collect_s"),
        "read bags": col("read_s"),
        "train": col("train_s"),
        "deploy": col("deploy_s"),
        "tests": sum(r - d for d, r in zip(deployed, returned)),
        "stopping": max(end - returned[-1], 0.0),
    }
    return a["wall_s"], p, sum(float(r["updates"]) for r in rows)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="run directories")
    ap.add_argument("--markdown", action="store_true", help="a Markdown table")
    args = ap.parse_args()
    head = ["run", "wall s"] + PHASES + ["unaccounted", "updates/s in training"]
    rows = []
    for d in args.runs:
        try:
            wall, p, updates = shares(d)
        except (OSError, ValueError, KeyError) as e:
            print(f"skipped {d}: {e}", file=sys.stderr)
            continue
        name = "/".join(pathlib.Path(d).parts[-3:])
        left = wall - sum(p.values())
        cells = [f"{p[k]:.1f} ({100 * p[k] / wall:.0f} %)" for k in PHASES]
        rows.append([name, f"{wall:.0f}"] + cells + [f"{left:.1f}", f"{updates / p['train']:.0f}"])
    if not rows:
        sys.exit("no run could be read")
    if args.markdown:
        print("| " + " | ".join(head) + " |")
        print("|" + "---|" * len(head))
        for r in rows:
            print("| " + " | ".join(r) + " |")
    else:
        w = [max(len(str(x)) for x in c) for c in zip(head, *rows)]
        for r in [head] + rows:
            print("  ".join(str(x).ljust(n) for x, n in zip(r, w)))


if __name__ == "__main__":
    main()
