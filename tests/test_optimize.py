"""Optimizer (spec §7.3): smoke run end to end, checkpoint/resume reproduces the run, CLI errors."""

from __future__ import annotations

import json
import os

import jax
import mujoco
import numpy as np
import pytest
from conftest import call_cli, run_cli

from reflexjax import params as prm
from reflexjax.checkpoint import RunState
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


def test_sigterm_checkpoints_and_resume_loses_nothing(smoke_runs, smoke_cfg, smoke_rollout, tmp_path):
    """SIGTERM during generation 1 (checkpoints only every 50): the run finishes that generation, checkpoints
    it and stops; the resumed run continues exactly as the uninterrupted one."""
    import os
    import signal

    from reflexjax.config import override

    a, _, _, _ = smoke_runs
    cfg = override(smoke_cfg, "optimizer", checkpoint_every=50)
    opt = Optimizer(cfg, tmp_path, rollout=smoke_rollout[0])
    record = opt.record

    def record_then_signal(*args, **kw):
        out = record(*args, **kw)
        if out[0].generation == 1:
            os.kill(os.getpid(), signal.SIGTERM)  # as `kill -TERM` during the next generation would
        return out

    opt.record = record_then_signal
    before = signal.getsignal(signal.SIGTERM)
    assert opt.run(progress=False) == {"interrupted_at": 1, "signal": "SIGTERM", "stop_reason": "signal"}
    assert signal.getsignal(signal.SIGTERM) is before  # handlers restored
    # generation 0 (written at the start) and generation 1 (the stop)
    assert [p.name for p in sorted((tmp_path / "checkpoints").glob("gen_*"))] == ["gen_000000", "gen_000001"]
    opt.record = record
    opt.run(progress=False, resume=True)
    _assert_same_run(a, tmp_path)


def test_target_speed_tol_tightens_the_in_batch_stop(smoke_cfg, smoke_rollout, tmp_path):
    from types import SimpleNamespace

    from reflexjax.config import override

    cfg = override(smoke_cfg, "optimizer", stop_at_target=True, target_speed_tol=0.03)
    opt = Optimizer(cfg, tmp_path, rollout=smoke_rollout[0])
    v = cfg.evaluation.v_tgt
    for dv, hit in ((0.04, False), (0.02, True)):  # 0.04 is inside final_speed_tol (0.05), not inside 0.03
        stats = SimpleNamespace(best=12.0, best_speed=v - dv)
        assert opt.at_target(stats) is hit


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
    for key in (
        "fell",
        "distance_m",
        "steady",
        "speed_mps",
        "cost_of_transport",
        "cost",
        "generations",
        "wall_time_s",
        "optimisation_devices",
        "final_selection_device",
        "metabolic_model",
    ):
        assert key in summ
    assert summ["generations"] == 2 and summ["metabolic_model"] == "umberger2003"
    assert 0.0 < summ["final_selection_s"] < 600.0
    # the software the result was made with: a chaotic gait's outcome moves with another jax build's rounding
    meta = json.loads((a / "best_params.json").read_text())["meta"]
    assert meta["versions"] == summ["final_selection_versions"]
    assert meta["versions"]["jax"] == jax.__version__ and meta["versions"]["mujoco"] == mujoco.__version__
    assert summ["best_cost_during_run"] == pytest.approx(min(r["best"] for r in log), rel=1e-6)
    # the shipped set is the candidate with the lowest single-world cost (what `evaluate` reproduces)
    assert summ["cost"] == pytest.approx(min(c["cost"] for c in summ["candidates"]), rel=1e-6)
    assert {c["candidate"] for c in summ["candidates"]} >= {"best_so_far", "mean", "last_generation_0"}


def _assert_same_run(a, b):
    """Run folders ``a`` (uninterrupted) and ``b`` (interrupted, resumed): the same 2-generation log and result."""
    la, lb = _log(a), _log(b)
    assert [r["generation"] for r in lb] == [1, 2]
    for ra, rb in zip(la, lb, strict=True):
        for key in ("best", "median", "sigma", "fallen", "steady", "best_speed", "best_cot"):
            assert ra[key] == rb[key], key
    np.testing.assert_array_equal(prm.load_json(a / "best_params.json"), prm.load_json(b / "best_params.json"))


def test_resume_reproduces_uninterrupted_run(smoke_runs):
    a, b, full, resumed = smoke_runs
    _assert_same_run(a, b)


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize(
    "text, needle",
    [
        ("[optimizer]\npopulaton = 4\n", "unknown key 'populaton'"),
        ("[evaluation]\nduration = -1.0\n", "duration"),
        ("[optimizer]\npopulation = 1\n", "population"),
        ("[optimizer]\npopulation = 'four'\n", "expected an integer"),
        ("[body]\ntimestep = 0.0007\n", "timestep"),
        ("[controller]\ninit_params = 'missing.json'\n", "file not found"),
        ("[evalution]\nduration = 1.0\n", "unknown section"),
        ("this is not toml = = \n", "invalid TOML"),
        ('[optimizer]\nfinal_device = "tpu"\n', "final_device"),
        ("[optimizer]\nfinal_workers = -1\n", "final_workers"),
        ("[optimizer]\nfinal_alone = -1\n", "final_alone"),
        ("[optimizer]\nfinal_scenarios = 'some'\n", "final_scenarios"),
        ("[evaluation]\nmin_distance = -1.0\n", "min_distance"),
        ("[body]\ncontact_dampratio = 0.0\n", "contact_dampratio"),
        ("[body]\nstep_unroll = 0\n", "step_unroll"),
        ('[body]\nmass_factor = "lapack"\n', "mass_factor"),
    ],
)
def test_bad_configs_exit_2_with_one_line(tmp_path, text, needle):
    cfg = _write(tmp_path, "bad.toml", text)
    r = call_cli("optimize", cfg, "--out", str(tmp_path / "o"))
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and "bad.toml" in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_missing_config_file(tmp_path):
    r = run_cli("optimize", str(tmp_path / "nope.toml"))
    assert r.returncode == 2 and "not found" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_cli_optimize_smoke_end_to_end(tmp_path, root):
    """`reflexjax optimize experiments/smoke/smoke.toml` as a user runs it (compiles hit the persistent cache)."""
    out = tmp_path / "cli"
    r = run_cli("optimize", str(root / "experiments" / "smoke" / "smoke.toml"), "--out", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    assert (out / "best_params.json").is_file() and (out / "summary.json").is_file()
    assert len((out / "log.jsonl").read_text().splitlines()) == 2
    assert "gen 2/2" in r.stderr  # plain progress lines when not on a terminal


@pytest.mark.parametrize("strategy", ["cma_es", "sep_cma_es", "open_es"])
def test_strategies_minimise_a_quadratic(smoke_cfg, strategy):
    """Every selectable evosax strategy runs ask/tell under jit and improves a toy objective."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from reflexjax.optimize import make_strategy

    cfg = dataclasses.replace(
        smoke_cfg, optimizer=dataclasses.replace(smoke_cfg.optimizer, strategy=strategy, sigma0=0.3, learning_rate=0.1)
    )
    x0 = jnp.ones(82)
    strat, params = make_strategy(cfg, 16, x0)
    state = strat.init(jax.random.key(0), x0, params)

    @jax.jit
    def gen(state, key):
        k1, k2 = jax.random.split(key)
        pop, state = strat.ask(k1, state, params)
        fit = jnp.sum(pop**2, axis=1)
        state, _ = strat.tell(k2, pop, fit, state, params)
        return state, fit.min()

    first = None
    for g in range(60):
        state, best = gen(state, jax.random.key(g + 1))
        first = float(best) if first is None else first
    assert float(best) < 0.5 * first


@pytest.mark.parametrize("mode", ["ipop", "bipop"])
def test_restart_policy(smoke_cfg, smoke_rollout, tmp_path, mode):
    """IPOP doubles the population on stagnation; BIPOP interleaves smaller populations."""
    import dataclasses

    from reflexjax.optimize import GenStats

    cfg = dataclasses.replace(smoke_cfg, optimizer=dataclasses.replace(smoke_cfg.optimizer, restarts=mode))
    opt = Optimizer(cfg, tmp_path, rollout=smoke_rollout[0])
    host = RunState(7, 0, 4, 7, 1.0, (1.0,), 0.0)
    pops = []
    for _ in range(3):
        restarts = []
        for g in range(31):  # no improvement for 30 generations triggers a restart
            host, restarted = opt._maybe_restart(host, GenStats(g, 1.0, 1.0, 0.05, 0, 0, 0, 0, 0, 0, host.restart, 4))
            restarts.append(restarted)
        assert restarts == [False] * 30 + [True] and host.gen_in_restart == 0
        pops.append(host.population)
    if mode == "ipop":
        assert pops == [8, 16, 32]
    else:
        assert pops[0] == 8 and pops[2] == 32 and 2 <= pops[1] <= 16


def test_a_stalled_run_restarts_while_it_has_restarts_left(smoke_cfg, smoke_rollout, tmp_path):
    """With ``restarts``, the stop_window rule restarts the run (from its best, IPOP population) instead of
    ending it; after the last restart it ends the run, counting only that restart's generations."""
    import dataclasses

    from reflexjax.optimize import GenStats

    o = dataclasses.replace(smoke_cfg.optimizer, restarts="ipop", max_restarts=1, stop_window=5, stop_tol=0.05)
    opt = Optimizer(dataclasses.replace(smoke_cfg, optimizer=o), tmp_path, rollout=smoke_rollout[0])
    flat = (10.0, 10.0, 9.99, 9.99, 9.98, 9.97)  # 0.03 better over 5 generations: stalled
    host = RunState(40, 0, 4, 40, 9.97, (1.0,), 0.0, best_restart_cost=9.97, best_history=flat)
    stats = GenStats(40, 9.97, 10.0, 0.02, 0, 4, 1.2, 9.0, 1.0, 1.0, 0, 4)
    assert opt.rule_met(host, 0.02) is None  # a restart is left: the rule does not end the run
    host, restarted = opt._maybe_restart(host, stats)
    assert restarted and (host.restart, host.population, host.gen_in_restart) == (1, 8, 0)
    assert opt.rule_met(host, None) is None
    host = dataclasses.replace(host, gen_in_restart=5)  # the window reaches back before the restart
    assert opt.rule_met(host, 0.02) is None
    host = dataclasses.replace(host, gen_in_restart=6)
    assert opt.rule_met(host, 0.02) == "stalled"
    moving = (10.0, 9.9, 9.8, 9.7, 9.6, 9.5)
    assert opt.rule_met(dataclasses.replace(host, best_history=moving), 0.02) is None


def test_objective_changes_ignores_optimizer_and_start(smoke_cfg, tmp_path):
    """A resume that changes only optimizer settings keeps the best cost; one that changes
    the objective (target speed) is reported, so that old best costs are not ranked against new ones."""
    from reflexjax.config import override
    from reflexjax.optimize import objective_changes

    rec = tmp_path / "config.json"
    rec.write_text(json.dumps(smoke_cfg.to_dict()))
    assert objective_changes(rec, override(smoke_cfg, "optimizer", generations=99).to_dict()) == []
    assert objective_changes(rec, override(smoke_cfg, "optimizer", sigma0=0.2).to_dict()) == []
    new = override(smoke_cfg, "evaluation", v_tgt=smoke_cfg.evaluation.v_tgt + 0.3)
    assert objective_changes(rec, new.to_dict()) == ["evaluation.v_tgt"]
    assert objective_changes(tmp_path / "missing.json", new.to_dict()) == []


def test_stop_at_target_ends_at_first_target_generation(smoke_cfg, smoke_rollout, tmp_path):
    """optimizer.stop_at_target: the run ends (and checkpoints) at the first generation whose best is
    steady (branch (c)) within final_speed_tol of v_tgt; a steady best at the wrong speed does not count."""
    from types import SimpleNamespace

    from reflexjax.config import override

    cfg = override(smoke_cfg, "optimizer", stop_at_target=True, checkpoint_every=50)
    opt = Optimizer(cfg, tmp_path, rollout=smoke_rollout[0])
    host, state = opt.start(resume=False)
    pop = np.tile(np.asarray(opt.x0), (4, 1))
    v = cfg.evaluation.v_tgt

    def gen(host, best_cost, best_speed):
        summ = SimpleNamespace(
            steps_executed=np.ones(4),
            fell=np.zeros(4, bool),
            steady=np.ones(4, bool),
            speed=np.array([best_speed, v, v, v]),
            cost_of_transport=np.ones(4),
        )
        return opt.record(host, state, pop, np.array([best_cost, 1e5 + 1, 1e5 + 2, 2e5]), summ, 1.5, 100)[0]

    host = gen(host, 20.0, v + 0.2)  # steady, too fast
    host = gen(host, 1e5 + 0.5, v)  # not steady
    assert not Optimizer.done(host, 100) and host.target_generation is None
    host = gen(host, 12.0, v - 0.04)  # steady within 0.05 m/s
    assert host.target_generation == 3 and host.target_wall_s == pytest.approx(4.5)
    assert Optimizer.done(host, 100)
    resumed, _ = Optimizer(cfg, tmp_path, rollout=smoke_rollout[0]).start(resume=True)
    assert resumed == host and Optimizer.done(resumed, 100)


@pytest.mark.parametrize("how", ["worst", "mean"])
def test_scenario_cost_worst_or_mean(smoke_cfg, smoke_rollout, tmp_path, how):
    """[evaluation] scenario_cost: an individual's S scenario costs become its worst or their mean; the
    logged summary is the worst scenario's either way."""
    import jax.numpy as jnp

    from reflexjax.config import override
    from reflexjax.cost import C0
    from reflexjax.rollout import Summary

    cfg = override(smoke_cfg, "evaluation", scenarios=3, scenario_cost=how)
    opt = Optimizer(cfg, tmp_path, rollout=smoke_rollout[0])
    dist = np.array([12.0, 16.0, 20.0, 5.0, 30.0, 31.0], np.float32)  # 2 individuals × 3 scenarios, all fell
    z = np.zeros(6, np.float32)
    summ = Summary(
        fell=np.ones(6, bool),
        diverged=np.zeros(6, bool),
        fall_time=z,
        duration=z,
        distance=dist,
        steady=np.zeros(6, bool),
        steps=z,
        v_avg=np.zeros((6, 2), np.float32),
        speed=z,
        cost_of_transport=z,
        cot_total=z,
        energy=z,
        d_steady=z,
        yaw_rate=z,
        heading_change=z,
        walk_direction=z,
        steps_executed=z,
    )
    fit, logged = opt.score(jax.tree.map(jnp.asarray, summ))
    want = [2 * C0 - 12.0, 2 * C0 - 5.0] if how == "worst" else [2 * C0 - 16.0, 2 * C0 - 22.0]
    np.testing.assert_allclose(np.asarray(fit), want, rtol=0, atol=0.05)
    np.testing.assert_array_equal(np.asarray(logged.distance), [12.0, 5.0])


def test_scenario_cost_rejects_unknown(tmp_path):
    cfg = _write(tmp_path, "bad.toml", "[evaluation]\nscenario_cost = 'median'\n")
    r = call_cli("optimize", cfg, "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "scenario_cost" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_final_selection_over_all_scenarios(smoke_cfg, smoke_rollout, tmp_path):
    """[optimizer] final_scenarios = "all": every candidate is run in the config's S scenarios and the kept
    one has the lowest (not within tolerance in all S, run fitness) key; its summary stays scenario 0's."""
    from reflexjax.config import override

    cfg = override(smoke_cfg, "optimizer", final_scenarios="all")
    opt = Optimizer(cfg, tmp_path, rollout=smoke_rollout[0])
    x0 = np.asarray(opt.x0)
    mean, top = tuple(x0 * np.float32(1.3)), (tuple(x0 * np.float32(0.7)),)
    host = RunState(0, 0, 4, 0, float("inf"), tuple(x0), 0.0, mean=mean, top_params=top)
    _, s, chosen, rows = opt.select_final(host)
    assert [r["candidate"] for r in rows] == ["best_so_far", "mean", "last_generation_0"]
    for r in rows:
        assert len(r["scenario_costs"]) == len(r["scenario_distance_m"]) == cfg.evaluation.scenarios == 2
        assert np.isfinite(r["scenario_costs"]).all()
        assert r["scenario_fitness"] == pytest.approx(max(r["scenario_costs"]), rel=1e-6)  # scenario_cost "worst"
        assert 0 <= r["scenarios_steady"] <= 2 and 0 <= r["scenarios_fell"] <= 2
        # scenario 0 of the batch is the world of the single-world evaluation (batch shape aside)
        assert r["scenario_costs"][0] == pytest.approx(r["cost"], rel=1e-3)
    assert len({r["scenario_fitness"] for r in rows}) == 3  # the three candidates differ
    best = min(rows, key=lambda r: (not r["within_speed_tol_all"], r["scenario_fitness"]))
    assert chosen == best["candidate"]
    assert float(s.distance) == pytest.approx(best["scenario_distance_m"][0], abs=0.02)


def test_final_selection_screen_runs_only_the_best_alone(smoke_cfg, smoke_rollout, tmp_path):
    """[optimizer] final_alone = 1: the four candidates run in one batch, then only the screen's best and the
    best so far alone; the kept set is the lowest single-world cost of those, and a screened-out row has no
    single-world numbers."""
    from reflexjax.config import override

    cfg = override(smoke_cfg, "optimizer", final_alone=1)
    opt = Optimizer(cfg, tmp_path, rollout=smoke_rollout[0])
    x0 = np.asarray(opt.x0)
    mean = tuple(x0 * np.float32(1.3))
    top = (tuple(x0 * np.float32(0.7)), tuple(x0 * np.float32(1.1)))
    host = RunState(0, 0, 4, 0, float("inf"), tuple(x0), 0.0, mean=mean, top_params=top)
    _, s, chosen, rows = opt.select_final(host)
    assert [r["candidate"] for r in rows] == ["best_so_far", "mean", "last_generation_0", "last_generation_1"]
    alone = [r for r in rows if not r.get("screened_out")]
    out = [r for r in rows if r.get("screened_out")]
    assert rows[0] in alone and len(out) in (2, 3)  # the best so far always; one more unless it was the best
    screen_best = min(rows, key=lambda r: r["screen_cost"])
    assert screen_best in alone
    for r in out:
        assert set(r) == {"candidate", "screen_cost", "screened_out"}
    for r in alone:  # one world alone against the same world in a batch of four (batch shape aside)
        assert r["cost"] == pytest.approx(r["screen_cost"], abs=0.05)
    assert chosen == min(alone, key=lambda r: (not r["within_speed_tol"], r["cost"]))["candidate"]


def test_final_selection_threads_change_nothing(smoke_cfg, smoke_rollout, tmp_path):
    """[optimizer] final_workers: four candidates on one thread and on three side by side give the same rows, in
    candidate order, and the same choice; auto (0) is one per core on the CPU."""
    from reflexjax.config import override
    from reflexjax.optimize import final_workers

    x0 = np.asarray(Optimizer(smoke_cfg, tmp_path / "a", rollout=smoke_rollout[0]).x0)
    mean = tuple(x0 * np.float32(1.3))
    top = (tuple(x0 * np.float32(0.7)), tuple(x0 * np.float32(1.1)))
    host = RunState(0, 0, 4, 0, float("inf"), tuple(x0), 0.0, mean=mean, top_params=top)
    picks = {}
    for w in (1, 3):
        opt = Optimizer(override(smoke_cfg, "optimizer", final_workers=w), tmp_path / f"w{w}", rollout=smoke_rollout[0])
        assert final_workers(opt.cfg.optimizer) == w
        raw, _, chosen, rows = opt.select_final(host)
        picks[w] = (raw, chosen, rows)
    assert [r["candidate"] for r in picks[3][2]] == ["best_so_far", "mean", "last_generation_0", "last_generation_1"]
    assert picks[1][2] == picks[3][2] and picks[1][1] == picks[3][1]
    np.testing.assert_array_equal(picks[1][0], picks[3][0])
    assert len({r["cost"] for r in picks[3][2]}) == 4  # four different worlds, not one repeated
    assert final_workers(smoke_cfg.optimizer) == min(os.cpu_count() or 1, 16)  # this suite runs on the CPU


def test_final_selection_runs_on_the_host_cpu_under_a_gpu_default(smoke_cfg, smoke_rollout, tmp_path, monkeypatch):
    """[optimizer] final_device = "cpu" where the default backend is a GPU (faked: the CPU's own calls then
    stand for it): every single-world call, on the caller's thread and the workers', runs inside
    ``jax.default_device(CPU)`` on a rollout built for the CPU, on one thread per core, and gives the rows
    of the plain CPU selection; "default" keeps one thread on the default device."""
    import jax

    from reflexjax import optimize as om
    from reflexjax.config import override
    from reflexjax.optimize import final_backend, final_workers

    x0 = np.asarray(Optimizer(smoke_cfg, tmp_path / "a", rollout=smoke_rollout[0]).x0)
    top = (tuple(x0 * np.float32(0.7)),)
    host = RunState(0, 0, 4, 0, float("inf"), tuple(x0), 0.0, mean=tuple(x0 * np.float32(1.3)), top_params=top)
    plain = Optimizer(override(smoke_cfg, "optimizer", final_workers=1), tmp_path / "p", rollout=smoke_rollout[0])
    _, _, chosen, rows = plain.select_final(host)
    opt = Optimizer(smoke_cfg, tmp_path / "g", rollout=smoke_rollout[0])
    seen, real = [], om.evaluate_raw

    def spy(*a, **k):
        seen.append(str(jax.config.jax_default_device))
        return real(*a, **k)

    monkeypatch.setattr(om, "evaluate_raw", spy)
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert final_backend(opt.cfg.optimizer) == "cpu"
    assert final_workers(opt.cfg.optimizer) == min(os.cpu_count() or 1, 16)
    assert final_backend(override(smoke_cfg, "optimizer", final_device="default").optimizer) == "gpu"
    assert final_workers(override(smoke_cfg, "optimizer", final_device="default").optimizer) == 1
    _, _, chosen_g, rows_g = opt.select_final(host)
    assert opt.final_rollout() is not smoke_rollout[0] and opt.final_rollout().cfg.muscle_unroll == 1
    assert seen == ["cpu:0"] * 3  # best so far (this thread), mean and last_generation_0 (the workers)
    assert rows_g == rows and chosen_g == chosen
