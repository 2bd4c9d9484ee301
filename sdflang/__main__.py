"""`python -m sdflang ARGS...`: the same command line as `sdfc ARGS...`."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
