"""Every shipped behaviour config and sweep in ``experiments/`` loads and validates (no compile, no rollout)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from reflexjax.config import load_config
from reflexjax.errors import UserError
from reflexjax.sweep import load_sweep

ROOT = Path(__file__).resolve().parent.parent
_ALL = sorted((ROOT / "experiments").glob("*.toml"))
SWEEPS = [p for p in _ALL if "runs" in tomllib.loads(p.read_text())]
CONFIGS = [p for p in _ALL if p not in SWEEPS]


def _loads_or_waits_for_a_stage(load, path: Path):
    """Load ``path``; a later stage of a chain (its init_params is an earlier stage's output under the git-ignored
    runs/) may instead fail with the one-line missing-file error, and only while that output is absent."""
    try:
        return load(path)
    except UserError as e:
        msg = str(e)
        assert "init_params file not found" in msg and "/runs/" in msg, msg
        missing = Path(msg.split("file not found: ", 1)[1])
        assert not missing.exists()
        pytest.skip(f"waits for an earlier stage's output: {missing.relative_to(ROOT.resolve())}")


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_config_loads(path: Path) -> None:
    cfg = _loads_or_waits_for_a_stage(load_config, path)
    assert cfg.evaluation.duration > 0 and cfg.optimizer.population >= 2


@pytest.mark.parametrize("path", SWEEPS, ids=[p.stem for p in SWEEPS])
def test_sweep_loads(path: Path) -> None:
    runs, _ = _loads_or_waits_for_a_stage(load_sweep, path)  # also checks that the runs share one compiled rollout
    assert runs and len({r.name for r in runs}) == len(runs)


def test_rough_curriculum_matches_the_survival_track() -> None:
    """The curriculum stages train on the robustness test's track (flat to 10 m, 20 m rough, 30 s), not its seeds."""
    for h in ("02", "04", "06"):
        t = load_config(ROOT / "experiments" / f"rough_c{h}.toml").terrain
        assert (t.kind, t.start, t.rough_length, t.rough_height) == ("rough", 10.0, 20.0, int(h) / 100)
        assert t.seed >= 20  # the survival test uses seeds 0..19 by default
