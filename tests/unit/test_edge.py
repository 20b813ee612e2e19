"""The edge's Host parsing (web/edge.py): exactly ``host[:port]``, or no name at all."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from pliant.web.edge import host_name


@pytest.mark.parametrize(
    "header, name",
    [
        ("127.0.0.1", "127.0.0.1"),
        ("127.0.0.1:8000", "127.0.0.1"),
        ("LocalHost:1", "localhost"),
        ("robot.lab:65535", "robot.lab"),
        ("[::1]", "::1"),
        ("[::1]:8001", "::1"),
        ("[fe80::1]:443", "fe80::1"),
    ],
)
def test_edge_host_names_a_host_with_at_most_a_port(header, name):
    assert host_name(header) == name


@pytest.mark.parametrize(
    "header",
    [
        "", "localhost:x", "127.0.0.1:1@evil.example", "user@127.0.0.1", "127.0.0.1:99999", "127.0.0.1:0",
        "127.0.0.1:", "127.0.0.1:+80", "127.0.0.1: 80", "127.0.0.1:８０", "127.0.0.1:000080", "[::1]x",
        "[::1]:80x", "[::1", "::1", "[localhost]", "[127.0.0.1]", "a b", "evil.example/x", "-a.example",
        "a..example", "127.0.0.1:80:80",
    ],
)  # fmt: skip
def test_edge_host_refuses_anything_but_host_and_port(header):
    assert host_name(header) is None


@given(st.text(max_size=30))
def test_edge_host_an_accepted_header_is_exactly_its_name_and_a_port(header):
    name = host_name(header)
    if name is None:
        return
    rebuilt = f"[{name}]" if ":" in name else name
    rest = header.lower()[len(rebuilt) :]
    assert header.lower().startswith(rebuilt)
    assert rest == "" or (rest[0] == ":" and 1 <= int(rest[1:]) <= 65535 and rest[1:].isdigit())
