"""What every command line shares: bad input is one line and exit 2; Ctrl-C says how to continue."""

from __future__ import annotations

import sys
from collections.abc import Callable

from mil_tune.errors import MilTuneError

RERUN = "rerun the same command to continue"


def guarded(body: Callable[[], int], on_interrupt: str = RERUN, interrupt_code: int = 130) -> int:
    """Run `body`; a MilTuneError is one line on stderr and exit 2, Ctrl-C a hint and `interrupt_code`."""
    try:
        return body()
    except MilTuneError as e:
        print(f"mil_tune: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if on_interrupt:
            print(f"mil_tune: interrupted; {on_interrupt}", file=sys.stderr)
        return interrupt_code
