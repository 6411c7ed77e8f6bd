"""python -m fdp_lite: see fdp_lite.cli."""
import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
