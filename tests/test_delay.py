"""Tests of the ring-buffer delay lines (spec §3)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reflexjax.delay import (
    MUSCLE_DELAY_S,
    T_L,
    T_M,
    T_S,
    T_SS,
    T_TARGET,
    T_TRUNK,
    DelayLine,
    delay_init,
    delay_step,
    muscle_delay_steps,
    steps_for,
)
from reflexjax.errors import UserError

DTS = (0.5e-3, 1.25e-3, 2.5e-3)
# single delay classes of §3 and pathway totals (afferent + efferent)
CLASSES_MS = (2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0)
N_T = 60  # steps simulated per scan (> T0 + the longest delay, 40 steps of 0.5 ms)
T0 = 9  # impulse time (step index); larger than no delay, so "init before" is tested for small d too


def _run(line: DelayLine, xs: jax.Array) -> jax.Array:
    def body(ln, x):
        ln, y = delay_step(ln, x, ln.delays)
        return ln, y

    return jax.lax.scan(body, line, xs)[1]


run = jax.jit(_run)


def test_constants():
    assert (T_S, T_M, T_L, T_SS) == (2.5e-3, 5e-3, 10e-3, 15e-3)
    assert T_TRUNK == pytest.approx(17.5e-3) and T_TARGET == pytest.approx(17.5e-3)
    expected = [2.5e-3] * 6 + [5e-3] * 2 + [10e-3] * 3  # HAB…RF t_s; VAS, BFSH t_m; GAS, SOL, TA t_l
    np.testing.assert_array_equal(MUSCLE_DELAY_S, expected)
    assert muscle_delay_steps(0.5e-3) == (5,) * 6 + (10,) * 2 + (20,) * 3


@pytest.mark.parametrize("dt", DTS)
def test_steps_for_exact(dt):
    for ms in CLASSES_MS:
        n = steps_for(ms * 1e-3, dt)
        assert n == round(ms * 1e-3 / dt) and abs(n * dt - ms * 1e-3) < 1e-12
    assert steps_for(0.0, dt) == 0


def test_steps_for_spec_numbers():
    # §2.1 MJX note: 2.5/5/10/15 ms = 5/10/20/30 steps of 0.5 ms; 17.5 ms = 35 steps
    assert [steps_for(d, 0.5e-3) for d in (T_S, T_M, T_L, T_SS, T_SS + T_S)] == [5, 10, 20, 30, 35]
    assert [steps_for(d, 1.25e-3) for d in (T_S, T_M, T_L, T_SS, T_SS + T_S)] == [2, 4, 8, 12, 14]
    assert [steps_for(d, 2.5e-3) for d in (T_S, T_M, T_L, T_SS, T_SS + T_S)] == [1, 2, 4, 6, 7]


def test_steps_for_rejects():
    with pytest.raises(UserError) as e:
        steps_for(T_S, 0.7e-3)
    msg = str(e.value)
    assert msg == "control step 0.7 ms cannot realise the 2.5 ms delay t_s (needs a whole number of steps)"
    assert "\n" not in msg
    with pytest.raises(UserError, match="t_ss \\+ t_s"):
        steps_for(17.5e-3, 2e-3)
    with pytest.raises(UserError, match="stance flag"):
        steps_for(T_M, 3e-3, "stance flag")
    with pytest.raises(UserError):
        steps_for(T_S, 1e-3)
    with pytest.raises(UserError):
        steps_for(T_S, 0.0)
    with pytest.raises(UserError):
        steps_for(-1e-3, 0.5e-3)
    with pytest.raises(UserError):
        muscle_delay_steps(2e-3)  # 2.5 ms is not a multiple of 2 ms


@pytest.mark.parametrize("dt", DTS)
def test_impulse_every_class(dt):
    """An impulse on each channel appears exactly d steps later; init before d, baseline after."""
    delays = tuple(steps_for(ms * 1e-3, dt) for ms in CLASSES_MS)
    assert max(delays) < N_T - T0
    n_ch = len(delays)
    init = jnp.arange(1.0, n_ch + 1.0) * 10.0  # distinct per-channel init values 10, 20, …
    base = -1.0
    xs = jnp.full((N_T, n_ch), base).at[T0].set(5.0)
    ys = np.asarray(run(delay_init(delays, init), xs))
    for ch, d in enumerate(delays):
        y = ys[:, ch]
        np.testing.assert_array_equal(y[:d], init[ch])  # t < d: init
        np.testing.assert_array_equal(y[d : T0 + d], base)  # baseline arrives after d steps
        assert y[T0 + d] == 5.0  # the impulse: exactly d steps later …
        assert y[T0 + d - 1] != 5.0 and y[T0 + d + 1] != 5.0  # … not one step earlier or later
        np.testing.assert_array_equal(y[T0 + d + 1 :], base)


@pytest.mark.parametrize("dt", DTS)
def test_pathway_totals(dt):
    """Afferent line then efferent line: totals of §3 (e.g. RF V → BFSH 7.5 ms, M9 → GAS 12.5 ms)."""
    pathways = {  # name: (afferent, efferent, total) in s
        "SOL F+ -> SOL": (T_L, T_L, 20e-3),
        "RF V -> BFSH (M7)": (T_S, T_M, 7.5e-3),
        "VAS V -> RF (M8)": (T_M, T_S, 7.5e-3),
        "BFSH L -> VAS (M2)": (T_M, T_M, 10e-3),
        "M9 -> GAS": (T_S, T_L, 12.5e-3),
        "GLU F+ -> GLU": (T_S, T_S, 5e-3),
        "trunk PD -> HFL": (T_SS + T_S, T_S, 20e-3),
    }
    aff = tuple(steps_for(a, dt) for a, _, _ in pathways.values())
    eff = tuple(steps_for(e, dt) for _, e, _ in pathways.values())
    totals = [steps_for(t, dt) for *_, t in pathways.values()]
    n_ch = len(aff)

    @jax.jit
    def chain(xs):
        def body(carry, x):
            la, le = carry
            la, y = delay_step(la, x, aff)
            le, z = delay_step(le, y, eff)
            return (la, le), z

        carry = (delay_init(aff, jnp.zeros(n_ch)), delay_init(eff, jnp.zeros(n_ch)))
        return jax.lax.scan(body, carry, xs)[1]

    ys = np.asarray(chain(jnp.zeros((N_T, n_ch)).at[T0].set(1.0)))
    for ch, total in enumerate(totals):
        assert np.flatnonzero(ys[:, ch]).tolist() == [T0 + total], list(pathways)[ch]


def test_zero_delay_passthrough_and_mixed():
    line = delay_init((0, 1, 3), jnp.array([9.0, 8.0, 7.0]))
    ys = []
    for t in range(6):
        line, y = delay_step(line, jnp.full((3,), float(t)), (0, 1, 3))
        ys.append(np.asarray(y))
    expected = [[0, 8, 7], [1, 0, 7], [2, 1, 7], [3, 2, 0], [4, 3, 1], [5, 4, 2]]
    np.testing.assert_array_equal(np.array(ys), expected)


def test_all_zero_delays_and_trailing_dims():
    line = delay_init((0, 0), jnp.zeros((2, 11)))
    x = jnp.arange(22.0).reshape(2, 11)
    line, y = delay_step(line, x)
    np.testing.assert_array_equal(y, x)
    # channels with trailing dims: (C, 11) with per-channel delays 1 and 2
    line = delay_init((1, 2), jnp.ones((2, 11)))
    outs = []
    for t in range(4):
        line, y = delay_step(line, jnp.full((2, 11), float(t)))
        outs.append(np.asarray(y)[:, 0])
    np.testing.assert_array_equal(np.array(outs), [[1, 1], [0, 1], [1, 0], [2, 1]])


def test_static_delays_and_pytree():
    line = delay_init((2, 5), jnp.zeros(2))
    leaves = jax.tree_util.tree_leaves(line)
    assert len(leaves) == 2  # buf and idx only; delays are static
    assert line.buf.shape == (5, 2)
    with pytest.raises(ValueError):
        delay_step(line, jnp.zeros(2), (2, 4))
    with pytest.raises(ValueError):
        delay_init((1, 2), jnp.zeros(3))
    with pytest.raises(ValueError):
        delay_init((1, -1), jnp.zeros(2))


def test_vmap_over_worlds():
    """A batch of delay lines (one per world) with the same static delays."""
    lines = jax.vmap(lambda v: delay_init((1, 3), v))(jnp.arange(8.0)[:, None] * jnp.ones((8, 2)))
    step = jax.jit(jax.vmap(lambda ln, x: delay_step(ln, x, (1, 3))))
    xs = jnp.full((8, 2), 100.0)
    for _ in range(3):
        lines, y = step(lines, xs)
    np.testing.assert_array_equal(y[:, 0], 100.0)  # d = 1 arrived
    np.testing.assert_array_equal(y[:, 1], jnp.arange(8.0))  # d = 3: still init of each world
    lines, y = step(lines, xs)
    np.testing.assert_array_equal(y, 100.0)
