"""Shared, session-scoped compiled objects: every JIT compile costs seconds on a CI CPU."""

from __future__ import annotations

import os
import sys
from pathlib import Path

# Persist XLA compilations across the test session and its CLI subprocesses.
_CACHE = Path(os.environ.get("REFLEXJAX_TEST_CACHE", Path(__file__).resolve().parent.parent / ".pytest_cache" / "jax"))
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_CACHE))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import pytest  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def body3d():
    from reflexjax.body import load_body

    return load_body("3d")


@pytest.fixture(scope="session")
def smoke_cfg():
    from reflexjax.config import load_config

    return load_config(ROOT / "experiments" / "smoke" / "smoke.toml")


@pytest.fixture(scope="session")
def smoke_rollout(smoke_cfg):
    """The smoke config's rollout (1 s) with its batched function compiled once."""
    from reflexjax.evaluate import build_rollout

    ro = build_rollout(smoke_cfg)
    return ro, ro.make_batch_fn()


def call_cli(*args: str):
    """Run ``reflexjax.cli.main(ARGS)`` in this process: no interpreter start and no re-import (≈ 5 s saved per
    call on a CI CPU); for one-line error paths and light commands. Returns (returncode, stdout, stderr) as a
    CompletedProcess. Process-level behaviour (pure JSON on stdout, exit status) stays with ``run_cli``."""
    import contextlib
    import io
    import subprocess

    from reflexjax.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(list(args))
        except SystemExit as e:  # argparse usage errors
            rc = e.code if isinstance(e.code, int) else 2
    return subprocess.CompletedProcess(list(args), rc, out.getvalue(), err.getvalue())


def run_cli(*args: str, timeout: int = 900):
    """Run ``python -m reflexjax.cli ARGS`` in a subprocess; returns CompletedProcess."""
    import subprocess

    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run(
        [sys.executable, "-m", "reflexjax.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=str(ROOT),
    )
