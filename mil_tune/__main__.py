"""`python -m mil_tune COMMAND ARGS`: the `mil-tune` command (mil_tune.cli) for an environment without its script."""

from mil_tune.cli import console

if __name__ == "__main__":
    console()
