"""``python -m plume_server``: the plume server's CLI (same as ``swarm plume-server``)."""

from __future__ import annotations

import sys

from plume_server.server import main

if __name__ == "__main__":
    sys.exit(main(prog="python -m plume_server"))
