"""Entry point of ``python -m sb3_symvd.experiments``."""

import sys

from sb3_symvd.experiments.cli import main

if __name__ == "__main__":
    sys.exit(main())
