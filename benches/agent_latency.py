"""Agent-node latency benchmark: observation-to-action latency of real
`macfn agent` processes over real DDS (loopback), driven in lockstep like the bridge.

For each configuration N x K it starts N processes `macfn agent --id i --k K --weights
<file>` in their own ROS_DOMAIN_ID, plays the bridge from one rclpy node (latched
TaskInfo on /macfn/task, start/end events on /macfn/episode, one observation per
agent per step on /agent_<i>/observation, waits for every agent's action with that
stamp), and after discovery and a warm-up measures, per answer, client send time ->
client receive time (the executor thread's callback, `time.perf_counter_ns`). The
sim-time convention of msgs/README.md is kept: 12-step robot-navigation-sparse
episodes plus the terminal observation, the first at a whole second after a start
event, steps 10 ms apart.

It also reads VmRSS of agent 0 (and the largest over the agents) after warm-up, the
agents' CPU time per answer (/proc/<pid>/stat), and the start-up time of one agent
(process start -> first action received, with TaskInfo already latched and the
weights file on disk), over a few fresh processes.

Weights: reference shapes (hidden [256, 256], obs dim 3, act dim 1, box [-1, 1], task
robot-navigation-sparse). With --weights-src DIR, DIR/agent_0.safetensors is used as
the template; otherwise the script makes one with `macfn train --bags <glob> --updates 1
--config <hidden = [256, 256]>` from an existing run's bags (--bags, default: the
newest runs/*/bags/*.mcap). Agents with ids >= 1 get a copy of the template whose
"agent" metadata field is rewritten (same tensors), since a policy records its id.

Run with the venv python that has rclpy, from the repository root:
  /tmp/venvtest/.venv/bin/python benches/agent_latency.py --write-md BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import functools
import glob
import json
import os
import platform
import random
import shlex
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "py"))
import player  # noqa: E402  (the harness shared with the tests: domains, endpoints, processes)

NS = 1_000_000_000
STEP_NS = 10_000_000
EPISODE_LEN = 12  # robot-navigation-sparse
TASK = "robot-navigation-sparse"
SECTION = "## Agent node latency"
BEGIN, END = "<!-- agent_latency.py: begin generated -->", "<!-- agent_latency.py: end generated -->"
GOAL_MEDIAN_MS, GOAL_P99_MS, GOAL_RSS_MB = 3.0, 10.0, 50.0

def task_info(n: int) -> dict[str, Any]:
    return {
        "task": TASK, "n_agents": n, "obs_dims": [3] * n, "action_dims": [1] * n,
        "action_low": [[-1.0]] * n, "action_high": [[1.0]] * n, "state_dim": 2 * n + 1,
        "episode_len": EPISODE_LEN, "seed": 0, "obs_labels": [["x", "y", "t"]] * n,
        "action_labels": [["heading"]] * n,
    }  # fmt: skip


def stamp_json(ns: int) -> dict[str, int]:
    return {"sec": ns // NS, "nanosec": ns % NS}


# ---------------------------------------------------------------- weights


def read_safetensors(path: Path) -> tuple[dict[str, Any], bytes]:
    b = path.read_bytes()
    (n,) = struct.unpack("<Q", b[:8])
    return json.loads(b[8 : 8 + n]), b[8 + n :]


def write_safetensors(path: Path, header: dict[str, Any], data: bytes) -> None:
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * (-len(h) % 8)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(struct.pack("<Q", len(h)) + h + data)
    tmp.replace(path)


def make_template(macfn: Path, bags: str | None, work: Path) -> Path:
    """Reference-shape weights for agents 0.. of a robot-navigation-sparse run's bags."""
    if bags is None:
        runs = sorted((ROOT / "runs").glob("*/bags/*.mcap"), key=lambda p: p.stat().st_mtime)
        runs = [p for p in runs if TASK in p.parent.parent.name]
        if not runs:
            sys.exit("no bags under runs/*/bags: run launch/demo.toml once, or pass --bags or --weights-src")
        bags = str(runs[-1].parent / "*.mcap")
    cfg = work / "train.toml"
    cfg.write_text("hidden = [256, 256]\ninverse_hidden = [64, 64, 64]\ninverse_pretrain_updates = 1\n")
    out = work / "train"
    cmd = [str(macfn), "train", "--bags", bags, "--out", str(out), "--updates", "1", "--config", str(cfg)]
    print(f"making reference-shape weights: {shlex.join(cmd)}", file=sys.stderr)
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"macfn train failed ({r.returncode}):\n{r.stderr[-3000:]}")
    return out / "weights"


def per_agent_weights(src: Path, n: int, work: Path) -> list[Path]:
    """agent_<i>.safetensors for i < n: agent 0's file with the "agent" metadata set to i."""
    tmpl = src / "agent_0.safetensors"
    header, data = read_safetensors(tmpl)
    meta = header["__metadata__"]
    got = {k: json.loads(meta[k]) for k in ("task", "obs_dim", "act_dim", "hidden", "action_low", "action_high")}
    want = {"task": TASK, "obs_dim": 3, "act_dim": 1, "hidden": [256, 256], "action_low": [-1.0], "action_high": [1.0]}
    if got != want:
        sys.exit(f"{tmpl} is not a reference-shape policy: {got} (want {want})")
    out = work / "weights"
    out.mkdir(exist_ok=True)
    paths = []
    for i in range(n):
        header["__metadata__"] = {**meta, "agent": json.dumps(i)}
        p = out / f"agent_{i}.safetensors"
        write_safetensors(p, header, data)
        paths.append(p)
    return paths


# ---------------------------------------------------------------- processes


class Agents(player.Processes):
    """The bench's `macfn agent` processes (the harness's process set, in one domain)."""

    def __init__(self, macfn: Path, domain: int, logdir: Path, extra: list[str]) -> None:
        super().__init__(macfn, domain, logdir)
        self.extra = extra

    def start_agent(self, i: int, k: int, weights: Path, tag: str) -> subprocess.Popen[bytes]:
        return self.start(["agent", "--id", str(i), "--k", str(k), "--weights", str(weights), *self.extra], f"{tag}-agent{i}.log")


def proc_status_kb(pid: int, key: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    return 0


def proc_stat(pid: int) -> tuple[int, int, int]:
    """(utime, stime, minor page faults) of a process, all threads; times in clock ticks."""
    s = Path(f"/proc/{pid}/stat").read_text()
    f = s[s.rindex(")") + 2 :].split()
    return int(f[11]), int(f[12]), int(f[7])


TICK_MS = 1000.0 / os.sysconf("SC_CLK_TCK")


# ---------------------------------------------------------------- client


class Client:
    """The harness's endpoints in one domain playing the bridge for agents 0..n-1, with
    receive-time hooks on the actions and statuses (nothing else recorded)."""

    def __init__(self, domain: int, n: int):
        self.JointState, self.String = player.msg_class("JointState"), player.msg_class("String")
        self.n = n
        self.ep = player.Endpoints(domain, list(range(n)), ["task", "episode", "observation"], ["action", "status"],
                                   record=False, name="agent_latency_bench")  # fmt: skip
        self.lock = threading.Lock()
        self.done = threading.Event()
        self.current = -1  # stamp (ns) being waited for
        self.recv = [0] * n
        self.pending = 0
        self.first_action_ns: int | None = None
        self.stray = 0
        self.status: list[dict[str, Any] | None] = [None] * n
        self.status_ns: list[int | None] = [None] * n
        self.pub_task = self.ep.pubs["task"]
        self.pub_ep = self.ep.pubs["episode"]
        self.pub_obs = [self.ep.pubs[f"observation/{i}"] for i in range(n)]
        self.sub_act = [self.ep.subs[f"action/{i}"] for i in range(n)]
        for i in range(n):
            self.ep.hooks[f"action/{i}"] = functools.partial(self._on_action, i)
            self.ep.hooks[f"status/{i}"] = functools.partial(self._on_status, i)

    def _on_action(self, i: int, m: Any, t: int) -> None:
        ns = m.header.stamp.sec * NS + m.header.stamp.nanosec
        with self.lock:
            if self.first_action_ns is None:
                self.first_action_ns = t
            if ns == self.current and self.recv[i] == 0:
                self.recv[i] = t
                self.pending -= 1
                if self.pending == 0:
                    self.done.set()
            else:
                self.stray += 1

    def _on_status(self, i: int, m: Any, t: int) -> None:
        with self.lock:
            self.status[i] = json.loads(m.data)
            if self.status_ns[i] is None:
                self.status_ns[i] = t

    def publish_task(self, n: int) -> None:
        self.pub_task.publish(self.String(data=json.dumps(task_info(n))))

    def event(self, ev: dict[str, Any]) -> None:
        self.pub_ep.publish(self.String(data=json.dumps(ev)))

    def obs_msg(self, i: int, ns: int, position: list[float]) -> Any:
        m = self.JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = ns // NS, ns % NS
        m.header.frame_id = f"agent_{i}"
        m.name = ["x", "y", "t"]
        m.position = position
        return m

    def wait_ready(self, agents: Agents, timeout: float) -> None:
        """Discovery: every agent's observation reader and action writer matched, the episode
        reader matched, and its latched status arrived (it has the task and its weights)."""
        deadline = time.monotonic() + timeout
        while True:
            agents.check_alive()
            with self.lock:
                have_status = all(s is not None for s in self.status)
            ok = (
                have_status
                and self.pub_ep.get_subscription_count() >= self.n
                and all(p.get_subscription_count() > 0 for p in self.pub_obs)
                and all(s.get_publisher_count() > 0 for s in self.sub_act)
            )
            if ok:
                return
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"agents not discovered within {timeout} s: statuses {[s is not None for s in self.status]}, "
                    f"episode readers {self.pub_ep.get_subscription_count()}/{self.n}, "
                    f"observation readers {[p.get_subscription_count() for p in self.pub_obs]}, "
                    f"action writers {[s.get_publisher_count() for s in self.sub_act]}"
                )
            time.sleep(0.01)

    def step(self, ns: int, msgs: list[Any], timeout: float) -> list[int]:
        """Publishes one observation per agent with stamp ns; waits for all answers; returns
        per-agent latencies in ns."""
        send = [0] * self.n
        with self.lock:
            self.current, self.recv, self.pending = ns, [0] * self.n, self.n
            self.done.clear()
        for i, (p, m) in enumerate(zip(self.pub_obs, msgs)):
            send[i] = time.perf_counter_ns()
            p.publish(m)
        if not self.done.wait(timeout):
            with self.lock:
                missing = [i for i in range(self.n) if self.recv[i] == 0]
            raise TimeoutError(f"no action within {timeout} s from agent(s) {missing} at stamp {ns}")
        with self.lock:
            recv = list(self.recv)
        return [r - s for r, s in zip(recv, send)]

    def close(self) -> None:
        self.ep.close()


# ---------------------------------------------------------------- runs


def pct(xs: list[float], q: float) -> float:
    """Nearest-rank percentile."""
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, int(-(-q * len(s) // 100)) - 1))]


def run_config(a: argparse.Namespace, n: int, k: int, domain: int, weights: list[Path], logdir: Path) -> dict[str, Any]:
    agents = Agents(a.macfn, domain, logdir, shlex.split(a.agent_args))
    client = Client(domain, n)
    rng = random.Random(1000 * n + k)
    try:
        client.publish_task(n)
        for i in range(n):
            agents.start_agent(i, k, weights[i], f"n{n}-k{k}")
        client.wait_ready(agents, a.discovery_timeout)
        lat: list[int] = []
        lat_first: list[int] = []
        total = a.warmup + a.steps
        t_global, episode, base = 0, 0, 1000 * NS
        cpu0 = None
        rss_kb: list[int] = []
        t_meas0 = 0.0
        client_cpu0 = 0.0
        while t_global < total:
            client.event({"event": "start", "episode": episode, "command": 1, "seed": episode, "mode": "sample",
                          "stamp": stamp_json(base)})  # fmt: skip
            pos = [[0.0, 0.0] for _ in range(n)]
            for t in range(EPISODE_LEN + 1):  # + the terminal observation, answered too
                if t_global == a.warmup:
                    rss_kb = [proc_status_kb(p.pid, "VmRSS") for p in agents.procs]
                    cpu0 = [proc_stat(p.pid) for p in agents.procs]
                    client_cpu0 = time.process_time()
                    t_meas0 = time.perf_counter()
                ns = base + t * STEP_NS
                msgs = [client.obs_msg(i, ns, [pos[i][0], pos[i][1], t / EPISODE_LEN]) for i in range(n)]
                d = client.step(ns, msgs, a.action_timeout)
                if t_global >= a.warmup:
                    lat.extend(d)
                    if t == 0:
                        lat_first.extend(d)
                for p in pos:
                    p[0] += rng.uniform(-1, 1)
                    p[1] += rng.uniform(-1, 1)
                t_global += 1
                if t_global >= total:
                    break
            client.event({"event": "end", "episode": episode, "command": 1, "status": "complete", "reason": "",
                          "steps": t, "return": 0.0, "stamp": stamp_json(ns)})  # fmt: skip
            episode += 1
            base = (ns // NS + 1) * NS
        wall = time.perf_counter() - t_meas0
        client_cpu = time.process_time() - client_cpu0
        agents.check_alive()
        cpu1 = [proc_stat(p.pid) for p in agents.procs]
        assert cpu0 is not None
        dsum = [sum(c1[j] - c0[j] for c0, c1 in zip(cpu0, cpu1)) for j in range(3)]
        agent_cpu_ms = (dsum[0] + dsum[1]) * TICK_MS
        rss_end = [proc_status_kb(p.pid, "VmRSS") for p in agents.procs]
        hwm = [proc_status_kb(p.pid, "VmHWM") for p in agents.procs]
        ms = [x / 1e6 for x in lat]
        rejected = [s.get("rejected", 0) if s else None for s in client.status]
        return {
            "n": n, "k": k, "domain": domain, "steps": a.steps, "answers": len(ms),
            "median_ms": pct(ms, 50), "p99_ms": pct(ms, 99), "max_ms": max(ms), "mean_ms": sum(ms) / len(ms),
            "median_first_ms": pct([x / 1e6 for x in lat_first], 50) if lat_first else None,
            "agent_cpu_ms_per_answer": agent_cpu_ms / len(ms), "agent_sys_ms_per_answer": dsum[1] * TICK_MS / len(ms),
            "agent_minflt_per_answer": dsum[2] / len(ms),
            "client_cpu_ms_per_step": 1000 * client_cpu / a.steps, "step_ms": 1000 * wall / a.steps,
            "rss0_mb": rss_kb[0] / 1024, "rss_max_mb": max(rss_kb) / 1024,
            "rss_end_max_mb": max(rss_end) / 1024, "hwm_max_mb": max(hwm) / 1024,
            "stray_actions": client.stray, "rejected": rejected,
        }  # fmt: skip
    finally:
        agents.stop()
        client.close()


def run_startup(a: argparse.Namespace, domain: int, k: int, weights: Path, logdir: Path) -> dict[str, Any]:
    """Process start -> first action received, TaskInfo latched beforehand, weights on disk.
    Observations (stamps with nanosec != 0, no episode boundary) go out every 2 ms from
    before the process starts; the first action of any stamp ends the measurement."""
    client = Client(domain, 1)
    client.publish_task(1)
    time.sleep(0.5)
    first: list[float] = []
    ready: list[float] = []
    try:
        for r in range(a.startup_runs):
            # A random phase: a late-joining reader may wait for the TaskInfo writer's periodic heartbeat.
            time.sleep(random.Random(r).uniform(0.0, 3.0))
            agents = Agents(a.macfn, domain, logdir, shlex.split(a.agent_args))
            with client.lock:
                client.first_action_ns, client.status, client.status_ns = None, [None], [None]
            p = agents.start_agent(0, k, weights, f"startup{r}")
            t0 = agents.started_ns[0]
            deadline = time.monotonic() + a.discovery_timeout
            ns = (5000 + 10 * r) * NS + STEP_NS
            try:
                while True:
                    with client.lock:
                        got = client.first_action_ns
                    if got is not None:
                        break
                    if p.poll() is not None or time.monotonic() > deadline:
                        raise RuntimeError(f"start-up run {r}: no action (exit {p.poll()}); logs in {logdir}")
                    client.pub_obs[0].publish(client.obs_msg(0, ns, [0.1, -0.2, 0.5]))
                    ns += STEP_NS if (ns + STEP_NS) % NS else 2 * STEP_NS
                    time.sleep(0.002)
                first.append((got - t0) / 1e6)
                with client.lock:
                    st = client.status_ns[0]
                if st is not None:
                    ready.append((st - t0) / 1e6)
            finally:
                agents.stop()
            time.sleep(0.5)
    finally:
        client.close()
    return {"k": k, "runs": len(first), "first_action_ms": first, "status_ms": ready,
            "median_first_action_ms": pct(first, 50), "median_status_ms": pct(ready, 50) if ready else None}  # fmt: skip


# ---------------------------------------------------------------- report


def machine() -> str:
    try:
        model = next(
            line.split(":", 1)[1].strip()
            for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()
            if line.startswith("Model name")
        )
    except (StopIteration, OSError):
        model = platform.processor() or "unknown CPU"
    mem_gib = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return f"{model}, {os.cpu_count()} cores, {mem_gib:.0f} GiB, {platform.system()} {platform.release()}"


def goal(ok: bool) -> str:
    return "met" if ok else "**not met**"


def markdown(results: list[dict[str, Any]], startup: dict[str, Any] | None, meta: dict[str, Any]) -> str:
    L = [
        f"Command (from the repository root): `{meta['command']}`",
        "",
        f"Machine: {meta['machine']}. Date: {meta['date']}. Load average before the run: {meta['load_before']}; "
        f"after: {meta['load_after']}. Niceness of the bench and its agents: {meta['nice']}. Commit: `{meta['commit']}`.",
        "",
        f"Each configuration: N `macfn agent --k K --weights <reference-shape policy>` processes "
        f"(hidden [256, 256], obs dim 3, act dim 1) in their own ROS domain, one rclpy client playing the bridge "
        f"in lockstep (one observation per agent per step, wait for all answers), {meta['warmup']} warm-up steps, "
        f"then {meta['steps']} measured steps; latency = client publish -> client action callback, per answer, "
        f"loopback; t=0 = the episodes' first observations only (they also wait for the start event). Agent CPU = the agents' utime + stime (sys = stime) per answer; page faults = the agents' minor faults per answer; step = wall time per lockstep step; "
        f"RSS = VmRSS of agent 0 after warm-up (largest over the agents in brackets).",
        "",
        "| N agents | K | answers | median ms | p99 ms | max ms | t=0 median ms | agent CPU ms/answer (sys) | page faults/answer | step ms | client CPU ms/step | RSS MB |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        L.append(
            f"| {r['n']} | {r['k']} | {r['answers']} | {r['median_ms']:.2f} | {r['p99_ms']:.2f} | {r['max_ms']:.2f} | "
            f"{r['median_first_ms']:.2f} | {r['agent_cpu_ms_per_answer']:.2f} ({r['agent_sys_ms_per_answer']:.2f}) | "
            f"{r['agent_minflt_per_answer']:.0f} | {r['step_ms']:.2f} | "
            f"{r['client_cpu_ms_per_step']:.2f} | {r['rss0_mb']:.1f} ({r['rss_max_mb']:.1f}) |"
        )
    L.append("")
    failed = [(r, f) for r in results for f in r.get("failed_attempts", [])]
    if failed:
        L.append(f"Discovery or step timeouts, retried in a fresh domain ({len(failed)}):")
        L.extend(f"- N = {r['n']}, K = {r['k']}, {f}" for r, f in failed)
        L.append("")
    if startup:
        fa = ", ".join(f"{x:.0f}" for x in startup["first_action_ms"])
        st = ", ".join(f"{x:.0f}" for x in startup["status_ms"])
        L.append(
            f"Start-up (one agent, K = {startup['k']}, process start -> first action received; TaskInfo latched and "
            f"weights on disk beforehand): median {startup['median_first_action_ms']:.0f} ms over {startup['runs']} "
            f"runs ({fa} ms); its latched status (task and weights loaded) arrived after {st} ms."
        )
        L.append("")
    goals = [r for r in results if r["n"] == 5 and r["k"] == 1000]
    rss = max(r["rss_max_mb"] for r in results)
    L.append("Goals:")
    if goals:
        g = goals[0]
        L.append(f"- median < {GOAL_MEDIAN_MS:g} ms at K = 1000 with 5 agents: {g['median_ms']:.2f} ms, {goal(g['median_ms'] < GOAL_MEDIAN_MS)}.")
        L.append(f"- p99 < {GOAL_P99_MS:g} ms at K = 1000 with 5 agents: {g['p99_ms']:.2f} ms, {goal(g['p99_ms'] < GOAL_P99_MS)}.")
    else:
        L.append("- (no N = 5, K = 1000 configuration was run)")
    L.append(f"- RSS < {GOAL_RSS_MB:g} MB per agent: largest after warm-up {rss:.1f} MB, {goal(rss < GOAL_RSS_MB)}.")
    return "\n".join(L)


def write_md(path: Path, body: str) -> None:
    block = f"{BEGIN}\n{body}\n{END}"
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    if BEGIN in text and END in text:
        pre, rest = text.split(BEGIN, 1)
        _, post = rest.split(END, 1)
        text = pre + block + post
    elif SECTION in text:
        pre, rest = text.split(SECTION, 1)
        nxt = rest.find("\n## ")
        post = rest[nxt:] if nxt >= 0 else "\n"
        text = pre + SECTION + "\n\n" + block + "\n" + post
    else:
        text = text.rstrip("\n") + f"\n\n{SECTION}\n\n{block}\n"
    path.write_text(text)


class Domains:
    """Hands out fresh domains: from `base` on if given, else the bench's block of the table."""

    def __init__(self, base: int | None) -> None:
        self.base, self.used = base, 0

    def next(self) -> int:
        k, self.used = self.used, self.used + 1
        if self.base is not None:
            return self.base + k
        if k >= player.domain_count("bench_agent_latency"):
            sys.exit("the bench_agent_latency block of tests/domains.toml is used up (configurations + retries + start-up): enlarge it")
        return player.domain("bench_agent_latency", k)


def parse_configs(s: str) -> list[tuple[int, int]]:
    out = []
    for part in s.split(","):
        n, k = part.lower().split("x")
        out.append((int(n), int(k)))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--macfn", type=Path, default=ROOT / "target" / "release" / "macfn", help="the macfn binary")
    ap.add_argument("--configs", default="1x100,1x1000,1x4000,2x1000,5x1000,10x1000,20x1000",
                    help="comma-separated NxK configurations (agents x candidates); default: %(default)s")  # fmt: skip
    ap.add_argument("--agent-args", default="", help="extra `macfn agent` arguments for every agent, e.g. '--bf16'")
    ap.add_argument("--steps", type=int, default=300, help="measured lockstep steps per configuration")
    ap.add_argument("--warmup", type=int, default=39, help="unmeasured steps first (3 episodes of 13)")
    ap.add_argument("--domain-base", type=int,
                    help="configurations, retries and the start-up runs take ROS domains base, base + 1, ... "
                         "(default: the bench_agent_latency block of tests/domains.toml, shifted by MACFN_DOMAIN_OFFSET)")  # fmt: skip
    ap.add_argument("--weights-src", type=Path, help="directory with a reference-shape agent_0.safetensors")
    ap.add_argument("--bags", help="bag glob for making the weights with `macfn train` (default: newest run's bags)")
    ap.add_argument("--startup-runs", type=int, default=5, help="fresh agent processes timed for start-up (0: skip)")
    ap.add_argument("--startup-k", type=int, default=1000)
    ap.add_argument("--action-timeout", type=float, default=10.0, help="seconds to wait for a step's answers")
    ap.add_argument("--discovery-timeout", type=float, default=30.0)
    ap.add_argument("--retries", type=int, default=2, help="fresh-domain retries of a configuration that timed out")
    ap.add_argument("--work-dir", type=Path, help="weights and agent logs (default: a fresh temporary directory)")
    ap.add_argument("--json", type=Path, help="also write the raw results as JSON here")
    ap.add_argument("--write-md", type=Path, help=f"write the table into this file under {SECTION!r}")
    a = ap.parse_args()

    if not a.macfn.exists():
        sys.exit(f"{a.macfn} is missing: cargo build --release -p macfn-nodes")
    configs = parse_configs(a.configs)
    work = a.work_dir or Path(tempfile.mkdtemp(prefix="agent-latency-"))
    work.mkdir(parents=True, exist_ok=True)
    logdir = work / "logs"
    logdir.mkdir(exist_ok=True)
    src = a.weights_src or make_template(a.macfn, a.bags, work)
    weights = per_agent_weights(src, max(n for n, _ in configs), work)
    load_before = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"load average {load_before}; work dir {work}", file=sys.stderr)

    domains = Domains(a.domain_base)
    results = []
    for n, k in configs:
        t0 = time.monotonic()
        failures: list[str] = []
        for attempt in range(a.retries + 1):
            # Every attempt (a retry too) runs in a fresh domain.
            d = domains.next()
            try:
                r = run_config(a, n, k, d, weights, logdir)
                break
            except TimeoutError as e:
                failures.append(f"domain {d}: {e}")
                print(f"N={n} K={k}: attempt {attempt + 1} failed: {e}", file=sys.stderr)
        else:
            sys.exit(f"N={n} K={k}: every attempt failed:\n" + "\n".join(failures))
        r["failed_attempts"] = failures
        results.append(r)
        print(f"N={n:>2} K={k:>4}: median {r['median_ms']:.2f} ms, p99 {r['p99_ms']:.2f} ms, max {r['max_ms']:.2f} ms, "
              f"agent CPU {r['agent_cpu_ms_per_answer']:.2f} ms/answer, RSS {r['rss0_mb']:.1f} MB "
              f"({time.monotonic() - t0:.0f} s)", file=sys.stderr)  # fmt: skip
    startup = None
    if a.startup_runs > 0:
        startup = run_startup(a, domains.next(), a.startup_k, weights[0], logdir)
        print(f"start-up: {startup}", file=sys.stderr)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    argv = sys.argv[1:]
    meta = {
        "command": (f"nice -n {os.nice(0)} " if os.nice(0) else "") + shlex.join([sys.executable, os.path.relpath(__file__, ROOT), *argv]),
        "machine": machine(), "date": dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
        "load_before": load_before, "load_after": " ".join(f"{x:.2f}" for x in os.getloadavg()),
        "commit": commit or "?", "nice": os.nice(0), "steps": a.steps, "warmup": a.warmup,
    }  # fmt: skip
    md = markdown(results, startup, meta)
    print(md)
    if a.json:
        a.json.write_text(json.dumps({"meta": meta, "results": results, "startup": startup}, indent=2))
    if a.write_md:
        write_md(a.write_md, md)
        print(f"wrote {a.write_md}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
