"""Writes the fixtures of the payloads the bridge sends (task_*.json, episode_*.json) from
the bridge's own payload classes and task specs: each file is the exact `std_msgs/String`
data the bridge publishes, plus a newline. The other fixtures are written by hand (see
README.md). `--check` writes nothing and exits 1 if a file differs (the pytest
`test_payload.py` makes the same check).

    PYTHONPATH=sim_bridge .venv/bin/python msgs/tests/data/generate.py [--check]
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2] / "sim_bridge"))

from macfn_bridge.envs import make_env  # noqa: E402
from macfn_bridge.payload import CommandDone, End, Stamp, Start, Timing  # noqa: E402

# (task, number of agents, bridge seed): one per task family, the point robots (with arena) both
TASKS = [("point-robot", 1, 0), ("robot-navigation-sparse", 2, 5), ("robot-modes-sparse", 2, 0), ("food-collection-sparse", 3, 3), ("reacher-2x1-sparse", 2, 0)]


def bridge_fixtures() -> dict[str, str]:
    """File name -> content, for every fixture of a payload the bridge sends."""
    out = {f"task_{task}.json": make_env(task, n).spec.task_info(seed).to_json() for task, n, seed in TASKS}
    # Values as the bridge sent them on robot-navigation-sparse, seed 5: command 7 ran two
    # episodes, the first aborted at step 3 (agent 1's only action was outside the box); the
    # timing seconds are made up (they are wall-clock).
    events = {
        "episode_start.json": Start(0, 7, 5, "sample", Stamp(1, 0)),
        "episode_end_aborted.json": End(0, 7, "aborted", "no valid action from agent(s) 1 at step 3 within 0.5 s", 3, 0.0, Stamp(1, 30_000_000)),
        "episode_end_complete.json": End(1, 7, "complete", "", 12, 0.3324660771008842, Stamp(2, 120_000_000)),
        "episode_command_done.json": CommandDone(7, 2, 1, [0.3324660771008842], [0, 1], [0, 0], [0, 0], Timing(0.002731, 0.001904, 0.514466, 15)),
    }
    out.update({name: e.to_json() for name, e in events.items()})
    return {name: text + "\n" for name, text in out.items()}


def main(argv: list[str]) -> int:
    check = argv == ["--check"]
    differ = []
    for name, text in bridge_fixtures().items():
        path = HERE / name
        if check:
            if not path.exists() or path.read_text() != text:
                differ.append(name)
        else:
            path.write_text(text)
    for name in differ:
        print(f"{name} differs from what the bridge writes; run {Path(__file__).name} without --check", file=sys.stderr)
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
