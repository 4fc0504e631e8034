"""Rollout (spec §4.8, §7): finite short rollouts, fall masking, NaN isolation, cost ordering."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reflexjax import params as prm
from reflexjax.cost import C0, D_MAX, X_MAX, branch, cost_eqn1
from reflexjax.rollout import Summary


@pytest.fixture(scope="module")
def batch_result(smoke_rollout):
    """Four worlds in one call: the public vector, two perturbations and one NaN-poisoned set."""
    ro, fn = smoke_rollout
    raw0 = prm.default_raw().astype(np.float32)
    rng = np.random.default_rng(0)
    pop = np.stack([raw0, raw0 + 0.05 * rng.standard_normal(82), raw0 + 0.05 * rng.standard_normal(82), raw0])
    pop = pop.astype(np.float32)
    pop[3, 15] = np.nan  # G_VAS1 = NaN: this world must fall at once and poison nothing
    s = jax.tree.map(np.asarray, fn(jnp.asarray(pop)))
    s_clean = jax.tree.map(np.asarray, fn(jnp.asarray(pop[[0, 1, 2, 0]])))
    return ro, pop, s, s_clean


def test_short_rollout_finite(batch_result):
    ro, pop, s, _ = batch_result
    for name, v in s.__dict__.items():
        assert np.all(np.isfinite(v[:3])), name
    assert s.duration[0] == pytest.approx(1.0)
    assert s.steps_executed[0] == ro.n_steps
    assert not s.fell[0]  # the public vector survives its first second
    assert s.distance[0] > 0.5  # it starts at 1.3 m/s and moves forward
    assert s.energy[0] > 0


def test_step_unroll_changes_no_result(smoke_cfg, batch_result):
    """[body] step_unroll = 2 (two control steps per time-loop iteration, 400 steps): the same four worlds
    give the same summary up to float rounding (another compiled program: 1.4 µm in distance after 1 s), with
    the same steps, falls and touch-down counts."""
    import dataclasses

    from reflexjax.rollout import Rollout

    ro, pop, _, s_clean = batch_result
    two = Rollout(ro.body, dataclasses.replace(ro.cfg, step_unroll=2), smoke_cfg.initial, n_tiles=ro.n_tiles)
    s = jax.tree.map(np.asarray, two.make_batch_fn()(jnp.asarray(pop[[0, 1, 2, 0]])))
    for name, v in s.__dict__.items():
        want = getattr(s_clean, name)
        if np.issubdtype(v.dtype, np.floating):
            np.testing.assert_allclose(v, want, rtol=1e-4, atol=1e-5, err_msg=name)
        else:
            np.testing.assert_array_equal(v, want, err_msg=name)


def test_nan_world_falls_and_poisons_nothing(batch_result):
    ro, pop, s, s_clean = batch_result
    # a diverged world ends like a fall at its last good state (here after 11 steps: a few mm of distance)
    assert s.fell[3] and s.diverged[3] and s.duration[3] < 0.01 and 0.0 <= s.distance[3] < 0.01
    assert not s.diverged[:3].any()
    for name in ("distance", "energy", "speed", "cost_of_transport", "fell", "steps"):
        np.testing.assert_array_equal(getattr(s, name)[:3], getattr(s_clean, name)[:3], err_msg=name)
    cost = np.asarray(cost_eqn1(jax.tree.map(jnp.asarray, s), 1.2))
    assert np.all(np.isfinite(cost))
    assert branch(cost[3]) == 2


def _summary(**kw) -> Summary:
    base = dict(
        fell=False,
        diverged=False,
        fall_time=20.0,
        duration=20.0,
        distance=24.0,
        steady=True,
        steps=30,
        v_avg=np.array([1.2, 0.0]),
        speed=1.2,
        cost_of_transport=5.0,
        cot_total=5.0,
        energy=1.0,
        d_steady=0.05,
        yaw_rate=0.0,
        heading_change=0.0,
        walk_direction=0.0,
        steps_executed=1,
    )
    base.update(kw)
    return Summary(**{k: jnp.asarray(v) for k, v in base.items()})


def test_cost_eqn1_ordering_and_values():
    steady = _summary()
    assert float(cost_eqn1(steady, 1.2)) == pytest.approx(5.0, rel=1e-6)
    slow = _summary(v_avg=np.array([1.0, 0.1]))
    assert float(cost_eqn1(slow, 1.2)) == pytest.approx(100 * np.hypot(0.2, 0.1) + 5.0, rel=1e-5)
    unsteady = _summary(steady=False, d_steady=0.7)
    assert float(cost_eqn1(unsteady, 1.2)) == pytest.approx(C0 + 0.7)
    fell = _summary(fell=True, steady=False, distance=3.0)
    assert float(cost_eqn1(fell, 1.2)) == pytest.approx(2 * C0 - 3.0)
    # worst cases of each branch keep the order (a) > (b) > (c)
    worst_c = _summary(v_avg=np.array([1e6, 0.0]), cost_of_transport=1e9)
    best_b = _summary(steady=False, d_steady=0.0)
    worst_b = _summary(steady=False, d_steady=1e12)
    best_a = _summary(fell=True, distance=1e12)
    assert float(cost_eqn1(worst_c, 1.2)) < float(cost_eqn1(best_b, 1.2))
    assert float(cost_eqn1(worst_b, 1.2)) < float(cost_eqn1(best_a, 1.2))
    assert float(cost_eqn1(best_a, 1.2)) >= 2 * C0 - X_MAX > C0 + D_MAX
    nan = _summary(fell=True, distance=np.nan)
    assert np.isfinite(float(cost_eqn1(nan, 1.2)))


@pytest.mark.parametrize("kind", ["eqn1", "turn", "heading"])
def test_min_distance_scores_a_short_non_faller_as_a_fall(kind):
    """[evaluation] min_distance: a world that ends upright short of the goal costs a fall at its distance
    (branch (a)); past the goal, and for fallers, eqn (1) is unchanged; 0 turns it off."""
    from reflexjax.cost import cost_for

    def c(s, md):
        return float(cost_for(kind, s, 1.2, 100.0, 50.0, min_distance=md))

    shuffler = _summary(steady=False, d_steady=0.7, distance=11.0)  # slow, never falls
    walker = _summary(fell=True, steady=False, distance=25.0)  # walks 25 m, then falls
    assert c(shuffler, 0.0) == pytest.approx(C0 + 0.7) and c(shuffler, 0.0) < c(walker, 0.0)  # eqn (1) as printed
    assert c(shuffler, 24.0) == pytest.approx(2 * C0 - 11.0) and c(shuffler, 24.0) > c(walker, 24.0)
    assert c(walker, 24.0) == c(walker, 0.0) == pytest.approx(2 * C0 - 25.0)
    far = _summary(steady=False, d_steady=0.7, distance=30.0)
    assert c(far, 24.0) == pytest.approx(C0 + 0.7)
    steady = _summary(distance=30.0)
    assert c(steady, 24.0) == c(steady, 0.0) < C0
    short_steady = _summary(distance=20.0)  # steady but short of the goal: a fall at 20 m
    assert c(short_steady, 24.0) == pytest.approx(2 * C0 - 20.0)


def test_cost_heading_uses_walking_direction():
    """Direction change cost (docs/unsteady.md): the path direction of the last six steps, not the trunk yaw."""
    from reflexjax.cost import cost_for

    tgt = np.radians(50.0)
    turned = _summary(
        v_avg=np.array([1.2 * np.cos(0.5), 1.2 * np.sin(0.5)]), walk_direction=0.5, heading_change=1.5
    )  # trunk yaw at the end is irrelevant
    assert float(cost_for("heading", turned, 1.2, 100.0, 50.0)) == pytest.approx(5.0 + 100 * (tgt - 0.5), rel=1e-5)
    past = _summary(walk_direction=1.0)
    assert float(cost_for("heading", past, 1.2, 100.0, 50.0)) == pytest.approx(5.0, rel=1e-5)
    right = _summary(walk_direction=-0.2)  # a right turn is further from a left target than straight walking
    assert float(cost_for("heading", right, 1.2, 100.0, 50.0)) == pytest.approx(5.0 + 100 * (tgt + 0.2), rel=1e-5)
    fell = _summary(fell=True, steady=False, distance=3.0)
    assert float(cost_for("heading", fell, 1.2, 100.0, 50.0)) == pytest.approx(2 * C0 - 3.0)
    unsteady = _summary(steady=False, d_steady=0.7)
    assert float(cost_for("heading", unsteady, 1.2, 100.0, 50.0)) == pytest.approx(C0 + 0.7)


def test_schedule_switches_at_heel_strikes(smoke_cfg, batch_result):
    """Spec §8 unsteady behaviours: set 0 until switch_time, then one more set per touch-down.

    The public vector's smoke run touches down at 0.06 s and 0.58 s; with switch_time = 0.2 s the
    second set takes over at 0.58 s and the third never comes. A schedule of equal sets is the plain
    rollout bit for bit.
    """
    from reflexjax.config import override
    from reflexjax.evaluate import build_rollout

    _, pop, _, s_clean = batch_result
    cfg = override(smoke_cfg, "schedule", switch_time=0.2, steps=1)
    ro = build_rollout(cfg)
    assert ro.switch_steps == 400
    p0, p1 = pop[0], pop[1]
    x = np.asarray(prm.clip_raw(p0 * 0.7))  # a very different set
    seqs = np.stack([[p0, p0, p0], [p1, p1, p1], [p0, p0, x], [p0, x, x]]).astype(np.float32)
    s = jax.tree.map(np.asarray, ro.make_batch_fn()(jnp.asarray(seqs)))
    assert s_clean.steps[0] == 2
    for f in ("distance", "energy", "steps", "heading_change", "fell"):
        got, ref = getattr(s, f), getattr(s_clean, f)
        np.testing.assert_array_equal(got[[0, 1]], ref[[0, 1]], err_msg=f)
        np.testing.assert_array_equal(got[2], ref[0], err_msg=f)  # set 2 never starts within 1 s
    assert abs(float(s.energy[3]) - float(s_clean.energy[0])) > 1.0  # set 1 took over at the second touch-down


def test_scheduled_control_index():
    from reflexjax.rollout import scheduled_control

    seq = jax.vmap(prm.to_control)(jnp.asarray(np.stack([prm.default_raw() * f for f in (1.0, 0.9, 0.8)]), jnp.float32))
    leaf = lambda c: np.concatenate([np.ravel(a) for a in jax.tree.leaves(c)])
    ref = [leaf(jax.tree.map(lambda a, k=k: a[k], seq)) for k in range(3)]
    assert not np.array_equal(ref[0], ref[1]) and not np.array_equal(ref[1], ref[2])
    for k, want in ((-3, 0), (0, 0), (1, 1), (2, 2), (7, 2)):
        np.testing.assert_array_equal(leaf(scheduled_control(seq, jnp.asarray(k))), ref[want])
    both = jax.tree.map(lambda a: jnp.stack([a, a]), seq)
    got = scheduled_control(both, jnp.asarray([0, 5]))
    np.testing.assert_array_equal(leaf(jax.tree.map(lambda a: a[0], got)), ref[0])
    np.testing.assert_array_equal(leaf(jax.tree.map(lambda a: a[1], got)), ref[2])


def test_afferent_channels_by_name():
    """The afferent line's named channels tile it in order, with the delays of docs/ARCHITECTURE.md."""
    from reflexjax import delay as dl
    from reflexjax.rollout import AFFERENT_CHANNELS, _aff_layout

    dt = 0.0025
    delays, init, sl = _aff_layout(dt)
    assert list(sl) == [name for name, *_ in AFFERENT_CHANNELS]
    assert sl["lce"].start == 0 and sl["sel_alpha_f"].stop == len(delays) == len(init) == 22 * 3 + 2 * 12
    assert all(a.stop == b.start for a, b in zip(list(sl.values())[:-1], list(sl.values())[1:], strict=True))
    steps = lambda t: round(t / dt)
    d = lambda name: set(delays[sl[name]])
    assert d("stance") == d("sel_alpha_s") == d("sel_alpha_f") == {steps(dl.T_M)}  # selector's leg angles: t_m
    assert d("load") == {steps(dl.T_S)} and d("sel_tgt_s") == {steps(dl.T_SS)}
    assert d("theta") == d("alpha_tgt_f") == {steps(dl.T_SS + dl.T_S)}
    assert delays[sl["lce"]] == tuple(np.tile(dl.muscle_delay_steps(dt), 2))


def test_run_rejects_record_with_chunks(smoke_rollout):
    ro, _ = smoke_rollout
    st = ro.init(jnp.asarray(prm.default_raw(), jnp.float32))
    with pytest.raises(ValueError, match="record needs"):
        ro.run(st, prm.to_control(prm.default_raw()), ro.scenario(), 4, record=lambda s, r: s.t, chunk=2)


def test_turn_direction_right_mirrors_the_turning_costs():
    """[evaluation] turn_direction = "right": the turn and heading costs of a right turn equal those of the
    mirrored left turn (ω → −ω, Δψ → −Δψ); a left turn is then penalised as a right one was."""
    from reflexjax.cost import YAW_MAX, cost_for

    left = _summary(yaw_rate=0.2, walk_direction=0.6)
    right = _summary(yaw_rate=-0.2, walk_direction=-0.6)
    for kind in ("turn", "heading"):
        assert float(cost_for(kind, right, 1.2, 100.0, 50.0, direction=-1.0)) == pytest.approx(
            float(cost_for(kind, left, 1.2, 100.0, 50.0))
        )
    assert float(cost_for("turn", right, 1.2, 100.0, direction=-1.0)) == pytest.approx(
        5.0 + 100.0 * (YAW_MAX - 0.2), rel=1e-5
    )
    assert float(cost_for("turn", left, 1.2, 100.0, direction=-1.0)) == pytest.approx(
        5.0 + 100.0 * (YAW_MAX + 0.2), rel=1e-5
    )
    tgt = np.radians(50.0)
    assert float(cost_for("heading", left, 1.2, 100.0, 50.0, direction=-1.0)) == pytest.approx(
        5.0 + 100.0 * (tgt + 0.6), rel=1e-5
    )
