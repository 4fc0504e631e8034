"""Skipping fallen worlds (``[evaluation] skip_fallen``, ``RolloutConfig.skip_block``; rollout._skipping_fallen)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from reflexjax import rollout as ro_mod
from reflexjax.evaluate import SKIP_BLOCK, build_rollout, skip_block
from reflexjax.rollout import Rollout


@struct.dataclass
class _Met:
    alive: jax.Array


@struct.dataclass
class _State:
    t: jax.Array
    metrics: _Met
    x: jax.Array  # advanced by length · ctrl + scn per chunk while alive
    runs: jax.Array  # chunks in which the world's block ran


def _fake_steps(carry, length, ctrl, scn):
    """A stand-in for ``Rollout.run``'s steps: a fallen world stays as it is (like ``_freeze_fallen``),
    every world of a block that runs counts the run."""
    s, td, w = carry
    x = jnp.where(s.metrics.alive, s.x + length * ctrl + scn, s.x)
    return s.replace(x=x, t=s.t + length * s.metrics.alive, runs=s.runs + 1), td + 1, w


def test_blocks_run_alive_first_and_skip_all_fallen_blocks():
    n, blocks = 8, 4  # 4 blocks of 2; worlds 1, 2, 4, 6 and 7 have fallen
    alive = jnp.array([True, False, False, True, False, True, False, False])
    st = _State(t=jnp.zeros(n, jnp.int32), metrics=_Met(alive), x=jnp.zeros(n), runs=jnp.zeros(n, jnp.int32))
    ctrl = jnp.arange(n, dtype=jnp.float32)  # world k moves by 10 k + 100 k per chunk of 10 steps
    scn = 100.0 * jnp.arange(n, dtype=jnp.float32)
    run = ro_mod._skipping_fallen(_fake_steps, ctrl, scn, blocks)
    out, td, _ = jax.jit(run, static_argnums=1)((st, jnp.zeros(n, jnp.int32), None), 10)
    # every world got back its own state, advanced with its own ctrl and scn while alive
    np.testing.assert_array_equal(out.x, np.where(alive, 110.0 * np.arange(n), 0.0))
    np.testing.assert_array_equal(out.t, np.where(alive, 10, 0))
    # alive first (stable): blocks (0, 3), (5, 1), (2, 4), (6, 7); the last two are all fallen and skipped
    np.testing.assert_array_equal(out.runs, [1, 1, 0, 1, 0, 1, 0, 0])
    np.testing.assert_array_equal(td, out.runs)
    # seven living worlds need all 4 blocks (≥ BLOCKED_BELOW of them): all eight run at once
    st = st.replace(metrics=_Met(jnp.ones(n, bool).at[4].set(False)))
    out, _, _ = jax.jit(run, static_argnums=1)((st, jnp.zeros(n, jnp.int32), None), 10)
    np.testing.assert_array_equal(out.runs, np.ones(n))
    # the same in two groups of two blocks, one group after the other: each world with its own ctrl and scn
    grouped = ro_mod._skipping_fallen(_fake_steps, ctrl, scn, blocks, groups=2)
    out, _, _ = jax.jit(grouped, static_argnums=1)((st, jnp.zeros(n, jnp.int32), None), 10)
    np.testing.assert_array_equal(out.runs, np.ones(n))
    np.testing.assert_array_equal(out.x, np.where(np.arange(n) == 4, 0.0, 110.0 * np.arange(n)))


def test_padding_worlds_have_fallen_and_are_dropped():
    st = _State(t=jnp.zeros(5, jnp.int32), metrics=_Met(jnp.ones(5, bool)), x=jnp.arange(5.0), runs=jnp.zeros(5))
    padded = ro_mod._pad_dead(st, 4)
    assert padded.x.shape == (8,)
    np.testing.assert_array_equal(padded.metrics.alive, [True] * 5 + [False] * 3)
    assert ro_mod._n_blocks(144, 32) == (4, 1) and ro_mod._n_blocks(31, 32) == (1, 1)
    assert ro_mod._n_blocks(64, 0) == (1, 1) and ro_mod._n_blocks(128, 16) == (8, 1)
    # past 8 blocks they run in groups of at most 8 (≤ 128 worlds per call): 13 blocks become 14 in 2 groups
    assert ro_mod._n_blocks(144, 16) == (10, 2) and ro_mod._n_blocks(208, 16) == (14, 2)
    assert ro_mod._n_blocks(384, 16) == (24, 3) and ro_mod._n_blocks(4096, 16) == (256, 32)


def test_skip_block_follows_the_backend():
    assert skip_block("off") == 0 and skip_block("on") == SKIP_BLOCK
    assert skip_block("auto") == (SKIP_BLOCK if jax.default_backend() == "cpu" else 0)


def test_skipping_fallen_worlds_matches_running_them(smoke_cfg):
    """Four worlds, two of which diverge at once (an initial speed past MAX_SPEED), in blocks of one world
    (the first chunk runs all four at once, the others two blocks): the two that walk (one of them pushed)
    end where they end when every world runs every step (the dynamics amplify the last bit of a float,
    which differs between compiled variants, so within 5 mm after 0.3 s), and the two that diverged stay
    at their first step."""
    base = build_rollout(smoke_cfg, duration=0.3)
    mk = lambda b: Rollout(
        base.body, dataclasses.replace(base.cfg, chunk=0.05, skip_block=b), smoke_cfg.initial, n_tiles=base.n_tiles
    )
    raw = jnp.broadcast_to(jnp.asarray(base_params(), jnp.float32), (4, 82))
    scn = jax.tree.map(lambda a: jnp.broadcast_to(a, (4, *jnp.shape(a))), base.scenario())
    scn = scn.replace(  # world 2 is pushed forward during the run: its scenario must stay with it
        v0_offset=jnp.array([0.0, 12.0, 0.0, 12.0], jnp.float32),
        push_force=jnp.zeros((4, 3)).at[2, 0].set(300.0),
        push_t0=jnp.full(4, 0.05),
        push_t1=jnp.full(4, 0.25),
    )
    every, skipped = (jax.block_until_ready(mk(b).make_world_fn()(raw, scn)) for b in (0, 1))
    np.testing.assert_array_equal(every.fell, [False, True, False, True])
    np.testing.assert_array_equal(skipped.fell, every.fell)
    np.testing.assert_array_equal(skipped.steps_executed, every.steps_executed)
    np.testing.assert_allclose(skipped.distance[::2], every.distance[::2], atol=5e-3)
    np.testing.assert_allclose(skipped.energy, every.energy, rtol=0.02)
    assert float(every.distance[2] - every.distance[0]) > 0.02  # the two walkers differ: no mix-up passes


def base_params() -> np.ndarray:
    from reflexjax import params as prm

    return np.asarray(prm.default_raw(), np.float32)
