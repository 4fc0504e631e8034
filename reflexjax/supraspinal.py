"""Supraspinal layer of Song & Geyer (2015): foot placement, swing-leg selection, l_clr (spec §5).

Per-leg arrays have a leading axis of size 2 (L, R). The targets are computed continuously for both
legs from undelayed states and delivered to the spinal modules after t_ss + t_s by the rollout;
the selector's inputs are delayed, its output is not (§9.11).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from reflexjax.params import Control

L_THIGH = 0.46  #: l_t, hip–knee distance (m), spec §1.1
L_SHANK = 0.46  #: l_s, knee–ankle distance (m)


@struct.dataclass
class FootState:
    """Foot-placement state of spec §1.4 / §5.1, per leg X (shape (2,)).

    ``ds``, ``vs``: forward position and velocity of the trunk CoM relative to the ankle of the leg
    contralateral to X (heading frame, m and m/s); ``df``, ``vf``: the lateral equivalents, signed
    positive toward leg X's side; ``theta``: trunk pitch (forward lean > 0, rad; scalar or (2,));
    ``theta_f``: trunk tilt toward leg X's side (θ_f,L = −θ_roll, θ_f,R = +θ_roll, rad).
    """

    ds: jax.Array
    vs: jax.Array
    df: jax.Array
    vf: jax.Array
    theta: jax.Array
    theta_f: jax.Array


def targets(ctrl: Control, fs: FootState) -> tuple[jax.Array, jax.Array]:
    """Body-frame target leg angles ``(alpha_tgt_s, alpha_tgt_f)``, each (2,) in rad (spec §5.1).

    α^s_tgt,w = α^s_0 − c^s_d d^s − c^s_v v^s;  α^f_tgt,w = (π/2 − φ_r0) − c^f_d d^f − c^f_v v^f;
    α^s_tgt = α^s_tgt,w − θ;  α^f_tgt = α^f_tgt,w − θ_f (the body-frame conversion of §9.8).
    """
    alpha_s_w = ctrl.alpha0_s - ctrl.cd_s * fs.ds - ctrl.cv_s * fs.vs
    alpha_f_w = (jnp.pi / 2 - ctrl.phi_r0) - ctrl.cd_f * fs.df - ctrl.cv_f * fs.vf
    theta = jnp.broadcast_to(fs.theta, jnp.shape(alpha_s_w))
    return alpha_s_w - theta, alpha_f_w - fs.theta_f


def select_swing_leg(
    alpha_tgt_s: jax.Array, alpha_tgt_f: jax.Array, alpha_s: jax.Array, alpha_f: jax.Array
) -> jax.Array:
    """One-hot (2,) float choice of the leg with the larger leg-angle error (spec §5.2).

    Error ‖α_tgt − α‖ = ((α^s_tgt − α^s)² + (α^f_tgt − α^f)²)^½ per leg (Euclidean, §9.10); compared
    as squares (same order). On an exact tie the left leg is chosen (§11.9). The spinal layer forms
    TR = ST · ST_c · select, so the choice only matters in double support.
    """
    err2 = (alpha_tgt_s - alpha_s) ** 2 + (alpha_tgt_f - alpha_f) ** 2
    left = err2[0] >= err2[1]
    return jnp.stack([left, ~left]).astype(jnp.result_type(err2.dtype, jnp.float32))


def phi_clr(l_clr: jax.typing.ArrayLike) -> jax.Array:
    """Sw1 knee-angle threshold (rad) at which the hip–ankle distance equals ``l_clr`` (spec §4.5).

    φ_clr = arccos((l_t² + l_s² − l_clr²) / (2 l_t l_s)), argument clipped to [−1, 1] (§11.8): l_clr ≥
    0.92 m gives π, never NaN. 0.87 m → 142.0°, 0.75 m → 109.2°.
    """
    l_clr = jnp.asarray(l_clr)
    cos_k = (L_THIGH**2 + L_SHANK**2 - l_clr**2) / (2.0 * L_THIGH * L_SHANK)
    return jnp.arccos(jnp.clip(cos_k, -1.0, 1.0))


def leg_angles(phi: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Body-frame leg angles ``(alpha_s, alpha_f)``, each (2,), from paper joint angles (spec §1.4).

    ``phi`` is (2, 4) = (φ_r, φ_h, φ_k, φ_a) per leg in rad; α^s = φ_h − φ_k/2 (90° standing),
    α^f = π/2 − φ_r (90° with the leg vertical).
    """
    phi = jnp.asarray(phi)
    return phi[..., 1] - 0.5 * phi[..., 2], jnp.pi / 2 - phi[..., 0]
