"""The distributed runtime's pure parts: one agent's logic, the shared clock, loop statistics.

``agent_logic`` (one agent's decision, planning and control with N = 1, fed
plain values by the agent process), ``clock`` (the launch's shared sim clock),
``loopstats`` (bounded statistics of loop lateness).
"""
