"""Fixtures shared by the bridge's tests."""

from __future__ import annotations

import os
import subprocess
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

OFFSET_ENV = "MACFN_DOMAIN_OFFSET"
MAX_DOMAIN = 101  # the largest ROS_DOMAIN_ID that is safe on Linux (ports of participants)


TABLE = Path(__file__).resolve().parents[2] / "tests" / "domains.toml"


def domain_id(name: str) -> int:
    """The ROS domain id of the DDS test `name`: its base id in tests/domains.toml (the one
    table of every test's and bench's domain, shared with the Rust harness) plus
    $MACFN_DOMAIN_OFFSET (default 0), which moves a whole suite to other domains."""
    with TABLE.open("rb") as f:
        table = tomllib.load(f)["domains"]
    if name not in table or not isinstance(table[name], int):
        raise KeyError(f"no single domain {name!r} in {TABLE}; add it there")
    base: int = table[name]
    raw = os.environ.get(OFFSET_ENV, "0")
    try:
        offset = int(raw)
    except ValueError:
        raise ValueError(f"{OFFSET_ENV}={raw!r} is not an integer") from None
    d = base + offset
    if not 0 <= d <= MAX_DOMAIN:
        raise ValueError(f"test {name!r}: domain {base} + {OFFSET_ENV} {offset} = {d} is outside 0..{MAX_DOMAIN}")
    return d


@pytest.fixture
def domain() -> Callable[[str], int]:
    """`domain(name)`: see `domain_id`."""
    return domain_id


@pytest.fixture
def cleanup() -> Iterator[list[Any]]:
    """A list to put processes (killed if still running) and closeables (closed) in; emptied
    after the test whatever its outcome."""
    items: list[Any] = []
    yield items
    for x in items:
        if isinstance(x, subprocess.Popen):
            if x.poll() is None:
                x.kill()
                x.wait()
        else:
            x.close()
