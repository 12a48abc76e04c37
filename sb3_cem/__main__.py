"""``python -m sb3_cem``: the same as the ``sb3-cem`` command."""

import sys

from sb3_cem.cli import main

if __name__ == "__main__":
    sys.exit(main())
