"""reflexjax: GPU-batched optimisation of the Song & Geyer (2015) reflex-based neuromuscular model."""

import contextlib as _contextlib
import io as _io

__version__ = "0.1.0"

# MJX prints "Failed to import warp" to stdout on import; swallow it so that machine-readable output
# (``--json``) stays clean. Anything else MJX prints at import time is forwarded to stderr.
_buf = _io.StringIO()
with _contextlib.redirect_stdout(_buf):
    try:
        from mujoco import mjx as _mjx  # noqa: F401
    except ImportError:  # reported properly where MJX is first used
        pass
_rest = "".join(ln + "\n" for ln in _buf.getvalue().splitlines() if "warp" not in ln)
if _rest:
    import sys as _sys

    _sys.stderr.write(_rest)
