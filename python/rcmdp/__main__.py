"""``python -m rcmdp``: the same command line as the ``rcmdp`` script."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
