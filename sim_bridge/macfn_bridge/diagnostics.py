"""The bridge's `/diagnostics` (diagnostic_msgs/DiagnosticArray, what the standard
aggregator and Foxglove's diagnostics panels read), about once a second.

One DiagnosticStatus per concern, named `<node>: <concern>` (the node's name, so
`-r __node:=` renames them too), hardware_id the task:

    <node>: lockstep    steps/s since the last report; steps, episodes, aborted episodes and
                        commands done over the bridge's life; level OK
    <node>: agent_<i>   the agent's actions that drove no step, over the bridge's life:
                        rejected (malformed CDR, wrong length, non-finite, outside the box),
                        stale (a stamp that is not the awaited one), duplicate (a second
                        answer to a stamp); WARN while any of them rose since the last report
    <node>: commands    accepted commands, and the refused ones by fault: not_json (not a
                        JSON object that can be read: not JSON, nested too deep, ...),
                        unknown_op, bad_field (payload.CommandError: a missing field, a
                        negative count, ...), duplicate_id (an id seen before); undecodable
                        messages dropped by the inbox; WARN while any refusal rose

Every value is a decimal string (steps_per_s with one decimal). The names rejected, stale
and duplicate are those of the `command_done` event, which counts the same per command.
The header's stamp is the last sim time the bridge published (its /clock).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

NS = 1_000_000_000
PERIOD_S = 1.0
COMMAND_FAULTS = ("not_json", "unknown_op", "bad_field", "duplicate_id")


@dataclass
class Totals:
    """Counts over the bridge's life that the diagnostics report (the per-agent action counts
    are the bridge's `Counters`)."""

    steps: int = 0
    episodes: int = 0
    aborted: int = 0
    commands_done: int = 0
    accepted: int = 0  # commands queued
    refused: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COMMAND_FAULTS, 0))
    undecodable: int = 0

    def snapshot(self) -> Totals:
        return replace(self, refused=dict(self.refused))


def _values(pairs: Sequence[tuple[str, object]]) -> list[KeyValue]:
    return [KeyValue(key=k, value=str(v)) for k, v in pairs]


def _status(name: str, hw: str, level: bytes, message: str, values: Sequence[tuple[str, object]]) -> DiagnosticStatus:
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hw, values=_values(values))


class Reporter:
    """Builds the bridge's DiagnosticArray when one is due (`due(now)`, monotonic seconds);
    remembers the last report to give rates and what rose since."""

    def __init__(self, node_name: str, task: str, n_agents: int, period_s: float = PERIOD_S):
        self.node, self.task, self.n = node_name, task, n_agents
        self.period = period_s
        self.last_t: float | None = None
        self.last_totals = Totals()
        self.last_actions: tuple[list[int], list[int], list[int]] = ([0] * n_agents, [0] * n_agents, [0] * n_agents)

    def due(self, now: float) -> bool:
        return self.last_t is None or now - self.last_t >= self.period

    def report(self, now: float, stamp_ns: int, totals: Totals, rejected: list[int], stale: list[int], duplicate: list[int]) -> DiagnosticArray:
        """The array for this moment; the next report's rates count from here."""
        dt = None if self.last_t is None else now - self.last_t
        before, (r0, s0, d0) = self.last_totals, self.last_actions
        rate = (totals.steps - before.steps) / dt if dt else 0.0
        hw, ok, warn = self.task, DiagnosticStatus.OK, DiagnosticStatus.WARN
        out = [_status(f"{self.node}: lockstep", hw, ok, f"{rate:.1f} steps/s", [
            ("task", self.task), ("agents", self.n), ("steps_per_s", f"{rate:.1f}"), ("steps", totals.steps),
            ("episodes", totals.episodes), ("aborted", totals.aborted), ("commands_done", totals.commands_done)])]  # fmt: skip
        for i in range(self.n):
            rose = [(k, now_ - was) for k, now_, was in (("rejected", rejected[i], r0[i]), ("stale", stale[i], s0[i]),
                                                         ("duplicate", duplicate[i], d0[i])) if now_ > was]  # fmt: skip
            msg = ", ".join(f"{d} {k}" for k, d in rose) + " since the last report" if rose else "ok"
            out.append(_status(f"{self.node}: agent_{i}", hw, warn if rose else ok, msg,
                               [("rejected", rejected[i]), ("stale", stale[i]), ("duplicate", duplicate[i])]))  # fmt: skip
        refused = {k: totals.refused[k] - before.refused[k] for k in COMMAND_FAULTS}
        bad = sum(refused.values()) + totals.undecodable - before.undecodable
        out.append(_status(f"{self.node}: commands", hw, warn if bad else ok,
                           f"{bad} refused since the last report" if bad else "ok",
                           [("accepted", totals.accepted), *((k, totals.refused[k]) for k in COMMAND_FAULTS),
                            ("undecodable", totals.undecodable)]))  # fmt: skip
        self.last_t, self.last_totals = now, totals.snapshot()
        self.last_actions = (list(rejected), list(stale), list(duplicate))
        msg = DiagnosticArray(status=out)
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp_ns // NS, stamp_ns % NS
        return msg
