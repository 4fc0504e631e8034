"""Scenarios: what differs between worlds of one compiled rollout (data flow: config → scenario → rollout).

A :class:`Scenario` is a pytree of per-world arrays — initial-speed offset, gravity (slopes), terrain
tiles (stairs, rough ground), obstacle boxes, a pelvis push and an epidural pulse — so that a
population × terrains × pushes × stimulation phases runs as one ``vmap``. Everything static (the body,
the time step, how many tiles and obstacles a world holds) lives in :class:`~reflexjax.rollout.Rollout`;
build scenarios with ``Rollout.scenario`` so that they fit it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from reflexjax import spinal as sp
from reflexjax import terrain as tr


@struct.dataclass
class Scenario:
    """Per-world conditions of one evaluation (batch them with a leading axis)."""

    v0_offset: jax.Array  # () m/s added to the initial forward speed
    gravity: jax.Array  # (3,) m/s² (slopes tilt it, terrain.gravity)
    tile_x: jax.Array  # (n_tiles,) left tile edges (terrain.tiles), ascending; (1,) = one flat tile
    tile_h: jax.Array  # (n_tiles,) tile heights (m)
    obs_pos: jax.Array  # (n_obstacles, 3) obstacle box centres (terrain.obstacle_boxes)
    obs_size: jax.Array  # (n_obstacles, 3) half-sizes
    push_force: jax.Array  # (3,) N on the trunk at the pelvis, world frame
    push_t0: jax.Array  # () s, window start (push active for push_t0 <= t < push_t1)
    push_t1: jax.Array  # ()
    stim: sp.Afferent  # afferent offset added during the pulse (epidural hook, spec §9.22)
    stim_t0: jax.Array  # ()
    stim_t1: jax.Array  # ()


def make(
    t: tr.TerrainCfg | None = None,
    v0_offset: float = 0.0,
    n_tiles: int = 1,
    n_obstacles: int = 0,
    seed: int | None = None,
    rough_height: float | None = None,
) -> Scenario:
    """One unbatched scenario on terrain ``t`` (flat if None) for a body holding ``n_tiles`` tiles and
    ``n_obstacles`` boxes; ``seed``/``rough_height`` override the terrain's (rough ground)."""
    t = t or tr.TerrainCfg()
    if t.uses_tiles and n_tiles < 2:
        raise ValueError(f"terrain {t.kind!r} needs a body with terrain tiles")
    if t.kind == "obstacles" and n_obstacles < len(t.obstacle_x):
        raise ValueError(f"terrain has {len(t.obstacle_x)} obstacles, the body {n_obstacles}")
    ex, eh = tr.padded_tiles(t, n_tiles, seed, rough_height)
    opos, osize = tr.obstacle_boxes(t, n_obstacles)
    z = jnp.zeros((), jnp.float32)
    return Scenario(
        v0_offset=jnp.asarray(v0_offset, jnp.float32),
        gravity=jnp.asarray(tr.gravity(t)),
        tile_x=jnp.asarray(ex),
        tile_h=jnp.asarray(eh),
        obs_pos=jnp.asarray(opos),
        obs_size=jnp.asarray(osize),
        push_force=jnp.zeros(3, jnp.float32),
        push_t0=z,
        push_t1=z,
        stim=sp.zero_afferent(),
        stim_t0=z,
        stim_t1=z,
    )


def stack(scns: list[Scenario]) -> Scenario:
    """Batch scenarios along a new leading axis."""
    return jax.tree.map(lambda *a: jnp.stack(a), *scns)


def repeat(scn: Scenario, n: int) -> Scenario:
    """Batch of ``n`` copies of one (unbatched) scenario."""
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (n, *jnp.shape(a))), scn)


def tile(batch: Scenario, n: int) -> Scenario:
    """``batch`` (S,) repeated ``n`` times: (n·S,), individual-major (world b·S + s)."""
    return jax.tree.map(lambda a: jnp.tile(a, (n,) + (1,) * (a.ndim - 1)), batch)


def for_config(t: tr.TerrainCfg, speed_offsets: tuple[float, ...], n_tiles: int = 1, n_obstacles: int = 0) -> Scenario:
    """The S evaluation scenarios of a config: initial-speed offsets, and for rough ground one terrain seed
    per scenario (seed + k), batched (S,)."""
    return stack([make(t, off, n_tiles, n_obstacles, seed=t.seed + k) for k, off in enumerate(speed_offsets)])
