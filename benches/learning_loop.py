"""Learning in the real loop over ROS: for each trainer seed, one `macfn launch` of a
launch file with its budget and training settings, then `macfn eval` of the trained weights
(greedy and flow-sampled returns, valid distinctive trajectories, and on arena tasks the
terminal TV to the reward-proportional target and that sampler's return). One line per seed
and the means go to stdout and to runs/learning/<tag>/results.txt.

    python3 benches/learning_loop.py TAG LAUNCH_FILE --seeds 0 1 2 [--set key=value ...]
    e.g. python3 benches/learning_loop.py nav-edge launch/demo.toml --seeds 0 1 2 \\
           --set train_config=launch/train/proportional.toml --set episodes_per_round=64

MACFN_BIN, MACFN_PYTHON and MACFN_TOPICS default to the checkout's (scripts/env.sh). The loops run one at a time in
the bench_learning_loop domain of tests/domains.toml.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests", "py"))
import player  # noqa: E402  (the domain table)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tag")
    ap.add_argument("launch_file")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--set", action="append", default=[], help="KEY=VALUE for the launch file's placeholders")
    ap.add_argument("--sampled", type=int, default=1000, help="flow-sampled episodes of the evaluation")
    ap.add_argument("--target-episodes", type=int, default=4000, help="uniform-policy episodes of the evaluation's reward-proportional target")
    ap.add_argument("--cell", type=float, default=1.0, help="grid cell of the evaluation's terminal TV, in position units")
    ap.add_argument("--uniform", type=int, default=0, help="also count the valid distinctive trajectories of that many uniform-policy episodes (macfn eval --uniform)")
    ap.add_argument("--untrained", action="store_true", help="also evaluate the run's untrained networks (untrained/) the same way")
    a = ap.parse_args()
    macfn = os.environ.get("MACFN_BIN", os.path.join(ROOT, "target", "release", "macfn"))
    # What scripts/env.sh sets, for a caller that did not source it.
    os.environ.setdefault("MACFN_PYTHON", os.path.join(ROOT, ".venv", "bin", "python"))
    os.environ.setdefault("MACFN_TOPICS", os.path.join(ROOT, "msgs", "topics.toml"))
    sets = dict(s.split("=", 1) for s in a.set)
    task = sets.get("task")
    if task is None:
        m = re.search(r'^task = "([^"]+)"', open(a.launch_file).read(), re.M)
        task = m.group(1) if m else sys.exit(f"{a.launch_file}: no task var; pass --set task=...")
    out = os.path.join(ROOT, "runs", "learning", a.tag)
    os.makedirs(out, exist_ok=True)
    domain = str(player.domain("bench_learning_loop"))
    rows = []
    for s in a.seeds:
        run = os.path.join(out, f"seed{s}")
        shutil.rmtree(run, ignore_errors=True)
        t0 = time.time()
        cmd = [macfn, "launch", a.launch_file, "--domain-id", domain, "--run-dir", run, "--set", f"seed={s}"] + [x for kv in a.set for x in ("--set", kv)]
        with open(os.path.join(out, f"seed{s}.log"), "w") as log:
            rc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT).returncode
        loop_s = time.time() - t0
        if rc != 0:
            sys.exit(f"seed {s}: macfn launch failed ({rc}); see {out}/seed{s}.log")
        def evaluate(weights: str, name: str) -> dict:
            ev = [macfn, "eval", "--weights", os.path.join(run, weights), "--task", task, "--episodes", "16", "--sampled", str(a.sampled)]
            ev += ["--target-episodes", str(a.target_episodes), "--cell", str(a.cell), "--uniform", str(a.uniform if weights == "weights" else 0), "--domain-id", domain, "--out", os.path.join(run, name)]
            with open(os.path.join(out, f"seed{s}.{name}.log"), "w") as log:
                if subprocess.run(ev, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT).returncode != 0:
                    sys.exit(f"seed {s}: macfn eval failed; see {out}/seed{s}.{name}.log")
            return dict(json.load(open(os.path.join(run, name, "eval.json"))))

        e = evaluate("weights", "eval")
        m = json.load(open(os.path.join(run, "summary.json")))
        row = {"seed": s, "loop_s": loop_s, "before": m["greedy_return_before"], "after": m["greedy_return_after"]} | e
        rows.append(row)
        line = f"seed {s}: loop {loop_s:.0f} s | greedy before {row['before']:.3f}, after {row['after']:.3f}, eval {e['greedy_return_mean']:.3f}"
        line += f" | sampled {e['sampled_return_mean']:.3f}, valid {e['valid_trajectories']}, distinct {e['distinct_trajectories']} of {e['sampled_episodes']}"
        if "uniform_episodes" in e:
            line += f" | uniform policy: return {e['uniform_return_mean']:.3f}, valid {e['uniform_valid_trajectories']}, distinct {e['uniform_distinct_trajectories']} of {e['uniform_episodes']}"
        if "terminal_tv" in e:
            line += f" | target sampler {e['target_sampler_return']:.3f} (uniform {e['uniform_policy_return']:.3f}), terminal TV {e['terminal_tv']:.3f} (uniform {e['terminal_tv_uniform_policy']:.3f})"
        if a.untrained:
            u = evaluate("untrained", "eval_untrained")
            line += f" | untrained networks: greedy {u['greedy_return_mean']:.3f}, sampled {u['sampled_return_mean']:.3f}, valid {u['valid_trajectories']}, distinct {u['distinct_trajectories']}"
        print(line, flush=True)
        with open(os.path.join(out, "results.txt"), "a") as f:
            f.write(line + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
