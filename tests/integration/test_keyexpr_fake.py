"""The in-memory transport's key matching against zenoh's own.

``swarm.net.keys.key_expr_matches`` (used by the fake transport, which may not
import zenoh) must answer as ``zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b))``
does (eclipse-zenoh 1.x): ``*`` is exactly one chunk, ``**`` zero or more,
``$*`` any run of characters inside a chunk, and a chunk starting with ``@`` is
verbatim: no wildcard matches it, only the same chunk does.

Every expression is canonical: zenoh rejects others (``**/**``, ``a/**/*``,
empty chunks), and each case constructs its ``zenoh.KeyExpr`` first.
"""

from __future__ import annotations

import itertools

import pytest

from swarm.net.keys import KeySpace, key_expr_matches

zenoh = pytest.importorskip("zenoh")

# No marker: zenoh's key expressions need no session, so these run in the fast tier.

# (a, b, whether they intersect): the expected answer is zenoh's, written out so
# that a change of zenoh's rules shows as such, not only as a disagreement.
CASES: list[tuple[str, str, bool]] = [
    # exact keys, different lengths
    ("a", "a", True),
    ("a", "b", False),
    ("a/b/c", "a/b/c", True),
    ("a/b", "a/b/c", False),
    ("a/b/c", "a/b", False),
    ("swarm/agent/2/state", "swarm/agent/22/state", False),
    ("swarm/agent/1/state", "swarm/agent/1/sensor", False),
    # * : exactly one chunk
    ("*", "a", True),
    ("*", "a/b", False),
    ("a/*", "a", False),
    ("a/*", "a/b", True),
    ("a/*/c", "a/b/c", True),
    ("a/*/c", "a/b/d", False),
    ("a/*/c", "a/b/x/c", False),
    ("*/*", "a/b", True),
    ("*", "*", True),
    ("a/*", "*/b", True),
    # ** : zero or more chunks, at the start, middle, end, on both sides
    ("**", "a", True),
    ("**", "a/b/c", True),
    ("a/**", "a", True),
    ("a/**", "a/b/c", True),
    ("a/**", "b/c", False),
    ("**/c", "a/b/c", True),
    ("**/c", "c", True),
    ("**/c", "c/d", False),
    ("a/**/c", "a/c", True),
    ("a/**/c", "a/b/x/c", True),
    ("a/**/c", "a/b/x/d", False),
    ("**/b/**", "a/b/c", True),
    ("**/b/**", "b", True),
    ("**/b/**", "a/c", False),
    ("a/**", "**/c", True),
    ("a/**/b", "a/*/**", True),
    ("**", "*/*", True),
    ("a/*/**", "a", False),
    ("a/*/**", "a/b", True),
    ("a/**", "**", True),
    ("**/a/**", "**/b/**", True),
    # $* : any run of characters (possibly none) inside one chunk
    ("a$*", "a", True),
    ("a$*", "abc", True),
    ("a$*", "ba", False),
    ("a$*b", "ab", True),
    ("a$*b", "axyb", True),
    ("a$*b", "a", False),
    ("a$*b", "ba", False),
    ("$*a", "ba", True),
    ("a$*", "*", True),
    ("a$*", "$*b", True),
    ("a$*", "b$*", False),
    ("a$*b", "a$*c", False),
    ("a$*b", "ab$*", True),
    ("swarm/agent/1$*/state", "swarm/agent/1/state", True),
    ("swarm/agent/1$*/state", "swarm/agent/12/state", True),
    ("swarm/agent/1$*/state", "swarm/agent/2/state", False),
    ("swarm/agent/1$*/state", "swarm/agent/1/sensor", False),
    ("swarm/agent/1$*/state", "swarm/agent/*/state", True),
    # verbatim chunks (starting with @): matched by the same chunk only
    ("@admin/**", "@admin", True),
    ("@admin/**", "@admin/x/y", True),
    ("@admin/**", "@admin/*", True),
    ("**", "@admin", False),
    ("**", "@admin/x", False),
    ("*", "@a", False),
    ("*/x", "@a/x", False),
    ("swarm/*", "swarm/@x", False),
    ("swarm/**", "swarm/@x", False),
    ("swarm/@x", "swarm/@x", True),
    ("swarm/@x", "swarm/@y", False),
    ("swarm/@x", "swarm/x", False),
    ("a$*", "@a", False),
    ("$*a", "@a", False),
    ("@a$*", "@ab", False),
    ("@a$*", "@a$*", True),
    ("a/**/@b", "a/x/@b", True),
    ("a/**/@b", "a/@b", True),
    ("a/**", "a/@b/c", False),
    ("a/**/c", "a/@b/c", False),
    # the project's keys (swarm.net.keys.KeySpace)
    ("swarm/agent/*/state", "swarm/agent/3/state", True),
    ("swarm/agent/*/state", "swarm/agent/3/sensor", False),
    ("swarm/agent/*/sensor", "swarm/agent/3/sensor", True),
    ("swarm/alive/**", "swarm/alive/agent/2", True),
    ("swarm/alive/**", "swarm/alive/plume", True),
    ("swarm/alive/**", "swarm/alive", True),
    ("swarm/alive/**", "swarm/agent/2/state", False),
    ("swarm/alive/agent/2", "swarm/alive/agent/*", True),
    ("swarm/alive/agent/2", "swarm/alive/agent/3", False),
    ("swarm/plume/truth", "swarm/plume/*", True),
    ("swarm/plume/truth", "swarm/plume/sample", False),
    ("swarm/plume/truth", "swarm/**", True),
    ("swarm/**", "swarm", True),
    ("other/**", "swarm/plume/truth", False),
]


def canonical_key_expr(text: str) -> zenoh.KeyExpr:
    key_expr = zenoh.KeyExpr(text)  # raises for an invalid or non-canonical expression
    assert str(key_expr) == text, f"{text!r} is not canonical: zenoh keeps {str(key_expr)!r}"
    return key_expr


def test_table_is_large_and_distinct():
    assert len(CASES) >= 40
    assert len({(a, b) for a, b, _ in CASES}) == len(CASES)


@pytest.mark.parametrize(("a", "b", "expected"), CASES, ids=[f"{a} ~ {b}" for a, b, _ in CASES])
def test_fake_matches_zenoh_intersects(a: str, b: str, expected: bool):
    ka, kb = canonical_key_expr(a), canonical_key_expr(b)
    real = ka.intersects(kb)
    assert real == kb.intersects(ka), f"zenoh is not symmetric on {a!r}, {b!r}"
    fake = (key_expr_matches(a, b), key_expr_matches(b, a))
    assert fake == (real, real), (
        f"key_expr_matches disagrees with zenoh: {a!r} ~ {b!r}: zenoh {real}, "
        f"fake {fake[0]} (and {fake[1]} with the arguments swapped)"
    )
    assert real == expected, f"zenoh's rules changed? {a!r} ~ {b!r}: now {real}"


def test_project_keys_are_canonical_and_match_their_patterns():
    keys = KeySpace()
    for agent_id in (1, 2, 10):
        for key in (keys.state(agent_id), keys.sensor(agent_id), keys.alive_agent(agent_id)):
            canonical_key_expr(key)
        state, sensor = keys.state(agent_id), keys.sensor(agent_id)
        alive = keys.alive_agent(agent_id)
        for pattern, key, expected in [
            (keys.all_states(), state, True),
            (keys.all_states(), sensor, False),
            (keys.alive_all(), alive, True),
            (keys.alive_all(), state, False),
        ]:
            real = canonical_key_expr(pattern).intersects(canonical_key_expr(key))
            assert real == expected == key_expr_matches(pattern, key), (pattern, key)
    for key in (keys.truth(), keys.sample(), keys.command(), keys.alive_role("plume")):
        canonical_key_expr(key)


@pytest.mark.parametrize("text", ["**/**", "a/**/*", "a/**/**", "a//b", "a/", "a$*$*b", "*$*"])
def test_zenoh_rejects_non_canonical_or_invalid(text: str):
    """Why the table holds canonical expressions only: zenoh refuses the others."""
    with pytest.raises(Exception):  # noqa: B017 (zenoh raises a plain ZError)
        zenoh.KeyExpr(text)


# Every canonical expression of up to 3 chunks from this alphabet, each against each.
_ALPHABET = ["a", "b", "*", "**", "a$*", "$*b", "@a"]


def test_fake_matches_zenoh_on_every_small_pair():
    exprs = []
    for n in (1, 2, 3):
        for chunks in itertools.product(_ALPHABET, repeat=n):
            text = "/".join(chunks)
            try:
                exprs.append((text, zenoh.KeyExpr(text)))
            except Exception:  # non-canonical, e.g. **/**
                continue
    assert len(exprs) > 200
    disagreements = [
        (a, b, ka.intersects(kb), key_expr_matches(a, b))
        for (a, ka), (b, kb) in itertools.product(exprs, repeat=2)
        if ka.intersects(kb) != key_expr_matches(a, b)
    ]
    assert not disagreements, "(a, b, zenoh, fake): " + "; ".join(map(str, disagreements[:20]))
