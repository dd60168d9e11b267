#!/usr/bin/env python3
"""Recorder throughput: `macfn record` against 16 publishers (/agent_{i}/observation,
JointState of 20 floats) at 200 Hz each over real DDS on loopback, zstd on and off.
Reports messages/s and MB/s written, the recorder's CPU, and drops two ways: the
recorder's own report (sequence numbers, <prefix>_drops.json) and sent vs stored counts.

Usage: benches/bags_recorder.py [--agents 16] [--hz 200] [--seconds 10] [--procs 2] [--domain D]
Run from the workspace root (needs target/release/macfn) with the venv python (rclpy, mcap).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "py"))
import player  # noqa: E402  (the domain table)
CONTRACT = tomllib.loads((ROOT / "msgs" / "topics.toml").read_text())
TOPICS = CONTRACT["topics"]


def qos(latched: bool):  # noqa: ANN201
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
        depth=1 if latched else CONTRACT["qos"]["depth"],
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def worker(agents: list[int], n: int, hz: float, seconds: float, leader: bool) -> None:
    """Publishes the observations of `agents` at `hz` for `seconds`; prints sent counts as JSON."""
    import rclpy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    rclpy.init()
    node = rclpy.create_node(f"bench_pub_{agents[0]}")
    extra = []
    if leader:
        task = {"task": "recorder-bench", "n_agents": n, "obs_dims": [20] * n, "action_dims": [2] * n,
                "action_low": [[-1.0, -1.0]] * n, "action_high": [[1.0, 1.0]] * n, "state_dim": 4,
                "episode_len": 1000, "seed": 0, "obs_labels": [[f"o{k}" for k in range(20)]] * n,
                "action_labels": [["a0", "a1"]] * n}
        tp = node.create_publisher(String, TOPICS["task"], qos(True))
        tp.publish(String(data=json.dumps(task)))
        extra.append(tp)
        # The recorder waits for publishers on these before it reports ready.
        for key in ["episode", "state", "reward"]:
            extra.append(node.create_publisher(String if key == "episode" else JointState, TOPICS[key], qos(False)))
        for i in range(n):
            extra.append(node.create_publisher(JointState, TOPICS["action"].replace("{i}", str(i)), qos(False)))
    pubs = {i: node.create_publisher(JointState, TOPICS["observation"].replace("{i}", str(i)), qos(False)) for i in agents}
    deadline = time.monotonic() + 60
    while not all(p.get_subscription_count() > 0 for p in pubs.values()):
        rclpy.spin_once(node, timeout_sec=0.01)
        if time.monotonic() > deadline:
            raise SystemExit("the recorder did not subscribe within 60 s")
    time.sleep(0.5)
    print("READY", flush=True)
    sys.stdin.readline()  # the parent says go
    sent = {i: 0 for i in agents}
    msg = JointState()
    msg.name = [f"o{k}" for k in range(20)]
    period = 1.0 / hz
    t0 = time.monotonic()
    k = 0
    late = 0
    while True:
        due = t0 + k * period
        if due - t0 >= seconds:
            break
        now = time.monotonic()
        if due > now:
            time.sleep(due - now)
        elif now - due > period:
            late += 1
        sec = int(k * period)
        msg.header.stamp.sec = 1 + sec
        msg.header.stamp.nanosec = int((k * period - sec) * 1e9)
        for i, p in pubs.items():
            msg.header.frame_id = f"agent_{i}"
            msg.position = [float(i + 0.001 * k + 0.01 * j) for j in range(20)]
            p.publish(msg)
            sent[i] += 1
        k += 1
    elapsed = time.monotonic() - t0
    time.sleep(1.0)  # let reliable delivery finish before the publishers go
    print(json.dumps({"sent": sent, "elapsed": elapsed, "late_ticks": late}), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def cpu_s(pid: int) -> float:
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def one(compression: str, a: argparse.Namespace, tmp: Path) -> dict:
    from mcap.reader import make_reader

    out = tmp / compression
    env = dict(os.environ, ROS_DOMAIN_ID=str(a.domain))
    rec = subprocess.Popen([str(ROOT / "target/release/macfn"), "record", "--out", str(out), "--compression", compression],
                           env=env, stderr=open(tmp / f"recorder_{compression}.log", "w"))
    groups = [list(range(a.agents))[g::a.procs] for g in range(a.procs)]
    workers = [subprocess.Popen([sys.executable, __file__, "--worker", ",".join(map(str, g)), "--agents", str(a.agents),
                                 "--hz", str(a.hz), "--seconds", str(a.seconds)] + (["--leader"] if k == 0 else []),
                                env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
               for k, g in enumerate(groups)]
    for w in workers:
        line = w.stdout.readline()
        assert line.strip() == "READY", f"worker said {line!r}"
    cpu0, t0 = cpu_s(rec.pid), time.monotonic()
    for w in workers:
        w.stdin.write("go\n")
        w.stdin.flush()
    results = [json.loads(w.stdout.readline()) for w in workers]
    for w in workers:
        w.wait()
    cpu1, t1 = cpu_s(rec.pid), time.monotonic()
    rec.send_signal(signal.SIGINT)
    rec.wait(timeout=30)
    sent = {int(i): c for r in results for i, c in r["sent"].items()}
    elapsed = max(r["elapsed"] for r in results)
    drops = json.loads((out / "run_drops.json").read_text())
    files = sorted(out.glob("run_*.mcap"))
    size = sum(f.stat().st_size for f in files)
    stored = {}
    for f in files:
        with open(f, "rb") as fh:
            s = make_reader(fh).get_summary()
            for cid, c in s.statistics.channel_message_counts.items():
                stored[s.channels[cid].topic] = stored.get(s.channels[cid].topic, 0) + c
    obs_stored = sum(v for t, v in stored.items() if t.endswith("/observation"))
    total_sent = sum(sent.values())
    return {
        "compression": compression, "sent": total_sent, "stored_obs": obs_stored, "lost": total_sent - obs_stored,
        "recorder_missing": drops["missing"], "recorder_before_first": drops["before_first"],
        "elapsed": elapsed, "msgs_per_s": obs_stored / elapsed, "mb_per_s": size / elapsed / 1e6,
        "bytes": size, "bytes_per_msg": size / max(obs_stored, 1), "recorder_cpu": (cpu1 - cpu0) / (t1 - t0),
        "late_ticks": sum(r["late_ticks"] for r in results), "achieved_hz": total_sent / elapsed / a.agents,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--agents", type=int, default=16)
    ap.add_argument("--hz", type=float, default=200.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--procs", type=int, default=2)
    ap.add_argument("--domain", type=int, help="ROS domain (default: bench_bags_recorder of tests/domains.toml)")
    ap.add_argument("--worker")
    ap.add_argument("--leader", action="store_true")
    a = ap.parse_args()
    if a.domain is None:
        a.domain = player.domain("bench_bags_recorder")
    if a.worker is not None:
        worker([int(x) for x in a.worker.split(",")], a.agents, a.hz, a.seconds, a.leader)
        return
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for comp in ["zstd", "none"]:
            rows.append(one(comp, a, Path(d)))
    print(f"{a.agents} publishers x {a.hz:.0f} Hz x {a.seconds:.0f} s, JointState of 20 floats, "
          f"{a.procs} rclpy publisher processes\n")
    print("| chunks | sent | stored | lost (sent - stored) | recorder's missing (seq) | achieved Hz/publisher "
          "| messages/s | MB/s written | bytes/message | recorder CPU |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['compression']} | {r['sent']} | {r['stored_obs']} | {r['lost']} | {r['recorder_missing']} "
              f"| {r['achieved_hz']:.1f} | {r['msgs_per_s']:,.0f} | {r['mb_per_s']:.3f} | {r['bytes_per_msg']:.0f} "
              f"| {100 * r['recorder_cpu']:.0f}% |")
    print("\n" + json.dumps(rows))


if __name__ == "__main__":
    main()
