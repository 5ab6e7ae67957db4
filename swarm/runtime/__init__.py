"""The distributed runtime: the real-time loops of the processes, and their pure parts.

``agent_loop`` (``AgentLoop``: one agent's start-up, control ticks and finish, over a
transport, a vehicle link and a clock it is given), ``agent_config`` (the agent
process's options), ``agent_logic`` (one agent's decision, planning and control
with N = 1, fed plain values by the loop), ``plume_loop`` (the plume server's loop),
``clock`` (the launch's shared sim clock); bounded statistics of loop lateness are
``swarm.core.loopstats``.
"""
