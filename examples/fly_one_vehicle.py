"""Fly one PX4-like vehicle through a whole flight with the project's vehicle link.

Waits until the vehicle is ready to arm (SYS_STATUS's pre-arm check) and has a home,
arms (from AUTO.LOITER, a mode PX4 arms in without a pilot), takes off to --altitude
(MAV_CMD_NAV_TAKEOFF), enters OFFBOARD (streaming setpoints first, as PX4 requires),
flies a velocity leg at that altitude while printing its position, then lands and waits
for the autopilot's own disarm. The link, ``swarm.mavlink.link.MavlinkVehicleLink``, is
the one every agent process flies with; it flies PX4 SITL the same way.

Run a vehicle yourself and fly it (PX4 SITL ports: it listens on 14580, this
script on 14540); ``--drift zero --disturbance zero`` turns off the paper's
drift f(x, t) and disturbance, so the leg is straight:

    swarm vehicle --id 1 --drift zero --disturbance zero &
    python3 examples/fly_one_vehicle.py --seconds 5 --vn 2 --ve 1

or let the script start that vehicle and stop it at the end:

    python3 examples/fly_one_vehicle.py --start-vehicle
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time

from swarm.core.errors import LinkError
from swarm.mavlink.link import MavlinkVehicleLink


def fly(link: MavlinkVehicleLink, vn: float, ve: float, seconds: float,
        altitude: float) -> None:
    hb = link.wait_heartbeat(timeout=15.0)
    print(f"heartbeat from vehicle {hb.system}: mode {hb.mode}, armed {hb.armed}", flush=True)
    if not link.wait_until(lambda: link.ready and link.home is not None, 30.0):
        raise LinkError(f"vehicle not ready to arm within 30 s (ready {link.ready})")
    home = link.home
    print(f"ready; home {home.lat:.6f}, {home.lon:.6f}, {home.alt:.1f} m AMSL", flush=True)
    if link.mode != "AUTO.LOITER":
        link.hold()  # PX4 arms in its AUTO modes without a pilot's sticks
    link.arm()
    link.takeoff(home.alt + altitude)  # AUTO.TAKEOFF, then it holds there (AUTO.LOITER)
    hold_down = home.down - altitude  # the altitude as a local z, m NED
    climbed = link.wait_until(lambda: link.mode == "AUTO.LOITER" and abs(
        link.latest_local_position().down - hold_down) < 0.5, 60.0)
    start = link.latest_local_position()
    print(f"took off: {home.down - start.down:.1f} m up, mode {link.mode}"
          + ("" if climbed else " (not at the altitude yet)"), flush=True)
    link.set_offboard(down=hold_down)  # 1 s of setpoints, then OFFBOARD
    print(f"mode {link.mode}; flying vn {vn} m/s, ve {ve} m/s for {seconds} s", flush=True)
    t0 = next_print = time.monotonic()
    while (now := time.monotonic()) - t0 < seconds:
        link.send_velocity(vn, ve, down=hold_down)  # > 2 Hz; the link's default is 20 Hz
        if now >= next_print:
            pos = link.latest_local_position()
            print(f"  t {now - t0:4.1f} s  north {pos.north:7.2f} m  east {pos.east:7.2f} m"
                  f"  altitude {home.down - pos.down:5.2f} m", flush=True)
            next_print += 0.5
        time.sleep(link.setpoint_period_s)
    end = link.latest_local_position()
    link.land()  # AUTO.LAND; PX4 disarms by itself once landed (COM_DISARM_LAND)
    print(f"landing, mode {link.mode}", flush=True)
    if not link.wait_until(lambda: not link.armed, 90.0):
        raise LinkError("vehicle still armed 90 s after the land command")
    print(f"landed and disarmed; the leg moved {end.north - start.north:.2f} m north, "
          f"{end.east - start.east:.2f} m east", flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--id", type=int, default=1, help="the vehicle's MAVLink system id")
    p.add_argument("--port-base", type=int, default=14540,
                   help="PX4 SITL offboard port of instance 0 (default 14540)")
    p.add_argument("--start-vehicle", action="store_true",
                   help="start `swarm vehicle` here (no drift, no disturbance) and stop it")
    p.add_argument("--seconds", type=float, default=5.0, help="length of the leg, s")
    p.add_argument("--vn", type=float, default=2.0, help="velocity north, m/s")
    p.add_argument("--ve", type=float, default=1.0, help="velocity east, m/s")
    p.add_argument("--altitude", type=float, default=5.0, help="take-off altitude, m")
    args = p.parse_args()

    vehicle = None
    if args.start_vehicle:
        vehicle = subprocess.Popen(
            [sys.executable, "-m", "swarm", "vehicle", "--id", str(args.id), "--port-base",
             str(args.port_base), "--drift", "zero", "--disturbance", "zero", "--gcs", "None"],
            start_new_session=True)
    try:
        with MavlinkVehicleLink(args.id, port_base=args.port_base) as link:
            fly(link, args.vn, args.ve, args.seconds, args.altitude)
    finally:
        if vehicle is not None:
            vehicle.send_signal(signal.SIGINT)  # the vehicle exits 0 on SIGINT
            print(f"vehicle exited {vehicle.wait(timeout=10)}", flush=True)


if __name__ == "__main__":
    try:
        main()
    except LinkError as err:  # no router, no heartbeat: one line, not a traceback
        sys.exit(f"fly_one_vehicle: {err}")
