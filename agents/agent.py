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

import numpy as np

from swarm.app import shell
from swarm.core.errors import ConfigError
from swarm.mavlink.signing_keys import key_file_warning, refuse_key_on_argv, signing_key_from
from swarm.runtime.agent_config import AgentConfig
from swarm.runtime.agent_loop import AgentLoop
from swarm.runtime.clock import SimClock

log = logging.getLogger("swarm.agent")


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
                         options=config.loop_options(),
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


__all__ = ["AgentConfig", "build_parser", "main", "run"]


if __name__ == "__main__":
    sys.exit(main())
