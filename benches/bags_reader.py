#!/usr/bin/env python3
"""Reader throughput: macfn-bags (Rust, bags/benches/bags_reader.rs) against the Python
`mcap` + `mcap-ros2-support` reader decoding every message, on the same synthetic bag
(>= 100k transitions) in the same run. Prints a markdown table.

Usage: benches/bags_reader.py [--episodes 4000] [--steps 25] [--agents 2]
Run from the workspace root with a python that has mcap and mcap-ros2-support.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def python_read(path: str) -> tuple[float, int]:
    """Seconds to decode every message with mcap_ros2, and the message count."""
    t = time.perf_counter()
    n = 0
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, _channel, _message, decoded in reader.iter_decoded_messages(log_time_order=False):
            n += decoded is not None
    return time.perf_counter() - t, n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=4000)
    ap.add_argument("--steps", type=int, default=25)
    ap.add_argument("--agents", type=int, default=2)
    ap.add_argument("--out", default="target/bags_reader_bench")
    a = ap.parse_args()
    rows = []
    for comp in ["zstd", "none"]:
        path = str(Path(f"{a.out}_{comp}.mcap").resolve())  # cargo runs benches in bags/
        cmd = ["cargo", "bench", "-q", "-p", "macfn-bags", "--bench", "bags_reader", "--", "--out", path,
               "--episodes", str(a.episodes), "--steps", str(a.steps), "--agents", str(a.agents), "--compression", comp]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed:\n{p.stderr}")
        out = p.stdout
        r = json.loads(out.strip().splitlines()[-1])
        py_s, py_n = python_read(path)
        assert py_n == r["messages"], (py_n, r["messages"])
        r.update(compression=comp, py_s=py_s, py_messages_per_s=py_n / py_s,
                 py_transitions_per_s=r["transitions"] / py_s, ratio=py_s / r["read_s"])
        rows.append(r)
        Path(path).unlink()
    print(f"bag: {a.episodes} episodes x {a.steps} steps = {rows[0]['transitions']} transitions, "
          f"{a.agents} agents, {rows[0]['messages']} messages\n")
    print("| chunks | bag MB | bytes/transition | Rust read s | episodes/s | transitions/s | messages/s "
          "| Python mcap_ros2 s | Python transitions/s | Rust / Python |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['compression']} | {r['bytes'] / 1e6:.1f} | {r['bytes_per_transition']:.0f} | {r['read_s']:.3f} "
              f"| {r['episodes_per_s']:,.0f} | {r['transitions_per_s']:,.0f} | {r['messages_per_s']:,.0f} "
              f"| {r['py_s']:.1f} | {r['py_transitions_per_s']:,.0f} | {r['ratio']:.0f}x |")
    print("\n" + json.dumps(rows))


if __name__ == "__main__":
    main()
