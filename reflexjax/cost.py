"""The optimisation objective, eqn (1) of the paper (spec §7.1).

    J = 2 c0 − x_fall                      if the model falls          (a)
    J = c0 + d_steady                      if it does not walk steadily (b)
    J = 100 ‖v_avg − v_tgt‖ + C_E          if it walks steadily         (c)

Every branch is clipped to a band so that (a) > (b) > (c) holds for all inputs, and any non-finite
value becomes the worst fall cost: a diverged world can never win a CMA-ES generation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from reflexjax.rollout import Summary

C0 = 1.0e5  # spec §7.1 [R]: any c0 above the largest x_fall + d_steady orders the branches
X_MAX = 1.0e4  # |x_fall| band (m): (a) ∈ [2c0 − X_MAX, 2c0 + X_MAX]
D_MAX = 1.0e4  # d_steady band (m): (b) ∈ [c0, c0 + D_MAX]
WORST = 2 * C0 + X_MAX


def _eqn1(s: Summary, c_steady: jax.Array, c0: float, min_distance: float = 0.0) -> jax.Array:
    """Branches (a) fall, (b) not steady of eqn (1) around a steady-branch value ``c_steady`` (clipped to
    [0, c0 − 1]); any non-finite result becomes :data:`WORST`.

    ``min_distance`` > 0 (m, [R], rough ground): a world that ends without a fall before its CoM has moved
    this far forward is scored as a fall there (branch (a), 2 c0 − x). Eqn (1) as printed puts every
    non-faller, however slow, ahead of every faller, so on a track that no candidate crosses yet a set
    that shuffles or stands wins; with the goal, only progress orders such sets.
    """
    a = 2 * c0 - jnp.clip(s.distance, -X_MAX, X_MAX)
    b = c0 + jnp.clip(s.d_steady, 0.0, D_MAX)
    c = jnp.clip(c_steady, 0.0, c0 - 1.0)
    fell = s.fell | (s.distance < min_distance) if min_distance > 0 else s.fell
    j = jnp.where(fell, a, jnp.where(s.steady, c, b))
    return jnp.where(jnp.isfinite(j), j, WORST)


def cost_eqn1(s: Summary, v_tgt: jax.Array | float, c0: float = C0, min_distance: float = 0.0) -> jax.Array:
    """Eqn (1) for one summary (or a batch); ``v_tgt`` is the forward target speed (m/s) or a 2-vector.

    Ordering: (a) ≥ 2c0 − X_MAX > c0 + D_MAX ≥ (b) ≥ c0 > c0 − 1 ≥ (c), since X_MAX + D_MAX < c0.
    """
    v_tgt = jnp.asarray(v_tgt, jnp.float32)
    if v_tgt.ndim == 0:
        v_tgt = jnp.stack([v_tgt, 0.0 * v_tgt])
    return _eqn1(s, 100.0 * jnp.linalg.norm(s.v_avg - v_tgt, axis=-1) + s.cost_of_transport, c0, min_distance)


def branch(cost: jax.Array, c0: float = C0) -> jax.Array:
    """0 = steady walking (c), 1 = not steady (b), 2 = fell (a), read back from a cost value."""
    return jnp.where(cost < c0, 0, jnp.where(cost < 2 * c0 - X_MAX, 1, 2))


YAW_MAX = 2.0  # rad/s: the turning term is offset by yaw_weight × YAW_MAX so that branch (c) stays ≥ 0


def cost_turn(
    s: Summary,
    v_tgt: jax.Array | float,
    yaw_weight: float,
    c0: float = C0,
    min_distance: float = 0.0,
    direction: float = 1.0,
) -> jax.Array:
    """Turning variant of eqn (1) (spec §7.1, "maximise the change in trunk yaw"), branch (c) only changes:

        J_c = 100 | ‖v_avg‖ − v_tgt | + C_E + yaw_weight · (YAW_MAX − min(d ω, YAW_MAX))

    with ω the heading rate over the last six steady steps (left turns > 0) and d = ``direction`` (+1 rewards
    left turns, −1 right turns). Branches (a), (b) and the ordering guarantee are those of :func:`cost_eqn1`.
    """
    v_tgt = jnp.asarray(v_tgt, jnp.float32)
    speed = jnp.linalg.norm(s.v_avg, axis=-1)
    turn = yaw_weight * (YAW_MAX - jnp.minimum(direction * s.yaw_rate, YAW_MAX))
    return _eqn1(s, 100.0 * jnp.abs(speed - v_tgt) + s.cost_of_transport + turn, c0, min_distance)


def cost_heading(
    s: Summary,
    v_tgt: jax.Array | float,
    yaw_weight: float,
    heading_tgt: float,
    c0: float = C0,
    min_distance: float = 0.0,
    direction: float = 1.0,
) -> jax.Array:
    """Direction change (spec §8, unsteady behaviours): branch (c) of eqn (1) becomes

        J_c = 100 | ‖v_avg‖ − v_tgt | + C_E + yaw_weight · max(0, ψ_tgt − d Δψ)

    with Δψ the walking direction of the last six steady steps, atan2 of v_avg (rad, left > 0; the model
    starts walking along +x), d = ``direction`` (+1 a change to the left, −1 to the right) and
    ψ_tgt = ``heading_tgt`` (rad): the walker must end in steady walking having turned its path by ψ_tgt.
    (Not the trunk yaw: it swings by ±15° within every step.) Branches (a), (b) and the ordering
    guarantee are those of :func:`cost_eqn1`.
    """
    v_tgt = jnp.asarray(v_tgt, jnp.float32)
    speed = jnp.linalg.norm(s.v_avg, axis=-1)
    short = yaw_weight * jnp.maximum(heading_tgt - direction * s.walk_direction, 0.0)
    return _eqn1(s, 100.0 * jnp.abs(speed - v_tgt) + s.cost_of_transport + short, c0, min_distance)


def cost_for(
    kind: str,
    s: Summary,
    v_tgt: float,
    yaw_weight: float = 0.0,
    heading_tgt_deg: float = 0.0,
    min_distance: float = 0.0,
    direction: float = 1.0,
) -> jax.Array:
    """The configured objective (``evaluation.cost``; ``heading_tgt_deg`` only for "heading";
    ``min_distance``: ``evaluation.min_distance``, see :func:`_eqn1`; ``direction``: +1 left, −1 right, for
    "turn" and "heading" (``evaluation.turn_direction``))."""
    if kind == "turn":
        return cost_turn(s, v_tgt, yaw_weight, min_distance=min_distance, direction=direction)
    if kind == "heading":
        tgt = float(np.radians(heading_tgt_deg))
        return cost_heading(s, v_tgt, yaw_weight, tgt, min_distance=min_distance, direction=direction)
    return cost_eqn1(s, v_tgt, min_distance=min_distance)
