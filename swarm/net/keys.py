"""The swarm's Zenoh key space and key-expression matching (no zenoh import).

Key space (``{swarm}`` is ``NetworkConfig.swarm``, default ``swarm``; ids are
decimal, no leading zeros; payloads are the compact JSON of ``swarm.net.messages``;
writers 0 are the plume server and the launcher):
| Key                         | Payload                        | Writer       | Readers            |
|-----------------------------|--------------------------------|--------------|--------------------|
| `{swarm}/agent/{id}/state`  | `AgentState`, sender = id      | agent id     | out-neighbours (1) |
| `{swarm}/agent/{id}/sensor` | `SensorReading`, agent_id = id | plume server | agent id           |
| `{swarm}/plume/truth`       | `PlumeTruth`                   | plume server | recorder (2)       |
| `{swarm}/plume/sample`      | queryable (3)                  | plume server | tools, tests       |
| `{swarm}/launcher/command`  | `LauncherCommand`              | launcher     | every process      |
| `{swarm}/alive/agent/{id}`  | liveliness token               | agent id     | launcher, recorder |
| `{swarm}/alive/{role}`      | liveliness token (4)           | plume server | launcher, recorder |

(1) Each agent subscribes to the exact keys of its in-neighbours (a_ij > 0), so
    other agents' states never reach it; the plume server, the recorder and the
    launcher read ``{swarm}/agent/*/state``.
(2) Ground truth, for evaluation and display only: no agent subscribes to it.
(3) ``get`` with a ``SampleRequest`` payload (points, metres); the reply is a
    ``SampleReply`` (one concentration per point) or an error reply with a reason.
(4) role: ``plume`` (plume server), ``launcher``, ``recorder``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from swarm.core.errors import ConfigError, MessageError

SWARM_NAME = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$")
_ROLE = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*$")


@dataclass(frozen=True)
class KeySpace:
    """Builds and parses the keys of one swarm (see the module docstring's table)."""

    swarm: str = "swarm"

    def __post_init__(self) -> None:
        if not SWARM_NAME.match(self.swarm):
            raise ConfigError(f"swarm: {self.swarm!r} is not a valid key prefix")

    @staticmethod
    def _id(agent_id: int) -> int:
        if isinstance(agent_id, bool) or not isinstance(agent_id, int) or agent_id < 1:
            raise ConfigError(f"agent id: expected an int >= 1, got {agent_id!r}")
        return agent_id

    def state(self, agent_id: int) -> str:
        return f"{self.swarm}/agent/{self._id(agent_id)}/state"

    def all_states(self) -> str:
        """Key expression matching every agent's state (recorders, not agents)."""
        return f"{self.swarm}/agent/*/state"

    def sensor(self, agent_id: int) -> str:
        return f"{self.swarm}/agent/{self._id(agent_id)}/sensor"

    def truth(self) -> str:
        return f"{self.swarm}/plume/truth"

    def sample(self) -> str:
        return f"{self.swarm}/plume/sample"

    def command(self) -> str:
        return f"{self.swarm}/launcher/command"

    def alive_agent(self, agent_id: int) -> str:
        return f"{self.swarm}/alive/agent/{self._id(agent_id)}"

    def alive_role(self, role: str) -> str:
        if not _ROLE.match(role) or role == "agent":
            raise ConfigError(f"role: {role!r} is not a valid liveliness role (e.g. 'plume')")
        return f"{self.swarm}/alive/{role}"

    def alive_all(self) -> str:
        return f"{self.swarm}/alive/**"

    def _chunks(self, key: str) -> list[str] | None:
        prefix = self.swarm + "/"
        return key[len(prefix) :].split("/") if key.startswith(prefix) else None

    @staticmethod
    def _parse_int(text: str) -> int | None:
        # Canonical decimal only: "02" or "+2" would be a different key than "2".
        if text.isdigit() and text.isascii() and not text.startswith("0"):
            return int(text)
        return None

    def parse_agent_id(self, key: str) -> int:
        """The agent id in ``{swarm}/agent/{id}/...`` or ``{swarm}/alive/agent/{id}``.

        Raises MessageError if the key is not such a key of this swarm.
        """
        chunks = self._chunks(key)
        agent_id = None
        if chunks and len(chunks) >= 3 and chunks[0] == "agent":
            agent_id = self._parse_int(chunks[1])
        elif chunks and len(chunks) == 3 and chunks[:2] == ["alive", "agent"]:
            agent_id = self._parse_int(chunks[2])
        if agent_id is None:
            raise MessageError(f"key {key!r}: not an agent key of swarm {self.swarm!r}")
        return agent_id

    def expected_ids(self, key: str) -> tuple[int | None, int | None]:
        """(sender, agent_id) a message on ``key`` must carry; None where the key says nothing.

        ``agent/{id}/state`` -> (id, None); ``agent/{id}/sensor`` -> (0, id);
        ``plume/...`` and ``launcher/...`` -> (0, None).
        """
        chunks = self._chunks(key)
        if not chunks:
            return None, None
        if chunks[0] == "agent" and len(chunks) == 3:
            agent_id = self._parse_int(chunks[1])
            if agent_id is None:
                return None, None
            if chunks[2] == "state":
                return agent_id, None
            if chunks[2] == "sensor":
                return 0, agent_id
            return None, None
        if chunks[0] in ("plume", "launcher"):
            return 0, None
        return None, None




def key_expr_matches(key_expr: str, key: str) -> bool:
    """Whether key expressions key_expr and key intersect, with zenoh's rules.

    Chunks are separated by '/'. ``*`` is exactly one chunk, ``**`` zero or more
    chunks, ``$*`` inside a chunk any run of characters (``a$*b``); a wildcard
    never matches a verbatim chunk (one starting with ``@``) unless the other side
    is the same chunk. Symmetric, like ``zenoh.KeyExpr.intersects``, against which
    tests/integration/test_keyexpr_fake.py checks it case by case.
    """
    return _intersect(tuple(key_expr.split("/")), tuple(key.split("/")))


def _chunk_regex(chunk: str) -> re.Pattern[str]:
    return re.compile("".join(".*" if p == "$*" else re.escape(p)
                              for p in re.split(r"(\$\*)", chunk) if p) + r"\Z", re.S)


def _chunks_intersect(a: str, b: str) -> bool:
    if a == b:
        return True
    if a.startswith("@") or b.startswith("@"):  # verbatim: only itself
        return False
    if a == "*" or b == "*":
        return True
    wild_a, wild_b = "$*" in a, "$*" in b
    if wild_a and not wild_b:
        return bool(_chunk_regex(a).match(b))
    if wild_b and not wild_a:
        return bool(_chunk_regex(b).match(a))
    if wild_a and wild_b:  # two sub-chunk patterns: compare the fixed ends
        pa, pb = a.split("$*"), b.split("$*")
        pre = min(len(pa[0]), len(pb[0]))
        suf = min(len(pa[-1]), len(pb[-1]))
        return pa[0][:pre] == pb[0][:pre] and (suf == 0 or pa[-1][-suf:] == pb[-1][-suf:])
    return False


def _intersect(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    if not a or not b:
        return all(c == "**" for c in a + b)
    if a[0] == "**":
        # ** takes none of b's chunks, or b's first one (a non-verbatim chunk) and stays.
        return _intersect(a[1:], b) or (not b[0].startswith("@") and _intersect(a, b[1:]))
    if b[0] == "**":
        return _intersect(b, a)
    return _chunks_intersect(a[0], b[0]) and _intersect(a[1:], b[1:])


__all__ = ["SWARM_NAME", "KeySpace", "key_expr_matches"]
