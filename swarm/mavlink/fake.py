"""The in-memory vehicle link: a test fake that flies the simulated vehicle in-process.

The same link code as ``MavlinkVehicleLink`` (``swarm.mavlink.link._LinkBase``),
its bytes delivered to and from a ``swarm.mavlink.vehicle.VehicleEndpoint``
without a socket or a clock of its own.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from swarm.core.errors import LinkError
from swarm.mavlink.link import _LinkBase
from swarm.mavlink.vehicle import VehicleConfig, VehicleEndpoint


class InMemoryVehicleLink(_LinkBase):
    """The same link code wired to an in-process simulated vehicle (a test fake).

    The vehicle is ``swarm.mavlink.vehicle.VehicleEndpoint``: the UDP
    vehicle's state machine and dynamics, fed the very bytes the link packs. Sim
    time starts at t0 and advances only through step(dt) / advance_to(t) or while a
    call waits (a wait of 1 s is 1 s of sim time). The vehicle boots on the ground at
    `start` (world frame), ready to arm after ready_after_s (default 0 here, so a test
    need not wait out PX4's estimator; pass 4.0 for the real vehicle's). `vehicle_model` exposes the
    simulated truth for assertions. Not thread-safe beyond the base's locking:
    drive it from one thread.
    """

    def __init__(
        self,
        agent_id: int = 1,
        *,
        start: tuple[float, float] = (0.0, 0.0),
        dynamics: Any = None,
        t0: float = 0.0,
        ready_after_s: float = 0.0,
        origin: tuple[float, float, float] | None = None,
        offboard_loss_timeout_s: float = 1.0,
        physics_hz: float = 200.0,
        position_hz: float = 50.0,
        hold_gain: float = 1.0,
        signing_key: bytes | None = None,
        command_timeout_s: float = 1.0,
        command_retries: int = 3,
        setpoint_hz: float = 20.0,
        heartbeat_timeout_s: float = 2.5,
    ) -> None:
        self._t = float(t0)
        super().__init__(
            agent_id,
            source_system=None,
            source_component=mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
            signing_key=signing_key,
            clock=lambda: self._t,
            command_timeout_s=command_timeout_s,
            command_retries=command_retries,
            setpoint_hz=setpoint_hz,
            heartbeat_timeout_s=heartbeat_timeout_s,
        )
        self._vehicle_options: dict[str, Any] = {
            "agent_id": self.agent_id,
            "start": tuple(start),
            "ready_after_s": ready_after_s,
            "offboard_loss_timeout_s": offboard_loss_timeout_s,
            "physics_hz": physics_hz,
            "hold_gain": hold_gain,
            "rates": {"local_position_hz": position_hz},
            "signing_key": None if signing_key is None else bytes(signing_key).hex(),
        }
        if dynamics is not None:
            self._vehicle_options["dynamics"] = dynamics
        if origin is not None:
            self._vehicle_options["origin"] = tuple(origin)
        self._endpoint: Any = None

    def open(self) -> InMemoryVehicleLink:
        if self._endpoint is None:
            config = VehicleConfig.model_validate(self._vehicle_options)
            self._endpoint = VehicleEndpoint(config, self._t)
            self._deliver(self._endpoint.tick(self._t))
        return self

    def close(self) -> None:
        self._endpoint = None

    @property
    def vehicle_model(self) -> Any:
        """The simulated vehicle's VehicleModel (ground truth for tests)."""
        if self._endpoint is None:
            raise LinkError(f"in-memory vehicle link {self.agent_id} is not open")
        return self._endpoint.model

    def now(self) -> float:
        """Sim time, s."""
        return self._t

    def step(self, dt: float) -> None:
        """Let dt sim seconds pass: vehicle physics, heartbeats and telemetry."""
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"step: dt must be finite and >= 0, got {dt!r}")
        self.advance_to(self._t + dt)

    def advance_to(self, t: float) -> None:
        if self._endpoint is None:
            raise LinkError(f"in-memory vehicle link {self.agent_id} is not open")
        if t > self._t:
            self._t = t
        self._deliver(self._endpoint.tick(self._t))

    def _deliver(self, packets: list[bytes]) -> None:
        for packet in packets:
            self._ingest(packet)

    def _transmit(self, packet: bytes) -> None:
        if self._endpoint is None:
            raise LinkError(f"in-memory vehicle link {self.agent_id} is not open")
        self._deliver(self._endpoint.receive(packet, self._t).replies)

    def _wait_until(
        self,
        predicate: Callable[[], bool],
        timeout: float,
        keepalive: Callable[[], None] | None = None,
    ) -> bool:
        deadline = self._t + timeout
        next_keepalive = self._t + self.setpoint_period_s
        while True:
            with self._cond:
                if predicate():
                    return True
            if self._t >= deadline - 1e-12:
                return False
            target = deadline if keepalive is None else min(deadline, next_keepalive)
            self.advance_to(min(target, self._t + self.setpoint_period_s))
            if keepalive is not None and self._t >= next_keepalive - 1e-12:
                next_keepalive += self.setpoint_period_s
                keepalive()



__all__ = ["InMemoryVehicleLink"]
