"""Progress of a long command's stages on stderr: a spinner with elapsed time on a terminal, plain lines otherwise."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Iterator


class Status:
    """A spinner with elapsed time per stage on a terminal (stderr), plain lines otherwise."""

    def __init__(self, enabled: bool | None = None, quiet: bool = False):
        self.tty = sys.stderr.isatty() if enabled is None else enabled
        self.quiet = quiet

    @contextlib.contextmanager
    def stage(self, text: str) -> Iterator[None]:
        t0 = time.perf_counter()
        if self.quiet:
            yield
            return
        if self.tty:
            from rich.console import Console
            from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

            con = Console(stderr=True)
            with Progress(
                SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(), console=con, transient=True
            ) as prog:
                prog.add_task(text, total=None)
                yield
            con.print(f"[green]✓[/] {text} [dim]({time.perf_counter() - t0:.1f} s)[/]")
        else:
            print(f"{text} ...", file=sys.stderr, flush=True)
            yield
            print(f"  done in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
