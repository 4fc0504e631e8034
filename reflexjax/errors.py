"""User-facing errors: one clear line and exit code 2, never a traceback."""

from __future__ import annotations


class UserError(Exception):
    """An error the user can cause (bad config, bad parameter file, missing file ...).

    The CLI prints ``str(err)`` on one line to stderr and exits with code 2.
    """

    exit_code = 2
