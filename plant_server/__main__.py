"""``python -m plant_server``: the same entry point as ``teleop plant``."""

import sys

from plant_server.main import main

if __name__ == "__main__":
    sys.exit(main())
