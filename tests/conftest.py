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

# The fast tier (`make test-fast`, `pytest -m fast`): the unit tests of the model core, the ground laws, the
# configs and the package layout; no test here compiles a whole-body rollout of more than a few steps.
FAST_MODULES = {
    "test_architecture", "test_delay", "test_dynamics", "test_experiments", "test_ground", "test_metabolic",
    "test_muscle",
    "test_params", "test_reference", "test_spinal", "test_supraspinal", "test_terrain",
}  # fmt: skip
SLOW_TESTS = {  # the few tests of those modules that roll out several worlds for a second or more
    "test_ground.py::test_worlds_with_different_terrains_match_each_alone",
    "test_ground.py::test_hip_load_sensor_sees_the_paper_ground",
    "test_terrain.py::test_worlds_with_different_terrains_one_call",
    "test_terrain.py::test_world_fn_equals_solo_run",
}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark the fast tier (see FAST_MODULES)."""
    for item in items:
        module = item.path.stem
        name = f"{item.path.name}::{item.originalname}"
        if module in FAST_MODULES and name not in SLOW_TESTS:
            item.add_marker(pytest.mark.fast)


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def body3d():
    """The 3-D body on MuJoCo contact: its tests step bare ``mjx.step`` and compare with C MuJoCo, which
    need MuJoCo's contacts (the paper ground's forces come from the rollout step, tests/test_ground.py)."""
    from reflexjax.body import SolverSettings, load_body

    return load_body("3d", SolverSettings(contact="mujoco"))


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
