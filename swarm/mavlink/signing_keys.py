"""MAVLink 2 signing keys and signing state on disk (an edge module: it reads files).

A key file holds the 32-byte secret as 64 hex characters (one line); it should
be readable by its owner only (mode 0600). Processes take it with
``--signing-key-file PATH`` or from the environment variable
``MAVLINK_SIGNING_KEY`` (hex), never on the command line, where every user of
the machine can read it in the process list.

The signing state file (``<keyfile>.timestamps.json`` by default) keeps what the
MAVLink signing spec asks a system to remember across restarts: its own last
outgoing timestamp and the last accepted timestamp of every incoming stream
(link id, system id, component id). Timestamps are MAVLink signing units:
10 microseconds since 2015-01-01 00:00 UTC.

Functions::

    new_signing_key() -> bytes                  32 random bytes
    write_signing_key(path, key)                 atomically, mode 0600
    read_signing_key(path) -> bytes              ConfigError on a bad file
    parse_signing_key(text, what) -> bytes       64 hex -> 32 bytes
    signing_key_from(path, environ) -> key | None  the file, else MAVLINK_SIGNING_KEY
    key_file_warning(path) -> str | None         group/world-readable key file?
    refuse_key_on_argv(parser)                   `--signing-key HEX` is a usage error
    default_state_path(key_path) -> str
    SigningState, load_signing_state, save_signing_state
"""

from __future__ import annotations

import argparse
import json
import os
import re
import secrets
import stat
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from swarm.core.errors import ConfigError

KEY_BYTES = 32
SIGNING_KEY_ENV = "MAVLINK_SIGNING_KEY"
KEY_FILE_FLAG = "--signing-key-file"
_HEX_KEY = re.compile(r"[0-9A-Fa-f]{64}")
_MAX_TIMESTAMP = 2**48 - 1  # the signing timestamp is a 48-bit field
_MAX_STREAMS = 4096  # bound on what a state file may hold


def new_signing_key() -> bytes:
    """A fresh random 32-byte signing key (from the OS's CSPRNG)."""
    return secrets.token_bytes(KEY_BYTES)


def _write_private(path: str | os.PathLike[str], text: str, durable: bool = True) -> None:
    """Write text to path atomically (temp file in the same folder, then rename), mode 0600.

    durable: fsync before the rename (survives a power loss, not only a crash of the
    process); a fsync can block for a second on a busy disk, so a control loop's
    periodic saves skip it (the page cache survives a kill -9 of the process)."""
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=folder)  # mkstemp creates it 0600
    try:
        with os.fdopen(fd, "w", encoding="ascii") as fh:
            fh.write(text)
            fh.flush()
            if durable:
                os.fsync(fh.fileno())
        os.chmod(tmp, 0o600)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_signing_key(path: str | os.PathLike[str], key: bytes) -> None:
    """Store a 32-byte key as one line of 64 hex characters, atomically, mode 0600."""
    if len(key) != KEY_BYTES:
        raise ConfigError(f"signing key must be {KEY_BYTES} bytes, got {len(key)}")
    _write_private(path, key.hex() + "\n")


def parse_signing_key(text: str, what: str = "signing key") -> bytes:
    """64 hex characters (surrounding whitespace ignored) -> 32 bytes; ConfigError otherwise.

    The message never repeats the text: it may be most of a secret.
    """
    s = text.strip()
    if not _HEX_KEY.fullmatch(s):
        raise ConfigError(
            f"{what}: must be 64 hex characters (a 32-byte key), got {len(s)} characters"
            + ("" if all(c in "0123456789abcdefABCDEF" for c in s) else " with non-hex ones")
        )
    return bytes.fromhex(s)


def read_signing_key(path: str | os.PathLike[str]) -> bytes:
    """The key in a key file; ConfigError naming the flag and the file if it is unusable."""
    what = f"{KEY_FILE_FLAG}: {os.fspath(path)}"
    try:
        with open(path, encoding="ascii") as fh:
            text = fh.read(4096)
    except UnicodeDecodeError:
        raise ConfigError(f"{what}: not a text file of 64 hex characters") from None
    except OSError as err:
        raise ConfigError(f"{what}: {err.strerror or err}") from None
    return parse_signing_key(text, what)


def key_file_warning(path: str | os.PathLike[str]) -> str | None:
    """A warning if the key file can be read by its group or by others, else None."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        return (
            f"signing key file {os.fspath(path)} is accessible by group/others "
            f"(mode {stat.S_IMODE(mode):04o}); chmod 600 it"
        )
    return None


def signing_key_from(
    path: str | os.PathLike[str] | None, environ: Mapping[str, str] | None = None
) -> bytes | None:
    """The key from the key file if given, else from MAVLINK_SIGNING_KEY, else None."""
    if path is not None:
        return read_signing_key(path)
    env = os.environ if environ is None else environ
    raw = env.get(SIGNING_KEY_ENV, "")
    if raw.strip() == "":
        return None
    return parse_signing_key(raw, SIGNING_KEY_ENV)


def default_state_path(key_path: str | os.PathLike[str]) -> str:
    """Where the signing state lives by default: next to the key file."""
    return os.fspath(key_path) + ".timestamps.json"


# --------------------------------------------------------------------------- signing state


StreamKey = tuple[int, int, int]  # (link_id, system id, component id), as pymavlink keys it


@dataclass
class SigningState:
    """Replay-protection state: own last outgoing timestamp, last accepted per stream.

    Timestamps in MAVLink signing units (10 us since 2015-01-01 UTC).
    """

    timestamp: int = 0
    streams: dict[StreamKey, int] = field(default_factory=dict)

    def to_json(self) -> str:
        rows = [[*k, ts] for k, ts in sorted(self.streams.items())]
        return json.dumps({"version": 1, "timestamp": int(self.timestamp), "streams": rows})

    @classmethod
    def from_json(cls, text: str) -> SigningState:
        """Parse a state file's text; ValueError on anything malformed."""
        data = json.loads(text)
        if not isinstance(data, dict) or data.get("version") != 1:
            raise ValueError("not a version-1 signing state")
        ts = _timestamp(data.get("timestamp"))
        rows = data.get("streams")
        if not isinstance(rows, list) or len(rows) > _MAX_STREAMS:
            raise ValueError("streams must be a list of at most 4096 rows")
        streams: dict[StreamKey, int] = {}
        for row in rows:
            if not (isinstance(row, list) and len(row) == 4):
                raise ValueError(f"stream row {row!r} is not [link, system, component, ts]")
            link, sysid, comp = (_byte(v) for v in row[:3])
            streams[(link, sysid, comp)] = _timestamp(row[3])
        return cls(ts, streams)


def _byte(v: object) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= 255:
        raise ValueError(f"{v!r} is not a byte")
    return v


def _timestamp(v: object) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= _MAX_TIMESTAMP:
        raise ValueError(f"{v!r} is not a 48-bit signing timestamp")
    return v


def load_signing_state(path: str | os.PathLike[str]) -> SigningState | None:
    """The saved state, or None if there is no file. ConfigError if it is unreadable or
    malformed: starting without it would silently reopen the replay window."""
    try:
        with open(path, encoding="ascii") as fh:
            text = fh.read(1 << 20)
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"--signing-state-file: {os.fspath(path)}: {err}") from None
    try:
        return SigningState.from_json(text)
    except ValueError as err:
        raise ConfigError(
            f"--signing-state-file: {os.fspath(path)}: malformed ({err}); remove it only if "
            "replays of older traffic are acceptable"
        ) from None


def save_signing_state(path: str | os.PathLike[str], state: SigningState,
                       durable: bool = True) -> None:
    """Write the state atomically (mode 0600): a crash mid-write leaves the old file.
    durable=False skips the fsync (see _write_private), for saves from a control loop."""
    _write_private(path, state.to_json() + "\n", durable)


__all__ = [
    "KEY_BYTES",
    "KEY_FILE_FLAG",
    "SIGNING_KEY_ENV",
    "SigningState",
    "default_state_path",
    "key_file_warning",
    "load_signing_state",
    "new_signing_key",
    "parse_signing_key",
    "read_signing_key",
    "refuse_key_on_argv",
    "save_signing_state",
    "signing_key_from",
    "write_signing_key",
]


def refuse_key_on_argv(parser: argparse.ArgumentParser) -> None:
    """Make `--signing-key HEX` a clear usage error (exit 2) that does not echo the value.

    Without it argparse would take `--signing-key` as an abbreviation of
    `--signing-key-file` and print the key back as a missing file name.
    """

    class _Refuse(argparse.Action):
        def __call__(self, parser: Any, namespace: Any, values: Any, option: Any = None) -> None:
            parser.error(
                "--signing-key: the key is not taken on the command line (every user sees "
                f"it in the process list); use {KEY_FILE_FLAG} PATH or env {SIGNING_KEY_ENV}"
            )

    parser.add_argument("--signing-key", action=_Refuse, help=argparse.SUPPRESS)
