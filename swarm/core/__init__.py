"""The pure core: the paper's mathematics and the scenario models (the bottom layer).

No zenoh, pymavlink, socket, clock, thread, process or file: every function
takes plain values (numpy arrays with shapes and units in its docstring) and
returns new ones. ``graph`` (A, B, L, H = L + B), ``controller`` (sliding-mode
consensus and formation, eq:usm), ``agent_law`` (one agent's law per tick in
Python floats), ``decision`` (x_l, x_g, q_i, psi_i, PSO),
``planning`` (surge / cast / search), ``dynamics`` (the paper's vehicle
model), ``plume`` (filament plume, wind, sensors), ``metrics`` (run
summaries), ``loopstats`` (bounded statistics: count, mean, max, percentiles in
constant memory), ``config`` (frozen pydantic scenario models), ``errors`` (the
exception tree of the whole package).
"""
