"""User-facing errors: one clear line and exit code 2, never a traceback."""

from __future__ import annotations

from pathlib import Path


class UserError(Exception):
    """An error the user can cause (bad config, bad parameter file, missing file ...).

    The CLI prints ``str(err)`` on one line to stderr and exits with code 2.
    """

    exit_code = 2


def output_folder(path: str | Path) -> Path:
    """Create ``path`` (and parents) for a command's outputs; a failure is a one-line :class:`UserError`."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserError(f"{p}: cannot create the output folder ({err.strerror or err})") from None
    return p
