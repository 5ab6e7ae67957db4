"""Watch a running swarm's agent states over Zenoh, as `swarm view` does, for N seconds.

Opens a Zenoh session to the swarm's router as the read-only ``viewer`` (a
client with mutual TLS, or plain TCP for a swarm run ``--insecure``), subscribes
to every agent's state (``{swarm}/agent/*/state``) and prints, once a second,
each agent's latest state: its sim time, position, search mode and tracking
error. Every message is validated on receipt (``swarm.net.transport``); what was
dropped, and why, is printed at the end.

Watch a launch (``--launch RUN`` reads its router's endpoint and credentials
directory from RUN/launch.json, which the launch writes as it starts), or any
swarm by its router and credentials (compose, other hosts):

    swarm launch --out runs/demo &
    python3 examples/watch_swarm.py --launch runs/demo --seconds 20
    python3 examples/watch_swarm.py --connect tls/ROUTER:7447 --credentials DIR
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from swarm.core.errors import LinkError
from swarm.net.messages import AgentState
from swarm.net.netconfig import NetworkConfig
from swarm.net.zenoh_transport import ZenohTransport


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--launch", type=Path, default=None, metavar="RUN",
                   help="a launch's run directory: its router and credentials")
    p.add_argument("--connect", default=None, metavar="ENDPOINT",
                   help="the router (default tls/127.0.0.1:7447, tcp/... without credentials)")
    p.add_argument("--credentials", type=Path, default=None, metavar="DIR",
                   help="the swarm's credentials directory (omit for an --insecure swarm)")
    p.add_argument("--swarm", default="swarm", help="key prefix (default swarm)")
    p.add_argument("--seconds", type=float, default=10.0, help="how long to watch, wall s")
    args = p.parse_args()

    if args.launch is not None:  # {"endpoint": "tls/127.0.0.1:PORT", "credentials": DIR, ...}
        info = json.loads((args.launch / "launch.json").read_text())
        args.connect, args.credentials = info["endpoint"], info["credentials"]
    connect = args.connect or f"{'tcp' if args.credentials is None else 'tls'}/127.0.0.1:7447"
    network = NetworkConfig(mode="client", connect=[connect], swarm=args.swarm,
                            credentials=args.credentials,
                            identity=None if args.credentials is None else "viewer")
    latest: dict[int, AgentState] = {}
    counts: dict[int, int] = {}
    with ZenohTransport(network, watch_all_alive=False) as tr:
        # No callback: states queue in the subscription, and this thread drains them.
        states = tr.subscribe(tr.keys.all_states(), AgentState, maxlen=100_000)
        print(f"watching {tr.keys.all_states()} at {connect} for {args.seconds:g} s",
              flush=True)
        end = time.monotonic() + args.seconds
        while (left := end - time.monotonic()) > 0:
            time.sleep(min(1.0, left))
            for state in states.drain():
                latest[state.agent_id] = state
                counts[state.agent_id] = counts.get(state.agent_id, 0) + 1
            for i, s in sorted(latest.items()):
                error = math.hypot(*s.tracking_error)
                print(f"  agent {i}  t {s.stamp:7.2f} s  north {s.position[0]:8.2f} m  "
                      f"east {s.position[1]:8.2f} m  {s.mode:6}  error {error:6.2f} m",
                      flush=True)
            if not latest:
                print("  no state yet", flush=True)
        dropped = tr.dropped
    heard = ", ".join(f"{i}: {n}" for i, n in sorted(counts.items())) or "none"
    print(f"states received per agent: {heard}; dropped: {dropped or 'none'}", flush=True)


if __name__ == "__main__":
    try:
        main()
    except LinkError as err:  # no router, no heartbeat: one line, not a traceback
        sys.exit(f"watch_swarm: {err}")
