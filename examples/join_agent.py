"""Join an agent to a running launch, and watch it fly with the swarm.

A launch leaves room for members with ``--absent IDS``: their vehicles are
simulated (disarmed, at their starts) but their agents are not started. As it
starts, the launch writes RUN/launch.json: everything a member needs to join
(the router's endpoint, the shared clock's epoch and time scale, the MAVLink
port base, the scenario file, the credentials directory, which ids are absent)
and ``agent_command``, the `swarm agent` command line with N for the id.

This script reads that file, starts the absent agent with that command (its own
process, its own certificate ``agent-N`` and its vehicle's signing key), watches
the agent's states as the read-only ``viewer`` for --seconds from the first one
heard, then stops it with SIGINT (the agent holds, disarms and exits 0). Under a ranked graph policy
(``plume-switching``) the agents above it re-form their graph rows to hear it;
under a fixed graph it flies the row the scenario gives it.

    swarm launch plume-switching --absent 2 --out runs/join &
    python3 examples/join_agent.py runs/join --id 2 --seconds 30
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from swarm.app.credentials_cli import vehicle_key_file
from swarm.core.errors import LinkError
from swarm.net.messages import AgentState
from swarm.net.netconfig import NetworkConfig
from swarm.net.zenoh_transport import ZenohTransport


def join_command(info: dict, agent_id: int) -> list[str]:
    """launch.json's agent_command for agent_id, run by this script's Python."""
    fill = {"N": str(agent_id)}
    if info["credentials"] is not None:  # the signing key file is named by the id too
        key = vehicle_key_file(info["credentials"], "N")
        fill[str(key)] = str(vehicle_key_file(info["credentials"], agent_id))
    command = [fill.get(word, word) for word in info["agent_command"]]
    return [sys.executable, "-m", "swarm", *command[1:]]  # command[0] is "swarm"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="the launch's run directory (--out)")
    p.add_argument("--id", type=int, default=None, help="the agent to join (default: the "
                   "first absent one)")
    p.add_argument("--seconds", type=float, default=30.0,
                   help="how long to watch it fly after its first state, wall s")
    args = p.parse_args()

    deadline = time.monotonic() + 60.0  # the launch writes launch.json once it starts
    while True:
        try:
            info = json.loads((args.run / "launch.json").read_text())
            break
        except (OSError, ValueError):  # not there yet, or half-written
            if time.monotonic() > deadline:
                sys.exit(f"no launch.json in {args.run}: is a launch running there?")
            time.sleep(0.2)
    agent_id = args.id if args.id is not None else min(info["absent"], default=0)
    if agent_id not in info["absent"]:
        sys.exit(f"--id: agent {agent_id} is not absent from this launch "
                 f"(absent: {info['absent']}); start the launch with --absent {agent_id}")
    print(f"joining agent {agent_id} to {info['endpoint']} (epoch {info['epoch']:.3f}, "
          f"time scale {info['time_scale']:g}, credentials {info['credentials']})", flush=True)

    network = NetworkConfig(mode="client", connect=[info["endpoint"]],
                            credentials=info["credentials"],
                            identity=None if info["credentials"] is None else "viewer")
    heard = 0
    with ZenohTransport(network, watch_all_alive=False) as tr:
        states = tr.subscribe(tr.keys.state(agent_id), AgentState, maxlen=100_000)
        agent = subprocess.Popen(join_command(info, agent_id), start_new_session=True)
        try:
            start_by = time.monotonic() + 60.0  # its start-up: session, vehicle, arming
            end = None
            while agent.poll() is None and time.monotonic() < (end or start_by):
                time.sleep(1.0)
                got = states.drain()
                heard += len(got)
                if got and end is None:  # it flies: watch it for --seconds from here
                    end = time.monotonic() + args.seconds
                if got:
                    s = got[-1]
                    print(f"  agent {agent_id}  t {s.stamp:7.2f} s  north {s.position[0]:8.2f}"
                          f" m  east {s.position[1]:8.2f} m  {s.mode}", flush=True)
        finally:
            if agent.poll() is None:
                agent.send_signal(signal.SIGINT)
            code = agent.wait(timeout=30)
    print(f"agent {agent_id} exited {code}; {heard} of its states heard", flush=True)
    return 0 if code == 0 and heard else 1


if __name__ == "__main__":
    try:
        sys.exit(main())
    except LinkError as err:  # no router, no heartbeat: one line, not a traceback
        sys.exit(f"join_agent: {err}")
