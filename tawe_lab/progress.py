"""Progress display for long commands: a rich progress bar with ETA on stderr when it is a
terminal, nothing otherwise (so JSON on stdout stays clean and CI logs stay short)."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

__all__ = ["progress_bar"]


@contextmanager
def progress_bar(
    description: str, total: float, *, enabled: bool | None = None, count: bool = False
) -> Iterator[Callable[[float, float], None]]:
    """Yield ``update(done, total)``; renders only on an interactive stderr. ``count`` shows
    "done/total" (whole items: a study's cases) beside the percentage."""
    show = sys.stderr.isatty() if enabled is None else enabled
    if not show:
        yield lambda done, tot: None
        return
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>5.1f}%"),
        *([MofNCompleteColumn()] if count else []),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        transient=True,
        console=Console(stderr=True),
        redirect_stdout=False,
        redirect_stderr=False,
    ) as prog:
        task = prog.add_task(description, total=total)

        def update(done: float, tot: float) -> None:
            prog.update(task, completed=done, total=tot)

        yield update
