"""Tests of reflexjax.metabolic (spec §7.2)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reflexjax import metabolic as E
from reflexjax import muscle as M

step_lmtu = jax.jit(M.step_lmtu, static_argnames=("n_sub", "unroll"))
models = {name: jax.jit(fn) for name, fn in E.MODELS.items()}
terms = jax.jit(E.umberger2003_terms)


def _out(**kw: float | np.ndarray) -> M.MuscleOut:
    """A (2, 11) MuscleOut with the given fields broadcast (defaults: isometric at l̃ = 1, A = 0.5)."""
    base = {"F": 0.0, "F_norm": 0.0, "lce_norm": 1.0, "vce_norm": 0.0, "v_ce": 0.0, "F_ce": 0.0,
            "f_l": 1.0, "A": 0.5, "stim": 0.5, "torque": 0.0}  # fmt: skip
    base.update(kw)
    shape = {"torque": (2, 4)}
    return M.MuscleOut(
        **{k: jnp.broadcast_to(jnp.asarray(v, jnp.float32), shape.get(k, (2, 11))) for k, v in base.items()}
    )


def _driven(A: float, dlmtu: float, n: int = 60) -> M.MuscleOut:
    """Muscle signals after n ms at activation A (held) with the MTU length changing at dlmtu (m/s)."""
    lce = jnp.broadcast_to(jnp.asarray(M.L_OPT, jnp.float32), (2, 11))
    lmtu = lce + jnp.asarray(M.L_SLACK * (1.0 + M.EPS_REF * math.sqrt(A)), jnp.float32)
    s = M.MuscleState(A=jnp.full((2, 11), A), lce=lce)
    u = jnp.full((2, 11), A)
    rate = jnp.full((2, 11), dlmtu)
    out = None
    for k in range(n):
        s, out = step_lmtu(s, u, lmtu + rate * (k * 1e-3), rate, 1e-3, n_sub=20)
    return out


def test_models_registry_and_shapes() -> None:
    assert set(E.MODELS) == {"umberger2003", "bhargava2004"}
    out = _out()
    for fn in models.values():
        p = fn(out, out.stim)
        assert p.shape == (2, 11) and p.dtype == jnp.float32
    batched = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (5,) + x.shape), out)
    assert models["umberger2003"](batched, batched.stim).shape == (5, 2, 11)


def test_umberger_hand_computed_values() -> None:
    """SOL at u = A = 1, l̃ = 1, ṽ = −1 l_opt/s (spec §7.2 numbers)."""
    m = M.SOL
    ft = 1.0 - M.TYPE1[m]  # 0.19
    F_ce, v_ce = 2000.0, -0.04
    t = terms(_out(A=1.0, stim=1.0, vce_norm=-1.0, v_ce=v_ce, F_ce=F_ce), jnp.ones((2, 11)))
    h_am = (128.0 * ft + 25.0) * 1.5
    h_sl = ((100.0 / 4.8) * (1.0 - ft) + (153.0 / 12.0) * ft) * 1.5
    assert float(t.h_am[0, m]) == pytest.approx(h_am, rel=1e-5)
    assert float(t.h_sl[0, m]) == pytest.approx(h_sl, rel=1e-5)
    assert float(t.w_mech[0, m]) == pytest.approx(-F_ce * v_ce, rel=1e-5)
    assert float(t.total[0, m]) == pytest.approx(M.MASS[m] * (h_am + h_sl) + 80.0, rel=1e-5)
    # slow-twitch shortening heat saturates at 100 W/kg (before the fibre share): ṽ = −10 l_opt/s
    t = terms(_out(A=1.0, stim=1.0, vce_norm=-10.0), jnp.ones((2, 11)))
    want = (100.0 * (1.0 - ft) + (153.0 / 12.0) * 10.0 * ft) * 1.5
    assert float(t.h_sl[0, m]) == pytest.approx(want, rel=1e-5)
    # lengthening: α_L ṽ Ã S with α_L = 4 α_ST, linear in Ã
    t = terms(_out(A=0.5, stim=0.5, vce_norm=2.0), jnp.full((2, 11), 0.5))
    assert float(t.h_sl[0, m]) == pytest.approx(4.0 * (100.0 / 4.8) * 2.0 * 0.5 * 1.5, rel=1e-5)


def test_umberger_effective_excitation_and_length_scaling() -> None:
    # u > A: Ã = u;  u < A: Ã = (u + A)/2
    up = terms(_out(A=0.2, stim=0.8), jnp.full((2, 11), 0.8))
    down = terms(_out(A=0.8, stim=0.2), jnp.full((2, 11), 0.2))
    ft = 1.0 - M.TYPE1
    np.testing.assert_allclose(np.asarray(up.h_am[0]), (128 * ft + 25) * 0.8**0.6 * 1.5, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(down.h_am[0]), (128 * ft + 25) * 0.5**0.6 * 1.5, rtol=1e-5)
    # l̃ > 1: h_AM × (0.4 + 0.6 f_l) and h_SL × f_l; l̃ ≤ 1: unscaled
    fl = 0.5
    long = terms(_out(lce_norm=1.2, f_l=fl, vce_norm=-1.0), jnp.full((2, 11), 0.5))
    short = terms(_out(lce_norm=0.9, f_l=fl, vce_norm=-1.0), jnp.full((2, 11), 0.5))
    ref = terms(_out(lce_norm=1.0, f_l=1.0, vce_norm=-1.0), jnp.full((2, 11), 0.5))
    np.testing.assert_allclose(np.asarray(long.h_am), np.asarray(ref.h_am) * (0.4 + 0.6 * fl), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(long.h_sl), np.asarray(ref.h_sl) * fl, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(short.h_am), np.asarray(ref.h_am), rtol=1e-6)


def test_heat_floor_and_nonnegativity() -> None:
    """Umberger heat ≥ 1 W/kg always; Ė ≥ m·1 W/kg whenever Ẇ ≥ 0; Bhargava ≥ 0."""
    zero = _out(A=0.0, stim=0.0)
    t = terms(zero, zero.stim)
    np.testing.assert_allclose(np.asarray(t.heat), 1.0)
    np.testing.assert_allclose(np.asarray(t.total), np.broadcast_to(M.MASS, (2, 11)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(models["bhargava2004"](zero, zero.stim)), 0.0, atol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(5):
        kw = {
            "A": rng.uniform(0, 1, (2, 11)),
            "stim": rng.uniform(0, 1, (2, 11)),
            "lce_norm": rng.uniform(0.1, 3.0, (2, 11)),
            "f_l": rng.uniform(0, 1, (2, 11)),
            "vce_norm": rng.uniform(-12.0, 0.0, (2, 11)),
            "F_ce": rng.uniform(0, 8000, (2, 11)),
            "F": rng.uniform(0, 8000, (2, 11)),
        }
        kw["v_ce"] = kw["vce_norm"] * M.L_OPT
        out = _out(**kw)
        t = terms(out, out.stim)
        assert bool(jnp.all(t.heat >= 1.0)) and bool(jnp.all(t.w_mech >= 0.0))
        assert bool(jnp.all(t.total >= M.MASS * (1.0 - 1e-6)))
        assert bool(jnp.all(models["bhargava2004"](out, out.stim) >= 0.0))


def test_finite_for_extreme_inputs() -> None:
    rng = np.random.default_rng(1)
    vals = np.array([-1e30, -1e6, -12.0, -1.0, 0.0, 1e-8, 0.5, 1.0, 3.0, 1e6, 1e30], np.float32)
    fields = ("F", "F_norm", "lce_norm", "vce_norm", "v_ce", "F_ce", "f_l", "A", "stim")
    for _ in range(20):
        out = _out(**{k: rng.choice(vals, (2, 11)) for k in fields})
        for fn in models.values():
            assert bool(jnp.all(jnp.isfinite(fn(out, out.stim))))


def test_finite_on_muscle_model_outputs() -> None:
    """Metabolic power stays finite on what the muscle model emits over extreme states and motion."""
    rng = np.random.default_rng(2)
    phi = rng.uniform([-0.26, 1.57, 0.52, 1.22], [0.87, 4.0, 3.05, 2.27], (64, 2, 4)).astype(np.float32)
    s = M.MuscleState(
        A=jnp.asarray(rng.choice([0.0, 0.01, 1.0], (64, 2, 11)), jnp.float32),
        lce=jnp.asarray(rng.choice([0.1, 1.0, 3.0], (64, 2, 11)) * M.L_OPT, jnp.float32),
    )
    stim = jnp.asarray(rng.uniform(0, 1, (64, 2, 11)), jnp.float32)
    dphi = jnp.asarray(rng.choice([-20.0, 20.0], (64, 2, 4)), jnp.float32)
    run = jax.jit(lambda s: M.step(s, stim, phi, dphi, 1e-3, 2))
    for _ in range(5):
        s, out = run(s)
        for fn in models.values():
            assert bool(jnp.all(jnp.isfinite(fn(out, stim))))


@pytest.mark.parametrize("name", sorted(E.MODELS))
def test_power_increases_with_activation(name: str) -> None:
    """Isometric muscles held at activation A (u = A): metabolic power rises strictly with A."""
    powers = []
    for A in (0.01, 0.1, 0.3, 0.6, 1.0):
        out = _driven(A, 0.0, n=30)
        powers.append(np.asarray(models[name](out, jnp.full((2, 11), A))))
    assert np.all(np.diff(np.stack(powers), axis=0) > 0.0)


def test_mechanical_work_term_sign() -> None:
    """Shortening: Ẇ = −F_ce v_ce > 0 adds to the heat; lengthening: Ẇ < 0 (Umberger keeps it)."""
    u = jnp.ones((2, 11))
    short = _driven(1.0, -0.05)
    assert bool(jnp.all(short.v_ce < 0.0)) and bool(jnp.all(short.F_ce > 0.0))
    t = terms(short, u)
    assert bool(jnp.all(t.w_mech > 0.0))
    np.testing.assert_allclose(np.asarray(t.w_mech), np.asarray(-short.F_ce * short.v_ce), rtol=1e-6)
    assert bool(jnp.all(t.total > M.MASS * t.heat))
    iso = _driven(1.0, 0.0)
    assert bool(jnp.all(models["bhargava2004"](short, u) > models["bhargava2004"](iso, u)))
    long = _driven(1.0, +0.05)
    assert bool(jnp.all(long.v_ce > 0.0))
    t = terms(long, u)
    assert bool(jnp.all(t.w_mech < 0.0))
    # Bhargava: no work or shortening heat while lengthening; only activation + maintenance remain
    b = np.asarray(models["bhargava2004"](long, u))
    f1 = M.TYPE1
    act = 40 * f1 + 133 * (1 - f1) * (1 - math.cos(math.pi / 2))
    g = np.where(np.asarray(long.lce_norm) <= 1.0, np.maximum(np.asarray(long.lce_norm), 0.5), 0.0)
    g = np.where(np.asarray(long.lce_norm) > 1.0, np.maximum(3 - 2 * np.asarray(long.lce_norm), 0.0), g)
    A = np.asarray(long.A)
    maint = 74 * f1 * np.sin(np.pi * A / 2) + 111 * (1 - f1) * (1 - np.cos(np.pi * A / 2))
    np.testing.assert_allclose(b, M.MASS * (act + g * maint), rtol=1e-5)


def test_bhargava_length_factor() -> None:
    l = jnp.asarray([0.2, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0])
    np.testing.assert_allclose(np.asarray(E._g_length(l)), [0.5, 0.5, 0.75, 1.0, 0.5, 0.0, 0.0], atol=1e-7)
