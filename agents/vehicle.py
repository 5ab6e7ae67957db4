"""The vehicle process: `swarm vehicle --id N`, simulated PX4-like quadrotors on UDP.

A thin shell: it parses the command line, builds the launch's shared sim clock and
runs ``swarm.mavlink.fleet`` (the loop, one UDP port per vehicle, PX4 SITL's port
convention) until SIGINT / SIGTERM. ``swarm.mavlink.vehicle`` is the vehicle itself:
the PX4 behaviour it mirrors, its physics and its MAVLink codec.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence

from swarm.app import shell
from swarm.core.errors import ConfigError
from swarm.mavlink.fleet import check_fleet, fleet_options, open_fleet, scenario_options
from swarm.mavlink.signing_keys import refuse_key_on_argv, signing_key_from
from swarm.mavlink.vehicle import VehicleConfig
from swarm.runtime.clock import SimClock


def run(config: VehicleConfig, stop_event: threading.Event | None = None, *,
        clock: SimClock | None = None) -> Counter[str]:
    """Run one vehicle until `stop_event` is set; return its counters (see `run_fleet`)."""
    return run_fleet([config], stop_event, clock=clock)[config.agent_id]


def run_fleet(configs: Sequence[VehicleConfig], stop_event: threading.Event | None = None,
              *, clock: SimClock | None = None) -> dict[int, Counter[str]]:
    """Run vehicles in this process until `stop_event` is set; their counters by id.

    clock defaults to the configs' epoch (now if none) and time scale. Raises LinkError
    if a listen address cannot be bound or a target resolved, ConfigError if the
    vehicles' ids repeat or their dynamics, rate or clock differ.
    """
    check_fleet(configs)
    stop = stop_event if stop_event is not None else threading.Event()
    if clock is None:
        epoch, scale = configs[0].epoch, configs[0].time_scale
        clock = SimClock(epoch=time.time() if epoch is None else epoch, time_scale=scale)
    with open_fleet(configs, clock) as fleet:
        shell.freeze_startup_objects()
        fleet.run(stop)
    return fleet.counters()


# --------------------------------------------------------------------------- the CLI

#: VehicleConfig fields that mean nothing to the vehicle process's user, or that must
#: not be options: a key on the command line is visible to every user in `ps`.
_NOT_OPTIONS = ("dynamics.controller_drift", "signing_key")


def build_parser() -> tuple[argparse.ArgumentParser, list[shell.OptionSpec]]:
    """The vehicle's command line, built from VehicleConfig: (parser, option specs)."""
    p = shell.OneLineParser(
        prog="swarm vehicle",
        description=(
            "Simulated PX4-like quadrotor: a MAVLink 2 UDP endpoint that boots on the ground "
            "at --start, is ready to arm after --ready-after, takes off, lands and returns "
            "to launch on PX4's commands and flies SET_POSITION_TARGET_LOCAL_NED setpoints "
            "in OFFBOARD mode, with the paper's 2-D dynamics on the horizontal plane. "
            "System id = --id, component 1. "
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
    """Fill dynamics, start and the world origin from --scenario (options win); the
    signing key from --signing-key-file, else from the environment variable
    MAVLINK_SIGNING_KEY."""
    name = ns.scenario or os.environ.get("SCENARIO") or None
    if name is not None:
        from swarm.app.scenarios import load_scenario

        data = scenario_options(data, load_scenario(name), name)
    if (key := signing_key_from(data.get("signing_key_file"))) is not None:
        data["signing_key"] = key.hex()
    return data


def config_from_args(argv: Sequence[str] | None = None) -> VehicleConfig:
    """Parse argv into a validated VehicleConfig; ConfigError names the flag and value."""
    parser, specs = build_parser()
    return shell.parse_model(VehicleConfig, parser, specs, argv, prepare=_from_scenario)[0]


def parse_ids(text: str) -> list[int]:
    """`--id` as ids: "3", "1-64" or "1,3,5-8" (ascending, no repeats); ConfigError names
    --id and the bad part (``shell.parse_id_list``)."""
    return shell.parse_id_list(text, "--id")


def fleet_configs_from_args(
    argv: Sequence[str] | None = None,
) -> tuple[list[VehicleConfig], argparse.Namespace]:
    """Parse argv into one validated VehicleConfig per id of --id (see `parse_ids` and
    ``swarm.mavlink.fleet.fleet_options``)."""
    parser, specs = build_parser()
    ns = parser.parse_args(argv)
    flags = {spec.path[0]: spec.flag for spec in specs if len(spec.path) == 1}
    return [_validated(one, ns, specs, parser) for one in fleet_options(
        shell.options_data(ns, specs), flags, parse_ids)], ns


def _validated(data: dict, ns: argparse.Namespace, specs: Sequence[shell.OptionSpec],
               parser: argparse.ArgumentParser) -> VehicleConfig:
    from pydantic import ValidationError

    data = _from_scenario(dict(data), ns)
    try:
        return VehicleConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(shell.flag_error(err, specs, parser.prog)) from None


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry: `swarm vehicle ...` / `python -m agents.vehicle ...`. Returns the exit code."""
    return shell.run_process(
        "swarm vehicle",
        lambda: fleet_configs_from_args(argv),
        lambda configs, stop: (run_fleet(configs, stop), 0)[1],
    )


__all__ = ["build_parser", "config_from_args", "fleet_configs_from_args", "main", "parse_ids",
           "run", "run_fleet"]


if __name__ == "__main__":
    sys.exit(main())
