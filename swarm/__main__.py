"""`python -m swarm ...` is the `swarm` command (how launched child processes run)."""

import sys

from swarm.cli import main

sys.exit(main())
