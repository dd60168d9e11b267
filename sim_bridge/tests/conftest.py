"""Fixtures shared by the bridge's tests."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Callable, Iterator
from typing import Any

import pytest

OFFSET_ENV = "MACFN_DOMAIN_OFFSET"
MAX_DOMAIN = 101  # the largest ROS_DOMAIN_ID that is safe on Linux (ports of participants)


def domain_id(name: str, default: int) -> int:
    """The ROS domain id of the DDS test `name`: its base id (`default` for now; later the
    table of every test's domain) plus $MACFN_DOMAIN_OFFSET (default 0), which moves a
    whole suite to other domains."""
    raw = os.environ.get(OFFSET_ENV, "0")
    try:
        offset = int(raw)
    except ValueError:
        raise ValueError(f"{OFFSET_ENV}={raw!r} is not an integer") from None
    d = default + offset
    if not 0 <= d <= MAX_DOMAIN:
        raise ValueError(f"test {name!r}: domain {default} + {OFFSET_ENV} {offset} = {d} is outside 0..{MAX_DOMAIN}")
    return d


@pytest.fixture
def domain() -> Callable[[str, int], int]:
    """`domain(name, default)`: see `domain_id`."""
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
