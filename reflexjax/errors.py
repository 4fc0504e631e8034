"""User-facing errors: one clear line and exit code 2, never a traceback."""

from __future__ import annotations

from pathlib import Path


class UserError(Exception):
    """An error the user can cause (bad config, bad parameter file, missing file ...).

    The CLI prints ``str(err)`` on one line to stderr and exits with code 2.
    """

    exit_code = 2


def output_folder(path: str | Path) -> Path:
    """Create ``path`` (and parents) for a command's outputs and check that it can be written; a failure
    (a file there, read-only, full, name too long) is a one-line :class:`UserError`."""
    from reflexjax.runfolder import ensure_dir

    return ensure_dir(path)
