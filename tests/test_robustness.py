"""Robustness tests (spec §8, Table 1) on tiny settings: one compile for the terrain, one for the pushes."""

from __future__ import annotations

import argparse
import csv
import math

import numpy as np
import pytest

from reflexjax import robustness as rb
from reflexjax.errors import UserError
from reflexjax.evaluate import load_run

GAIT = "experiments/results/walk_1p2/best_params.json"


@pytest.fixture(scope="module")
def gait(root):
    raw, cfg, _ = load_run(root / GAIT)
    return raw, cfg


def _rows(path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# --- no compile --------------------------------------------------------------------------------------------


def test_parse_and_user_errors(tmp_path) -> None:
    assert rb.parse_numbers("0, 2,4", "--heights") == [0.0, 2.0, 4.0]
    assert rb.parse_directions("forward,Lateral") == ["forward", "lateral"]
    for bad in ("0,a", "0,-2", "", "1,,2", "nan", "2,2"):
        with pytest.raises(UserError):
            rb.parse_numbers(bad, "--heights", 0.0, 30.0)
    with pytest.raises(UserError):
        rb.parse_directions("forward,up")
    p = argparse.ArgumentParser()
    rb.register(p.add_subparsers(dest="cmd"))
    a = p.parse_args(["robustness", "terrain", "x.json"])
    assert (a.trials, a.heights, a.out, a.seed, a.duration) == (20, "0,2,4,6,8,10", "out/robustness_terrain", 0, None)
    assert a.func is rb.terrain_command
    a = p.parse_args(["robustness", "push", "x.json"])
    assert (a.onsets, a.iters, a.max_impulse, a.out) == ("0,10,20,30,40", 8, 150.0, "out/robustness_push")
    assert a.directions.split(",") == list(rb.DIRECTIONS)
    assert a.func is rb.push_command
    for argv in (
        ["terrain", "x.json", "--trials", "0"],
        ["terrain", "x.json", "--heights", "0,-1"],
        ["push", "x.json", "--directions", "up"],
        ["push", "x.json", "--iters", "0"],
    ):
        with pytest.raises(UserError):
            a = p.parse_args(["robustness", *argv])
            a.func(a)
    assert rb.main(["terrain", str(tmp_path / "missing.json")]) == 2


def test_terrain_profiles_bounded() -> None:
    prof = rb.terrain_profiles([0.0, 6.0], trials=3, seed=5)
    assert np.all(prof[0] == 0.0)
    x = rb.tr.grid_x(rb._trial_terrain(0.06))
    for k in range(3):
        h = prof[1, k]
        assert np.all(np.abs(h) <= 0.06 + 1e-7) and np.abs(h).max() > 0.03
        assert np.all(h[(x < rb.ROUGH_START) | (x >= rb.ROUGH_START + rb.ROUGH_LENGTH)] == 0.0)
    assert not np.array_equal(prof[1, 0], prof[1, 1])  # trials differ


def test_direction_vectors() -> None:
    np.testing.assert_allclose(rb.direction_vector("forward", 0.0), [1, 0, 0])
    np.testing.assert_allclose(rb.direction_vector("lateral", 0.0), [0, 1, 0], atol=1e-7)  # toward the left leg
    np.testing.assert_allclose(rb.direction_vector("medial", math.pi / 2), [1, 0, 0], atol=1e-7)
    np.testing.assert_allclose(rb.direction_vector("backward", math.pi / 2), [0, -1, 0], atol=1e-7)


def test_terrain_counts_add_up(tmp_path) -> None:
    """Each trial is counted once: crossed + fell (before crossing) + timeout = trials; a trial that crossed
    and fell afterwards counts as crossed and in 'fell_after_crossing'."""
    crossed = np.array([[True, True, False, False]])
    fell = np.array([[False, True, True, False]])
    z = np.zeros((1, 4))
    res = rb.TerrainResult(
        heights_cm=np.array([2.0]),
        seeds=np.arange(4),
        duration=33.3,
        x0=0.0,
        x_cross=31.0,
        distance=z + 20.0,
        fell=fell,
        fall_time=z,
        crossed=crossed,
        profile_max=z + 0.02,
        calls=[],
    )
    rb.write_terrain(res, tmp_path)
    (row,) = _rows(tmp_path / "terrain.csv")
    assert (row["crossed"], row["fell_before_crossing"], row["timeout"], row["fell_after_crossing"]) == (
        "2",
        "1",
        "1",
        "1",
    )
    assert row["survival_pct"] == "50.0"
    assert (row["survival_ci95_lo_pct"], row["survival_ci95_hi_pct"]) == ("15.0", "85.0")  # Wilson, 2 of 4
    line = rb.terrain_table(res).splitlines()[2].split()
    assert line[1:8] == ["2/4", "1", "1", "50", "90", "1", "15–85"]


def test_wilson_interval_known_values() -> None:
    """Wilson 95 % intervals for 20 trials (the paper's Table 1A sample size)."""
    lo, hi = rb.wilson_interval(np.array([0, 16, 20]), 20)
    np.testing.assert_allclose(lo, [0.0, 58.40, 83.89], atol=0.01)
    np.testing.assert_allclose(hi, [16.11, 91.93, 100.0], atol=0.01)


# --- one compile each --------------------------------------------------------------------------------------


def test_terrain_tiny(gait, tmp_path) -> None:
    raw, cfg = gait
    res = rb.run_terrain(raw, cfg, heights_cm=[0.0, 4.0], trials=2, duration=1.0, seed=3, verbose=False)
    assert res.crossed.shape == res.fell.shape == res.distance.shape == (2, 2)
    assert len(res.calls) == 1 and res.calls[0]["worlds"] == 4  # every trial in one call
    assert not res.crossed.any() and not res.fell.any()  # 1 s: neither fallen nor at x = 31 m
    assert np.all(np.isfinite(res.distance)) and np.all(res.distance > 0.5)
    # the rough stretch starts at x = 10 m: within 1 s every world walks on identical flat ground
    np.testing.assert_allclose(res.distance, res.distance[0, 0], atol=1e-4)
    assert np.all(res.profile_max[0] == 0.0) and np.all((res.profile_max[1] > 0) & (res.profile_max[1] <= 0.04 + 1e-6))
    files = rb.write_terrain(res, tmp_path)
    assert all(f.is_file() and f.stat().st_size > 0 for f in files)
    rows = _rows(tmp_path / "terrain.csv")
    assert [r["height_cm"] for r in rows] == ["0", "4"] and [r["paper_pct"] for r in rows] == ["100", "80"]
    assert all(r["trials"] == "2" and r["crossed"] == "0" and r["timeout"] == "2" for r in rows)
    trials = _rows(tmp_path / "terrain_trials.csv")
    assert len(trials) == 4 and [r["seed"] for r in trials] == ["3", "4", "3", "4"]
    assert all(math.isfinite(float(r["x_reached_m"])) for r in trials)
    assert "±4" in rb.terrain_table(res)


@pytest.fixture(scope="module")
def push_exp(gait):
    raw, cfg = gait
    return rb.PushExperiment(
        raw, cfg, onsets_pct=[20.0], directions=["forward"], post=0.5, t_hs=0.3, period=1.0, verbose=False
    )


def test_push_zero_survives_huge_falls(push_exp) -> None:
    assert push_exp.t_on[0] == pytest.approx(0.5)
    ok0, ft0 = push_exp.survived(np.array([0.0]))
    ok1, ft1 = push_exp.survived(np.array([2000.0]))  # 10 kN for 0.2 s
    assert ok0[0] and np.isnan(ft0[0])
    assert not ok1[0] and push_exp.t_on[0] <= ft1[0] < push_exp.t_end[0]


def test_push_window_steps(push_exp) -> None:
    """The push acts on exactly 0.2 s / dt control steps (t = step × dt in float32, as the rollout computes it)."""
    scn = push_exp.scenarios(np.array([10.0]))
    dt = push_exp.ro.dt
    t = np.arange(push_exp.ro.n_steps, dtype=np.float32) * np.float32(dt)
    on = (t >= np.asarray(scn.push_t0[1])) & (t < np.asarray(scn.push_t1[1]))
    assert on.sum() == push_exp.n_win == round(0.2 / dt) and np.flatnonzero(on)[0] == push_exp.k_on[0]
    np.testing.assert_allclose(np.asarray(scn.push_force[1]) * on.sum() * dt, [10.0, 0.0, 0.0], rtol=1e-5)
    assert not np.any(np.asarray(scn.push_force[0]))  # world 0: the unpushed control


def test_push_bisection_csv(push_exp, tmp_path) -> None:
    res = rb.bisect_pushes(push_exp, iters=1, max_impulse=4000.0)  # one round: 2000 N·s falls
    assert res.survived_ns[0] == 0.0 and res.failed_ns[0] == 2000.0 and not res.censored[0]
    files = rb.write_push(res, tmp_path)
    assert all(f.is_file() and f.stat().st_size > 0 for f in files)
    rows = _rows(tmp_path / "push.csv")
    assert [(r["onset_pct"], r["direction"], r["paper_Ns"]) for r in rows] == [("20", "forward", "52")]
    assert all(math.isfinite(float(rows[0][k])) for k in ("onset_s", "impulse_Ns", "force_N", "fall_impulse_Ns"))
    assert "52" in rb.push_table(res)
