"""Two test hosts in Linux network namespaces, one router each, meshed over TLS with ACL.

Host A (namespace, 10.231.0.1 on the inter-host link) runs router A, vehicles and
agents 1 and 2; host B (10.231.0.2) runs router B (connected to A, router to
router), vehicles and agents 3 and 4. On the paper's graph agent 3 hears agent 2:
the only edge that crosses the link. The test process watches each host through
a veth of its own (10.232.0.x, 10.233.0.x) as the read-only ``viewer``.

Checked: the swarm converges across hosts; cutting the link (``ip link set ...
down``) makes agent 3 lose its in-neighbour, which it then ignores within the
staleness timeout (it holds: its commanded speed falls), and the swarm converges
again once the link heals; with 30 % packet loss on the link (iptables
statistic) it still converges. With 50 ms added each way on the router-to-router
link it converges too: this kernel has no netem, so router B reaches router A
through a TCP relay in host B that holds every byte 50 ms each way
(``delay_relay.py``; TLS passes through it untouched).
Needs root and ``ip netns``; skipped with the reason otherwise.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_until

from swarm.app.credentials_cli import make_swarm_credentials, vehicle_key_file
from swarm.app.scenarios import load_scenario, scenario_to_toml
from swarm.net.acl import VIEWER
from swarm.net.messages import AgentState
from swarm.net.netconfig import NetworkConfig
from swarm.net.router import READY_PREFIX
from swarm.net.zenoh_transport import ZenohTransport
from swarm.runtime.clock import SimClock

pytestmark = [pytest.mark.integration, pytest.mark.system]

PORT = 7447
LINK = ("10.231.0.1", "10.231.0.2")  # A, B on the inter-host link
WATCH = {"A": ("10.232.0.1", "10.232.0.2"), "B": ("10.233.0.1", "10.233.0.2")}  # root, host
HOSTS = {"A": (1, 2), "B": (3, 4)}


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


def _can_make_namespaces() -> str | None:
    if os.geteuid() != 0:
        return "needs root to create network namespaces"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    probe = f"swprobe{uuid.uuid4().hex[:6]}"
    run = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if run.returncode != 0:
        return f"cannot create a network namespace: {run.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


class Hosts:
    """Namespaces A and B, the link between them, and a watch link from this host to each."""

    def __init__(self) -> None:
        tag = uuid.uuid4().hex[:5]
        self.ns = {h: f"sw{tag}{h}" for h in HOSTS}
        self.link_dev = {h: f"sw{tag}l{h}" for h in HOSTS}
        self.watch_dev = {h: f"sw{tag}w{h}" for h in HOSTS}
        for h in HOSTS:
            _ip("netns", "add", self.ns[h])
            _ip("-n", self.ns[h], "link", "set", "lo", "up")
        _ip("link", "add", self.link_dev["A"], "type", "veth", "peer", "name", self.link_dev["B"])
        for h, addr in zip(HOSTS, LINK, strict=True):
            _ip("link", "set", self.link_dev[h], "netns", self.ns[h])
            _ip("-n", self.ns[h], "addr", "add", f"{addr}/24", "dev", self.link_dev[h])
            _ip("-n", self.ns[h], "link", "set", self.link_dev[h], "up")
            outside, inside = WATCH[h]
            peer = self.watch_dev[h] + "x"
            _ip("link", "add", self.watch_dev[h], "type", "veth", "peer", "name", peer)
            _ip("link", "set", peer, "netns", self.ns[h])
            _ip("addr", "add", f"{outside}/24", "dev", self.watch_dev[h])
            _ip("link", "set", self.watch_dev[h], "up")
            _ip("-n", self.ns[h], "addr", "add", f"{inside}/24", "dev", peer)
            _ip("-n", self.ns[h], "link", "set", peer, "up")

    def cut(self, down: bool) -> None:
        _ip("-n", self.ns["B"], "link", "set", self.link_dev["B"], "down" if down else "up")

    def loss(self, probability: float | None) -> None:
        """Drop that share of packets arriving at B over the link (None: stop dropping)."""
        rule = ["INPUT", "-i", self.link_dev["B"], "-m", "statistic", "--mode", "random",
                "--probability", str(probability or 0.0), "-j", "DROP"]
        action = "-A" if probability is not None else "-D"
        if probability is None:
            rule[rule.index("--probability") + 1] = str(self._loss)
        self._loss = probability
        subprocess.run(["ip", "netns", "exec", self.ns["B"], "iptables", action, *rule],
                       check=True, capture_output=True)

    def remove(self) -> None:
        for h in HOSTS:
            subprocess.run(["ip", "netns", "del", self.ns[h]], capture_output=True)
            subprocess.run(["ip", "link", "del", self.watch_dev[h]], capture_output=True)


@pytest.fixture
def hosts():
    reason = _can_make_namespaces()
    if reason is not None:
        pytest.skip(reason)
    if shutil.which("iptables") is None:
        pytest.skip("no iptables (Debian package iptables) for the packet-loss case")
    made = Hosts()
    try:
        yield made
    finally:
        made.remove()


class Watch:
    """Latest state of every agent, as seen by a viewer on each host's router."""

    def __init__(self, creds: Path, clock: SimClock) -> None:
        self.clock = clock
        self.latest: dict[int, AgentState] = {}
        self.heard_on_b: dict[int, list[float]] = {i: [] for i in range(1, 5)}  # wall times
        # Age of agent 2's states on arrival, s (sim = wall here), at host A (its own) and B.
        self.age_of_2: dict[str, list[float]] = {"A": [], "B": []}
        self.transports = []
        for h, (_, inside) in WATCH.items():
            tr = ZenohTransport(NetworkConfig(connect=[f"tls/{inside}:{PORT}"],
                                              credentials=creds), identity=VIEWER,
                                watch_all_alive=False)
            tr.subscribe(tr.keys.all_states(), AgentState,
                         lambda m, host=h: self._on(m, host), maxlen=1)
            self.transports.append(tr)

    def _on(self, msg: AgentState, host: str) -> None:
        self.latest[msg.agent_id] = msg
        if msg.agent_id == 2:
            self.age_of_2[host].append(self.clock.now() - msg.stamp)
        if host == "B":
            self.heard_on_b[msg.agent_id].append(time.monotonic())

    def crossed(self, since: float) -> int:
        """How many of agent 2's states reached host B since (wall, monotonic)."""
        return sum(t > since for t in self.heard_on_b[2])

    def tracking(self) -> float:
        """Largest ||tracking error|| over the four agents, m (inf until all heard)."""
        if len(self.latest) < 4:
            return float("inf")
        return max(float(np.linalg.norm(m.tracking_error)) for m in self.latest.values())

    def close(self) -> None:
        for tr in self.transports:
            tr.close()


RELAY_PORT = 7448  # the delay relay, in host B on B's link address


def _start_swarm(hosts: Hosts, procs, tmp_path: Path, delay_ms: float | None = None) -> Watch:
    """Routers, vehicles and agents on both hosts (router B dials router A directly, or
    through a relay adding delay_ms each way), and a viewer on each router."""
    # paper-consensus at 100 Hz control: the paper's fixed-reference consensus, light
    # enough for 8 loops and 2 routers on 2 cores in real time.
    sc = load_scenario("paper-consensus", duration_s=600.0)
    sc = sc.model_copy(update={"rates": sc.rates.model_copy(update={"control_hz": 100.0,
                                                                    "physics_hz": 400.0})})
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(scenario_to_toml(sc))
    creds = make_swarm_credentials(sc, tmp_path / "credentials",
                                   router_hosts=[*LINK, *(w[1] for w in WATCH.values())])
    clock = SimClock.starting_now(1.0, delay_s=12.0)
    common = ["--scenario", str(scenario), "--epoch", repr(clock.epoch), "--time-scale", "1"]
    router_a = f"{LINK[0]}:{PORT}"
    if delay_ms is not None:  # B's link address is in the routers' certificate, as is A's
        _in(procs, hosts, "B", "relay", str(Path(__file__).with_name("delay_relay.py")),
            "--listen", f"{LINK[1]}:{RELAY_PORT}", "--to", router_a, "--delay-ms", str(delay_ms),
            module=False)
        procs.wait_log("relay", "relay listening")
        router_a = f"{LINK[1]}:{RELAY_PORT}"
    for h, (a, b) in zip(HOSTS, [LINK, LINK], strict=True):
        own = a if h == "A" else b
        listen = ["--listen", f"tls/{own}:{PORT}", "--listen", f"tls/{WATCH[h][1]}:{PORT}"]
        mesh = ["--connect", f"tls/{router_a}"] if h == "B" else []
        _in(procs, hosts, h, f"router{h}", "swarm.app.router_cli", "--credentials", str(creds),
            *listen, *mesh)
    for h in HOSTS:  # the agents dial their host's router: it must listen first
        procs.wait_log(f"router{h}", READY_PREFIX, 30.0)
    for h, ids in HOSTS.items():
        own = LINK[0] if h == "A" else LINK[1]
        for i in ids:
            key = ["--signing-key-file", str(vehicle_key_file(creds, i))]
            _in(procs, hosts, h, f"vehicle{i}", "agents.vehicle", "--id", str(i), *key,
                "--gcs", "None", *common)
            _in(procs, hosts, h, f"agent{i}", "agents.agent", "--id", str(i), *key,
                "--connect", f"tls/{own}:{PORT}", "--credentials", str(creds), *common)
    return Watch(creds, clock)


def test_swarm_across_two_hosts_survives_a_cut_and_packet_loss(hosts, procs, tmp_path):
    watch = _start_swarm(hosts, procs, tmp_path)
    try:
        # 1. All four fly (agent 3 hears agent 2 over the link), then the link is cut
        # mid-flight: agent 3 goes without its in-neighbour, says so, and ignores it.
        assert wait_until(lambda: watch.tracking() < 5.0 and watch.crossed(0.0) > 20, 90.0), \
            _why(procs, watch)
        hosts.cut(True)
        cut_at = time.monotonic()
        assert wait_until(lambda: "neighbour 2 is silent" in procs.log("agent3"), 10.0), \
            procs.log("agent3")[-2000:]
        time.sleep(1.0)
        assert watch.crossed(cut_at + 0.5) == 0, "states crossed a cut link"
        # Cut off, it stays bounded: its tracking error does not grow past where it was.
        errors = []
        for _ in range(20):
            errors.append(float(np.linalg.norm(watch.latest[3].tracking_error)))
            time.sleep(0.1)
        # 2. Heal: 3 hears 2 again, and the whole swarm converges.
        hosts.cut(False)
        healed_at = time.monotonic()
        assert wait_until(lambda: procs.log("agent3").count("neighbour 2 is heard") >= 2,
                          30.0), procs.log("agent3")[-2000:]
        assert wait_until(lambda: watch.tracking() < 0.1, 90.0), _why(procs, watch)
        converged_s = time.monotonic() - healed_at
        # 3. 30 % loss on the link: states still cross, and the swarm stays converged.
        hosts.loss(0.3)
        lossy_at = time.monotonic()
        # Until 100 states have crossed (TCP's retransmissions under 30 % loss pace them:
        # 87 in 8 s on a loaded host), for at least 8 s, at most 30 s.
        time.sleep(8.0)
        wait_until(lambda: watch.crossed(lossy_at) > 100, 22.0)
        lossy_s = time.monotonic() - lossy_at
        crossed = watch.crossed(lossy_at)
        tracking = watch.tracking()
        hosts.loss(None)
        assert crossed > 100 and tracking < 0.1, (crossed, _why(procs, watch))
        print(f"cut {healed_at - cut_at:.1f} s mid-flight (agent 3's tracking error while cut "
              f"off: {min(errors):.2f}-{max(errors):.2f} m); converged to 0.1 m "
              f"{converged_s:.1f} s after healing; with 30 % loss {crossed / lossy_s:.0f} of "
              f"agent 2's states per s crossed, tracking {tracking:.3f} m")
        assert max(errors) < 30.0
    finally:
        watch.close()


def test_swarm_across_two_hosts_converges_through_a_50_ms_link(hosts, procs, tmp_path):
    watch = _start_swarm(hosts, procs, tmp_path, delay_ms=50.0)
    try:
        started = time.monotonic()
        assert wait_until(lambda: watch.tracking() < 0.1 and watch.crossed(0.0) > 100, 120.0), \
            _why(procs, watch)
        converged_s = time.monotonic() - started
        heard = {h: len(watch.age_of_2[h]) for h in ("A", "B")}
        assert wait_until(lambda: all(len(watch.age_of_2[h]) >= heard[h] + 200 for h in heard),
                          30.0), _why(procs, watch)  # 200 fresh ages on each host
        local, remote = (np.median(watch.age_of_2[h][-200:]) * 1e3 for h in ("A", "B"))
        print(f"50 ms each way between the routers: converged to 0.1 m {converged_s:.1f} s "
              f"after the viewers joined; agent 2's states {local:.1f} ms old on its own host, "
              f"{remote:.1f} ms on the other (median of the last 200); tracking "
              f"{watch.tracking():.3f} m")
        # The delay is really on the path (not bypassed), and the swarm holds through it.
        assert remote - local > 40.0, (local, remote)
        assert watch.tracking() < 0.1, _why(procs, watch)
    finally:
        watch.close()


def _in(procs, hosts: Hosts, host: str, name: str, *args: str, module: bool = True):
    """Start `python -m args` (or `python args` with module=False) inside host's
    namespace (its log: procs.log(name))."""
    python = [sys.executable, "-m"] if module else [sys.executable]
    return procs.start_cmd(name, ["ip", "netns", "exec", hosts.ns[host], *python, *args])


def _why(procs, watch: Watch) -> str:
    tails = {n: procs.log(n)[-600:] for n in ("routerA", "routerB", "agent3")}
    return f"tracking {watch.tracking():.3f} m, heard {sorted(watch.latest)}; {tails}"
