"""PX4 SITL in the loop: real PX4 (SIH) processes flown by the swarm's own agent.

Needs a PX4 SITL build (bin/px4 and etc/, e.g. PX4's ``px4_sitl_sih`` target) named by
the environment variable PX4_SITL_DIR; each test skips, saying so, without one. The
instances are the first free ones from PX4_SITL_INSTANCE (default 0): an instance whose
ports are taken (a PX4 of that number running) is passed over.

- one agent process flies one PX4 instance through a whole flight: from the ground to
  the scenario's altitude, a velocity leg in OFFBOARD at that altitude, a landing and
  PX4's own disarm, all read from PX4's telemetry on its GCS link (a second MAVLink
  connection, 18570 + N) and its console;
- `swarm launch plume-consensus+ --vehicles px4`: four agents on four instances come
  within the success radius of the source together, end near it, and every vehicle
  ends landed and disarmed (about 4 min at real time).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from conftest import wait_until
from pymavlink import mavutil

from swarm.app import px4_sitl
from swarm.app.scenarios import load_scenario, scenario_to_toml
from swarm.core.geodesy import Geodetic

pytestmark = [pytest.mark.integration, pytest.mark.system]

ALTITUDE_M = 5.0  # the scenarios' [vehicle] altitude_m


def _build() -> Path:
    where = os.environ.get(px4_sitl.ENV_VAR)
    if not where:
        pytest.skip(f"no PX4 SITL build: set {px4_sitl.ENV_VAR} to a directory holding "
                    "bin/px4 and etc/ (PX4's px4_sitl_sih build)")
    return px4_sitl.check_build(Path(where))


def _free_instances(count: int) -> int:
    """The first instance N >= $PX4_SITL_INSTANCE such that N .. N + count - 1 are free."""
    first = int(os.environ.get("PX4_SITL_INSTANCE", "0"))
    for n in range(first, px4_sitl.MAX_INSTANCES - count + 1):
        probe = [px4_sitl.Px4Instance(k + 1, n + k, Geodetic(0, 0, 0), Path()) for k in
                 range(count)]
        if not px4_sitl.busy_ports(probe):
            return n
    pytest.skip(f"no {count} free PX4 SITL instances from {first} on")


@pytest.fixture(scope="module")
def runnable(tmp_path_factory) -> Path:
    return px4_sitl.runnable_copy(_build(), tmp_path_factory.mktemp("px4-cache"))


@dataclass
class GcsWatch:
    """PX4's own account of its flight, read on its GCS link: (wall s, value) samples."""

    modes: list[tuple[float, str, bool]] = field(default_factory=list)  # mode, armed
    landed: list[tuple[float, int]] = field(default_factory=list)
    # LOCAL_POSITION_NED north, east, down, m (GLOBAL_POSITION_INT's relative altitude
    # jumps by up to a metre between samples in SIH: GPS noise)
    local: list[tuple[float, float, float, float]] = field(default_factory=list)

    def altitudes(self) -> list[tuple[float, float]]:
        """(wall s, m above the ground PX4 stood on before it armed)."""
        armed_at = next(t for t, _, armed in self.modes if armed)
        # the last 2 s before it armed: its first samples predate the estimator's height
        ground = [d for t, _, _, d in self.local if armed_at - 2.0 < t < armed_at]
        assert ground, "no LOCAL_POSITION_NED from PX4 in the 2 s before it armed"
        z0 = sorted(ground)[len(ground) // 2]
        return [(t, z0 - d) for t, _, _, d in self.local]

    def mode_at(self, t: float) -> tuple[str, bool] | None:
        last = None
        for at, mode, armed in self.modes:
            if at > t:
                break
            last = (mode, armed)
        return last


def _watch_gcs(port: int, sysid: int, watch: GcsWatch, stop: threading.Event) -> None:
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250,
                                      source_component=190)
    last_hb = 0.0
    try:
        while not stop.is_set():
            now = time.monotonic()
            if now - last_hb >= 1.0:  # PX4 answers a link that speaks to it
                conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                        mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                last_hb = now
            msg = conn.recv_match(blocking=True, timeout=0.2)
            if msg is None or msg.get_srcSystem() != sysid:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                watch.modes.append((now, mavutil.interpret_px4_mode(
                    msg.base_mode, msg.custom_mode), armed))
            elif kind == "EXTENDED_SYS_STATE":
                watch.landed.append((now, msg.landed_state))
            elif kind == "LOCAL_POSITION_NED":
                watch.local.append((now, msg.x, msg.y, msg.z))
    finally:
        conn.close()


def _start_px4(procs, runnable: Path, inst: px4_sitl.Px4Instance):
    px4_sitl.fresh_workdirs([inst])
    env = [f"{k}={v}" for k, v in inst.env().items()]
    return procs.start_cmd(inst.name, ["env", *env, str(runnable / "bin" / "px4"),
                                       *inst.args(runnable)])


def test_one_agent_flies_one_px4_from_the_ground_through_offboard_to_its_disarm(
        procs, runnable, tmp_path):
    n = _free_instances(1)
    # One agent flying to the reference (fixed mode) from its start, 42 m away: a
    # velocity leg as long as the mission, 15 s after the take-off.
    sc = load_scenario("paper-consensus", agents=1, duration_s=15.0)
    scenario = tmp_path / "one.toml"
    scenario.write_text(scenario_to_toml(sc))
    inst = px4_sitl.plan_instances(sc, n, tmp_path / "px4")[0]
    watch, stop = GcsWatch(), threading.Event()
    reader = threading.Thread(target=_watch_gcs, args=(inst.gcs_port, 1, watch, stop),
                              daemon=True)
    started = time.monotonic()
    px4 = _start_px4(procs, runnable, inst)
    reader.start()
    try:
        # t = 0 once PX4 has booted and the agent has taken off (about 20 s).
        epoch = time.time() + 30.0
        agent = procs.start_cmd("agent", [
            sys.executable, "-m", "swarm", "agent", "--id", "1", "--scenario", str(scenario),
            "--mavlink-listen", f"127.0.0.1:{inst.offboard_port}",
            "--vehicle", f"127.0.0.1:{inst.vehicle_port}", "--epoch", repr(epoch),
            "--time-scale", "1.0", "--duration", repr(sc.duration_s),
            "--stats-file", str(tmp_path / "agent1.json")])
        assert wait_until(lambda: agent.poll() is not None, 150.0), procs.log("agent")[-3000:]
        assert agent.returncode == 0, procs.log("agent")[-3000:]
        # PX4 itself: still running, and its telemetry since the agent's exit says
        # disarmed, on the ground.
        assert px4.poll() is None, procs.log(inst.name)[-2000:]
        ended = time.monotonic()
        assert wait_until(lambda: watch.modes and watch.modes[-1][0] > ended
                          and watch.landed and watch.landed[-1][0] > ended
                          and watch.local and watch.local[-1][0] > ended, 5.0)
    finally:
        stop.set()
        reader.join(5.0)
    log = procs.log(inst.name)
    assert "Takeoff detected" in log and "Landing detected" in log, log[-3000:]
    assert "Disarmed by landing" in log, log[-3000:]
    assert watch.landed[-1][1] == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND
    assert watch.modes[-1][2] is False  # disarmed
    altitudes = watch.altitudes()
    # On the ground says PX4 (landed state, above); its estimate of the height, from
    # SIH's simulated GPS and baro, drifts by up to about a metre over a flight
    # (measured -0.9 m against the ground it armed on).
    assert abs(altitudes[-1][1]) < 1.5, altitudes[-1]
    # The climb reached the altitude; PX4 holds its take-off target AMSL, which read up
    # to 0.9 m over in its local frame.
    top = max(alt for _, alt in altitudes)
    assert ALTITUDE_M - 0.6 < top < ALTITUDE_M + 1.5, top
    # OFFBOARD: the velocity leg flown at the held altitude.
    offboard = [t for t, mode, armed in watch.modes if mode == "OFFBOARD" and armed]
    assert offboard, f"never armed in OFFBOARD: {sorted({m for _, m, _ in watch.modes})}"
    leg = [(t, x, y) for t, x, y, _ in watch.local if offboard[0] + 2.0 <= t <= offboard[-1]]
    moved = ((leg[-1][1] - leg[0][1]) ** 2 + (leg[-1][2] - leg[0][2]) ** 2) ** 0.5
    assert moved > 10.0, f"the leg moved {moved:.1f} m in {leg[-1][0] - leg[0][0]:.1f} s"
    held = [alt for t, alt in altitudes if offboard[0] + 2.0 <= t <= offboard[-1]]
    mean = sum(held) / len(held)
    # Held on average (the agent holds it above the ground it armed on, not above the home
    # PX4 sent at boot, 0.42 m off); PX4's estimate of its own height (SIH's simulated GPS and baro)
    # corrected itself by up to 1.2 m in a few seconds mid-leg in two runs of nine, and
    # its controller followed.
    assert abs(mean - ALTITUDE_M) < 0.3, (mean, min(held), max(held))
    assert max(abs(a - ALTITUDE_M) for a in held) < 1.5, (min(held), max(held))
    stats = json.loads((tmp_path / "agent1.json").read_text())
    assert stats.get("landed_and_disarmed") is True, stats
    print(f"\nPX4 SITL one flight: {time.monotonic() - started:.0f} s wall; leg "
          f"{moved:.1f} m at {min(held):.2f}..{max(held):.2f} m (mean {mean:.2f}); top "
          f"{top:.2f} m")


@pytest.mark.timeout(480)
def test_a_launch_of_four_agents_on_px4_reaches_the_source_and_lands_every_vehicle(tmp_path):
    build = _build()
    n = _free_instances(4)
    out = tmp_path / "run"
    run = subprocess.run(
        # 100 s of the scenario's 180: the swarm reaches the source in the first 60 s.
        [sys.executable, "-m", "swarm", "launch", "plume-consensus+", "--vehicles", "px4",
         "--px4", str(build), "--px4-instance", str(n), "--duration", "100",
         "--out", str(out)],
        capture_output=True, text=True, timeout=450,
        env={**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")})
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["time_scale"] == 1.0 and summary["dead_at_end"] == []
    assert set(summary["exit_codes"]) >= {f"px4-{k}" for k in range(1, 5)}
    assert set(summary["exit_codes"].values()) == {0}, summary["exit_codes"]
    # Every agent came within the success radius of the source (together), and ended
    # near it: PX4 tracks the velocities with its own lag and limits, so the swarm
    # flies about the source within about a metre of the simulated vehicles' spread.
    radius = summary["success_radius_m"]
    assert summary["first_time_all_within_radius_s"] is not None, summary
    assert max(summary["final_distance_to_source_m"]) < 2 * radius, summary
    assert set(summary["vehicles_landed_and_disarmed"].values()) == {True}, summary
    for k in range(1, 5):
        console = (out / "logs" / f"px4-{k}.log").read_text(errors="replace")
        assert "Disarmed by landing" in console, console[-2000:]
    print(f"\nPX4 SITL launch: {summary['wall_s']:.0f} s wall; all within {radius:g} m at "
          f"{summary['first_time_all_within_radius_s']} s; final distances "
          f"{[round(d, 2) for d in summary['final_distance_to_source_m']]} m; located "
          f"{summary['located']}")
