"""``python -m teleop_operator``: the same as ``teleop operator``."""

import sys

from teleop_operator.main import main

if __name__ == "__main__":
    sys.exit(main())
