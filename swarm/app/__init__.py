"""The application layer: the process shell, the launcher and what a run leaves behind.

``shell`` (one shell for every process: options from the config models,
logging, signals, exit codes), ``processes`` (child processes and readiness),
``launcher`` (`swarm launch`), ``router`` (`swarm router`), ``scenarios``
(built-in and TOML scenarios), ``rundir`` / ``figures`` / ``report`` (the run
directory, its PNG figures and the printed summary).
"""
