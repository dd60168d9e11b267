"""The topic contract (msgs/topics.toml), read at run time so that no topic name is a literal here.

Found through the environment variable MACFN_TOPICS, else at ../msgs/topics.toml relative to
the sim_bridge/ directory of the repository this package lives in. Names resolve as ROS
resolves them (the Rust side's rule): the run's absolute names move under the run's namespace
(MACFN_NAMESPACE, or the bridge's --namespace); agent i's relative names resolve under agent
i's namespace (MACFN_AGENT_NAMESPACE, or --agent-namespace, e.g. /robot_{i}; default the
run's); the names in [names] global (/diagnostics) under neither.
"""

from __future__ import annotations

import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rclpy.qos import QoSProfile

ENV_VAR = "MACFN_TOPICS"
NAMESPACE_ENV = "MACFN_NAMESPACE"
AGENT_NAMESPACE_ENV = "MACFN_AGENT_NAMESPACE"
# Topics of the bridge's visualisation (--markers) that msgs/topics.toml does not name (the
# Rust `Topics` denies unknown keys, so a key in the file needs the Rust side to know it too);
# an entry in the file wins.
EXTRA_TOPICS = {
    "markers": "/macfn/markers",  # visualization_msgs/msg/MarkerArray, frame world (--markers)
    "pose": "agent_{i}/pose",  # geometry_msgs/msg/PoseStamped, frame world (--markers)
}
_SEGMENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def parse_namespace(ns: str) -> str:
    """A ROS namespace normalised: "" for none ("" or "/"), else "/seg[/seg...]" with
    segments of letters, digits and "_" not starting with a digit (the Rust side's rule)."""
    ns = ns.strip()
    if ns in ("", "/"):
        return ""
    if not ns.startswith("/") or not all(_SEGMENT.fullmatch(s) for s in ns[1:].split("/")):
        raise ValueError(f"namespace {ns!r} is not a ROS namespace (expected e.g. /team_a or /site/robots)")
    return ns


def parse_agent_namespace(pattern: str) -> str:
    """An agents' namespace pattern normalised ("" for none): a namespace once `{i}` is an index."""
    p = pattern.strip()
    try:
        ns = parse_namespace(p.replace("{i}", "0"))
    except ValueError as e:
        raise ValueError(f"agent namespace pattern {p!r}: {e}") from None
    return p if ns else ""


def default_path() -> Path:
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env)
    # macfn_bridge/contract.py -> macfn_bridge -> sim_bridge -> repo root
    return Path(__file__).resolve().parent.parent.parent / "msgs" / "topics.toml"


@dataclass(frozen=True)
class Contract:
    """Topic names, QoS depth, latched topics and the sim-time step of the contract."""

    topics: dict[str, str]
    depth: int
    latched: frozenset[str]
    step_ns: int
    path: Path
    namespace: str = ""
    agents: str = ""
    global_keys: frozenset[str] = frozenset()

    def agent_namespace(self, agent: int) -> str:
        """Agent `agent`'s namespace ("" for the root): the agents' pattern, else the run's."""
        return self.agents.replace("{i}", str(agent)) if self.agents else self.namespace

    def topic(self, key: str, agent: int | None = None) -> str:
        """Fully qualified name of topic `key`; per-agent topics (with `{i}`) need `agent`."""
        try:
            name = self.topics[key]
        except KeyError:
            raise KeyError(f"topic {key!r} is not in the contract {self.path}") from None
        if "{i}" in name:
            if agent is None:
                raise ValueError(f"topic {key!r} ({name}) is per agent; give the agent index")
            return f"{self.agent_namespace(agent)}/{name.replace('{i}', str(agent))}"
        return name if key in self.global_keys else self.namespace + name

    def is_latched(self, key: str) -> bool:
        return key in self.latched

    def qos(self, key: str) -> QoSProfile:
        """The QoS of topic `key`: reliable; latched topics transient-local with depth 1,
        the others volatile keep-last `depth`. Imports rclpy only when called."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        latched = self.is_latched(key)
        return QoSProfile(
            reliability=ReliabilityPolicy.RELIABLE,
            history=HistoryPolicy.KEEP_LAST,
            depth=1 if latched else self.depth,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )


def load_contract(path: Path | str | None = None, namespace: str | None = None, agent_namespace: str | None = None) -> Contract:
    """The contract at `path` (default: MACFN_TOPICS or the repository's), the run's topics
    under `namespace` (default: MACFN_NAMESPACE, else none), agent i's under
    `agent_namespace` (a pattern with {i}; default: MACFN_AGENT_NAMESPACE, else the run's)."""
    p = Path(path) if path is not None else default_path()
    ns = parse_namespace(namespace if namespace is not None else os.environ.get(NAMESPACE_ENV, ""))
    agents = parse_agent_namespace(agent_namespace if agent_namespace is not None else os.environ.get(AGENT_NAMESPACE_ENV, ""))
    try:
        with open(p, "rb") as f:
            raw = tomllib.load(f)
    except FileNotFoundError:
        raise FileNotFoundError(f"topic contract not found at {p} (set {ENV_VAR})") from None
    topics = {str(k): str(v) for k, v in (EXTRA_TOPICS | raw["topics"]).items()}
    for k, v in topics.items():
        if ("{i}" in v) == v.startswith("/"):
            raise ValueError(f"{p}: topic {k} = {v!r}: the run's topics are absolute names, an agent's relative ones with {{i}}")
    global_keys = frozenset(str(x) for x in raw.get("names", {}).get("global", []))
    qos = raw.get("qos", {})
    depth = int(qos.get("depth", 10))
    latched = frozenset(str(x) for x in qos.get("latched", []))
    unknown = latched - topics.keys()
    if unknown:
        raise ValueError(f"{p}: qos.latched names unknown topics {sorted(unknown)}")
    step_ns = int(raw["time"]["step_ns"])
    if not 0 < step_ns < 1_000_000_000 or depth < 1:
        raise ValueError(f"{p}: need 0 < time.step_ns < 1e9 and qos.depth >= 1, got {step_ns}, {depth}")
    return Contract(topics=topics, depth=depth, latched=latched, step_ns=step_ns, path=p, namespace=ns, agents=agents, global_keys=global_keys)
