"""A strict JSON reader: what serde_json accepts, no more, for the payloads of payload.py.

`loads` reads one JSON object and refuses what serde_json refuses: NaN/Infinity literals,
duplicate keys, and text nested more than `MAX_DEPTH` arrays and objects deep (serde_json's
recursion limit). The depth is measured by a scan of the text, outside string literals,
before `json.loads` sees it, so a deeply nested text (Python's `json` recurses once per
level) is refused with a `PayloadError` instead of a RecursionError. `Reader` gives typed
access to the fields of one object with serde's checks (integers are JSON integers in the
Rust type's range, floats are finite, ...). `guarded` makes a parser raise `PayloadError`
for a RecursionError or MemoryError it meets. Every error names the payload (`what`), and
the field and the value where there is one.

`dumps` writes `json.dumps` with its default separators: the bytes the bridge publishes.
"""

from __future__ import annotations

import functools
import json
import math
import re
from collections.abc import Callable
from typing import Any, ParamSpec, TypeAlias, TypeVar, cast

U64 = 2**64 - 1
# The deepest nesting of arrays and objects read (the top-level object is level 1): serde_json's
# recursion limit, so that both sides accept the same texts; real payloads have at most 3 levels.
MAX_DEPTH = 127

Obj: TypeAlias = dict[str, Any]
E = TypeVar("E", bound=str)
P = ParamSpec("P")
R = TypeVar("R")


class PayloadError(ValueError):
    """A JSON text that is not the payload it should be."""


# ---- reading a JSON text ----

_OUTSIDE = re.compile(r'["\[\]{}]')  # what changes the depth, or opens a string
_INSIDE = re.compile(r'["\\]')  # what ends a string, or escapes the next character


def too_deep(text: str, limit: int = MAX_DEPTH) -> int | None:
    """The index of the first `[` or `{` in `text` that opens level `limit + 1` (not counting
    brackets inside string literals), or None when the text nests at most `limit` deep.
    Linear and without recursion; it checks nothing else (json.loads does). A closing bracket
    with nothing open counts as nothing: json.loads refuses the text at that bracket anyway."""
    depth, at = 0, 0
    while (m := _OUTSIDE.search(text, at)) is not None:
        c, at = m.group(), m.end()
        if c == '"':
            while (m := _INSIDE.search(text, at)) is not None:
                if m.group() == '"':
                    at = m.end()
                    break
                at = m.end() + 1  # a backslash: the next character is escaped, `\"` included
            else:
                return None  # an unterminated string: nothing after it can open a level
        elif c in "[{":
            depth += 1
            if depth > limit:
                return m.start()
        elif depth > 0:
            depth -= 1
    return None


def _refuse_constant(name: str) -> float:
    raise PayloadError(f"{name} is not JSON")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> Obj:
    d: Obj = {}
    for k, v in pairs:
        if k in d:
            raise PayloadError(f"duplicate field {k!r}")
        d[k] = v
    return d


def loads(text: str | bytes, what: str) -> Obj:
    """The JSON object in `text` (strict JSON: no NaN/Infinity, no duplicate keys, at most
    MAX_DEPTH levels of arrays and objects)."""
    try:
        if isinstance(text, (bytes, bytearray)):  # decoded as json.loads decodes bytes
            text = text.decode(json.detect_encoding(text), "surrogatepass")
        deep = too_deep(text) if isinstance(text, str) else None
        if deep is not None:
            raise PayloadError(f"nesting too deep: more than {MAX_DEPTH} levels of arrays and objects (at character {deep})")
        v = json.loads(text, parse_constant=_refuse_constant, object_pairs_hook=_no_duplicates)
    except PayloadError as e:
        raise PayloadError(f"{what}: {e}") from None
    except RecursionError:
        raise PayloadError(f"{what}: nesting too deep to read") from None
    except MemoryError:
        raise PayloadError(f"{what}: too large to read") from None
    except (ValueError, TypeError) as e:  # json.JSONDecodeError, UnicodeDecodeError
        raise PayloadError(f"{what}: not JSON: {e}") from None
    if not isinstance(v, dict):
        raise PayloadError(f"{what}: expected a JSON object, got {type(v).__name__}")
    return cast(Obj, v)


def guarded(what: str, error: Callable[[str], PayloadError] = PayloadError) -> Callable[[Callable[P, R]], Callable[P, R]]:
    """Decorates a parser of `what`: a RecursionError or MemoryError raised in it becomes
    `error(message)` (a PayloadError), so that no text makes a parser raise anything else."""

    def wrap(parse: Callable[P, R]) -> Callable[P, R]:
        @functools.wraps(parse)
        def parse_guarded(*args: P.args, **kwargs: P.kwargs) -> R:
            try:
                return parse(*args, **kwargs)
            except RecursionError:
                raise error(f"{what}: nesting too deep to read") from None
            except MemoryError:
                raise error(f"{what}: too large to read") from None

        return parse_guarded

    return wrap


def dumps(d: Obj) -> str:
    return json.dumps(d)


# ---- reading JSON values, with the checks serde makes ----


class Reader:
    """Typed access to the fields of one JSON object, errors naming `what` and the field."""

    def __init__(self, d: Any, what: str):
        if not isinstance(d, dict):
            raise PayloadError(f"{what}: expected a JSON object, got {d!r}")
        self.d, self.what = cast(Obj, d), what

    def _get(self, key: str) -> Any:
        if key not in self.d:
            raise PayloadError(f"{self.what}: missing field {key!r}")
        return self.d[key]

    def fail(self, key: str, expected: str, v: Any) -> PayloadError:
        return PayloadError(f"{self.what}: field {key!r} must be {expected}, got {v!r}")

    def integer(self, key: str, lo: int = 0, hi: int = U64) -> int:
        v = self._get(key)
        if not is_int(v) or not lo <= v <= hi:
            raise self.fail(key, f"an integer in [{lo}, {hi}]", v)
        return cast(int, v)

    def number(self, key: str) -> float:
        v = self._get(key)
        if not is_number(v):
            raise self.fail(key, "a finite number", v)
        return float(v)

    def string(self, key: str, default: str | None = None) -> str:
        if default is not None and key not in self.d:
            return default
        v = self._get(key)
        if not isinstance(v, str):
            raise self.fail(key, "a string", v)
        return v

    def boolean(self, key: str) -> bool:
        v = self._get(key)
        if not isinstance(v, bool):
            raise self.fail(key, "true or false", v)
        return v

    def enum(self, key: str, names: tuple[E, ...]) -> E:
        v = self._get(key)
        if v not in names:
            raise self.fail(key, " or ".join(repr(n) for n in names), v)
        return cast(E, v)

    def ints(self, key: str) -> list[int]:
        v = self._get(key)
        if not isinstance(v, list) or not all(is_int(x) and 0 <= x <= U64 for x in v):
            raise self.fail(key, "a list of integers >= 0", v)
        return list(v)

    def floats(self, key: str) -> list[float]:
        v = self._get(key)
        if not isinstance(v, list) or not all(is_number(x) for x in v):
            raise self.fail(key, "a list of finite numbers", v)
        return [float(x) for x in v]

    def strs(self, key: str, optional: bool = False) -> list[str]:
        """A list of strings; `optional`: absent means empty (serde's default Vec, which
        has no null)."""
        if optional and key not in self.d:
            return []
        v = self._get(key)
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise self.fail(key, "a list of strings", v)
        return list(v)

    def obj(self, key: str) -> Any:
        return self._get(key)

    def float_rows(self, key: str) -> list[list[float]]:
        v = self._get(key)
        if not isinstance(v, list) or not all(isinstance(r, list) and all(is_number(x) for x in r) for r in v):
            raise self.fail(key, "a list of lists of finite numbers", v)
        return [[float(x) for x in r] for r in v]

    def str_rows(self, key: str) -> list[list[str]]:
        v = self._get(key)
        if not isinstance(v, list) or not all(isinstance(r, list) and all(isinstance(x, str) for x in r) for r in v):
            raise self.fail(key, "a list of lists of strings", v)
        return [list(r) for r in v]

    def pair(self, key: str) -> list[Any]:
        v = self._get(key)
        if not isinstance(v, list) or len(v) != 2:
            raise self.fail(key, "a list of 2 values", v)
        return v

    def deny_unknown(self, known: tuple[str, ...]) -> None:
        extra = sorted(set(self.d) - set(known))
        if extra:
            raise PayloadError(f"{self.what}: unknown field(s) {', '.join(map(repr, extra))}")


def is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def is_number(v: Any) -> bool:
    """A JSON number that fits a finite f64 (json.loads makes 1e400 inf; serde_json refuses it)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an int beyond the f64 range
        return False


def tag(d: Obj, key: str, what: str) -> str:
    """The string field `key` that tells which variant `d` is."""
    t = d.get(key)
    if t is None:
        raise PayloadError(f"{what}: missing field {key!r}")
    if not isinstance(t, str):
        raise PayloadError(f"{what}: field {key!r} must be a string, got {t!r}")
    return t
