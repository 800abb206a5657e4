"""The ``spc`` command and ``python -m spc_cli``.

The signal handlers are installed here, before the package's heavy imports (numba, scipy), so that Ctrl-C
or SIGTERM at any moment, start-up included, ends in the one ``spc: interrupted`` line.
"""

from __future__ import annotations

import os
import signal
import sys

from .errors import Interrupted, on_signal

__all__ = ["main", "READY_VARIABLE", "READY_LINE"]

#: set (to anything non-empty) in the environment, ``main`` writes :data:`READY_LINE` to stderr once its signal
#: handlers are installed, so a test can interrupt at a known point after the interpreter has started
READY_VARIABLE = "SPC_ANNOUNCE_READY"
READY_LINE = "[spc ready: signal handlers installed]"


def _ignore_interrupted(unraisable) -> None:
    """A signal raised inside a C callback (numba's compiler) cannot propagate; it stays pending instead."""
    if not isinstance(unraisable.exc_value, Interrupted):
        sys.__unraisablehook__(unraisable)


def main() -> None:
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    sys.unraisablehook = _ignore_interrupted
    if os.environ.get(READY_VARIABLE):  # tests: a signal sent after this line cannot race the interpreter's start-up
        print(READY_LINE, file=sys.stderr, flush=True)
    try:
        from .cli import main as cli_main
    except Interrupted as exc:
        print("spc: interrupted", file=sys.stderr)
        sys.exit(exc.exit_code)
    cli_main()


if __name__ == "__main__":
    main()
