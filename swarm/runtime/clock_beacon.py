"""The launcher's clock beacon: its sim time on ``{swarm}/launcher/command``, twice a second.

Every member compares the beacon's stamp with its own clock (``Transport.watch_clock``,
``swarm.net.clock_skew``), so a member on a host whose clock is off says so within
a second or two of its start, before any state flies (states are the other
evidence, once the agents fly). A shell module: it runs a thread.
"""

from __future__ import annotations

import logging
import threading

from swarm.net.messages import LauncherCommand
from swarm.runtime.clock import SimClock

log = logging.getLogger("swarm.launcher")

BEACON_PERIOD_S = 0.5  # wall s between beacons: a skewed member knows within ~2 s


class ClockBeacon:
    """Puts LauncherCommand("clock") with clock's sim time on transport every period_s
    wall s from a thread of its own, from ``start`` until ``stop``; a failed put is
    logged once and the beacon goes on."""

    def __init__(self, transport, clock: SimClock, period_s: float = BEACON_PERIOD_S) -> None:
        self.transport = transport
        self.clock = clock
        self.period_s = period_s
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="clock-beacon", daemon=True)
        self._warned = False

    def start(self) -> ClockBeacon:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0 * self.period_s)

    def _run(self) -> None:
        key = self.transport.keys.command()
        while not self._stop.is_set():
            beacon = LauncherCommand(sender=0, seq=self.sent, stamp=self.clock.now(),
                                     command="clock", epoch=self.clock.epoch,
                                     time_scale=self.clock.time_scale)
            try:
                self.transport.put(key, beacon)
                self.sent += 1
            except Exception as err:  # noqa: BLE001 (a closing session: the end is near)
                if not self._warned:
                    log.warning("clock beacon not sent: %s", err)
                    self._warned = True
            self._stop.wait(self.period_s)


__all__ = ["BEACON_PERIOD_S", "ClockBeacon"]
