"""The agent watches its vehicle: real router, vehicle and agent processes, real Zenoh.

kill -9 the vehicle: the agent's states stop (no frozen position is published);
the vehicle comes back: they resume; SIGTERM while the vehicle is gone: exit 1.
"""

from __future__ import annotations

import signal
import threading
import time

import pytest
from conftest import free_tcp_port, wait_until

from swarm.app.launcher import free_udp_base
from swarm.app.processes import wait_for_router
from swarm.net.messages import AgentState
from swarm.net.netconfig import NetworkConfig
from swarm.net.zenoh_transport import ZenohTransport
from swarm.runtime.clock import SimClock

pytestmark = [pytest.mark.integration, pytest.mark.system]

STARTUP_S = 60.0
LOSS_S = 1.0  # the agent's --vehicle-timeout, sim s (= wall s at time scale 1)


class Arrivals:
    """Wall times (monotonic) at which agent 1's states arrived, and the states."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.items: list[tuple[float, AgentState]] = []

    def __call__(self, msg: AgentState) -> None:
        with self.lock:
            self.items.append((time.monotonic(), msg))

    def since(self, t: float) -> list[AgentState]:
        with self.lock:
            return [m for at, m in self.items if at > t]


def test_agent_stops_publishing_while_its_vehicle_is_gone(procs):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    base = free_udp_base(1)
    router = procs.start("router", "swarm.app.router_cli", "--insecure", "--listen", endpoint)
    wait_for_router(endpoint, 30.0, router, procs.log_dir / "router.log")
    clock = SimClock.starting_now(1.0, delay_s=2.0)
    common = ["--epoch", repr(clock.epoch), "--time-scale", "1.0"]
    vehicle_args = ["agents.vehicle", "--id", "1", "--scenario", "paper-consensus",
                    "--port-base", str(base), "--gcs", "None", *common]
    procs.start("vehicle", *vehicle_args)
    agent = procs.start("agent", "agents.agent", "--id", "1", "--scenario", "paper-consensus",
                        "--port-base", str(base), "--mode", "client", "--connect", endpoint,
                        "--vehicle-timeout", str(LOSS_S), *common)
    arrivals = Arrivals()
    with ZenohTransport(NetworkConfig(mode="client", connect=[endpoint])) as tr:
        tr.subscribe(tr.keys.state(1), AgentState, arrivals)
        assert wait_until(lambda: len(arrivals.since(0.0)) > 20, STARTUP_S), procs.log("agent")

        procs.kill9("vehicle")
        killed = time.monotonic()
        # Silent for LOSS_S, then one control period: nothing may arrive 1.5 s after.
        time.sleep(3.0)
        late = arrivals.since(killed + 1.5)
        assert late == [], f"{len(late)} states after the vehicle died:\n{procs.log('agent')}"
        assert arrivals.since(killed), "states stopped before the vehicle died"
        assert procs.log("agent").count("vehicle silent for") == 1
        # ... and it withdrew its liveliness token: the swarm sees it as absent.
        assert wait_until(lambda: 1 not in tr.alive_members(), 5.0), tr.alive_members()

        procs.start("vehicle-again", *vehicle_args)
        back = time.monotonic()
        assert wait_until(lambda: len(arrivals.since(back)) > 20, STARTUP_S), procs.log("agent")
        assert "vehicle is back" in procs.log("agent")
        assert wait_until(lambda: 1 in tr.alive_members(), 5.0), "its token did not return"
        assert agent.poll() is None

        procs.kill9("vehicle-again")
        time.sleep(2.0)
    agent.send_signal(signal.SIGTERM)
    assert agent.wait(30) == 1, procs.log("agent")  # exit 1: the vehicle link failed
    assert "vehicle lost at exit" in procs.log("agent")
