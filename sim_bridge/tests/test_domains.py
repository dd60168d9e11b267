"""conftest's `domain(name, base)`: the base id plus $MACFN_DOMAIN_OFFSET, checked."""

from __future__ import annotations

import pytest

from fake_agents import Domain


def test_domain_adds_the_offset_and_checks_the_range(domain: Domain, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("MACFN_DOMAIN_OFFSET", raising=False)
    assert domain("bridge-lockstep", 61) == 61
    monkeypatch.setenv("MACFN_DOMAIN_OFFSET", "30")
    assert domain("bridge-lockstep", 61) == 91 and domain("bridge-namespaces", 60) == 90
    monkeypatch.setenv("MACFN_DOMAIN_OFFSET", "41")
    assert domain("bridge-namespaces", 60) == 101
    with pytest.raises(ValueError, match=r"test 'bridge-lockstep': domain 61 \+ MACFN_DOMAIN_OFFSET 41 = 102 is outside 0\.\.101"):
        domain("bridge-lockstep", 61)
    monkeypatch.setenv("MACFN_DOMAIN_OFFSET", "-70")
    with pytest.raises(ValueError, match="= -9 is outside"):
        domain("bridge-lockstep", 61)
    monkeypatch.setenv("MACFN_DOMAIN_OFFSET", "ten")
    with pytest.raises(ValueError, match="MACFN_DOMAIN_OFFSET='ten' is not an integer"):
        domain("bridge-lockstep", 61)
