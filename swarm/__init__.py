"""odor-swarm: cooperative odor-source localization (Sinha et al.), a reference implementation.

The folder tree is the architecture, read from the bottom up; a package may
import only those below it (import-linter contracts in pyproject.toml, run by
the test suite):

    swarm.cli                  the `swarm` command (top)
    swarm.bench                benchmarks: core, search, system
    swarm.app                  launcher, run directory, figures, scenarios, the process shell
    swarm.sim | swarm.runtime  the batch simulator | the agent process's pure logic and clock
    swarm.net | swarm.mavlink | swarm.policy
                               Zenoh edge | MAVLink edge | search methods (independent)
    swarm.core                 pure math and config: graph, controller, decision,
                               planning, dynamics, plume, metrics, errors

Nothing here imports the applications built on it (agents/, plume_server/).
"""

from importlib import metadata

try:
    __version__ = metadata.version("odor-swarm")
except metadata.PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"
