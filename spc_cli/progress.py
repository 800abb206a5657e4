"""Progress for long loops: a rich bar on a terminal; nothing off a terminal or with --quiet.

Everything goes to stderr, so stdout stays clean for data (``spc show``).
"""

from __future__ import annotations

import sys
from typing import Any

__all__ = ["Progress"]


class Progress:
    """Report ``k`` of ``total`` steps of one labelled task.

    On a terminal: a transient rich progress bar. Not on a terminal (CI, pipes, log files): nothing,
    since each stage prints one summary line per method there. Quiet: nothing.

    Parameters
    ----------
    label : what is running (e.g. ``refine f-spc``); total : number of steps; quiet : silence.
    """

    def __init__(self, label: str, total: int, quiet: bool = False):
        self.label, self.total, self.quiet = label, max(int(total), 1), quiet
        self._bar: Any = None  # a rich Progress while shown

    def __enter__(self) -> Progress:
        if not self.quiet and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                console=Console(stderr=True),
                transient=True,
            )
            self._bar.start()
            self._task = self._bar.add_task(self.label, total=self.total)
        return self

    def update(self, done: int) -> None:
        """``done`` steps of ``total`` are finished."""
        if self._bar is not None:
            self._bar.update(self._task, completed=done)

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.stop()
