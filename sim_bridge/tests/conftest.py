"""Fixtures shared by the bridge's tests."""

from __future__ import annotations

import subprocess

import pytest


@pytest.fixture
def cleanup():
    """A list to put processes (killed if still running) and closeables (closed) in; emptied
    after the test whatever its outcome."""
    items: list = []
    yield items
    for x in items:
        if isinstance(x, subprocess.Popen):
            if x.poll() is None:
                x.kill()
                x.wait()
        else:
            x.close()
