"""The payload classes (macfn_bridge/payload.py) against the wire fixtures shared with the
Rust types (msgs/tests/data/, README there; msgs/src/tests/fixtures.rs reads the same files)
and against exact strings captured from the bridge over DDS; the strict JSON reader
(macfn_bridge/strict_json.py): its depth limit and its errors."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import random
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from macfn_bridge import payload, strict_json
from macfn_bridge.envs import make_env
from macfn_bridge.payload import (
    AgentStatus, Arena, CommandDone, CommandError, End, PayloadError, Run, Shutdown, Stamp, Start, TaskInfo, Timing, loads,
    parse_bag_event, parse_command, parse_episode_event,
)  # fmt: skip
from macfn_bridge.strict_json import MAX_DEPTH, guarded, too_deep

DATA = Path(__file__).resolve().parents[2] / "msgs" / "tests" / "data"
PARSERS: dict[str, Callable[[str], Any]] = {
    "task": TaskInfo.from_json,
    "command": parse_command,
    "episode": parse_episode_event,
    "bag": parse_bag_event,
    "status": AgentStatus.from_json,
}
BRIDGE_SENDS = ("task", "episode")  # fixtures in the bridge's own bytes; the others are serde_json's


def kind(name: str) -> str:
    return name.removeprefix("bad_").split("_")[0]


GOOD = sorted(p.name for p in DATA.glob("*.json") if not p.name.startswith("bad_"))
BAD = sorted(p.name for p in DATA.glob("bad_*.json"))


def test_the_fixtures_are_there() -> None:
    assert len(GOOD) >= 16 and len(BAD) >= 20, (GOOD, BAD)
    assert {kind(n) for n in GOOD} == {kind(n) for n in BAD} == set(PARSERS)


@pytest.mark.parametrize("name", GOOD)
def test_fixture_parses_and_re_encodes_to_the_same_json(name: str) -> None:
    text = (DATA / name).read_text()
    assert text.endswith("}\n") and text.count("\n") == 1, f"{name}: one payload, one newline"
    line = text[:-1]
    again = PARSERS[kind(name)](line).to_json()
    if kind(name) in BRIDGE_SENDS:
        assert again == line  # byte for byte what the bridge sends
    else:
        # the same value with the same key order (Python's separators, not serde_json's)
        assert again == json.dumps(json.loads(line))


@pytest.mark.parametrize("name", BAD)
def test_bad_fixture_is_refused(name: str) -> None:
    with pytest.raises(PayloadError):
        PARSERS[kind(name)]((DATA / name).read_text().rstrip("\n"))


def test_generated_fixtures_are_what_the_bridge_writes() -> None:
    """task_* and episode_* come from generate.py: a changed task spec or payload class
    shows here until the fixtures are written again (and then in the Rust test too)."""
    spec = importlib.util.spec_from_file_location("generate_fixtures", DATA / "generate.py")
    assert spec is not None and spec.loader is not None
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    made = gen.bridge_fixtures()
    assert set(made) == {n for n in GOOD if kind(n) in BRIDGE_SENDS}
    for name, text in made.items():
        assert (DATA / name).read_text() == text, f"{name}: run msgs/tests/data/generate.py"


# Strings the bridge published over DDS, captured from its subscribers (same arguments; the
# timing seconds, wall-clock, made up): the classes must write exactly these bytes.
BEFORE = {
    "point-robot": '{"task": "point-robot", "n_agents": 1, "obs_dims": [2], "action_dims": [1], "action_low": [[-1.0]], '
    '"action_high": [[1.0]], "state_dim": 2, "episode_len": 12, "seed": 0, "obs_labels": [["x", "y"]], "action_labels": [["heading"]]}',
    "start": '{"event": "start", "episode": 2, "command": 8, "seed": 7, "mode": "greedy", "stamp": {"sec": 3, "nanosec": 0}}',
    "end": '{"event": "end", "episode": 0, "command": 7, "status": "aborted", "reason": "no valid action from agent(s) 1 at step 3 '
    'within 0.5 s", "steps": 3, "return": 0.0, "stamp": {"sec": 1, "nanosec": 30000000}}',
    "done": '{"event": "command_done", "command": 7, "episodes": 2, "aborted": 1, "returns": [0.3324660771008842], "rejected": '
    '[0, 1], "stale": [0, 0], "duplicate": [0, 0], "timing": {"sim_s": 0.002731, "publish_s": 0.001904, "wait_s": 0.514466, "steps": 15}}',
}
ARENA = ', "arena": {"position": [0, 1], "bounds": [-1.0, 13.0], "proportional_target": true}}'


def test_the_bridge_writes_the_bytes_it_wrote_before() -> None:
    # the captured TaskInfo, with `arena` as the last key
    assert make_env("point-robot").spec.task_info(0).to_json() == BEFORE["point-robot"][:-1] + ARENA
    assert Start(2, 8, 7, "greedy", Stamp.of_ns(3_000_000_000)).to_json() == BEFORE["start"]
    why = "no valid action from agent(s) 1 at step 3 within 0.5 s"
    assert End(0, 7, "aborted", why, 3, 0.0, Stamp.of_ns(1_030_000_000)).to_json() == BEFORE["end"]
    done = CommandDone(7, 2, 1, [0.3324660771008842], [0, 1], [0, 0], [0, 0], Timing(0.002731, 0.001904, 0.514466, 15))
    assert done.to_json() == BEFORE["done"]


def test_arena_only_on_the_point_robot_tasks() -> None:
    for task in ("point-robot", "robot-navigation-sparse"):
        spec = make_env(task).spec
        assert spec.arena is not None and spec.arena.bounds == (-1.0, 13.0) and spec.arena.proportional_target
        assert all(labels[spec.arena.position[0]] == "x" and labels[spec.arena.position[1]] == "y" for labels in spec.obs_labels)
    assert make_env("food-collection-sparse").spec.arena is None
    spec = make_env("point-robot").spec
    with pytest.raises(ValueError, match=r"point-robot: arena .* does not fit obs dims \[2\]"):
        dataclasses.replace(spec, arena=Arena((0, 2), (-1.0, 13.0), True))


def test_commands_parse_and_errors_name_the_field() -> None:
    assert parse_command('{"op": "run", "command": 7, "episodes": 2, "mode": "greedy", "extra": 1}') == Run(7, 2, "greedy")
    assert parse_command(b'{"op":"shutdown","command":9}') == Shutdown(9)
    for text, why, fault in [
        ('{"op": "run", "command": 7, "episodes": 2}', "Command run: missing field 'mode'", "bad_field"),
        ('{"op": "run", "command": 7, "episodes": -2, "mode": "sample"}', "Command run: field 'episodes' must be an integer in [0, ", "bad_field"),
        ('{"op": "run", "command": true, "episodes": 2, "mode": "sample"}', "Command run: field 'command' must be an integer", "bad_field"),
        ('{"op": "run", "command": 7, "episodes": 2, "mode": "best"}', "field 'mode' must be 'sample' or 'greedy', got 'best'", "bad_field"),
        ('{"op": "shutdown", "command": -1}', "Command shutdown: field 'command' must be an integer in [0, ", "bad_field"),
        ('{"op": "jump", "command": 7}', "Command: unknown op 'jump', expected 'run' or 'shutdown'", "unknown_op"),
        ('{"command": 7}', "Command: missing field 'op'", "unknown_op"),
        ('{"op": 3, "command": 7}', "Command: field 'op' must be a string, got 3", "unknown_op"),
        ('{"op": "shutdown", "command": 7, "command": 8}', "Command: duplicate field 'command'", "not_json"),
        ('{"op": "shutdown"', "Command: not JSON", "not_json"),
        ("[1, 2]", "Command: expected a JSON object, got list", "not_json"),
        ("\xff", "Command: not JSON", "not_json"),
    ]:
        with pytest.raises(CommandError) as e:
            parse_command(text)
        assert why in str(e.value) and e.value.fault == fault, (text, str(e.value), e.value.fault)
        assert isinstance(e.value, PayloadError)


def nested_objects(depth: int) -> str:
    """An object `depth` levels deep: {"a": {"a": ... 1 ...}}."""
    return '{"a": ' * depth + "1" + "}" * depth


def nested_arrays(depth: int) -> str:
    """An object holding arrays, `depth` levels in all: {"a": [[...[]...]]}."""
    return '{"a": ' + "[" * (depth - 1) + "]" * (depth - 1) + "}"


def test_depth_limit_refuses_deep_texts_without_parsing_them(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_json(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("json.loads called on a text nested too deep")

    monkeypatch.setattr(strict_json.json, "loads", no_json)
    for text, at in [("[" * 5000, MAX_DEPTH), ('{"a":' * 5000, 5 * MAX_DEPTH), ("[" * 5000 + "]" * 5000, MAX_DEPTH),
                     (nested_objects(MAX_DEPTH + 1), 6 * MAX_DEPTH), (nested_arrays(MAX_DEPTH + 1), 6 + MAX_DEPTH - 1)]:  # fmt: skip
        with pytest.raises(PayloadError) as e:
            loads(text, "Command")
        assert str(e.value) == f"Command: nesting too deep: more than {MAX_DEPTH} levels of arrays and objects (at character {at})"
        assert text[at] in "[{" and too_deep(text) == at
    for parse, what in [(parse_command, "Command"), (parse_episode_event, "EpisodeEvent"), (parse_bag_event, "BagEvent"),
                        (TaskInfo.from_json, "TaskInfo"), (AgentStatus.from_json, "AgentStatus")]:  # fmt: skip
        for text in ("[" * 5000, '{"a":' * 5000, b"[" * 5000):
            with pytest.raises(PayloadError, match=f"^{what}: nesting too deep: more than {MAX_DEPTH} levels"):
                parse(text)
    with pytest.raises(CommandError) as ce:
        parse_command("[" * 5000)
    assert ce.value.fault == "not_json"


def test_depth_limit_exactly_at_the_limit_is_read() -> None:
    assert MAX_DEPTH == 127  # serde_json's: it refuses 128 levels, as the Rust payload types do
    for text in (nested_objects(MAX_DEPTH), nested_arrays(MAX_DEPTH)):
        assert too_deep(text) is None and isinstance(loads(text, "X"), dict)
        with pytest.raises(PayloadError, match="nesting too deep"):
            loads('{"a": [' + text[6:-1] + "]}", "X")  # its value in an array: one level more
    # a deep value in an unknown field is ignored up to the limit, as serde ignores it
    run = '{"op": "run", "command": 1, "episodes": 2, "mode": "sample", "x": ' + "[" * (MAX_DEPTH - 1) + "]" * (MAX_DEPTH - 1) + "}"
    assert parse_command(run) == Run(1, 2, "sample")
    with pytest.raises(CommandError, match="^Command: nesting too deep"):
        parse_command(run.replace('"x": ', '"x": [', 1).replace("]}", "]]}"))


def test_depth_counts_no_brackets_inside_strings() -> None:
    deep = "[" * 5000 + "{" * 5000
    for value in (deep, '\\"' + deep, deep + "\\\\", '\\\\\\"]]]' + deep, "\\u005b" * 5000):
        text = json.dumps({"a": value, "b": [value], value: 1})
        assert too_deep(text) is None
        d = loads(text, "X")
        assert d["a"] == d["b"][0] == value and d[value] == 1
    # a string ends at the first quote not escaped: brackets after it count again
    head = '{"a": "\\\\", '  # the string holds one backslash: its quote is not escaped
    assert too_deep(head + "[" * 200) == len(head) + MAX_DEPTH - 1  # the "[" of level MAX_DEPTH + 1
    assert too_deep('{"a": "' + "[" * 200) is None  # unterminated: not JSON, which json.loads says
    with pytest.raises(PayloadError, match="^X: not JSON: Unterminated string"):
        loads('{"a": "' + "[" * 200, "X")


def test_recursion_and_memory_errors_become_payload_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    for exc, why in [(RecursionError, "nesting too deep to read"), (MemoryError, "too large to read")]:

        def fail(*args: Any, exc: type[BaseException] = exc, **kwargs: Any) -> Any:
            raise exc()

        with monkeypatch.context() as m:  # in json.loads
            m.setattr(strict_json.json, "loads", fail)
            with pytest.raises(PayloadError, match=f"^TaskInfo: {why}$"):
                TaskInfo.from_json("{}")
        with monkeypatch.context() as m:  # after it, in a payload class
            m.setattr(payload, "Run", fail)
            with pytest.raises(CommandError, match=f"^Command: {why}$") as e:
                parse_command('{"op": "run", "command": 1, "episodes": 2, "mode": "sample"}')
            assert e.value.fault == "not_json"

        @guarded("Thing")
        def parse(text: str) -> int:
            raise exc()

        with pytest.raises(PayloadError, match=f"^Thing: {why}$"):
            parse("x")


def test_no_mangled_fixture_makes_a_parser_raise_anything_but_payload_error() -> None:
    """Every fixture cut short at each character, and with pieces of JSON and other text put in
    at random places: each parser returns or raises PayloadError, nothing else."""
    rng = random.Random(0)
    pieces = ["[", "]", "{", "}", '"', "\\", ",", ":", "1e400", "NaN", "null", "true", "9" * 5000, '"\\ud800"', "\x00", "\xff",
              "18446744073709551616", "[" * 5000, '{"a":' * 500]  # fmt: skip
    for name in GOOD + BAD:
        text = (DATA / name).read_text().rstrip("\n")
        texts = [text[:k] for k in range(len(text))]
        for _ in range(200):
            k = rng.randrange(len(text))
            texts.append(text[:k] + rng.choice(pieces) + text[k + rng.randrange(8) :])
        for t in texts:
            try:
                PARSERS[kind(name)](t)
            except PayloadError:
                pass
