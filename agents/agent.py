"""The agent process: `swarm agent --id N`, a thin shell over swarm.runtime.agent_loop.

It parses the command line into an ``AgentConfig``, opens the real edges (a Zenoh
transport, the MAVLink UDP link to its vehicle, the launch's shared clock) and
hands them to ``AgentLoop``, which flies the agent: start-up, arming and OFFBOARD,
the control ticks, hold and disarm. SIGINT/SIGTERM: hold, disarm, close, exit 0.
Bad arguments or config: one clear line, exit 2. Link failure, or the vehicle lost
at exit: exit 1.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from typing import Literal

import numpy as np
from pydantic import Field

from swarm.app import shell
from swarm.core.configbase import FrozenConfig
from swarm.core.errors import ConfigError
from swarm.mavlink.keys import key_file_warning, refuse_key_on_argv, signing_key_from
from swarm.net.netconfig import NetworkConfig
from swarm.runtime.agent_loop import AgentLoop, AgentLoopOptions
from swarm.runtime.clock import SimClock

log = logging.getLogger("swarm.agent")


class AgentConfig(FrozenConfig):
    """Everything one agent process needs; also its command line (``swarm.app.shell``)."""

    agent_id: int = Field(ge=1, le=255, description="agent id, 1-based; also the MAVLink "
                          "system id", json_schema_extra={"flag": "--id", "env": "AGENT_ID",
                                                          "metavar": "N"})
    scenario: str = Field("plume-consensus", description="built-in scenario name or TOML file",
                          json_schema_extra={"env": "SCENARIO", "metavar": "NAME_OR_FILE"})
    mavlink_listen: str | None = Field(
        None, description="HOST:PORT this agent binds for MAVLink (default 0.0.0.0:"
        "PORT_BASE+id-1, the PX4 SITL offboard port)", json_schema_extra={"metavar": "HOST:PORT"})
    vehicle_address: str | None = Field(
        None, description="HOST:PORT of the vehicle (default: learned from its packets; with "
        "a signing key 127.0.0.1:PORT_BASE+40+id-1, and only that address is heard)",
        json_schema_extra={"flag": "--vehicle", "metavar": "HOST:PORT"})
    port_base: int = Field(14540, ge=1, le=65535 - 255, description="PX4 offboard port base",
                           json_schema_extra={"env": "PORT_BASE", "metavar": "P"})
    signing_key: str | None = Field(
        None, pattern=r"^[0-9A-Fa-f]{64}$", repr=False, description="MAVLink 2 signing key, 64 "
        "hex characters (never a command-line option: read from --signing-key-file or env "
        "MAVLINK_SIGNING_KEY)", json_schema_extra={"metavar": "HEX"})
    signing_key_file: str | None = Field(
        None, description="file holding the 32-byte MAVLink 2 signing key as 64 hex "
        "characters, mode 0600 (or set env MAVLINK_SIGNING_KEY to the hex); with a key the "
        "link talks only to --vehicle (default 127.0.0.1:PORT_BASE+40+id-1)",
        json_schema_extra={"metavar": "PATH"})
    epoch: float | None = Field(None, description="UNIX time of sim t = 0 shared by the launch "
                                "(default: now)", json_schema_extra={"env": "SWARM_EPOCH",
                                                                     "metavar": "UNIX_S"})
    time_scale: float = Field(1.0, gt=0.0, le=1000.0, description="sim seconds per wall second "
                              "(real vehicles need 1)",
                              json_schema_extra={"env": "TIME_SCALE", "metavar": "X"})
    staleness_s: float = Field(1.0, gt=0.0, description="ignore neighbour data older than this, "
                               "sim s", json_schema_extra={"metavar": "S"})
    silent_after_s: float = Field(
        3.0, gt=0.0, description="ranked graphs: a member heard before whose state has been "
        "stale this long is left out of the graph though its liveliness token remains (a "
        "hung process), until it is heard again; sim s", json_schema_extra={"metavar": "S"})
    inverse: Literal["local", "distributed"] | None = Field(
        None, description="form of (Lambda H)^-1 (default: the scenario's; centralised "
        "becomes distributed)")
    duration_s: float | None = Field(None, gt=0.0, description="stop after this sim time, s "
                                     "(default: run until signalled)",
                                     json_schema_extra={"metavar": "S"})
    reclaim_offboard: bool = Field(
        True, description="re-enter OFFBOARD (and re-arm a vehicle that came back disarmed) "
        "when the vehicle leaves it: its offboard-loss failsafe, or a pilot taking over",
        json_schema_extra={"flag": "--no-reclaim", "flag_help": "do not re-enter OFFBOARD "
                           "when the vehicle leaves it (its offboard-loss failsafe, or a pilot "
                           "taking over); default: retry"})
    reclaim_offboard_s: float = Field(
        5.0, gt=0.0, description="re-enter OFFBOARD this often after the vehicle left it, sim s",
        json_schema_extra={"flag": "--reclaim-every", "metavar": "S"})
    spread_ticks: bool = Field(
        True, description="tick at an offset of this agent's own within the control period "
        "(golden-ratio spread by id), so that a host with fewer cores than agents is not "
        "asked for every tick at the same instant; False: at t = k / control_hz",
        json_schema_extra={"flag": "--aligned-ticks", "flag_help": "tick at t = k / "
                           "control_hz like every other agent of the launch, all at once; "
                           "default: at an offset of this agent's own within the period "
                           "(golden-ratio spread by id), so that a host with fewer cores than "
                           "agents is not asked for every tick at the same instant"})
    stats_file: str | None = Field(
        None, description="write loop timing, CPU, memory and neighbour latency as JSON here "
        "at exit (used by `swarm bench system`)", json_schema_extra={"metavar": "PATH"})
    heartbeat_timeout_s: float = Field(15.0, gt=0.0, description="wall s to wait for the "
                                       "vehicle's first heartbeat and position",
                                       json_schema_extra={"metavar": "S"})
    vehicle_timeout_s: float | None = Field(
        None, gt=0.0, description="sim s without a heartbeat or telemetry after which the "
        "vehicle is lost: the agent stops publishing its state (never a frozen position) "
        "and withdraws its liveliness until it returns; lost at exit = exit 1 (default: 1 s "
        "sim but never under 3 wall s, MAVSDK's timeout, since a busy host delays "
        "telemetry; a value given is used as it is)", json_schema_extra={"metavar": "S"})
    network: NetworkConfig = NetworkConfig()


def _validated(config: AgentConfig):
    from swarm.app.scenarios import load_scenario

    sc = load_scenario(config.scenario)
    if config.agent_id > sc.n_agents:
        raise ConfigError(f"--id: agent {config.agent_id} does not exist in scenario "
                          f"{sc.name!r} ({sc.n_agents} agents)")
    if config.inverse is not None:
        sc = sc.model_copy(update={"gains": sc.gains.model_copy(
            update={"inverse": config.inverse})})
    return sc


def loop_options(config: AgentConfig) -> AgentLoopOptions:
    """The loop's settings from the process's config."""
    return AgentLoopOptions(
        staleness_s=config.staleness_s, silent_after_s=config.silent_after_s,
        duration_s=config.duration_s, reclaim_offboard=config.reclaim_offboard,
        reclaim_offboard_s=config.reclaim_offboard_s, spread_ticks=config.spread_ticks,
        heartbeat_timeout_s=config.heartbeat_timeout_s,
        vehicle_timeout_s=config.vehicle_timeout_s,
        measure_latency=config.stats_file is not None)


def run(config: AgentConfig, stop_event: threading.Event | None = None,
        transport=None, vehicle=None) -> int:
    """Fly one agent until stop_event, the scenario's duration, or a signal.

    Returns 0, or 1 when the vehicle was lost at exit. transport / vehicle: open-able
    edges to use instead of Zenoh and the MAVLink UDP link (tests)."""
    sc = _validated(config)
    stop = stop_event or threading.Event()
    clock = SimClock(config.epoch if config.epoch is not None else time.time(),
                     config.time_scale)
    aid = config.agent_id
    if transport is None:
        from swarm.net.acl import agent_name
        from swarm.net.zenoh_transport import ZenohTransport

        # Under access control an agent may watch only its in-neighbours' tokens.
        transport = ZenohTransport(config.network, identity=agent_name(aid),
                                   watch_all_alive=False)
    if vehicle is None:
        vehicle = _mavlink_link(config, clock)
    rng = np.random.default_rng(np.random.SeedSequence([sc.seed, aid]))
    with transport, vehicle:
        loop = AgentLoop(sc, aid, clock=clock, transport=transport, vehicle=vehicle, rng=rng,
                         options=loop_options(config),
                         before_arming=lambda: shell.freeze_startup_objects())
        try:
            landed_well = loop.run(stop)
        finally:
            if config.stats_file:
                with open(config.stats_file, "w") as fh:
                    json.dump(loop.stats_report(), fh, indent=2)
    return shell.EXIT_OK if landed_well else shell.EXIT_LINK_FAILURE


def _mavlink_link(config: AgentConfig, clock: SimClock):
    """The MAVLink UDP link to this agent's vehicle, signed when a key is given."""
    from swarm.mavlink.link import MavlinkVehicleLink

    key = bytes.fromhex(config.signing_key) if config.signing_key else None
    if key is not None and config.signing_key_file is not None:
        warning = key_file_warning(config.signing_key_file)
        if warning is not None:
            log.warning("agent %d: %s", config.agent_id, warning)
    return MavlinkVehicleLink(
        config.agent_id, listen=config.mavlink_listen, vehicle=config.vehicle_address,
        port_base=config.port_base, signing_key=key, clock=clock.now,
    )


def build_parser(prog: str = "swarm agent") -> tuple[argparse.ArgumentParser, list]:
    """The agent's command line, built from AgentConfig: (parser, option specs)."""
    p = shell.OneLineParser(
        prog=prog, description="Run one agent: decision, planning and sliding-mode control; "
        "neighbour states over Zenoh, velocity setpoints to its vehicle over MAVLink. "
        "SIGINT/SIGTERM: hold, disarm, exit 0; link failure: exit 1; bad input: exit 2.")
    specs = shell.add_model_options(p, AgentConfig, skip=_NOT_OPTIONS)
    refuse_key_on_argv(p)
    shell.add_log_option(p)
    return p, specs


#: AgentConfig fields that must not be options: a key on argv is visible in `ps`.
_NOT_OPTIONS = ("signing_key",)


def _signing_key_from_file_or_env(data: dict, ns: argparse.Namespace) -> dict:
    """Fill signing_key from --signing-key-file, else from env MAVLINK_SIGNING_KEY."""
    key = signing_key_from(data.get("signing_key_file"))
    if key is not None:
        data["signing_key"] = key.hex()
    return data


def main(argv: list[str] | None = None) -> int:
    parser, specs = build_parser()

    def parse():
        config, ns = shell.parse_model(AgentConfig, parser, specs, argv,
                                       prepare=_signing_key_from_file_or_env)
        _validated(config)  # the scenario exists, has this agent, and its graph is sound
        return config, ns

    return shell.run_process(parser.prog, parse, lambda config, stop: run(config, stop))


__all__ = ["AgentConfig", "build_parser", "loop_options", "main", "run"]


if __name__ == "__main__":
    sys.exit(main())
