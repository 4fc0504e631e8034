"""Output of the studies: checked output folders, CSV files, figures, numbers printed beside the paper's."""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from reflexjax.runfolder import ensure_dir

__all__ = ["output_dir", "pyplot", "save_figure", "write_csv", "paper_value"]


def output_dir(path: str | Path) -> Path:
    """Create a study's output folder (and parents) and check that it can be written (one-line UserError)."""
    return ensure_dir(path)


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the non-interactive Agg backend (figures are only saved)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: Path, dpi: int = 110) -> None:
    """Write ``fig`` to ``path`` and close it."""
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    """A CSV file (the ``csv`` module's default dialect): ``header``, then one line per row."""
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)


def paper_value(v: float | None, spec: str = ".0f") -> str:
    """A number of ours or the paper's for a printed table; "–" where there is none (None, NaN)."""
    return "–" if v is None or not math.isfinite(v) else format(v, spec)
