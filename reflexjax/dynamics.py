"""The body's smooth forward dynamics for the paper ground, with the mass matrix factorised in plain JAX.

With contacts and constraints disabled (``[body] contact = "paper"``, spec §1.3), ``mjx.forward`` is the
smooth dynamics M q̈ = τ_smooth. On a dense mass matrix MJX factorises M with LAPACK's ``potrf`` and solves
with two ``trsm`` calls; batched under ``vmap`` on XLA:CPU those custom calls split the batch over the
intra-op thread pool and wait for the parts, which on two cores can stop the process (every thread idle in
``BlockUntilReady``, docs/performance.md). :func:`forward` runs ``mjx.forward``'s phases in its order with
:func:`cholesky` in place of ``potrf`` and :func:`cho_solve` in place of the ``trsm`` pair: nv = 14, unrolled,
no custom call. A sparse mass matrix (``[body] jacobian = "sparse"``) keeps MJX's own factorisation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco import mjx
from mujoco.mjx._src import collision_driver, constraint, sensor, smooth, support
from mujoco.mjx._src import forward as mjx_forward


def cholesky_columns(A: jax.Array) -> list[jax.Array]:
    """The Cholesky factor L of a small symmetric positive definite A (…, n, n) by columns: ``cols[j]`` =
    L[j:, j] (…, n − j), unrolled over n (A = L Lᵀ, the outer-product order of LAPACK's ``potf2``)."""
    n = A.shape[-1]
    cols: list[jax.Array] = []
    for j in range(n):  # L[j:, j] = (A[j:, j] − Σ_k<j L[j:, k] L[j, k]) / √(·)_jj
        s = A[..., j:, j]
        for k in range(j):
            s = s - cols[k][..., j - k :] * cols[k][..., j - k : j - k + 1]
        cols.append(s / jnp.sqrt(s[..., :1]))
    return cols


def solve_columns(cols: list[jax.Array], b: jax.Array) -> jax.Array:
    """x = (L Lᵀ)⁻¹ b for L given by :func:`cholesky_columns`: L y = b, then Lᵀ x = y."""
    n = len(cols)
    y: list[jax.Array] = []
    for i in range(n):  # y_i = (b_i − Σ_k<i L[i, k] y_k) / L[i, i]
        acc = b[..., i]
        for k in range(i):
            acc = acc - cols[k][..., i - k] * y[k]
        y.append(acc / cols[i][..., 0])
    x: list[jax.Array] = [None] * n  # type: ignore[list-item]
    for i in reversed(range(n)):  # x_i = (y_i − Σ_k>i L[k, i] x_k) / L[i, i]
        acc = y[i]
        for k in range(i + 1, n):
            acc = acc - cols[i][..., k - i] * x[k]
        x[i] = acc / cols[i][..., 0]
    return jnp.stack(x, axis=-1)


def cholesky(A: jax.Array) -> jax.Array:
    """The upper Cholesky factor U (A = Uᵀ U) of a small SPD A (…, n, n): the layout of
    ``jax.scipy.linalg.cho_factor(A, lower=False)``, which MJX keeps in ``Data._impl.qLD``."""
    n = A.shape[-1]
    cols = cholesky_columns(A)
    pad = [jnp.concatenate([jnp.zeros((*c.shape[:-1], n - c.shape[-1]), c.dtype), c], axis=-1) for c in cols]
    return jnp.stack(pad, axis=-2)  # row j of U = column j of L


def cho_solve(U: jax.Array, b: jax.Array) -> jax.Array:
    """x = A⁻¹ b for A = Uᵀ U (U from :func:`cholesky`)."""
    n = U.shape[-1]
    return solve_columns([U[..., j, j:] for j in range(n)], b)


def solve_m(m: mjx.Model, d: mjx.Data, x: jax.Array, factor: str = "jax") -> jax.Array:
    """M⁻¹ x with the factorisation that :func:`forward` with the same ``factor`` left in ``d`` ("mjx" or a
    sparse mass matrix: MJX's ``solve_m``)."""
    if factor == "mjx" or support.is_sparse(m):
        return smooth.solve_m(m, d, x)
    return cho_solve(d._impl.qLD, x)


def forward(m: mjx.Model, d: mjx.Data, factor: str = "jax") -> mjx.Data:
    """``mjx.forward`` for a body without active contacts or constraints (``mjDSBL_CONTACT |
    mjDSBL_CONSTRAINT``): the same phases in the same order, the dense mass matrix factorised by
    :func:`cholesky`; ``qacc`` = ``qacc_smooth``. ``factor`` = "mjx" or a sparse mass matrix: ``mjx.forward``
    itself (``[body] mass_factor``)."""
    if factor == "mjx" or support.is_sparse(m):
        return mjx.forward(m, d)
    d = smooth.kinematics(m, d)  # mjx.forward → fwd_position
    d = smooth.com_pos(m, d)
    d = smooth.camlight(m, d)
    d = smooth.tendon(m, d)
    d = smooth.crb(m, d)
    d = smooth.tendon_armature(m, d)
    d = d.tree_replace({"_impl.qLD": cholesky(d._impl.M)})
    d = collision_driver.collision(m, d)
    d = constraint.make_constraint(m, d)
    d = smooth.transmission(m, d)
    d = sensor.sensor_pos(m, d)
    d = mjx_forward.fwd_velocity(m, d)
    d = sensor.sensor_vel(m, d)
    d = mjx_forward.fwd_actuation(m, d)
    qfrc_applied = d.qfrc_applied + support.xfrc_accumulate(m, d)  # → fwd_acceleration
    qfrc_smooth = d.qfrc_passive - d.qfrc_bias + d.qfrc_actuator + qfrc_applied
    qacc_smooth = cho_solve(d._impl.qLD, qfrc_smooth)
    return d.replace(qfrc_smooth=qfrc_smooth, qacc_smooth=qacc_smooth, qacc=qacc_smooth)
