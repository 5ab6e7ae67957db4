"""The batch simulator: every agent, vehicle and the plume in one process, one run loop.

``simulator.simulate(scenario, policy)`` flies any ``swarm.policy`` method on
the same plume, sensors, dynamics and timing; deterministic for a seed.
"""
