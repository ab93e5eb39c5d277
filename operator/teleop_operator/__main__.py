"""``python -m teleop_operator``: the same as ``teleop operator``."""

import sys

from teleop.cli import main

if __name__ == "__main__":
    sys.exit(main(["operator", *sys.argv[1:]]))
