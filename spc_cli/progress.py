"""Progress for long loops: a rich bar on a terminal, plain log lines otherwise, nothing with --quiet.

Everything goes to stderr, so stdout stays clean for data (``spc show``).
"""

from __future__ import annotations

import sys
from collections.abc import Callable

__all__ = ["Progress"]


class Progress:
    """Report ``k`` of ``total`` steps of one labelled task.

    On a terminal: a transient rich progress bar. Not on a terminal (CI, pipes): one log line
    at every fifth of the way. Quiet: nothing.

    Parameters
    ----------
    label : what is running (e.g. ``refine f-spc``); total : number of steps;
    log : the plain-line logger (used when stderr is not a terminal); quiet : silence.
    """

    def __init__(self, label: str, total: int, log: Callable[[str], None], quiet: bool = False):
        self.label, self.total, self.log, self.quiet = label, max(int(total), 1), log, quiet
        self._bar = None
        self._every = max(1, self.total // 5)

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
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.update(self._task, completed=done)
        elif done % self._every == 0 or done == self.total:
            self.log(f"{self.label}: {done}/{self.total}")

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.stop()
