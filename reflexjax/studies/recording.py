"""Recorded rollouts of the analyses: one row of signals per control step, batched over worlds (spec §8)."""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from reflexjax import metabolic as met
from reflexjax import muscle as mus
from reflexjax import params as prm
from reflexjax import scenario as scn_mod
from reflexjax.rollout import Watch

# --- recording rollouts ----------------------------------------------------------------------------------------


def _record_row(kind: str, st: Any, rec: Any) -> dict[str, jax.Array]:
    """One row of a recorded step: ``st`` the state after it, ``rec`` its :class:`~reflexjax.rollout.StepRecord`."""
    sens, mout = rec.sensors, rec.muscles
    row = {"alive": st.metrics.alive, "contact": sens.contact, "A": mout.A, "x": sens.trunk_com[0]}
    if kind == "modules":
        row["contrib"] = rec.spinal.contrib
    elif kind == "energy":  # the Umberger (2003) terms in W per muscle, Bhargava (2004) beside them
        t = met.umberger2003_terms(mout, rec.stim)
        mass = jnp.asarray(mus.MASS, t.h_am.dtype)
        row.update(
            h_AM=mass * t.h_am,
            h_SL=mass * t.h_sl,
            floor=mass * jnp.maximum(t.heat - t.h_am - t.h_sl, 0.0),
            w_pos=jnp.maximum(t.w_mech, 0.0),
            w_neg=jnp.minimum(t.w_mech, 0.0),
            total=t.total,
            bhargava=met.bhargava2004(mout, rec.stim),
            xy=sens.trunk_com[:2],
        )
    elif kind == "baseline":  # the afferent sources, to compare the typical ranges with the gait's own spans
        row.update(
            lce=mout.lce_norm,
            vce=mout.vce_norm,
            F=mout.F_norm,
            load=sens.load,
            theta=sens.theta,
            dtheta=sens.dtheta,
            theta_f=sens.theta_f,
            dtheta_f=sens.dtheta_f,
        )
    return row


@functools.lru_cache(maxsize=8)
def record_fn(rollout: Any, n_steps: int, kind: str) -> Callable:
    """Jitted ``(raw (N, 82|2×82), scn (N,)) -> dict of (N, n_steps, ...)`` arrays, one row per control step.

    ``kind`` picks the recorded signals: ``"modules"`` (module contributions), ``"baseline"`` (afferent
    sources too), ``"energy"`` (the metabolic terms) or ``"stim"`` (activation and contact only). Row n
    describes control step n (its sensors at t = n·dt, its activation at t = (n + 1)·dt).
    """
    ro = rollout
    init = jax.vmap(lambda raw, v0: ro.init(raw, ro.qpos0, ro.qvel0.at[0].add(v0)))

    def run(raw: jax.Array, scn: scn_mod.Scenario) -> dict[str, jax.Array]:
        ctrl = jax.vmap(prm.to_control)(raw)
        st = init(raw, scn.v0_offset)
        return ro.run(st, ctrl, scn, n_steps, record=functools.partial(_record_row, kind)).rows

    return jax.jit(run)


@functools.lru_cache(maxsize=8)
def branch_fn(rollout: Any, n_steps: int, save_at: tuple[int, ...]) -> Callable:
    """Jitted ``raw (82|2×82,) -> (states (P, ...), record)``: one unbatched world run for ``n_steps`` steps,
    keeping its exact state whenever its step counter equals an entry of ``save_at`` (sorted, distinct,
    each in [0, n_steps]) and recording ``"stim"`` rows (as :func:`record_fn`, without the world axis)."""
    ro = rollout
    marks = jnp.asarray(save_at, jnp.int32)

    def keep(b: Any, _: Any, s2: Any) -> Any:
        k = jnp.clip(jnp.searchsorted(marks, s2.t.astype(jnp.int32)), 0, len(save_at) - 1)
        hit = marks[k] == s2.t
        return jax.tree.map(lambda bb, x: bb.at[k].set(jnp.where(hit, x, bb[k])), b, s2)

    def world(raw: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
        ctrl = prm.to_control(raw)
        st = ro.init(raw, ro.qpos0, ro.qvel0)
        buf = jax.tree.map(lambda a: jnp.broadcast_to(a, (len(save_at), *jnp.shape(a))), st)
        out = ro.run(
            st, ctrl, ro.scenario(), n_steps, record=functools.partial(_record_row, "stim"), watch=Watch(buf, keep)
        )
        return out.watch, out.rows

    return jax.jit(world)


@functools.lru_cache(maxsize=8)
def record_from_fn(rollout: Any, n_steps: int, kind: str) -> Callable:
    """As :func:`record_fn`, but world i continues from its own state: ``(states (N, ...), raw (N, ...),
    scn (N,)) -> dict of (N, n_steps, ...)``; row n of world i describes its control step states.t[i] + n."""
    ro = rollout

    def run(st: Any, raw: jax.Array, scn: scn_mod.Scenario) -> dict[str, jax.Array]:
        ctrl = jax.vmap(prm.to_control)(raw)
        return ro.run(st, ctrl, scn, n_steps, record=functools.partial(_record_row, kind)).rows

    return jax.jit(run)


def run_worlds(
    rollout: Any, raw: np.ndarray, scns: scn_mod.Scenario, n_steps: int, kind: str
) -> tuple[dict[str, np.ndarray], float]:
    """Run the worlds of ``scns`` (N,) with the same parameters ``raw`` in one call; returns records and wall s."""
    n = int(jax.tree.leaves(scns)[0].shape[0])
    x = jnp.broadcast_to(jnp.asarray(raw, jnp.float32), (n, *np.shape(raw)))
    t0 = time.perf_counter()
    out = jax.block_until_ready(record_fn(rollout, int(n_steps), kind)(x, scns))
    return {k: np.asarray(v) for k, v in out.items()}, time.perf_counter() - t0
