"""Config inheritance: ``extends`` chains, path re-basing, one-line errors (exit 2) for cycles and unknown keys."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import pytest
from conftest import call_cli

from reflexjax.config import BodyCfg, load_config
from reflexjax.evaluate import muscle_unroll


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_child_overrides_parent_and_chains(tmp_path):
    base = "[optimizer]\npopulation = 8\ngenerations = 3\n[evaluation]\nduration = 2.0\n"
    base += '[terrain]\nkind = "obstacles"\nobstacle_x = [4.0]\nobstacle_height = [0.1]\nobstacle_length = [0.1]\n'
    _write(tmp_path / "base.toml", base)
    _write(tmp_path / "mid.toml", 'extends = "base.toml"\n[optimizer]\ngenerations = 5\n')
    leaf = _write(tmp_path / "sub" / "leaf.toml", 'extends = "../mid.toml"\n[evaluation]\nv_tgt = 1.0\n')
    cfg = load_config(leaf)
    assert (cfg.optimizer.population, cfg.optimizer.generations) == (8, 5)
    assert (cfg.evaluation.duration, cfg.evaluation.v_tgt) == (2.0, 1.0)
    assert cfg.terrain.obstacle_x == (4.0,) and cfg.source == str(leaf)


def test_parent_paths_resolve_from_the_parent(tmp_path):
    _write(tmp_path / "gaits" / "start.json", "{}")
    _write(tmp_path / "base.toml", '[controller]\ninit_params = "gaits/start.json"\n[optimizer]\npopulation = 4\n')
    leaf = _write(tmp_path / "sub" / "leaf.toml", 'extends = "../base.toml"\n')
    cfg = load_config(leaf)
    assert (leaf.parent / cfg.controller.init_params).resolve() == (tmp_path / "gaits" / "start.json").resolve()


@pytest.mark.parametrize(
    "files, needle, where",
    [
        ({"a.toml": 'extends = "b.toml"\n', "b.toml": 'extends = "a.toml"\n'}, "extends cycle", "b.toml"),
        ({"a.toml": 'extends = "a.toml"\n'}, "extends cycle", "a.toml"),
        ({"a.toml": 'extends = "b.toml"\n[optimizer]\npopulaton = 4\n', "b.toml": ""}, "unknown key", "a.toml"),
        ({"a.toml": 'extends = "b.toml"\n', "b.toml": "[optimizer]\npopulaton = 4\n"}, "unknown key", "b.toml"),
        ({"a.toml": 'extends = "b.toml"\n', "b.toml": "[evalution]\nduration = 1.0\n"}, "unknown section", "b.toml"),
        ({"a.toml": 'extends = "missing.toml"\n'}, "not found", "missing.toml"),
        ({"a.toml": "extends = 3\n"}, "extends must be", "a.toml"),
    ],
)
def test_extends_errors_exit_2_with_one_line(tmp_path, files, needle, where):
    for name, text in files.items():
        _write(tmp_path / name, text)
    r = call_cli("optimize", str(tmp_path / "a.toml"), "--out", str(tmp_path / "o"))
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and where in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_turn_direction_reads_and_rejects_a_bad_side(tmp_path):
    from reflexjax.errors import UserError

    right = load_config(_write(tmp_path / "r.toml", '[evaluation]\ncost = "turn"\nturn_direction = "right"\n'))
    assert (
        right.evaluation.direction == -1.0
        and load_config(_write(tmp_path / "l.toml", '[evaluation]\ncost = "turn"\n')).evaluation.direction == 1.0
    )
    with pytest.raises(UserError, match=r"turn_direction must be 'left' or 'right', got 'up'"):
        load_config(_write(tmp_path / "bad.toml", '[evaluation]\nturn_direction = "up"\n'))


def test_muscle_unroll_zero_is_resolved_by_device():
    """[body] muscle_unroll = 0 (the default): a rolled loop on the CPU, every sub-step in one loop body on a
    GPU; a number given is kept as it is."""
    b = BodyCfg(muscle_substeps=25)
    assert b.muscle_unroll == 0
    assert muscle_unroll(b) == (25 if jax.default_backend() == "gpu" else 1)
    assert muscle_unroll(dataclasses.replace(b, muscle_unroll=5)) == 5
