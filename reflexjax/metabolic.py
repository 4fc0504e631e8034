"""Muscle metabolic power, Umberger et al. (2003) and Bhargava et al. (2004) (spec §7.2).

Each model maps the muscle signals of one step (:class:`reflexjax.muscle.MuscleOut`) and the stimulation
u that drove it to the metabolic power of every muscle, (..., 2, 11) in W; E_M is its time integral
summed over the 22 muscles (spec §7.2). Muscle masses and type-I fractions come from
:data:`reflexjax.muscle.MASS` and :data:`reflexjax.muscle.TYPE1` (spec §2.2). Pure jnp, jit-/vmap-able.

Guards (never active in a physical run): u and A are clipped to [0, 1], ṽ to ±1000 l_opt/s, v_ce to
±100 m/s and F_ce, F to [0, 1e6] N, so that the result is finite for any finite input.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from reflexjax.muscle import MASS, TYPE1, MuscleOut

Array = jax.Array

__all__ = [
    "MODELS",
    "UmbergerTerms",
    "bhargava2004",
    "umberger2003",
    "umberger2003_terms",
]

# --- Umberger et al. (2003) constants, spec §7.2 -----------------------------------------------------
S_AEROBIC = 1.5  # aerobic scale S
VMAX_FT = 12.0  # ṽ_max,FT (l_opt/s)
VMAX_ST = VMAX_FT / 2.5  # ṽ_max,ST (l_opt/s)
ALPHA_ST = 100.0 / VMAX_ST  # shortening heat coefficient, slow twitch (W/kg per l_opt/s)
ALPHA_FT = 153.0 / VMAX_FT  # shortening heat coefficient, fast twitch
ALPHA_L = 4.0 * ALPHA_ST  # lengthening heat coefficient
ST_CAP = ALPHA_ST * VMAX_ST  # = 100 W/kg: cap of the slow-twitch shortening term (before fibre share, Ã²)
HEAT_FLOOR = 1.0  # minimum total heat rate (W/kg)

_V_NORM_MAX = 1000.0  # guard on ṽ (l_opt/s)
_V_MAX = 100.0  # guard on v_ce (m/s)
_F_MAX = 1e6  # guard on forces (N)


def _c(x: Any, like: Array) -> Array:
    return jnp.asarray(x, dtype=like.dtype)


def _inputs(out: MuscleOut, stim: Any) -> tuple[Array, Array, Array, Array, Array, Array]:
    """Guarded (u, A, l̃, ṽ, v_ce, F_ce) in the dtype of ``out.A``."""
    A = jnp.clip(out.A, 0.0, 1.0)
    u = jnp.clip(jnp.asarray(stim, dtype=A.dtype), 0.0, 1.0)
    vn = jnp.clip(out.vce_norm, -_V_NORM_MAX, _V_NORM_MAX)
    v = jnp.clip(out.v_ce, -_V_MAX, _V_MAX)
    f_ce = jnp.clip(out.F_ce, 0.0, _F_MAX)
    return u, A, out.lce_norm, vn, v, f_ce


class UmbergerTerms(NamedTuple):
    """Terms of the Umberger (2003) model, each (..., 2, 11): heat rates per kg and powers in W."""

    h_am: Array  # activation–maintenance heat rate (W/kg)
    h_sl: Array  # shortening / lengthening heat rate (W/kg)
    heat: Array  # max(1, h_am + h_sl) (W/kg)
    w_mech: Array  # mechanical power −F_ce v_ce (W), > 0 while shortening
    total: Array  # m h + Ẇ (W)


def umberger2003_terms(out: MuscleOut, stim: Any) -> UmbergerTerms:
    """All terms of Umberger et al. (2003) as specified in spec §7.2.

    Ã = u if u > A else (u + A)/2; h_AM = (1.28 %FT + 25) Ã^0.6 S, ×(0.4 + 0.6 f_l) for l̃ > 1;
    shortening (ṽ ≤ 0): h_SL = [min(−α_ST ṽ, 100)(1 − %FT/100) − α_FT ṽ %FT/100] Ã² S;
    lengthening (ṽ > 0): h_SL = α_L ṽ Ã S; h_SL ×f_l for l̃ > 1; heat = max(1, h_AM + h_SL) W/kg;
    Ẇ = −F_ce v_ce (negative work kept); Ė = m·heat + Ẇ.
    """
    u, A, lce, vn, v, f_ce = _inputs(out, stim)
    ft = _c(1.0 - TYPE1, A)  # fast-twitch fraction = %FT/100
    mass = _c(MASS, A)
    a_eff = jnp.where(u > A, u, 0.5 * (u + A))
    long = lce > 1.0
    h_am = (128.0 * ft + 25.0) * jnp.power(a_eff, 0.6) * S_AEROBIC
    h_am = jnp.where(long, h_am * (0.4 + 0.6 * out.f_l), h_am)
    shorten = (jnp.minimum(-ALPHA_ST * vn, ST_CAP) * (1.0 - ft) - ALPHA_FT * vn * ft) * a_eff**2 * S_AEROBIC
    lengthen = ALPHA_L * vn * a_eff * S_AEROBIC
    h_sl = jnp.where(vn <= 0.0, shorten, lengthen)
    h_sl = jnp.where(long, h_sl * out.f_l, h_sl)
    heat = jnp.maximum(h_am + h_sl, HEAT_FLOOR)
    w_mech = -f_ce * v
    return UmbergerTerms(h_am, h_sl, heat, w_mech, mass * heat + w_mech)


def umberger2003(out: MuscleOut, stim: Any) -> Array:
    """Metabolic power per muscle (W), Umberger et al. (2003), the primary model (spec §7.2, §9 item 19)."""
    return umberger2003_terms(out, stim).total


def _g_length(lce: Array) -> Array:
    """Bhargava length factor g(l̃): 0.5 (l̃ ≤ 0.5), l̃ (0.5–1), 3 − 2 l̃ (1–1.5), 0 (> 1.5)."""
    return jnp.where(lce <= 1.0, jnp.maximum(lce, 0.5), jnp.maximum(3.0 - 2.0 * lce, 0.0))


def bhargava2004(out: MuscleOut, stim: Any) -> Array:
    """Metabolic power per muscle (W), Bhargava et al. (2004) in the form of spec §7.2 (the alternative).

    Ė = m[40 f_I sin(πu/2) + 133 (1 − f_I)(1 − cos(πu/2))]
      + m g(l̃)[74 f_I sin(πA/2) + 111 (1 − f_I)(1 − cos(πA/2))] + 0.25 F v_sh + F_ce v_sh,
    the last two only while shortening (v_sh = −v_ce > 0); the maintenance term uses A (Bhargava),
    not u as in the [SG]-derived block.
    """
    u, A, lce, _, v, f_ce = _inputs(out, stim)
    f1 = _c(TYPE1, A)
    mass = _c(MASS, A)
    half_pi = 0.5 * jnp.pi
    activation = 40.0 * f1 * jnp.sin(half_pi * u) + 133.0 * (1.0 - f1) * (1.0 - jnp.cos(half_pi * u))
    maintenance = 74.0 * f1 * jnp.sin(half_pi * A) + 111.0 * (1.0 - f1) * (1.0 - jnp.cos(half_pi * A))
    v_sh = jnp.maximum(-v, 0.0)
    f_mtu = jnp.clip(out.F, 0.0, _F_MAX)
    return mass * (activation + _g_length(lce) * maintenance) + (0.25 * f_mtu + f_ce) * v_sh


#: Metabolic models by name: ``fn(out, stim) -> (..., 2, 11)`` W.
MODELS: dict[str, Callable[[MuscleOut, Any], Array]] = {
    "umberger2003": umberger2003,
    "bhargava2004": bhargava2004,
}
