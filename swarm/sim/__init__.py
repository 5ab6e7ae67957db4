"""The batch simulator: every agent, vehicle and the plume in one process, one run loop.

``simulator.simulate(scenario, policy)`` flies any ``swarm.policy`` method on
the same plume, sensors, dynamics and timing; deterministic for a seed.
``plume_engine.PlumeEngine`` is the same plume and wind (the simulator's step,
plume grid and random streams) stepped to a sim time it is told, for the plume
server's real-time loop.
"""
