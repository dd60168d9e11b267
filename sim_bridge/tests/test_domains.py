"""conftest's `domain(name)`: the table's base id (tests/domains.toml) plus $MACFN_DOMAIN_OFFSET, checked."""

from __future__ import annotations

import pytest

from fake_agents import Domain


def test_domain_reads_the_table_adds_the_offset_and_checks_the_range(domain: Domain, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("MACFN_DOMAIN_OFFSET", raising=False)
    assert domain("pytest_protocol_lockstep") == 25 and domain("pytest_render_bridge") == 34
    monkeypatch.setenv("MACFN_DOMAIN_OFFSET", "45")
    assert domain("pytest_protocol_lockstep") == 70
    monkeypatch.setenv("MACFN_DOMAIN_OFFSET", "77")
    with pytest.raises(ValueError, match=r"test 'pytest_protocol_lockstep': domain 25 \+ MACFN_DOMAIN_OFFSET 77 = 102 is outside 0\.\.101"):
        domain("pytest_protocol_lockstep")
    monkeypatch.setenv("MACFN_DOMAIN_OFFSET", "-30")
    with pytest.raises(ValueError, match="= -5 is outside"):
        domain("pytest_protocol_lockstep")
    monkeypatch.setenv("MACFN_DOMAIN_OFFSET", "ten")
    with pytest.raises(ValueError, match="MACFN_DOMAIN_OFFSET='ten' is not an integer"):
        domain("pytest_protocol_lockstep")
    monkeypatch.delenv("MACFN_DOMAIN_OFFSET")
    with pytest.raises(KeyError, match="no single domain 'bridge-lockstep'"):
        domain("bridge-lockstep")
