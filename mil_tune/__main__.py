"""`python -m mil_tune COMMAND ARGS`: the `mil-tune` command (mil_tune.cli) for an environment without its script."""

import sys

from mil_tune.cli import main

if __name__ == "__main__":
    sys.exit(main())
