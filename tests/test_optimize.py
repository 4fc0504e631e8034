"""Optimizer (spec §7.3): smoke run end to end, checkpoint/resume reproduces the run, CLI errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_cli

from reflexjax import params as prm
from reflexjax.optimize import Optimizer


@pytest.fixture(scope="module")
def smoke_runs(smoke_cfg, smoke_rollout, tmp_path_factory):
    """An uninterrupted 2-generation run, and one interrupted after generation 1 then resumed."""
    ro, _ = smoke_rollout
    a = tmp_path_factory.mktemp("full")
    b = tmp_path_factory.mktemp("resumed")
    opt = Optimizer(smoke_cfg, a, rollout=ro)
    full = opt.run(progress=False)
    opt.out = b  # same compiled generation, fresh output folder
    part = opt.run(progress=False, stop_after=1)
    assert part == {"interrupted_at": 1}
    resumed = opt.run(progress=False, resume=True)
    return a, b, full, resumed


def _log(path):
    return [json.loads(ln) for ln in (path / "log.jsonl").read_text().splitlines()]


def test_smoke_outputs(smoke_runs):
    a, _, full, _ = smoke_runs
    log = _log(a)
    assert [r["generation"] for r in log] == [1, 2]
    for key in ("best", "median", "sigma", "fallen", "steady", "best_speed", "best_cot", "wall_s", "steps_per_s"):
        assert key in log[0]
    raw = prm.load_json(a / "best_params.json")
    assert raw.shape == (82,)
    summ = json.loads((a / "summary.json").read_text())
    for key in ("fell", "distance_m", "steady", "speed_mps", "cost_of_transport", "cost", "generations",
                "wall_time_s", "device", "metabolic_model"):
        assert key in summ
    assert summ["generations"] == 2 and summ["metabolic_model"] == "umberger2003"
    assert summ["best_cost_during_run"] == pytest.approx(min(r["best"] for r in log), rel=1e-6)
    # the shipped set is the candidate with the lowest single-world cost (what `evaluate` reproduces)
    assert summ["cost"] == pytest.approx(min(c["cost"] for c in summ["candidates"]), rel=1e-6)
    assert {c["candidate"] for c in summ["candidates"]} >= {"best_so_far", "mean", "last_generation_0"}


def test_resume_reproduces_uninterrupted_run(smoke_runs):
    a, b, full, resumed = smoke_runs
    la, lb = _log(a), _log(b)
    assert [r["generation"] for r in lb] == [1, 2]
    for ra, rb in zip(la, lb, strict=True):
        for key in ("best", "median", "sigma", "fallen", "steady", "best_speed", "best_cot"):
            assert ra[key] == rb[key], key
    np.testing.assert_array_equal(prm.load_json(a / "best_params.json"), prm.load_json(b / "best_params.json"))


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize("text, needle", [
    ("[optimizer]\npopulaton = 4\n", "unknown key 'populaton'"),
    ("[evaluation]\nduration = -1.0\n", "duration"),
    ("[optimizer]\npopulation = 1\n", "population"),
    ("[optimizer]\npopulation = 'four'\n", "expected an integer"),
    ("[body]\ntimestep = 0.0007\n", "timestep"),
    ("[controller]\ninit_params = 'missing.json'\n", "file not found"),
    ("[evalution]\nduration = 1.0\n", "unknown section"),
    ("this is not toml = = \n", "invalid TOML"),
])
def test_bad_configs_exit_2_with_one_line(tmp_path, text, needle):
    cfg = _write(tmp_path, "bad.toml", text)
    r = run_cli("optimize", cfg, "--out", str(tmp_path / "o"))
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and "bad.toml" in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_missing_config_file(tmp_path):
    r = run_cli("optimize", str(tmp_path / "nope.toml"))
    assert r.returncode == 2 and "not found" in r.stderr and len(r.stderr.strip().splitlines()) == 1
