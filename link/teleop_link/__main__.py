"""``python -m teleop_link``: the same as ``teleop link``."""

import sys

from teleop_link.main import main

if __name__ == "__main__":
    sys.exit(main())
