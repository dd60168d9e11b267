"""The rclpy node: steps a `MultiAgentEnv` in lockstep with decentralised agent nodes.

Per step t (stamp = episode start + t * step_ns; an episode starts at the first whole second
past --stamp-origin-ns, 0 by default, that is more than a full episode's steps after the last
stamp): Clock, global state, every agent's
observation; then wait for one valid action per agent carrying that stamp; step the env;
reward [r, done] with the same stamp. After the last step the terminal state and
observations go out, then the end event. sim_bridge/README.md has the full protocol.

One thread: the episode loop takes the actions and commands itself from an rcl wait set
(`Inbox`), so no executor runs and no callback crosses a thread. The same loop publishes
/diagnostics about once a second (diagnostics.py) and, with markers on, the scene
(markers.py) at most `markers_hz` times a second of wall time.

Topic names are fully qualified (contract.py: the run's under the run's namespace, agent i's
under agent i's), so a `__ns:=` remap moves the node only, as rclcpp resolves absolute names;
`-r from:=to` remaps still apply.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from macfn_bridge.contract import Contract
from macfn_bridge.diagnostics import Reporter, Totals
from macfn_bridge.envs import MultiAgentEnv, Vec, check_action
from macfn_bridge.inbox import Inbox
from macfn_bridge.loglimit import LogLimit, clip
from macfn_bridge.payload import Command, CommandDone, CommandError, End, EpisodeEvent, Mode, Shutdown, Stamp, Start, parse_command
from macfn_bridge.payload import Timing as TimingPayload
from macfn_bridge.wire import Malformed, RawClock, RawJointState, read_joint_state

if TYPE_CHECKING:
    from macfn_bridge.markers import Painter, RateLimit
    from macfn_bridge.render import Frames
    from macfn_bridge.scene import Scene

NS = 1_000_000_000
MEMORY = 4096  # stamps remembered per agent to tell duplicates from stale actions


@dataclass
class Counters:
    """Per-agent counts of actions that did not drive a step."""

    rejected: list[int]
    stale: list[int]
    duplicate: list[int]

    @classmethod
    def zeros(cls, n: int) -> Counters:
        return cls([0] * n, [0] * n, [0] * n)

    def since(self, before: Counters) -> Counters:
        def d(a: list[int], b: list[int]) -> list[int]:
            return [x - y for x, y in zip(a, b)]

        return Counters(d(self.rejected, before.rejected), d(self.stale, before.stale), d(self.duplicate, before.duplicate))

    def copy(self) -> Counters:
        return Counters(list(self.rejected), list(self.stale), list(self.duplicate))


@dataclass
class Timing:
    """Seconds the episode loop spent, per command: in the simulator (reset, step, state),
    building and publishing messages, and waiting for the agents' actions."""

    sim_s: float = 0.0
    publish_s: float = 0.0
    wait_s: float = 0.0
    steps: int = 0

    def payload(self) -> TimingPayload:
        return TimingPayload(round(self.sim_s, 6), round(self.publish_s, 6), round(self.wait_s, 6), self.steps)


@dataclass
class _Step:
    """What the action callbacks compare against."""

    stamp: int | None = None
    t: int = 0
    actions: list[Vec | None] = field(default_factory=list)


class Bridge:
    def __init__(self, node: Node, env: MultiAgentEnv, contract: Contract, seed: int, action_timeout: float,
                 markers_hz: float | None = None, stamp_origin_ns: int = 0):  # fmt: skip
        self.node, self.env, self.contract = node, env, contract
        self.spec = env.spec
        self.seed, self.action_timeout = seed, action_timeout
        self.log = node.get_logger()
        n = self.spec.n_agents
        self.counters = Counters.zeros(n)
        self.episode = 0
        # Episode e's stamps start at origin + a whole number of seconds past the last stamp.
        self.origin_ns = stamp_origin_ns
        self.last_ns = stamp_origin_ns
        self.stop = threading.Event()
        self.commands: deque[Command] = deque()
        self._seen_commands: set[int] = set()
        self._step = _Step()
        self._missing = 0  # actions still to come for the current step
        self._answered: list[OrderedDict[int, None]] = [OrderedDict() for _ in range(n)]
        self._terminal: OrderedDict[int, None] = OrderedDict()
        # One bad peer floods the log at most this much (every bad message is still counted).
        self._command_log = LogLimit()
        self._action_log = [LogLimit() for _ in range(n)]

        pub, name = node.create_publisher, contract.topic
        self.pub_task = pub(String, name("task"), self._qos("task"))
        self.pub_episode = pub(String, name("episode"), self._qos("episode"))
        self.pub_clock = pub(Clock, name("clock"), self._qos("clock"))
        self.pub_state = pub(JointState, name("state"), self._qos("state"))
        self.pub_reward = pub(JointState, name("reward"), self._qos("reward"))
        self.pub_obs = [pub(JointState, name("observation", i), self._qos("observation")) for i in range(n)]
        self.pub_diagnostics = pub(DiagnosticArray, name("diagnostics"), self._qos("diagnostics"))
        subs = [
            node.create_subscription(  # raw: the CDR bytes, read by wire.read_joint_state
                JointState, name("action", i), partial(self._on_action, i), self._qos("action"),
                raw=True,
            )
            for i in range(n)
        ]
        self._action_topics = [s.topic_name for s in subs]  # resolved: remaps applied
        subs.append(node.create_subscription(String, name("command"), self._on_command, self._qos("command")))
        # Every subscription is taken by the main thread through this wait set (no executor).
        self.inbox = Inbox(node, subs)
        # Messages serialised once (wire.py): per step only the stamps and the values are
        # written into the CDR bytes, which are published as they are.
        self._raw_clock = RawClock()
        self._raw_state = RawJointState("world", self.spec.state_labels, self.spec.state_dim)
        self._raw_obs = [RawJointState(f"agent_{i}", self.spec.obs_labels[i], self.spec.obs_dims[i]) for i in range(n)]
        self._raw_reward = RawJointState("world", ["reward", "done"], 2)
        self.timing = Timing()
        self.render_dir: Path | None = None
        self.frames: Frames | None = None
        self.totals = Totals()
        self.reporter = Reporter(node.get_name(), self.spec.task, n)
        self.scene: Scene | None = None
        if markers_hz is not None:
            self._draw_markers(markers_hz)

    def _draw_markers(self, hz: float) -> None:
        """Publishes the scene at most `hz` times a second (ValueError for a task with no
        layout, e.g. MuJoCo)."""
        from geometry_msgs.msg import PoseStamped
        from visualization_msgs.msg import MarkerArray

        from macfn_bridge.markers import Painter, RateLimit
        from macfn_bridge.scene import Scene, layout_of

        layout = layout_of(self.env)
        if layout is None:
            raise ValueError(f"no markers for task {self.spec.task} (point robots and MPE tasks only)")
        self.scene = Scene.of(layout)
        self.painter: Painter = Painter(self.scene)
        self.marker_rate: RateLimit = RateLimit(hz)
        pub, name = self.node.create_publisher, self.contract.topic
        self.pub_markers = pub(MarkerArray, name("markers"), self._qos("markers"))
        self.pub_poses = [pub(PoseStamped, name("pose", i), self._qos("pose")) for i in range(self.spec.n_agents)]

    def record_to(self, directory: Path | str, frames: Frames) -> None:
        """Renders every episode from now on to `directory`/episode_<e>.gif (render.py)."""
        self.render_dir, self.frames = Path(directory), frames

    def _qos(self, key: str) -> QoSProfile:
        return self.contract.qos(key)

    # ---- callbacks (main thread, from Inbox.poll) ----
    # Neither raises for any message: a malformed one is counted, logged (rate-limited) and
    # ignored, and the bridge goes on.

    def _on_command(self, msg: String) -> None:
        try:
            cmd = parse_command(msg.data)
        except Exception as e:  # a CommandError; anything else (a fault of the reader) leaves the text unread too
            fault, why = (e.fault, str(e)) if isinstance(e, CommandError) else ("not_json", f"{type(e).__name__}: {e}")
            if (line := self._refuse_command(fault, f"ignoring malformed command {clip(repr(msg.data))}: {clip(why)}")) is not None:
                self.log.error(line)
            return
        cid = cmd.command
        if cid in self._seen_commands:
            if (line := self._refuse_command("duplicate_id", f"ignoring duplicate command id {cid}")) is not None:
                self.log.warning(line)
            return
        self._seen_commands.add(cid)
        self.totals.accepted += 1
        self.commands.append(cmd)

    def _refuse_command(self, fault: str, text: str) -> str | None:
        """Counts a refused command; the line to log about it, or None (rate limit)."""
        self.totals.refused[fault] += 1
        return self._command_log.line(text, time.monotonic())

    def _reject_action(self, i: int, why: str) -> None:
        self.counters.rejected[i] += 1
        text = f"rejected action of agent {i} at step {self._step.t} (episode {self.episode - 1}): {clip(why)}"
        if (line := self._action_log[i].line(text, time.monotonic())) is not None:
            self.log.warning(line)

    def _on_action(self, i: int, raw: bytes) -> None:
        s = self._step
        try:
            ns, effort = read_joint_state(raw)
        except Malformed as e:
            self._reject_action(i, str(e))
            return
        except Exception as e:  # read_joint_state raises Malformed only; anything else still leaves the bytes unread
            self._reject_action(i, f"unreadable JointState: {type(e).__name__}: {e}")
            return
        if ns in self._terminal and ns not in self._answered[i]:
            self._remember(i, ns)  # the answer to a terminal observation: expected, unused
        elif ns == s.stamp and s.actions[i] is None:
            try:
                why = check_action(self.spec, i, effort)
            except Exception as e:  # check_action takes any floats; should it fail, the action is still not valid
                why = f"unreadable effort: {type(e).__name__}: {e}"
            if why is not None:
                self._reject_action(i, why)
                return
            s.actions[i] = np.array(effort, dtype=np.float64)
            self._missing -= 1
            self._remember(i, ns)
        elif ns in self._answered[i]:
            self.counters.duplicate[i] += 1
            self.log.debug(f"duplicate action of agent {i} for stamp {ns / NS:.9f}")
        else:
            self.counters.stale[i] += 1
            self.log.debug(f"stale action of agent {i} for stamp {ns / NS:.9f}")

    def _remember(self, i: int, ns: int) -> None:
        d = self._answered[i]
        d[ns] = None
        if len(d) > MEMORY:
            d.popitem(last=False)

    # ---- publishing ----

    def _event(self, event: EpisodeEvent) -> None:
        self.pub_episode.publish(String(data=event.to_json()))

    def publish_task(self) -> None:
        self.pub_task.publish(String(data=self.spec.task_info(self.seed).to_json()))

    def _publish_step(self, ns: int, obs: list[Vec], state: Vec) -> None:
        self.pub_clock.publish(self._raw_clock.pack(ns))
        self.pub_state.publish(self._raw_state.pack(ns, state))
        for pub, raw, o in zip(self.pub_obs, self._raw_obs, obs):
            pub.publish(raw.pack(ns, o))
        self.last_ns = ns
        if self.scene is not None:
            self.scene.add(state)
            if self.marker_rate.due(time.monotonic()):
                markers, poses = self.painter.paint(ns)
                self.pub_markers.publish(markers)
                for p, m in zip(self.pub_poses, poses):
                    p.publish(m)
        self.tick()

    def tick(self) -> None:
        """Publishes the diagnostics when a report is due (called between waits and steps)."""
        now = time.monotonic()
        if self.reporter.due(now):
            self.totals.undecodable = self.inbox.dropped
            c = self.counters
            self.pub_diagnostics.publish(self.reporter.report(now, self.last_ns, self.totals, c.rejected, c.stale, c.duplicate))

    def _publish_reward(self, ns: int, reward: float, done: bool) -> None:
        self.pub_reward.publish(self._raw_reward.pack(ns, np.array((reward, 1.0 if done else 0.0))))

    # ---- episodes (main thread) ----

    def wait_for_agents(self, timeout: float) -> bool:
        """Checks every 10 ms until every observation topic has a subscriber and every
        action topic a publisher; True when they do."""
        deadline = time.monotonic() + timeout
        n = self.spec.n_agents
        while not self.stop.is_set():
            subs = [self.pub_obs[i].get_subscription_count() for i in range(n)]
            pubs = [self.node.count_publishers(t) for t in self._action_topics]
            if min(subs) > 0 and min(pubs) > 0:
                return True
            if time.monotonic() > deadline:
                return False
            self.inbox.poll(0.01)  # keeps taking commands (and early actions, counted stale)
            self.tick()
        return False

    def run_episode(self, command: int, mode: Mode) -> tuple[bool, float]:
        """Runs one episode; returns (complete, return)."""
        e, seed = self.episode, self.seed + self.episode
        self.episode += 1
        step_ns, cap, n = self.contract.step_ns, self.spec.episode_len, self.spec.n_agents
        # The first whole second (past the origin) after a full episode's steps beyond the last
        # stamp: no stamp of this episode is a step of the one before (an agent tells them apart
        # without waiting for the end event).
        base = self.origin_ns + ((self.last_ns + cap * step_ns - self.origin_ns) // NS + 1) * NS
        tm, clock = self.timing, time.perf_counter
        t0 = clock()
        obs = self.env.reset(seed)
        state = self.env.state()
        if self.scene is not None:
            self.scene.reset()
        imgs = self._render_start()
        t1 = clock()
        self._event(Start(e, command, seed, mode, Stamp.of_ns(base)))
        ret, t, done = 0.0, 0, False
        while True:
            ns = base + t * step_ns
            terminal = done or t >= cap
            self._step = _Step(None if terminal else ns, t, [None] * n)
            self._missing = 0 if terminal else n
            if terminal:
                self._terminal[ns] = None
                if len(self._terminal) > MEMORY:
                    self._terminal.popitem(last=False)
            self._publish_step(ns, obs, state)
            t2 = clock()
            tm.sim_s += t1 - t0
            tm.publish_s += t2 - t1
            if terminal:
                break
            self._await_actions(time.monotonic() + self.action_timeout)
            actions = self._step.actions
            self._step = _Step(None, t, [])
            t3 = clock()
            tm.wait_s += t3 - t2
            missing = [i for i, a in enumerate(actions) if a is None]
            if missing or self.stop.is_set():
                why = "bridge stopping" if self.stop.is_set() else (
                    f"no valid action from agent(s) {', '.join(map(str, missing))} at step {t} "
                    f"within {self.action_timeout} s")  # fmt: skip
                self.log.error(f"episode {e} aborted: {why}")
                self._save_render(e, imgs)
                self._event(End(e, command, "aborted", why, t, ret, Stamp.of_ns(ns)))
                self.totals.episodes += 1
                self.totals.aborted += 1
                return False, ret
            res = self.env.step([a for a in actions if a is not None])
            state = self.env.state()
            if imgs is not None:
                imgs.append(self.frames.frame(t + 1, res.reward))  # type: ignore[union-attr]
            t4 = clock()
            ret += res.reward
            done = res.done
            self._publish_reward(ns, res.reward, done)
            obs = res.observations
            t += 1
            tm.steps += 1
            self.totals.steps += 1
            t0, t1 = t3, t4  # the next publish_s counts from here, including the reward
        self._save_render(e, imgs)
        self._event(End(e, command, "complete", "", t, ret, Stamp.of_ns(ns)))
        self.totals.episodes += 1
        return True, ret

    def _render_start(self) -> list[Any] | None:
        """The first frame of an episode when rendering (render time counts as sim time)."""
        if self.frames is None:
            return None
        self.frames.reset()
        return [self.frames.frame(0, 0.0)]

    def _save_render(self, e: int, imgs: list[Any] | None) -> None:
        """Writes the episode's GIF before its end event; a failure is logged, not fatal."""
        if imgs is None or self.render_dir is None:
            return
        from macfn_bridge.render import write

        path = self.render_dir / f"episode_{e}.gif"
        try:
            write(imgs, path)
            self.log.info(f"episode {e}: {len(imgs)} frames rendered to {path}")
        except OSError as err:
            self.log.error(f"episode {e}: could not write {path}: {err}")

    def _await_actions(self, deadline: float) -> None:
        """Takes messages in this thread until the step has all its actions, the deadline
        passes or the bridge is stopping."""
        while self._missing > 0 and not self.stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                return
            self.inbox.poll(left)
            self.tick()

    def run_command(self, command: int, episodes: int, mode: Mode) -> None:
        self.wait_for_agents(self.action_timeout)
        before = self.counters.copy()
        self.timing = Timing()
        returns: list[float] = []
        aborted = 0
        for _ in range(episodes):
            if self.stop.is_set():
                break
            complete, ret = self.run_episode(command, mode)
            if complete:
                returns.append(ret)
            else:
                aborted += 1
        c = self.counters.since(before)
        self.totals.commands_done += 1
        # rejected/stale/duplicate (per agent, this command) and timing are extra fields:
        # the Rust EpisodeEvent parser ignores unknown fields.
        self._event(CommandDone(command, episodes, aborted, returns, c.rejected, c.stale, c.duplicate, self.timing.payload()))
        self.log.info(f"command {command} done: episodes={episodes} aborted={aborted} "
                      f"rejected={c.rejected} stale={c.stale} duplicate={c.duplicate}")  # fmt: skip

    def serve(self, episodes: int | None) -> None:
        """Publishes TaskInfo, then runs `episodes` sample episodes (if given) or commands
        until shutdown or stop."""
        self.publish_task()
        self.log.info(f"task {self.spec.task} with {self.spec.n_agents} agent(s), seed {self.seed}")
        if episodes is not None:
            self.run_command(0, episodes, "sample")
            return
        self.tick()
        while not self.stop.is_set():
            if not self.commands:
                self.inbox.poll(0.1)
                self.tick()
                continue
            cmd = self.commands.popleft()
            if isinstance(cmd, Shutdown):
                self.log.info(f"shutdown (command {cmd.command})")
                return
            self.run_command(cmd.command, cmd.episodes, cmd.mode)

    def flush(self, timeout: float = 2.0) -> None:
        """Waits until the reliable events have been acknowledged (before the process exits)."""
        self.pub_episode.wait_for_all_acked(Duration(seconds=timeout))

    def request_stop(self) -> None:
        """Safe from a signal handler: the main thread's waits last at most inbox.SLICE_S."""
        self.stop.set()
