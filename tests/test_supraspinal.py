"""Tests of the supraspinal layer (spec §5): targets, swing-leg selection, φ_clr, leg angles."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reflexjax.params import Control
from reflexjax.supraspinal import FootState, leg_angles, phi_clr, select_swing_leg, targets

deg = np.pi / 180.0
FIELDS = [f.name for f in dataclasses.fields(Control)]


def make_ctrl(**kw) -> Control:
    vals = {}
    for name in FIELDS:
        shape = (2, 11) if name in ("S0st", "S0sw") else (2,)
        vals[name] = jnp.broadcast_to(jnp.asarray(kw.pop(name, 0.0), jnp.float32), shape)
    assert not kw
    return Control(**vals)


FP = dict(alpha0_s=1.1, cd_s=0.3, cv_s=0.2, phi_r0=-0.01, cd_f=0.28, cv_f=0.34)


def _fs(theta=0.05):
    return FootState(
        ds=jnp.array([0.1, -0.2]), vs=jnp.array([1.2, 1.3]), df=jnp.array([0.05, -0.04]),
        vf=jnp.array([0.1, -0.2]), theta=jnp.asarray(theta), theta_f=jnp.array([0.02, -0.02]),
    )  # fmt: skip


def test_targets_by_hand():
    a_s, a_f = targets(make_ctrl(**FP), _fs())
    # α^s = α0 − c_d d − c_v v − θ
    want_s = [1.1 - 0.3 * 0.1 - 0.2 * 1.2 - 0.05, 1.1 - 0.3 * -0.2 - 0.2 * 1.3 - 0.05]  # 0.78, 0.85
    # α^f = (π/2 − φ_r0) − c_d^f d^f − c_v^f v^f − θ_f
    want_f = [
        np.pi / 2 + 0.01 - 0.28 * 0.05 - 0.34 * 0.1 - 0.02,  # π/2 − 0.058
        np.pi / 2 + 0.01 - 0.28 * -0.04 - 0.34 * -0.2 + 0.02,  # π/2 + 0.1092
    ]
    np.testing.assert_allclose(a_s, want_s, rtol=1e-6)
    np.testing.assert_allclose(a_f, want_f, rtol=1e-6)
    assert a_s.shape == a_f.shape == (2,)


def test_targets_theta_per_leg_and_sign():
    """Forward lean θ > 0 lowers the body-frame sagittal target (α^w − θ, spec §9.8)."""
    ctrl = make_ctrl(alpha0_s=70 * deg, phi_r0=0.0)
    zero = FootState(*(jnp.zeros(2) for _ in range(4)), theta=jnp.array([0.1, 0.1]), theta_f=jnp.zeros(2))
    a_s, a_f = targets(ctrl, zero)
    np.testing.assert_allclose(a_s, [70 * deg - 0.1] * 2, rtol=1e-6)
    np.testing.assert_allclose(a_f, [np.pi / 2] * 2, rtol=1e-6)


def test_select_larger_error():
    tgt_s, tgt_f = jnp.array([1.2, 1.2]), jnp.array([1.6, 1.6])
    # L: error² = 0.2² = 0.04; R: 0.05² + 0.1² = 0.0125 → L
    sel = select_swing_leg(tgt_s, tgt_f, jnp.array([1.0, 1.15]), jnp.array([1.6, 1.5]))
    np.testing.assert_array_equal(sel, [1.0, 0.0])
    assert sel.dtype == jnp.float32
    sel = select_swing_leg(tgt_s, tgt_f, jnp.array([1.15, 1.0]), jnp.array([1.5, 1.6]))
    np.testing.assert_array_equal(sel, [0.0, 1.0])


def test_select_euclidean_not_l1():
    # L errors (0.3, 0): ‖·‖₂ = 0.3, ‖·‖₁ = 0.3; R errors (0.2, 0.2): ‖·‖₂ = 0.2828, ‖·‖₁ = 0.4
    sel = select_swing_leg(jnp.array([1.3, 1.2]), jnp.array([1.6, 1.8]), jnp.array([1.0, 1.0]), jnp.array([1.6, 1.6]))
    np.testing.assert_array_equal(sel, [1.0, 0.0])


def test_select_tie_is_left():
    sel = select_swing_leg(jnp.array([1.2, 1.2]), jnp.array([1.6, 1.6]), jnp.array([1.0, 1.4]), jnp.array([1.6, 1.6]))
    np.testing.assert_array_equal(sel, [1.0, 0.0])  # |−0.2| = |+0.2|


def test_phi_clr_values():
    assert float(phi_clr(0.87)) / deg == pytest.approx(142.0, abs=0.1)
    assert float(phi_clr(0.75)) / deg == pytest.approx(109.2, abs=0.1)
    # by hand: arccos((0.46² + 0.46² − 0.87²) / (2·0.46·0.46)) = arccos(−0.788516)
    assert float(phi_clr(0.87)) == pytest.approx(np.arccos((0.2116 + 0.2116 - 0.7569) / 0.4232), rel=1e-6)
    for l_clr in (0.92, 0.93, 1.0, 2.0):
        assert float(phi_clr(l_clr)) == pytest.approx(np.pi, abs=1e-3)  # clipped, never NaN
    assert float(phi_clr(0.0)) == pytest.approx(0.0, abs=1e-3)
    v = phi_clr(jnp.array([0.87, 0.95]))
    assert v.shape == (2,) and np.all(np.isfinite(v))
    assert np.isfinite(jax.grad(lambda x: phi_clr(x))(0.87))


def test_leg_angles():
    standing = jnp.array([[0.0, np.pi, np.pi, np.pi / 2]] * 2)
    a_s, a_f = leg_angles(standing)
    np.testing.assert_allclose(a_s, [np.pi / 2] * 2, rtol=1e-6)  # 90° standing (§1.4)
    np.testing.assert_allclose(a_f, [np.pi / 2] * 2, rtol=1e-6)
    phi = jnp.array([[5 * deg, 160 * deg, 170 * deg, 95 * deg], [-3 * deg, 200 * deg, 150 * deg, 80 * deg]])
    a_s, a_f = leg_angles(phi)
    np.testing.assert_allclose(a_s, [(160 - 85) * deg, (200 - 75) * deg], rtol=1e-6)  # φ_h − φ_k/2
    np.testing.assert_allclose(a_f, [85 * deg, 93 * deg], rtol=1e-6)  # 90° − φ_r


def test_jit_vmap():
    ctrl = jax.tree.map(lambda x: jnp.stack([x] * 4), make_ctrl(**FP))
    fs = jax.tree.map(lambda x: jnp.stack([x] * 4), _fs())
    a_s, a_f = jax.jit(jax.vmap(targets))(ctrl, fs)
    assert a_s.shape == (4, 2)
    sel = jax.jit(jax.vmap(select_swing_leg))(a_s, a_f, a_s + 0.1, a_f)
    np.testing.assert_array_equal(sel, [[1.0, 0.0]] * 4)  # equal errors → L
