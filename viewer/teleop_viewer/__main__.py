"""``python -m teleop_viewer``: the same flags and behaviour as ``teleop viewer``."""

import sys

from teleop_viewer.main import main

if __name__ == "__main__":
    sys.exit(main())
