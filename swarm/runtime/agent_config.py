"""The agent process's options (``swarm agent``): one pydantic model, also its command line.

``swarm.app.shell`` builds the command line from the fields (flag, environment
variable and metavar in ``json_schema_extra``); ``loop_options`` hands the loop's
own settings to ``swarm.runtime.agent_loop.AgentLoop``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from swarm.core.configbase import FrozenConfig
from swarm.net.netconfig import NetworkConfig
from swarm.runtime.agent_loop import AgentLoopOptions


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
    ready_timeout_s: float = Field(
        60.0, gt=0.0, description="wall s to wait for the vehicle to be ready to arm (its "
        "pre-arm checks passed) and to report a home position; then exit 1 naming the step",
        json_schema_extra={"metavar": "S"})
    on_end: Literal["land", "rtl", "hold"] = Field(
        "land", description="at the mission's end (its duration, or a signal): land where "
        "the vehicle is, return to launch and land there, or hold in the air (armed); with "
        "land and rtl the agent waits for the autopilot's disarm",
        json_schema_extra={"env": "ON_END"})
    network: NetworkConfig = NetworkConfig()

    def loop_options(self) -> AgentLoopOptions:
        """The loop's own settings from these options."""
        return AgentLoopOptions(
            staleness_s=self.staleness_s, silent_after_s=self.silent_after_s,
            duration_s=self.duration_s, reclaim_offboard=self.reclaim_offboard,
            reclaim_offboard_s=self.reclaim_offboard_s, spread_ticks=self.spread_ticks,
            heartbeat_timeout_s=self.heartbeat_timeout_s,
            vehicle_timeout_s=self.vehicle_timeout_s,
            measure_latency=self.stats_file is not None, on_end=self.on_end,
            ready_timeout_s=self.ready_timeout_s)


__all__ = ["AgentConfig"]
