"""The MAVLink edge: PX4 conventions, the codec, the vehicle link and the simulated vehicle.

``px4`` (modes from pymavlink's tables, setpoint masks, SITL ports), ``codec``
(MAVLink 2 packing, signing, one-datagram parsing), ``keys`` (signing key files
and the replay-protection state kept across restarts), ``link`` (the agent's
``VehicleLink`` interface and ``MavlinkVehicleLink`` over UDP), ``fake``
(``InMemoryVehicleLink``: the same link code on an in-process vehicle),
``vehicle`` (the PX4-like state machine and physics), ``fleet`` (the real-time loop
that puts a process's vehicles on their UDP ports, for ``agents/vehicle.py``).
"""
