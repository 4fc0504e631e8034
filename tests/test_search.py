"""The search space and the end of a run (issue 22): ``[optimizer] free`` (CMA-ES over a subset of the 82
parameters, every written file a whole vector) and the convergence rules ``stop_sigma`` and
``stop_window``/``stop_tol`` beside the generation cap, for ``optimize`` and for the runs of a ``sweep``."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from conftest import ROOT, call_cli

from reflexjax import params as prm
from reflexjax import runfolder as rf
from reflexjax.config import override
from reflexjax.errors import UserError
from reflexjax.optimize import Optimizer, initial_raw

EXP = ROOT / "experiments" / "smoke"
FREE = ("l_clr", "alpha0_s")  # clearance and target-angle offset: what the paper re-tuned for most behaviours
TIMING = {"wall_s", "steps_per_s", "wall_time_s", "final_selection_s"}


def _log(out) -> list[dict]:
    return [
        {k: v for k, v in json.loads(ln).items() if k not in TIMING}
        for ln in (out / "log.jsonl").read_text().splitlines()
    ]


def _strip(rows: list[dict]) -> list[dict]:
    """Log records without the ``stop`` key of the last generation."""
    return [{k: v for k, v in r.items() if k != "stop"} for r in rows]


def _host(out) -> dict:
    return json.loads((sorted((out / "checkpoints").glob("gen_*"))[-1] / "host.json").read_text())


def _summary(out) -> dict:
    return {k: v for k, v in json.loads((out / "summary.json").read_text()).items() if k not in TIMING}


# -- names and config errors ----------------------------------------------------------------------------
def test_group_names_never_name_a_parameter():
    """Bare group names are unambiguous: no parameter is called like a group."""
    assert not set(prm.GROUPS) & set(prm.NAMES)
    assert prm.free_indices(FREE) == (prm.INDEX["alpha0_s"], prm.INDEX["l_clr"])  # code order
    swing = prm.free_indices(["swing"])
    assert len(swing) == prm.GROUP_SIZES["swing"] and all(prm.PARAMS[i].group == "swing" for i in swing)
    assert len(prm.free_indices(prm.GROUPS)) == prm.N_PARAMS and prm.free_indices(()) == ()


@pytest.mark.parametrize(
    "text, needle",
    [
        ('free = ["l_clear"]', "did you mean 'l_clr'"),
        ('free = ["swnig"]', "did you mean 'swing'"),
        ('free = ["l_clr", "l_clr"]', "lists 'l_clr' twice"),
        ('free = ["swing", "dalpha"]', "'dalpha' twice (by 'swing' and 'dalpha')"),
        ("free = [1]", "expected a list of strings"),
        ('free = "swing"', "expected a list of strings"),
        ("stop_sigma = 0.05", "stop_sigma must be in [0, sigma0 = 0.05)"),
        ("stop_sigma = -0.01", "stop_sigma"),
        ('stop_sigma = 0.01\nstrategy = "open_es"', "open_es"),
        ("stop_window = -1", "stop_window"),
        ("stop_window = 1.5", "expected an integer"),
        ("stop_tol = 0.5", "without stop_window"),
        ("stop_window = 3\nstop_tol = -1.0", "stop_tol"),
        ("sigma_scale = { thetatgt = 2.0 }", "did you mean 'theta_tgt'"),
        ("sigma_scale = { stance = 2.0, theta_tgt = 3.0 }", "'theta_tgt' twice (by 'stance' and 'theta_tgt')"),
        ("sigma_scale = { theta_tgt = 0.0 }", "theta_tgt = 0: a factor must be in [1e-3, 1e3]"),
        ('free = ["l_clr"]\nsigma_scale = { theta_tgt = 2.0 }', "scales 'theta_tgt', which [optimizer] free"),
        ('sigma_scale = ["theta_tgt"]', "expected a table of names to numbers"),
        ('sigma_scale = { theta_tgt = "x" }', "expected a table of names to numbers"),
    ],
)
def test_bad_free_and_stop_keys_exit_2_with_one_line(tmp_path, text, needle):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(f"[optimizer]\npopulation = 4\n{text}\n")
    r = call_cli("optimize", str(cfg), "--out", str(tmp_path / "o"))
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert needle in lines[0] and "bad.toml" in lines[0] and "[optimizer]" in lines[0], lines[0]
    assert not (tmp_path / "o").exists()


def test_free_coordinates_of_every_set(smoke_cfg, smoke_rollout, tmp_path):
    """Asymmetric: the free names of both legs; expand puts a search vector into the start, clip keeps the
    bounds of the parameters it holds, project inverts expand."""
    import jax.numpy as jnp

    cfg = override(override(smoke_cfg, "controller", asymmetric=True), "optimizer", free=("l_clr",))
    opt = Optimizer(cfg, tmp_path, rollout=smoke_rollout[0])
    i = prm.INDEX["l_clr"]
    np.testing.assert_array_equal(opt.free, [i, prm.N_PARAMS + i])
    start = np.asarray(opt.start_raw)
    assert opt.x0.shape == (2,) and np.array_equal(opt.x0, start[[i, prm.N_PARAMS + i]])
    x = opt.clip(jnp.array([[5.0, 0.7]], jnp.float32))  # l_clr's bounds: [0.6, 1.1]
    np.testing.assert_allclose(np.asarray(x), [[1.1, 0.7]])
    full = np.asarray(opt.expand(x))
    assert full.shape == (1, 164) and np.array_equal(np.delete(full[0], [i, 82 + i]), np.delete(start, [i, 82 + i]))
    assert np.array_equal(np.asarray(opt.project(full)), np.asarray(x))
    assert np.asarray(opt.params_of(x)).shape == (1, 2, prm.N_PARAMS)
    assert opt.settings()["free"] == ["l_clr"] and opt.settings()["dimensions"] == 2
    assert Optimizer(override(smoke_cfg, "optimizer", free=prm.GROUPS), tmp_path, rollout=smoke_rollout[0]).free is None


def test_sigma_scale_is_a_diagonal_initial_covariance(smoke_cfg, smoke_rollout, tmp_path):
    """``sigma_scale = {alpha0_s = 0.25}`` with free = [l_clr, alpha0_s]: the search vector z maps to raw =
    x0 + s (z − x0), s = (0.25, 1) in code order, project inverts it, and a fresh CMA-ES state's samples have
    the raw standard deviations σ0 · s (σ0 = 0.05: 0.0125 and 0.05; 4000 samples, 5 % sampling error)."""
    import jax
    import jax.numpy as jnp

    cfg = override(smoke_cfg, "optimizer", free=FREE, sigma_scale=(("alpha0_s", 0.25),), population=4000)
    opt = Optimizer(cfg, tmp_path, rollout=smoke_rollout[0])
    ia, il = prm.INDEX["alpha0_s"], prm.INDEX["l_clr"]
    x0 = np.asarray(opt.x0)
    np.testing.assert_array_equal(np.asarray(opt.scale), [0.25, 1.0])
    full = np.asarray(opt.expand(jnp.asarray(x0 + np.array([0.4, -0.1], np.float32))))
    np.testing.assert_allclose(full[[ia, il]], [x0[0] + 0.1, x0[1] - 0.1], rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(opt.project(full)), x0 + [0.4, -0.1], rtol=0, atol=1e-6)
    strat, sparams = opt.strategy(4000)
    pop, _ = strat.ask(jax.random.key(0), opt.init_state(4000, 0, opt.x0), sparams)
    raw = np.asarray(opt.expand(pop))
    np.testing.assert_allclose(raw[:, [ia, il]].std(axis=0), [0.0125, 0.05], rtol=0.05)
    np.testing.assert_allclose(raw[:, [ia, il]].mean(axis=0), x0, atol=0.005)
    assert opt.settings()["sigma_scale"] == {"alpha0_s": 0.25}
    assert Optimizer(override(cfg, "optimizer", sigma_scale=()), tmp_path, rollout=smoke_rollout[0]).scale is None


# -- a subset: written files are whole vectors; resume continues identically --------------------------------
@pytest.fixture(scope="module")
def subset_runs(smoke_cfg, smoke_rollout, tmp_path_factory):
    """``free = [l_clr, alpha0_s]``: an uninterrupted 2-generation run, and one interrupted after generation 1,
    then resumed."""
    cfg = override(smoke_cfg, "optimizer", free=FREE)
    a, b = tmp_path_factory.mktemp("sub_full"), tmp_path_factory.mktemp("sub_resumed")
    opt = Optimizer(cfg, a, rollout=smoke_rollout[0])
    opt.run(progress=False)
    opt.out = b  # the same compiled generation, a fresh folder
    assert opt.run(progress=False, stop_after=1) == {"interrupted_at": 1}
    opt.run(progress=False, resume=True)
    return cfg, a, b


def test_subset_writes_whole_vectors_that_differ_in_the_free_parameters_only(subset_runs):
    cfg, a, _ = subset_runs
    start, best = initial_raw(cfg), prm.load_json(a / "best_params.json")
    free = [prm.INDEX[n] for n in FREE]
    assert best.shape == (82,)
    np.testing.assert_array_equal(np.delete(best, free), np.delete(start, free))  # bit for bit
    assert not np.array_equal(best[free], start[free])
    host = _host(a)
    assert host["settings"]["dimensions"] == 2 and host["settings"]["free"] == ["alpha0_s", "l_clr"]
    for vec in (host["best_params"], host["mean"], *host["top_params"]):
        assert len(vec) == 82 and np.array_equal(np.delete(np.float32(vec), free), np.delete(np.float32(start), free))
    assert [r["generation"] for r in _log(a)] == [1, 2]
    assert {c["candidate"] for c in _summary(a)["candidates"]} >= {"best_so_far", "mean", "last_generation_0"}


def test_resume_of_a_finished_run_keeps_its_final_selection(subset_runs, smoke_rollout, tmp_path, capsys):
    """A finished run resumed makes no final selection again: summary.json and best_params.json stay byte for
    byte (a selection on another machine could keep another set); without summary.json it makes it again."""
    import shutil

    cfg, a, _ = subset_runs
    out = tmp_path / "again"
    shutil.copytree(a, out)
    before = {n: (out / n).read_bytes() for n in ("summary.json", "best_params.json")}
    Optimizer(cfg, out, rollout=smoke_rollout[0]).run(progress=False, resume=True)
    assert {n: (out / n).read_bytes() for n in before} == before
    assert "final selection of generation 2 already made" in capsys.readouterr().err
    (out / "summary.json").unlink()
    Optimizer(cfg, out, rollout=smoke_rollout[0]).run(progress=False, resume=True)
    again = json.loads((out / "summary.json").read_text())
    assert (
        again["generations"] == 2
        and again["selected_candidate"] == json.loads(before["summary.json"])["selected_candidate"]
    )
    assert "already made" not in capsys.readouterr().err


def test_subset_resume_continues_as_the_uninterrupted_run(subset_runs):
    _, a, b = subset_runs
    assert _log(b) == _log(a)
    assert (b / "best_params.json").read_bytes() == (a / "best_params.json").read_bytes()
    assert _summary(b) == _summary(a)


@pytest.mark.parametrize(
    "free, scale, needle",
    [
        (("l_clr", "dalpha"), (), "changed free ['alpha0_s', 'l_clr'] -> ['l_clr', 'dalpha']"),
        ((), (), "dimensions 2 -> 82, free ['alpha0_s', 'l_clr'] -> []"),
        (FREE, (("l_clr", 0.5),), "changed sigma_scale {} -> {'l_clr': 0.5}"),
    ],
)
def test_resume_refuses_changed_free(subset_runs, smoke_rollout, tmp_path, free, scale, needle):
    cfg, a, _ = subset_runs
    shutil.copytree(a, tmp_path / "run", ignore=shutil.ignore_patterns(rf.LOCK_NAME))
    cfg = override(cfg, "optimizer", free=free, sigma_scale=scale)
    opt = Optimizer(cfg, tmp_path / "run", rollout=smoke_rollout[0])
    with pytest.raises(UserError, match="cannot resume with changed") as err:
        opt.start(resume=True)
    opt.release()
    assert needle in str(err.value) and "\n" not in str(err.value)


# -- free = [] and the stopping rules: a 3-generation reference run -----------------------------------------
@pytest.fixture(scope="module")
def reference(smoke_cfg, smoke_rollout, tmp_path_factory):
    """The smoke config (no ``free``, no rule) for 3 generations, without the final selection."""
    out = tmp_path_factory.mktemp("ref")
    res = Optimizer(smoke_cfg, out, rollout=smoke_rollout[0]).run(generations=3, progress=False, finish=False)
    assert res == {"generations": 3, "finished": False, "stop_reason": "generations"}
    return out


def test_all_groups_free_is_the_run_without_free(reference, smoke_cfg, smoke_rollout, tmp_path):
    """Naming every group searches all 82 exactly as the default does: the same samples, log and state."""
    cfg = override(smoke_cfg, "optimizer", free=prm.GROUPS)
    Optimizer(cfg, tmp_path, rollout=smoke_rollout[0]).run(generations=3, progress=False, finish=False)
    assert _log(tmp_path) == _log(reference) and _log(reference)[-1]["stop"] == "generations"
    ha, hb = _host(reference), _host(tmp_path)
    for k in ("best_params", "mean", "top_params", "best_cost", "settings"):
        assert ha[k] == hb[k], k


def test_stop_sigma_ends_at_the_first_generation_below_it(reference, smoke_cfg, smoke_rollout, tmp_path):
    """stop_sigma between σ of generations 1 and 2: the run ends after generation 2, the first whose logged σ
    is below it; the reason is in summary.json, the last log line and host.json; a resume runs nothing more,
    one with the rule off goes on exactly as the run without it."""
    sig = [r["sigma"] for r in _log(reference)]
    assert sig[1] < sig[0] < smoke_cfg.optimizer.sigma0
    cfg = override(smoke_cfg, "optimizer", stop_sigma=(sig[0] + sig[1]) / 2, generations=3)
    res = Optimizer(cfg, tmp_path, rollout=smoke_rollout[0]).run(progress=False)
    log = _log(tmp_path)
    first_below = next(r["generation"] for r in log if r["sigma"] < cfg.optimizer.stop_sigma)
    assert [r["generation"] for r in log] == [1, first_below] == [1, 2]
    assert log[-1]["stop"] == "sigma" and "stop" not in log[0]
    assert res["stop_reason"] == _summary(tmp_path)["stop_reason"] == _host(tmp_path)["stop_reason"] == "sigma"
    assert _summary(tmp_path)["generations"] == 2
    assert _strip(log) == _strip(_log(reference))[:2]  # the rule ends the search, it does not change it
    again = Optimizer(cfg, tmp_path, rollout=smoke_rollout[0]).run(progress=False, resume=True, finish=False)
    assert again == {"generations": 2, "finished": False, "stop_reason": "sigma"} and len(_log(tmp_path)) == 2
    off = override(cfg, "optimizer", stop_sigma=0.0)
    Optimizer(off, tmp_path, rollout=smoke_rollout[0]).run(progress=False, resume=True, finish=False)
    assert _strip(_log(tmp_path)) == _strip(_log(reference))


def test_stall_rule_ends_where_the_log_says(reference, smoke_cfg, smoke_rollout, tmp_path):
    """stop_window = 1: the run ends after the first generation g > 1 whose best cost so far is at most
    stop_tol below generation g − 1's (absolute); the tolerance lies between the two improvements of the
    reference, so the rule holds first at generation 3 (before the cap of 4)."""
    best = np.minimum.accumulate([r["best"] for r in _log(reference)])
    gain = best[:-1] - best[1:]  # improvement at generations 2 and 3
    assert gain[1] < gain[0]
    tol = float(gain.mean())
    cfg = override(smoke_cfg, "optimizer", stop_window=1, stop_tol=tol, generations=4)
    Optimizer(cfg, tmp_path, rollout=smoke_rollout[0]).run(progress=False)
    log = _log(tmp_path)
    own = np.minimum.accumulate([r["best"] for r in log])
    predicted = next(g for g in range(2, 5) if g == 4 or own[g - 2] - own[g - 1] <= tol)
    assert predicted == 3 and [r["generation"] for r in log] == [1, 2, 3]
    assert log[-1]["stop"] == "stalled" and _summary(tmp_path)["stop_reason"] == "stalled"
    assert _host(tmp_path)["best_history"] == [float(own[1]), float(own[2])]


def test_sweep_runs_stop_by_their_own_rules(tmp_path):
    """In a sweep each run's rule ends that run alone: the slope run stalls at once (any change of its best
    within 1e6 counts), the stairs run goes on to the sweep's generation count; a resume runs nothing."""
    from reflexjax.sweep import Sweep, load_sweep

    slope = tmp_path / "slope_stall.toml"
    slope.write_text(
        (EXP / "smoke_slope.toml").read_text().replace("[optimizer]", "[optimizer]\nstop_window = 1\nstop_tol = 1e6")
    )
    (tmp_path / "sweep.toml").write_text(f'''[sweep]
out = "{tmp_path / "out"}"
generations = 3
[[runs]]
name = "stairs"
config = "{EXP / "smoke_terrain.toml"}"
[[runs]]
name = "slope"
config = "{slope}"
seed = 3
''')
    runs, out = load_sweep(tmp_path / "sweep.toml")
    summary = Sweep(runs, out).run(finish=False)
    assert [r["generation"] for r in _log(out / "stairs")] == [1, 2, 3] and _log(out / "stairs")[-1][
        "stop"
    ] == "generations"
    assert [r["generation"] for r in _log(out / "slope")] == [1, 2] and _log(out / "slope")[-1]["stop"] == "stalled"
    assert _host(out / "slope")["stop_reason"] == "stalled" and "stop_reason" not in _host(out / "stairs")
    assert summary["generation_calls"] == 3
    assert Sweep(runs, out).run(resume=True, finish=False)["generation_calls"] == 0
