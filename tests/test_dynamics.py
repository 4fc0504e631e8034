"""reflexjax.dynamics: the plain-JAX Cholesky and the paper ground's forward dynamics without LAPACK."""

from __future__ import annotations

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from reflexjax import dynamics as dyn
from reflexjax.body import InitialCondition, SolverSettings, initial_qpos_qvel, load_body


def _spd(n: int, batch: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(batch, n, n))
    return a @ np.swapaxes(a, -1, -2) + n * np.eye(n)


def test_cholesky_is_the_upper_factor_and_solves():
    """U is upper triangular with Uᵀ U = A (cho_factor's lower=False layout, which MJX keeps in qLD), and
    cho_solve gives A⁻¹ b, on a batch of random 14 × 14 SPD matrices (float32 against float64 NumPy)."""
    A = _spd(14, 5, 0)
    b = np.random.default_rng(1).normal(size=(5, 14))
    U = np.asarray(jax.jit(dyn.cholesky)(jnp.asarray(A, jnp.float32)), np.float64)
    x = np.asarray(jax.jit(dyn.cho_solve)(jnp.asarray(U, jnp.float32), jnp.asarray(b, jnp.float32)), np.float64)
    assert np.all(np.tril(U, -1) == 0.0)
    np.testing.assert_allclose(U, np.swapaxes(np.linalg.cholesky(A), -1, -2), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(x, np.linalg.solve(A, b[..., None])[..., 0], rtol=1e-4, atol=1e-5)


@pytest.fixture(scope="module")
def paper_data():
    body = load_body("3d", SolverSettings(timestep=0.0025, mass_factor="jax"))
    m = body.mjx_model
    q, v = initial_qpos_qvel(body, InitialCondition())
    tau = np.random.default_rng(3).normal(0.0, 30.0, m.nv)
    d = mjx.make_data(m).replace(
        qpos=jnp.asarray(q, jnp.float32), qvel=jnp.asarray(v, jnp.float32), qfrc_applied=jnp.asarray(tau, jnp.float32)
    )
    return body, m, d


def test_forward_equals_mjx_forward(paper_data):
    """dynamics.forward (contacts and constraints disabled) gives mjx.forward's accelerations, forces and mass
    matrix factor up to float32 rounding, and solve_m with either factorisation the same M⁻¹ x."""
    body, m, d = paper_data
    a = jax.jit(mjx.forward)(m, d)
    b = jax.jit(dyn.forward)(m, d)
    assert a._impl.efc_J.shape[0] == 0  # no constraint rows: mjx.forward's qacc is qacc_smooth too
    for name in ("qfrc_bias", "qfrc_smooth", "xpos", "xipos"):
        np.testing.assert_array_equal(np.asarray(getattr(b, name)), np.asarray(getattr(a, name)), err_msg=name)
    scale = float(np.abs(np.asarray(a.qacc)).max())
    assert scale > 1.0
    for name in ("qacc", "qacc_smooth"):
        np.testing.assert_allclose(np.asarray(getattr(b, name)), np.asarray(a.qacc), rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(np.asarray(b._impl.qLD), np.asarray(a._impl.qLD), rtol=1e-5, atol=1e-5)
    x = jnp.asarray(np.random.default_rng(4).normal(size=m.nv), jnp.float32)
    np.testing.assert_allclose(
        np.asarray(dyn.solve_m(m, b, x)), np.asarray(dyn.solve_m(m, a, x, "mjx")), rtol=1e-4, atol=1e-5
    )


@pytest.mark.parametrize("factor, lapack", [("jax", False), ("mjx", True)])
def test_paper_step_calls_lapack_only_with_mjx_factor(smoke_cfg, factor, lapack):
    """[body] mass_factor reaches the rollout step: with "jax" the lowered paper-ground step holds no LAPACK
    custom call (the batched potrf / trsm that can stop XLA:CPU's thread pool), with "mjx" it does."""
    from reflexjax import params as prm
    from reflexjax.evaluate import build_rollout

    cfg = dataclasses.replace(smoke_cfg, body=dataclasses.replace(smoke_cfg.body, mass_factor=factor))
    ro = build_rollout(cfg)
    assert ro.body.settings.mass_factor == factor and ro.paper
    raw = jnp.asarray(prm.default_raw(), jnp.float32)
    st = jax.eval_shape(ro.init, raw)
    ctrl = jax.eval_shape(prm.to_control, raw)
    text = jax.jit(ro.step).lower(st, ctrl, ro.scenario()).as_text()
    assert ("lapack" in text) is lapack


def test_step_and_init_dots_are_full_float32(smoke_cfg):
    """Every dot of the lowered rollout step and initial state, MJX's included, asks for HIGHEST precision
    (a GPU's default for float32 dots may be TF32; rollout.MATMUL_PRECISION)."""
    from reflexjax import params as prm
    from reflexjax.evaluate import build_rollout

    ro = build_rollout(smoke_cfg)
    raw = jnp.asarray(prm.default_raw(), jnp.float32)
    st = jax.eval_shape(ro.init, raw)
    ctrl = jax.eval_shape(prm.to_control, raw)
    for text in (
        jax.jit(ro.step).lower(st, ctrl, ro.scenario()).as_text(),
        jax.jit(ro.init).lower(raw).as_text(),
    ):
        dots = [ln for ln in text.splitlines() if "stablehlo.dot_general" in ln]
        assert dots
        precisions = {re.search(r"precision = \[(\w+), (\w+)\]", ln).groups() for ln in dots}
        assert precisions == {("HIGHEST", "HIGHEST")}, precisions
