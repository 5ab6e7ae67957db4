"""The vehicle process: `swarm vehicle --id N`, a simulated PX4-like quadrotor on UDP.

A thin shell over ``swarm.mavlink.vehicle`` (the PX4 state machine, physics and
MAVLink codec): this module owns the socket, the loop on the launch's shared
sim clock, and the command line. See ``swarm.mavlink.vehicle`` for the
behaviour it mirrors from PX4.

Ports follow PX4 SITL's offboard-API convention: instance i (default agent id - 1)
listens on udp 14580 + i and sends to 14540 + i, where the offboard program
(MAVSDK, MAVROS, ``swarm.mavlink.link.MavlinkVehicleLink``) listens. Like PX4 it
also answers whoever sends it valid MAVLink, so a ground station that connects
to the listen port is served too.
"""

from __future__ import annotations

import argparse
import logging
import os
import select
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence

from swarm.app import shell
from swarm.core.errors import ConfigError, LinkError
from swarm.mavlink.keys import (
    SIGNING_KEY_ENV,
    key_file_warning,
    load_signing_state,
    refuse_key_on_argv,
    save_signing_state,
    signing_key_from,
)
from swarm.mavlink.px4 import parse_udp_address
from swarm.mavlink.vehicle import (
    _MAX_PEERS,
    _PEER_TIMEOUT_S,
    VehicleConfig,
    VehicleEndpoint,
)
from swarm.runtime.clock import SimClock

log = logging.getLogger("agents.vehicle")


# --------------------------------------------------------------------------- the UDP loop


def _resolve(address: tuple[str, int]) -> tuple[str, int]:
    host, port = address
    try:
        info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as err:
        raise LinkError(f"cannot resolve udp address {host}:{port}: {err}") from None
    return info[0][4][0], port


def run(
    config: VehicleConfig,
    stop_event: threading.Event | None = None,
    *,
    clock: SimClock | None = None,
) -> Counter[str]:
    """Run the vehicle until `stop_event` is set; return its counters.

    Raises LinkError if the listen address cannot be bound or the target resolved.
    """
    stop = stop_event if stop_event is not None else threading.Event()
    if clock is None:
        epoch = config.epoch if config.epoch is not None else time.time()
        clock = SimClock(epoch=epoch, time_scale=config.time_scale)
    listen = config.listen_address()
    target = _resolve(config.target_address())
    gcs = None if config.gcs is None else _resolve(parse_udp_address(config.gcs))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        try:
            sock.bind(_resolve(listen))
        except OSError as err:
            raise LinkError(
                f"cannot bind udp {listen[0]}:{listen[1]}: {err.strerror or err}"
            ) from None
        sock.setblocking(False)
        bound = sock.getsockname()
        endpoint = VehicleEndpoint(config, clock.now())
        log.info(
            "vehicle %d listening on %s:%d, sending to %s:%d%s",
            config.agent_id,
            bound[0],
            bound[1],
            target[0],
            target[1],
            " (signed)" if endpoint.signed else "",
        )
        save = _signing_persistence(config, endpoint)
        try:
            _loop(sock, endpoint, clock, target, stop, gcs, on_idle=save)
        finally:
            if save is not None:
                save(force=True)
    finally:
        sock.close()
    counters = endpoint.counters
    log.info(
        "vehicle %d stopped: %s",
        config.agent_id,
        ", ".join(f"{k}={v}" for k, v in sorted(counters.items())) or "no traffic",
    )
    return counters


def _signing_persistence(
    config: VehicleConfig, endpoint: VehicleEndpoint
) -> Callable[..., None] | None:
    """With signing on: warn about a readable key file, load the saved signing state
    into the endpoint, and return save(force=False), which writes the state at most
    once per _STATE_SAVE_PERIOD_S wall seconds (always when forced). None unsigned."""
    if not endpoint.signed:
        return None
    if config.signing_key_file is not None:
        warning = key_file_warning(config.signing_key_file)
        if warning is not None:
            log.warning("vehicle %d: %s", config.agent_id, warning)
    path = config.signing_state_path()
    if path is None:
        log.warning(
            "vehicle %d: signing key from %s and no --signing-state-file: replay protection "
            "does not survive a restart", config.agent_id, SIGNING_KEY_ENV)
        return None
    state = load_signing_state(path)
    if state is not None:
        endpoint.restore_signing_state(state)
        log.info("vehicle %d: signing state restored from %s (%d streams)", config.agent_id,
                 path, len(state.streams))
    last_save = -float("inf")
    last_saved: object = None

    def save(force: bool = False) -> None:
        nonlocal last_save, last_saved
        now = time.monotonic()
        if not force and now - last_save < _STATE_SAVE_PERIOD_S:
            return
        last_save = now
        state = endpoint.signing_state()
        if state == last_saved and not force:
            return
        try:
            # Periodic saves skip the fsync that stalled the physics loop on a busy disk;
            # the final (forced) one is durable.
            save_signing_state(path, state, durable=force)
            last_saved = state
        except OSError as err:
            endpoint.counters["signing_state_save_errors"] += 1
            if endpoint.counters["signing_state_save_errors"] == 1:  # once, not every second
                log.warning("vehicle %d: cannot save signing state to %s (its folder must be "
                            "writable): %s", config.agent_id, path, err)

    save(force=True)  # the file exists (and is writable) from the start
    return save


def _loop(
    sock: socket.socket,
    endpoint: VehicleEndpoint,
    clock: SimClock,
    target: tuple[str, int],
    stop: threading.Event,
    gcs: tuple[str, int] | None = None,
    on_idle: Callable[[], None] | None = None,
) -> None:
    peers: dict[tuple[str, int], float] = {}  # address -> wall time of its last valid message
    wait_s = min(clock.wall_seconds(endpoint.model.dt), 0.02)

    def send(packets: list[bytes]) -> None:
        if not packets:
            return
        wall = time.monotonic()
        for addr in [a for a, seen in peers.items() if wall - seen > _PEER_TIMEOUT_S]:
            del peers[addr]
        destinations = {target, *peers} | ({gcs} if gcs is not None else set())
        for packet in packets:
            for addr in destinations:
                try:
                    sock.sendto(packet, addr)
                except OSError as err:  # e.g. ECONNREFUSED echoed from an earlier ICMP
                    endpoint.counters["send_errors"] += 1
                    log.debug("send to %s failed: %s", addr, err)

    while not stop.is_set():
        send(endpoint.tick(clock.now()))
        if on_idle is not None:
            on_idle()
        readable, _, _ = select.select([sock], [], [], wait_s)
        if not readable:
            continue
        for _ in range(256):  # bounded, so a flood cannot starve the physics
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as err:  # ICMP errors surface here on some systems
                endpoint.counters["receive_errors"] += 1
                log.debug("recvfrom failed: %s", err)
                continue
            inbound = endpoint.receive(data, clock.now())
            if inbound.valid:
                peers.pop(addr, None)
                peers[addr] = time.monotonic()
                while len(peers) > _MAX_PEERS:
                    del peers[next(iter(peers))]
            send(inbound.replies)


# --------------------------------------------------------------------------- the CLI

#: VehicleConfig fields that mean nothing to the vehicle process's user, or that must
#: not be options: a key on the command line is visible to every user in `ps`.
_NOT_OPTIONS = ("dynamics.controller_drift", "signing_key")
_STATE_SAVE_PERIOD_S = 1.0  # wall s between saves of the signing state (what kill -9 keeps)


def build_parser() -> tuple[argparse.ArgumentParser, list[shell.OptionSpec]]:
    """The vehicle's command line, built from VehicleConfig: (parser, option specs)."""
    p = shell.OneLineParser(
        prog="swarm vehicle",
        description=(
            "Simulated PX4-like quadrotor: a MAVLink 2 UDP endpoint flown by "
            "SET_POSITION_TARGET_LOCAL_NED velocity setpoints in OFFBOARD mode, at a fixed "
            "altitude, with the paper's 2-D dynamics. System id = --id, component 1. "
            "Ports follow PX4 SITL: instance i listens on PORT_BASE+40+i and sends to "
            "PORT_BASE+i (14580+i / 14540+i); it also answers any peer that sends it valid "
            "MAVLink. Times are sim seconds on the shared clock. SIGINT/SIGTERM stop it "
            "(exit 0); bad arguments exit 2; a port that cannot be bound exits 1."
        ),
    )
    p.add_argument(
        "--scenario", metavar="NAME_OR_FILE",
        help="take the dynamics and this agent's initial position from a scenario; the "
        "options below override it (env SCENARIO)",
    )
    specs = shell.add_model_options(p, VehicleConfig, skip=_NOT_OPTIONS)
    refuse_key_on_argv(p)
    shell.add_log_option(p)
    return p, specs


def _from_scenario(data: dict, ns: argparse.Namespace) -> dict:
    """Fill dynamics and start from --scenario (options win); the signing key from
    --signing-key-file, else from the environment variable MAVLINK_SIGNING_KEY."""
    name = ns.scenario or os.environ.get("SCENARIO") or None
    if name is not None:
        from swarm.app.scenarios import load_scenario

        scenario = load_scenario(name)
        agent_id = data.get("agent_id", 1)
        try:
            index = int(agent_id) - 1
        except ValueError:
            index = -1  # the model names the bad --id
        if 0 <= index < scenario.n_agents:
            data.setdefault("start", tuple(scenario.initial_positions[index]))
        elif index >= 0:
            raise ConfigError(f"--id {agent_id}: scenario {name!r} has {scenario.n_agents} "
                              "agents")
        data["dynamics"] = {**scenario.dynamics.model_dump(), **data.get("dynamics", {})}
    key = signing_key_from(data.get("signing_key_file"))
    if key is not None:
        data["signing_key"] = key.hex()
    return data


def config_from_args(argv: Sequence[str] | None = None) -> VehicleConfig:
    """Parse argv into a validated VehicleConfig; ConfigError names the flag and value."""
    parser, specs = build_parser()
    return shell.parse_model(VehicleConfig, parser, specs, argv, prepare=_from_scenario)[0]


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry: `swarm vehicle ...` / `python -m agents.vehicle ...`. Returns the exit code."""
    parser, specs = build_parser()
    return shell.run_process(
        parser.prog,
        lambda: shell.parse_model(VehicleConfig, parser, specs, argv, prepare=_from_scenario),
        lambda config, stop: (run(config, stop), 0)[1],
    )


__all__ = ["build_parser", "config_from_args", "main", "run"]


if __name__ == "__main__":
    sys.exit(main())
