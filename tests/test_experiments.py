"""Every shipped behaviour config and sweep under ``experiments/`` loads and validates (no compile, no rollout)."""

from __future__ import annotations

import tomllib
from pathlib import Path
from unittest import mock

import pytest

from reflexjax import config as cfgmod
from reflexjax.config import load_config
from reflexjax.errors import UserError
from reflexjax.sweep import load_sweep

ROOT = Path(__file__).resolve().parent.parent
EXP = ROOT / "experiments"
_ALL = sorted(p for p in EXP.rglob("*.toml") if "results" not in p.relative_to(EXP).parts)
SWEEPS = [p for p in _ALL if "runs" in tomllib.loads(p.read_text())]
CONFIGS = [p for p in _ALL if p not in SWEEPS]
_IDS = {p: str(p.relative_to(EXP).with_suffix("")) for p in _ALL}


def _load(load, path: Path):
    """Load ``path``. A later stage of a chain (its init_params is an earlier stage's output under the git-ignored
    runs/) fails with the one-line missing-file error only while that output is absent; it is then loaded again
    with every file counted as present, so that all its other checks still run."""
    try:
        return load(path)
    except UserError as e:
        msg = str(e)
        assert "file not found" in msg and "/runs/" in msg, msg
        assert not Path(msg.split("file not found: ", 1)[1]).exists()
    real = Path.is_file
    with mock.patch.object(cfgmod.Path, "is_file", lambda p: "runs" in p.parts or real(p)):
        return load(path)


def test_experiments_are_found() -> None:
    assert {p.parent.name for p in _ALL} >= {"shipped", "behaviours", "studies", "smoke"}
    assert len(CONFIGS) > 30 and len(SWEEPS) > 5


@pytest.mark.parametrize("path", CONFIGS, ids=[_IDS[p] for p in CONFIGS])
def test_config_loads(path: Path) -> None:
    cfg = _load(load_config, path)
    assert cfg.evaluation.duration > 0 and cfg.optimizer.population >= 2


@pytest.mark.parametrize("path", SWEEPS, ids=[_IDS[p] for p in SWEEPS])
def test_sweep_loads(path: Path) -> None:
    runs, _ = _load(load_sweep, path)  # also checks that the runs share one compiled rollout
    assert runs and len({r.name for r in runs}) == len(runs)


def test_rough_curriculum_matches_the_survival_track() -> None:
    """The curriculum stages train on the robustness test's track (flat to 10 m, 20 m rough, 30 s), not its seeds."""
    for h in ("01", "02", "04", "06"):
        t = load_config(EXP / "studies" / f"rough_c{h}.toml").terrain
        assert (t.kind, t.start, t.rough_length, t.rough_height) == ("rough", 10.0, 20.0, int(h) / 100)
        assert t.seed >= 20  # the survival test uses seeds 0..19 by default


def test_experiments_index_lists_every_config() -> None:
    index = (EXP / "README.md").read_text()
    missing = [_IDS[p] for p in _ALL if f"{_IDS[p]}.toml" not in index]
    assert not missing, f"experiments/README.md does not list {missing}"


def test_the_ground_of_configs_and_recorded_results() -> None:
    """The paper ground is the default; a result is evaluated on the ground it recorded, and a recording
    whose ``[body]`` has no ``contact`` key is a MuJoCo-contact run."""
    from reflexjax.body import SolverSettings

    assert cfgmod.Config().body.contact == "paper" and SolverSettings().contact == "paper"
    assert cfgmod.from_recorded({"body": {"variant": "3d"}}, "rec").body.contact == "mujoco"
    assert cfgmod.from_recorded({"body": {"contact": "paper"}}, "rec").body.contact == "paper"
    for result, ground in (
        ("walk_1p2", "mujoco"),
        ("walk_1p2_paper_cpu", "paper"),
        ("walk_1p2_shipped", "paper"),
        ("walk_1p2_robust", "paper"),
        ("rough_ramp", "mujoco"),
    ):
        cfg = cfgmod.config_from_params_meta(EXP / "results" / result / "best_params.json")
        assert cfg is not None and cfg.body.contact == ground, result
    assert load_config(EXP / "shipped" / "walk_1p2.toml").body.contact == "mujoco"
    assert load_config(EXP / "smoke" / "smoke.toml").body.contact == "paper"
