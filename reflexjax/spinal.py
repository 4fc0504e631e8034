"""Spinal layer of Song & Geyer (2015): reflex modules M1–M10 and swing triggers Sw1–Sw4 (spec §4).

Both legs are computed at once: every per-leg array has a leading axis of size 2 (L, R) and the
contralateral value of ``x`` is ``x[::-1]``. Muscle axis (size 11): HAB, HAD, HFL, GLU, HAM, RF, VAS,
BFSH, GAS, SOL, TA. All afferent signals arrive already delayed (the rollout owns the delay lines,
spec §3); signals generated inside the spinal cord (co-stimulation, the contralateral M4 sources,
thresholds) add no delay.

Conventions fixed here (see ``docs/control.md``):

* update order §4.8: phase signals → latch reset → triggers Sw1–Sw4 → swing block (M5sw–M10) of
  both legs → stance block (M1–M5st, M4 reading the *gated* contralateral swing outputs of the same
  step, §11.4) → sum and clip;
* latch chaining (§11.5): a later latch may fire in the same step as its predecessor (Sw2/Sw3 in the
  step Sw1 fires, Sw4 in the step Sw2 fires); gates use the latches after this step's update;
* latches L1–L4 reset whenever the swing block (SW or TR) becomes (re)active and on every rising edge
  of ST (§11.6); the reset precedes this step's trigger evaluation;
* S_HAM,3 = G^{HAM,3}_GLU · S_GLU,3 and S_HAM,4 = G^{HAM,3}_GLU · S_GLU,4 (spec form, §11.7);
* the contact flag and the selector output are binary by definition (§4.2) and are read as ``> 0.5``.
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from reflexjax import muscle as mus
from reflexjax.params import Control

# --- muscle indices (spec §2.2 order; identical to reflexjax.muscle)
MUSCLES = mus.NAMES  # spec §2 order (muscle.NAMES)
HAB, HAD, HFL, GLU, HAM, RF, VAS, BFSH, GAS, SOL, TA = range(11)
N_MUSCLES = 11
N_MODULES = 10  #: contrib axis: module Mi at index i - 1

_DEG = np.pi / 180.0

# --- fixed conversion ("measurement") constants of spec §4.4, from [SG]'s formulas with the
# Table 4 geometry (r ρ / l_opt and φ_0 in deg); C maps rad to l̃, α_0 / φ̂ in rad.
C_RF = 0.7999 * 0.08 * 0.3 / 0.08  #: 0.23997
ALPHA0_RF = 1.2605 * (170.0 - 125.0 / 2.0) * _DEG  #: 135.504°
C_HAM = 0.8178 * 0.08 * 0.5 / 0.10  #: 0.32712
ALPHA0_HAM = 0.7239 * (150.0 - 180.0 / 2.0) * _DEG  #: 43.434°
C_BFSH = 0.8520 * 0.04 * 0.7 / 0.12  #: 0.19880
PHI_HAT_BFSH = 1.0557 * 160.0 * _DEG  #: 168.912°
C_HFL = 1.0045 * 0.08 * 0.5 / 0.11  #: 0.36527
PHI_HAT_HFL = 1.0170 * 160.0 * _DEG  #: 162.720°
C_GLU = 0.9969 * 0.08 * 0.5 / 0.11  #: 0.36251
PHI_HAT_GLU = 0.9876 * 120.0 * _DEG  #: 118.512°
C_HAB = 0.5442 * 0.06 * 0.7 / 0.09  #: 0.25396
ALPHA0_HAB = 0.8628 * (90.0 - 10.0) * _DEG  #: 69.024°
C_HAD = 0.6798 * 0.03 * 1.0 / 0.10  #: 0.20394
ALPHA0_HAD = 0.8053 * (90.0 - 15.0) * _DEG  #: 60.398°

S_MIN, S_MAX = 0.01, 1.0  #: net-stimulation saturation (spec §4.7)

#: muscle -> modules with a pathway to it (spec §4.7); every other contrib entry is exactly 0
MEMBERSHIP: dict[str, tuple[int, ...]] = {
    "HAB": (1, 3, 4, 6),
    "HAD": (3, 4, 6),
    "HFL": (3, 4, 6, 10),
    "GLU": (1, 3, 4, 6, 10),
    "HAM": (2, 3, 4, 9),
    "RF": (8,),
    "VAS": (1, 2, 10),
    "BFSH": (2, 7, 8, 9),
    "GAS": (2, 9),
    "SOL": (1,),
    "TA": (5,),
}

M4Wiring = Literal["paper", "sg_code"]


@struct.dataclass
class Afferent:
    """Every signal as it arrives at the spinal cord, already delayed (spec §3, §4.2).

    Muscle signals ``(2, 11)``: ``lce`` = l̃ (l_ce/l_opt), ``vce`` = ṽ (l_opt/s, lengthening > 0),
    ``F`` = F̃ (F/F_max). Per leg ``(2,)``: ``stance`` contact flag (0/1), ``load`` F̂_ℓ (§1.4),
    ``theta``/``dtheta`` trunk pitch and rate (same for both legs), ``theta_f``/``dtheta_f`` trunk
    tilt toward the ipsi side and rate, ``alpha_tgt_s``/``alpha_tgt_f`` body-frame target leg angles
    (rad, §5.1), ``select`` the supraspinal swing-leg choice (one-hot, §5.2).
    """

    lce: jax.Array
    vce: jax.Array
    F: jax.Array
    stance: jax.Array
    load: jax.Array
    theta: jax.Array
    dtheta: jax.Array
    theta_f: jax.Array
    dtheta_f: jax.Array
    alpha_tgt_s: jax.Array
    alpha_tgt_f: jax.Array
    select: jax.Array


@struct.dataclass
class SpinalState:
    """Spinal memory carried between control steps (bool arrays).

    ``latch`` ``(2, 4)``: L1…L4 of Sw1…Sw4 (§4.5); ``active`` ``(2,)``: swing block (SW or TR) active at
    the previous step; ``stance`` ``(2,)``: ST at the previous step (for the touch-down reset, §11.6).
    """

    latch: jax.Array
    active: jax.Array
    stance: jax.Array


@struct.dataclass
class SpinalOut:
    """Result of one spinal step.

    ``stim`` ``(2, 11)`` net stimulation clipped to [0.01, 1] (§4.7), to be sent through the efferent
    delays; ``prestim`` ``(2, 11)`` S0 = ST·S0st + SW·S0sw; ``contrib`` ``(2, 11, 10)`` gated
    contribution of module Mi (index i − 1) to each muscle, so ``prestim + contrib.sum(-1)`` is the
    unclipped net stimulation; ``st``, ``tr`` ``(2,)`` phase flags ST and TR (0/1 floats);
    ``latch`` ``(2, 4)`` L1…L4 after this step (0/1 floats).
    """

    stim: jax.Array
    prestim: jax.Array
    contrib: jax.Array
    st: jax.Array
    tr: jax.Array
    latch: jax.Array


def init_spinal_state() -> SpinalState:
    """Initial spinal state: all latches clear, both legs previously inactive and not in stance.

    Consistent with the contact-flag delay buffers starting at 0 (spec §6.2): the first step in
    which a leg's swing block is active or its ST rises resets its latches (they are already clear).
    """
    return SpinalState(latch=jnp.zeros((2, 4), bool), active=jnp.zeros((2,), bool), stance=jnp.zeros((2,), bool))


def zero_afferent(dtype: jnp.dtype = jnp.float32) -> Afferent:
    """An :class:`Afferent` of zeros (the neutral ``offset`` of :func:`spinal_step`)."""
    m = jnp.zeros((2, N_MUSCLES), dtype)
    z = jnp.zeros((2,), dtype)
    return Afferent(m, m, m, z, z, z, z, z, z, z, z, z)


def _pos(x: jax.Array) -> jax.Array:
    """[x]_+ = max(x, 0)."""
    return jnp.maximum(x, 0.0)


def _entry_index() -> tuple[list[tuple[int, int]], np.ndarray]:
    order = [(MUSCLES.index(m), i) for m in MUSCLES for i in MEMBERSHIP[m]]
    flat = np.array([mu * N_MODULES + (i - 1) for mu, i in order], dtype=np.int32)
    return order, flat


_ENTRIES, _FLAT = _entry_index()


def spinal_step(
    ctrl: Control,
    aff: Afferent,
    state: SpinalState,
    m4_wiring: M4Wiring = "sg_code",
    offset: Afferent | None = None,
) -> tuple[SpinalState, SpinalOut]:
    """One control step of the spinal layer for both legs (spec §4.2–§4.8).

    ``offset`` (an :class:`Afferent`) is added to every afferent signal before use (epidural
    stimulation hook, §8/§9.22); ``None`` means no offset. ``m4_wiring="sg_code"`` (the default, as in every
    config and run) makes row 30 (``G_HFL4_HAMc``) act on the contralateral RF (M8) and row 32
    (``G_GLU4_RFc``) on the contralateral HAM (M9), as in [SG]'s code (§10.1); ``"paper"`` follows §4.3.
    """
    if m4_wiring not in ("paper", "sg_code"):
        raise ValueError(f"m4_wiring must be 'paper' or 'sg_code', got {m4_wiring!r}")
    if offset is not None:
        aff = jax.tree.map(jnp.add, aff, offset)
    c = ctrl
    lce, vce, F = aff.lce, aff.vce, aff.F
    dt_ = lce.dtype

    def contra(x: jax.Array) -> jax.Array:
        return x[::-1]

    # ---- phase and modulation signals (§4.2)
    st_b = aff.stance > 0.5
    tr_b = st_b & contra(st_b) & (aff.select > 0.5)  # TR = ST · ST_c · select
    active_b = ~st_b | tr_b  # swing block computes while SW = 1 or TR = 1
    ST = st_b.astype(dt_)
    SW = 1.0 - ST
    CSW = 1.0 - contra(ST)
    TR = tr_b.astype(dt_)
    F_l = aff.load  # F̂_ℓ (ipsi)
    F_c = contra(aff.load)  # F̂_c (contra)
    mu_st = ST * (1.0 - TR) + TR * (1.0 - c.K_st * F_c)  # unclipped (§9.13)
    mu_st_f = ST * (1.0 - TR) + TR * (1.0 - c.K_st_f * F_c)
    mu_sw = SW + TR * c.K_sw * F_c
    mu_sw_f = SW + TR * c.K_sw_f * F_c
    prestim = ST[:, None] * c.S0st + SW[:, None] * c.S0sw

    # ---- target-angle thresholds (§4.4): source CE length at the target leg angle
    a_s = aff.alpha_tgt_s
    a_sd = a_s + c.dalpha  # α^{sΔ}_tgt
    a_f = aff.alpha_tgt_f
    l_rf_tgt = 1.0 + C_RF * (a_s - ALPHA0_RF)
    l_ham_tgt = 1.0 - C_HAM * (a_sd - ALPHA0_HAM)
    l_hab_tgt = 1.0 + C_HAB * (a_f - ALPHA0_HAB)
    l_had_tgt = 1.0 - C_HAD * (a_f - ALPHA0_HAD)
    l_hfl_tgt = 1.0 + C_HFL * (a_s + np.pi / 2 - PHI_HAT_HFL)
    l_glu_tgt = 1.0 - C_GLU * (a_s + np.pi / 2 - PHI_HAT_GLU)
    l_bfsh_clr = 1.0 + C_BFSH * (c.phi_clr - PHI_HAT_BFSH)

    # ---- latches L1..L4 (§4.5): reset, then same-step chained triggers
    reset = (active_b & ~state.active) | (st_b & ~state.stance)
    held = state.latch & ~reset[:, None]
    sw1 = ~st_b & (lce[:, BFSH] <= l_bfsh_clr)
    sw2 = lce[:, HAM] >= l_ham_tgt
    sw3 = lce[:, RF] <= l_rf_tgt
    sw4 = vce[:, HAM] <= 0.0
    L1b = held[:, 0] | sw1
    L2b = held[:, 1] | (L1b & sw2)
    L3b = held[:, 2] | (L1b & sw3)
    L4b = held[:, 3] | (L2b & sw4)
    L1, L2, L3, L4 = (x.astype(dt_) for x in (L1b, L2b, L3b, L4b))

    # ---- swing block (M5sw, M6–M10), both legs, gated (§4.4, §4.7)
    g7 = SW * (1.0 - L1) + TR * c.K_sw * F_c
    g8 = SW * L1 * (1.0 - L3)
    g9 = SW * L1 * L2
    g10 = SW * L1 * L4
    ta5sw = SW * c.G_TA5sw * _pos(lce[:, TA] - c.loff_TA5sw)
    hfl6 = mu_sw * (c.GL_HFL6 * _pos(lce[:, RF] - l_rf_tgt) - c.GV_HFL6 * _pos(-vce[:, RF]))
    glu6 = mu_sw * (c.GL_GLU6 * _pos(lce[:, HAM] - l_ham_tgt) - c.GV_GLU6 * _pos(-vce[:, HAM]))
    hab6 = mu_sw_f * c.G_HAB6 * _pos(lce[:, HAB] - l_hab_tgt)
    had6 = mu_sw_f * c.G_HAD6 * _pos(lce[:, HAD] - l_had_tgt)
    bfsh7 = g7 * c.G_BFSH7 * _pos(-vce[:, RF])
    rf8 = g8 * c.G_RF8 * _pos(vce[:, VAS])
    m_l = _pos(lce[:, RF] - l_rf_tgt) / C_RF
    m_v = _pos(vce[:, BFSH] / C_BFSH + vce[:, RF] / C_RF)
    bfsh8 = g8 * c.G_BFSH8 * _pos(vce[:, BFSH]) * m_l * m_v
    s_ham9 = c.G_HAM9 * _pos(lce[:, HAM] - l_ham_tgt)
    ham9 = g9 * s_ham9
    bfsh9 = g9 * c.G_BFSH9 * _pos(s_ham9 - c.S_thr)
    gas9 = g9 * c.G_GAS9 * _pos(s_ham9 - c.S_thr)
    hfl10 = g10 * c.G_HFL10 * _pos(lce[:, HFL] - l_hfl_tgt)
    glu10 = g10 * c.G_GLU10 * _pos(lce[:, GLU] - l_glu_tgt)
    vas10 = g10 * c.G_VAS10 * _pos(lce[:, VAS] - c.loff_VAS10)

    # ---- M4 sources: the contralateral leg's gated swing outputs of this step (§4.3, §11.4)
    src_hfl = contra(hfl6 + hfl10)
    src_glu = contra(glu6 + glu10)
    src_rf = contra(rf8)
    src_ham = contra(ham9)
    src_hab = contra(SW * c.S0sw[:, HAB] + hab6)
    src_had = contra(SW * c.S0sw[:, HAD] + had6)
    if m4_wiring == "paper":
        s_hfl4 = c.G_HFL4_GLUc * src_glu + c.G_HFL4_HAMc * src_ham
        s_glu4 = c.G_GLU4_HFLc * src_hfl + c.G_GLU4_RFc * src_rf
    else:  # [SG] code: rows 30 and 32 read the contralateral RF and HAM respectively (§10.1)
        s_hfl4 = c.G_HFL4_GLUc * src_glu + c.G_HFL4_HAMc * src_rf
        s_glu4 = c.G_GLU4_HFLc * src_hfl + c.G_GLU4_RFc * src_ham
    g4 = ST * CSW
    hfl4 = g4 * s_hfl4
    glu4 = g4 * s_glu4
    ham4 = g4 * c.G_HAM3 * s_glu4
    hab4 = g4 * c.G_HAB4 * src_hab
    had4 = g4 * c.G_HAD4 * src_had

    # ---- stance block (M1, M2, M3, M5st) (§4.3)
    glu1 = mu_st * c.G_GLU1 * F[:, GLU]
    vas1 = mu_st * c.G_VAS1 * F[:, VAS]
    hab1 = mu_st_f * c.G_HAB1 * F[:, HAB]
    sol1 = ST * c.G_SOL1 * F[:, SOL]
    ham2 = mu_st * c.G_HAM2 * F[:, HAM]
    gas2 = ST * c.G_GAS2 * F[:, GAS]
    bfsh2 = mu_st * c.G_BFSH2 * _pos(lce[:, BFSH] - c.loff_BFSH2)
    vas2 = -mu_st * c.G_VAS2 * _pos(lce[:, BFSH] - c.loff_VAS2)
    pitch_err = aff.theta - c.theta_tgt
    s_hfl3 = _pos(-c.KP_HFL3 * pitch_err - c.KD_HFL3 * aff.dtheta)
    s_glu3 = _pos(c.KP_GLU3 * pitch_err + c.KD_GLU3 * aff.dtheta)
    s_hab3 = _pos(-c.KP_HAB3 * aff.theta_f - c.KD_HAB3 * aff.dtheta_f)  # frontal target 0 [SG]
    s_had3 = _pos(c.KP_HAD3 * aff.theta_f + c.KD_HAD3 * aff.dtheta_f)
    g3 = ST * F_l
    hfl3 = g3 * s_hfl3
    glu3 = g3 * s_glu3
    ham3 = g3 * c.G_HAM3 * s_glu3
    hab3 = g3 * s_hab3
    had3 = g3 * s_had3
    ta5st = ST * (c.G_TA5st * _pos(lce[:, TA] - c.loff_TA5st) - c.G_TA5_SOL * F[:, SOL])

    # ---- assemble contrib (2, 11, 10) in MEMBERSHIP order (§4.7)
    terms = {
        (HAB, 1): hab1, (HAB, 3): hab3, (HAB, 4): hab4, (HAB, 6): hab6,
        (HAD, 3): had3, (HAD, 4): had4, (HAD, 6): had6,
        (HFL, 3): hfl3, (HFL, 4): hfl4, (HFL, 6): hfl6, (HFL, 10): hfl10,
        (GLU, 1): glu1, (GLU, 3): glu3, (GLU, 4): glu4, (GLU, 6): glu6, (GLU, 10): glu10,
        (HAM, 2): ham2, (HAM, 3): ham3, (HAM, 4): ham4, (HAM, 9): ham9,
        (RF, 8): rf8,
        (VAS, 1): vas1, (VAS, 2): vas2, (VAS, 10): vas10,
        (BFSH, 2): bfsh2, (BFSH, 7): bfsh7, (BFSH, 8): bfsh8, (BFSH, 9): bfsh9,
        (GAS, 2): gas2, (GAS, 9): gas9,
        (SOL, 1): sol1,
        (TA, 5): ta5st + ta5sw,
    }  # fmt: skip
    vals = jnp.stack([jnp.broadcast_to(terms[k], (2,)).astype(dt_) for k in _ENTRIES], axis=-1)
    contrib = jnp.zeros((2, N_MUSCLES * N_MODULES), dt_).at[:, _FLAT].set(vals)
    contrib = contrib.reshape(2, N_MUSCLES, N_MODULES)
    net = prestim + contrib.sum(-1)
    stim = jnp.clip(net, S_MIN, S_MAX)

    latch_b = jnp.stack([L1b, L2b, L3b, L4b], axis=-1)
    new_state = SpinalState(latch=latch_b, active=active_b, stance=st_b)
    out = SpinalOut(
        stim=stim,
        prestim=prestim.astype(dt_),
        contrib=contrib,
        st=ST,
        tr=TR,
        latch=latch_b.astype(dt_),
    )
    return new_state, out
