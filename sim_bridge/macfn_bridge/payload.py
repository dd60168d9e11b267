"""The JSON payloads of the `std_msgs/String` topics, one class each, as in
msgs/src/payload.rs (the Rust types are the contract; msgs/tests/data/ holds fixtures
that both sides parse and re-encode, msgs/src/tests/fixtures.rs and tests/test_payload.py).

`to_json()` writes `json.dumps` with its default separators (strict_json.dumps) and the
keys in the order of the fields here. `from_json()` / the `parse_*` functions read the text
with strict_json.loads and accept what serde accepts for the Rust type, no more: integers
must be JSON integers in the Rust type's range, floats may be integers, strings are strings,
an enum value must be one of its names, a missing field is an error unless the Rust field
has a default, and unknown fields are ignored (except in `Arena` and `Diversity`, which deny
them, like the Rust types). NaN/Infinity literals, duplicate keys and nesting deeper than
serde_json's recursion limit are refused, as serde_json does. A text that does not fit
raises `PayloadError` naming the payload, and the field and the value where there is one;
no text makes a parser raise anything else.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, TypeAlias

# The reader's names that payload users import from here too.
from macfn_bridge.strict_json import U64 as U64
from macfn_bridge.strict_json import Obj as Obj
from macfn_bridge.strict_json import PayloadError as PayloadError
from macfn_bridge.strict_json import Reader, guarded, is_int, is_number, tag
from macfn_bridge.strict_json import dumps as dumps
from macfn_bridge.strict_json import loads as loads

NS = 1_000_000_000

Mode: TypeAlias = Literal["sample", "greedy"]
Status: TypeAlias = Literal["complete", "aborted"]
ClosedByName: TypeAlias = Literal["command", "split"]
MODES: tuple[Mode, ...] = ("sample", "greedy")
STATUSES: tuple[Status, ...] = ("complete", "aborted")
CLOSED_BY: tuple[ClosedByName, ...] = ("command", "split")


# ---- the payloads ----


@dataclass(frozen=True)
class Stamp:
    """builtin_interfaces/Time as JSON: {"sec": s, "nanosec": n}."""

    sec: int
    nanosec: int

    @classmethod
    def of_ns(cls, ns: int) -> Stamp:
        return cls(ns // NS, ns % NS)

    def to_dict(self) -> Obj:
        return {"sec": self.sec, "nanosec": self.nanosec}

    @classmethod
    def from_dict(cls, d: Any, what: str) -> Stamp:
        r = Reader(d, what)
        return cls(r.integer("sec", -(2**31), 2**31 - 1), r.integer("nanosec", 0, 2**32 - 1))


@dataclass(frozen=True)
class Arena:
    """A planar field the agents move on (TaskInfo.arena): what `macfn eval` needs."""

    position: tuple[int, int]  # indices of x and y in every agent's observation
    bounds: tuple[float, float]  # lower and upper bound of both coordinates (a square)
    proportional_target: bool  # the reward-proportional terminal distribution is estimable

    def to_dict(self) -> Obj:
        return {"position": list(self.position), "bounds": list(self.bounds), "proportional_target": self.proportional_target}

    @classmethod
    def from_dict(cls, d: Any, what: str = "Arena") -> Arena:
        r = Reader(d, what)
        r.deny_unknown(("position", "bounds", "proportional_target"))
        p, b = r.pair("position"), r.pair("bounds")
        if not all(is_int(x) and 0 <= x <= U64 for x in p):
            raise r.fail("position", "2 integers >= 0", p)
        if not all(is_number(x) for x in b):
            raise r.fail("bounds", "2 finite numbers", b)
        return cls((p[0], p[1]), (float(b[0]), float(b[1])), r.boolean("proportional_target"))


@dataclass(frozen=True)
class Diversity:
    """The task's distinctive-trajectory rule (TaskInfo.diversity): an episode is valid when
    its return is at least `valid_return`; a valid one is distinctive when its mean per-step
    distance between global states to every one kept before exceeds `distance`."""

    valid_return: float
    distance: float  # > 0

    def to_dict(self) -> Obj:
        return {"valid_return": self.valid_return, "distance": self.distance}

    @classmethod
    def from_dict(cls, d: Any, what: str = "Diversity") -> Diversity:
        r = Reader(d, what)
        r.deny_unknown(("valid_return", "distance"))
        distance = r.number("distance")
        if not distance > 0:  # as the Rust Task checks
            raise r.fail("distance", "a number > 0", distance)
        return cls(r.number("valid_return"), distance)


@dataclass(frozen=True)
class TaskInfo:
    """`/macfn/task`, latched: everything needed to interpret the other topics."""

    task: str
    n_agents: int
    obs_dims: list[int]
    action_dims: list[int]
    action_low: list[list[float]]
    action_high: list[list[float]]
    state_dim: int
    episode_len: int
    seed: int
    obs_labels: list[list[str]]
    action_labels: list[list[str]]
    arena: Arena | None = None  # sent only when present
    diversity: Diversity | None = None  # sent only when present

    def to_dict(self) -> Obj:
        d: Obj = {
            "task": self.task, "n_agents": self.n_agents, "obs_dims": self.obs_dims, "action_dims": self.action_dims,
            "action_low": self.action_low, "action_high": self.action_high, "state_dim": self.state_dim,
            "episode_len": self.episode_len, "seed": self.seed, "obs_labels": self.obs_labels,
            "action_labels": self.action_labels,
        }  # fmt: skip
        if self.arena is not None:
            d["arena"] = self.arena.to_dict()
        if self.diversity is not None:
            d["diversity"] = self.diversity.to_dict()
        return d

    def to_json(self) -> str:
        return dumps(self.to_dict())

    @classmethod
    def from_dict(cls, d: Any) -> TaskInfo:
        r = Reader(d, "TaskInfo")
        arena = r.d.get("arena")
        diversity = r.d.get("diversity")
        return cls(
            task=r.string("task"),
            n_agents=r.integer("n_agents"),
            obs_dims=r.ints("obs_dims"),
            action_dims=r.ints("action_dims"),
            action_low=r.float_rows("action_low"),
            action_high=r.float_rows("action_high"),
            state_dim=r.integer("state_dim"),
            episode_len=r.integer("episode_len"),
            seed=r.integer("seed"),
            obs_labels=r.str_rows("obs_labels"),
            action_labels=r.str_rows("action_labels"),
            arena=None if arena is None else Arena.from_dict(arena, "TaskInfo: arena"),
            diversity=None if diversity is None else Diversity.from_dict(diversity, "TaskInfo: diversity"),
        )

    @classmethod
    @guarded("TaskInfo")
    def from_json(cls, text: str | bytes) -> TaskInfo:
        return cls.from_dict(loads(text, "TaskInfo"))


# -- /macfn/command: Command, tagged by "op" --


@dataclass(frozen=True)
class Run:
    """Run `episodes` episodes with the agents in `mode`."""

    command: int
    episodes: int
    mode: Mode

    def to_dict(self) -> Obj:
        return {"op": "run", "command": self.command, "episodes": self.episodes, "mode": self.mode}

    def to_json(self) -> str:
        return dumps(self.to_dict())


@dataclass(frozen=True)
class Shutdown:
    """Stop the bridge."""

    command: int

    def to_dict(self) -> Obj:
        return {"op": "shutdown", "command": self.command}

    def to_json(self) -> str:
        return dumps(self.to_dict())


Command: TypeAlias = Run | Shutdown


CommandFault: TypeAlias = Literal["not_json", "unknown_op", "bad_field"]


class CommandError(PayloadError):
    """A text that is not a Command, and why in one word (`fault`, a diagnostics counter):
    "not_json" (not a JSON object that can be read: not JSON, a duplicate key, nested too
    deep, too large), "unknown_op" (`op` missing or neither run nor shutdown),
    "bad_field" (a field missing or out of range, e.g. a negative `episodes`)."""

    def __init__(self, message: str, fault: CommandFault):
        super().__init__(message)
        self.fault: CommandFault = fault


@guarded("Command", lambda message: CommandError(message, "not_json"))
def parse_command(text: str | bytes) -> Command:
    """A `/macfn/command` payload; `CommandError` says what is wrong with any other text."""
    try:
        d = loads(text, "Command")
    except PayloadError as e:
        raise CommandError(str(e), "not_json") from None
    op = d.get("op")
    if op not in ("run", "shutdown"):
        try:
            op = tag(d, "op", "Command")  # missing, or not a string
        except PayloadError as e:
            raise CommandError(str(e), "unknown_op") from None
        raise CommandError(f"Command: unknown op {op!r}, expected 'run' or 'shutdown'", "unknown_op")
    try:
        if op == "run":
            r = Reader(d, "Command run")
            return Run(r.integer("command"), r.integer("episodes"), r.enum("mode", MODES))
        return Shutdown(Reader(d, "Command shutdown").integer("command"))
    except PayloadError as e:
        raise CommandError(str(e), "bad_field") from None


# -- /macfn/episode: EpisodeEvent, tagged by "event" --


@dataclass(frozen=True)
class Start:
    """Before the episode's first observation; `stamp` is that observation's stamp."""

    episode: int
    command: int
    seed: int
    mode: Mode
    stamp: Stamp

    def to_dict(self) -> Obj:
        return {"event": "start", "episode": self.episode, "command": self.command, "seed": self.seed, "mode": self.mode,
                "stamp": self.stamp.to_dict()}  # fmt: skip

    def to_json(self) -> str:
        return dumps(self.to_dict())


@dataclass(frozen=True)
class End:
    """After the last step: `stamp` is the terminal observation's (complete) or the failed
    step's (aborted)."""

    episode: int
    command: int
    status: Status
    reason: str
    steps: int
    ret: float  # "return" on the wire
    stamp: Stamp

    def to_dict(self) -> Obj:
        return {"event": "end", "episode": self.episode, "command": self.command, "status": self.status, "reason": self.reason,
                "steps": self.steps, "return": self.ret, "stamp": self.stamp.to_dict()}  # fmt: skip

    def to_json(self) -> str:
        return dumps(self.to_dict())


@dataclass(frozen=True)
class Timing:
    """Seconds the episode loop spent during a command, over `steps` steps (bridge only)."""

    sim_s: float
    publish_s: float
    wait_s: float
    steps: int

    def to_dict(self) -> Obj:
        return {"sim_s": self.sim_s, "publish_s": self.publish_s, "wait_s": self.wait_s, "steps": self.steps}

    @classmethod
    def from_dict(cls, d: Any) -> Timing:
        r = Reader(d, "command_done: timing")
        return cls(r.number("sim_s"), r.number("publish_s"), r.number("wait_s"), r.integer("steps"))


@dataclass(frozen=True)
class CommandDone:
    """All episodes of a command have run. `rejected`, `stale`, `duplicate` (per agent,
    this command) and `timing` are the bridge's extra fields, which the Rust type ignores;
    they are sent when set (the bridge always sets them)."""

    command: int
    episodes: int
    aborted: int
    returns: list[float]
    rejected: list[int] | None = None
    stale: list[int] | None = None
    duplicate: list[int] | None = None
    timing: Timing | None = None

    def to_dict(self) -> Obj:
        d: Obj = {"event": "command_done", "command": self.command, "episodes": self.episodes, "aborted": self.aborted,
                  "returns": self.returns}  # fmt: skip
        for k in ("rejected", "stale", "duplicate"):
            v = getattr(self, k)
            if v is not None:
                d[k] = v
        if self.timing is not None:
            d["timing"] = self.timing.to_dict()
        return d

    def to_json(self) -> str:
        return dumps(self.to_dict())


EpisodeEvent: TypeAlias = Start | End | CommandDone


@guarded("EpisodeEvent")
def parse_episode_event(text: str | bytes) -> EpisodeEvent:
    d = loads(text, "EpisodeEvent")
    ev = tag(d, "event", "EpisodeEvent")
    if ev == "start":
        r = Reader(d, "EpisodeEvent start")
        return Start(r.integer("episode"), r.integer("command"), r.integer("seed"), r.enum("mode", MODES), Stamp.from_dict(r.obj("stamp"), "start: stamp"))
    if ev == "end":
        r = Reader(d, "EpisodeEvent end")
        return End(r.integer("episode"), r.integer("command"), r.enum("status", STATUSES), r.string("reason", default=""), r.integer("steps"),
                   r.number("return"), Stamp.from_dict(r.obj("stamp"), "end: stamp"))  # fmt: skip
    if ev == "command_done":
        r = Reader(d, "EpisodeEvent command_done")
        extra = {k: r.ints(k) if k in d else None for k in ("rejected", "stale", "duplicate")}
        timing = Timing.from_dict(d["timing"]) if "timing" in d else None
        return CommandDone(r.integer("command"), r.integer("episodes"), r.integer("aborted"), r.floats("returns"), extra["rejected"],
                           extra["stale"], extra["duplicate"], timing)  # fmt: skip
    raise PayloadError(f"EpisodeEvent: unknown event {ev!r}, expected 'start', 'end' or 'command_done'")


# -- /agent_<i>/status and /macfn/bag (written by the Rust nodes; read here by tests and tools) --


@dataclass(frozen=True)
class AgentStatus:
    """`/agent_<i>/status`, latched: what an agent node runs."""

    agent: int
    received_version: int
    running_version: int
    rejected: int

    def to_dict(self) -> Obj:
        return {"agent": self.agent, "received_version": self.received_version, "running_version": self.running_version,
                "rejected": self.rejected}  # fmt: skip

    def to_json(self) -> str:
        return dumps(self.to_dict())

    @classmethod
    @guarded("AgentStatus")
    def from_json(cls, text: str | bytes) -> AgentStatus:
        r = Reader(loads(text, "AgentStatus"), "AgentStatus")
        return cls(r.integer("agent"), r.integer("received_version"), r.integer("running_version"), r.integer("rejected"))


@dataclass(frozen=True)
class BagReady:
    """The recorder subscribed to every topic of the run and matched their publishers."""

    file: str

    def to_dict(self) -> Obj:
        return {"event": "ready", "file": self.file}

    def to_json(self) -> str:
        return dumps(self.to_dict())


@dataclass(frozen=True)
class BagClosed:
    """A bag file was closed. `command` only for closed_by "command"; `split_files` (the
    files split off since the previous command's close) only when there are some."""

    path: str
    closed_by: ClosedByName
    command: int | None
    messages: int
    split_files: list[str] = field(default_factory=list)

    def to_dict(self) -> Obj:
        d: Obj = {"event": "closed", "path": self.path, "closed_by": self.closed_by}
        if self.command is not None:
            d["command"] = self.command
        d["messages"] = self.messages
        if self.split_files:
            d["split_files"] = self.split_files
        return d

    def to_json(self) -> str:
        return dumps(self.to_dict())


BagEvent: TypeAlias = BagReady | BagClosed


@guarded("BagEvent")
def parse_bag_event(text: str | bytes) -> BagEvent:
    d = loads(text, "BagEvent")
    ev = tag(d, "event", "BagEvent")
    if ev == "ready":
        return BagReady(Reader(d, "BagEvent ready").string("file"))
    if ev == "closed":
        r = Reader(d, "BagEvent closed")
        command = None if d.get("command") is None else r.integer("command")
        closed = BagClosed(r.string("path"), r.enum("closed_by", CLOSED_BY), command, r.integer("messages"), r.strs("split_files", optional=True))
        if closed.closed_by == "command" and command is None:
            raise PayloadError(f"BagEvent closed {closed.path}: closed_by command without a command")
        if closed.closed_by == "split" and (command is not None or closed.split_files):
            raise PayloadError(f"BagEvent closed {closed.path}: closed_by split with a command or split_files")
        return closed
    raise PayloadError(f"BagEvent: unknown event {ev!r}, expected 'ready' or 'closed'")
