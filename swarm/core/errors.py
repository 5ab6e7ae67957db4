"""All exceptions raised by this package.

Tree::

    SwarmError                      (base of everything below)
     +-- GraphError(ValueError)     bad adjacency / pinning, leader cannot reach agents
     +-- ConfigError(ValueError)    scenario file or CLI value is wrong (names the field)
     +-- MessageError(ValueError)   a wire message failed validation (dropped and counted)
     +-- LinkError(ConnectionError) a transport or vehicle link failed to open or died
"""

from __future__ import annotations


class SwarmError(Exception):
    """Base class of every error this package raises on purpose."""


class GraphError(SwarmError, ValueError):
    """The communication graph is malformed or the leader does not reach every agent."""


class ConfigError(SwarmError, ValueError):
    """A scenario or CLI value is invalid; the message names the field and the value."""


class MessageError(SwarmError, ValueError):
    """A received message is malformed, non-finite, spoofed or too large."""


class LinkError(SwarmError, ConnectionError):
    """A network link (Zenoh session, MAVLink endpoint) could not be opened or was lost."""


__all__ = ["SwarmError", "GraphError", "ConfigError", "MessageError", "LinkError"]
