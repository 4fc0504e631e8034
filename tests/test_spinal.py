"""Tests of the spinal layer (spec §4): every module M1–M10, trigger Sw1–Sw4, gate and latch reset.

Expected values are computed by hand from the spec's formulas with the printed constants of §4.4
(C_RF = 0.23997, α_0,RF = 135.504°, …), never by calling the code under test. Leg 0 = L, 1 = R.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reflexjax import spinal
from reflexjax.params import Control
from reflexjax.spinal import (
    BFSH,
    GAS,
    GLU,
    HAB,
    HAD,
    HAM,
    HFL,
    MUSCLES,
    RF,
    SOL,
    TA,
    VAS,
    Afferent,
    SpinalState,
    init_spinal_state,
    spinal_step,
    zero_afferent,
)
from reflexjax.supraspinal import FootState, leg_angles, select_swing_leg, targets

deg = np.pi / 180.0
L, R = 0, 1
RTOL, ATOL = 1e-4, 1e-5
FIELDS = [f.name for f in dataclasses.fields(Control)]

# printed constants of spec §4.4 (used for the hand computations)
C_RF, A0_RF = 0.23997, 135.504 * deg
C_HAM, A0_HAM = 0.32712, 43.434 * deg
C_BFSH, PH_BFSH = 0.19880, 168.912 * deg
C_HFL, PH_HFL = 0.36527, 162.720 * deg
C_GLU, PH_GLU = 0.36251, 118.512 * deg
C_HAB, A0_HAB = 0.25396, 69.024 * deg
C_HAD, A0_HAD = 0.20394, 60.398 * deg


def make_ctrl(**kw) -> Control:
    """Control with every gain 0, prestims 0, φ_clr = 142°; keyword values are scalars or (2,) per leg."""
    vals = {}
    for name in FIELDS:
        shape = (2, 11) if name in ("S0st", "S0sw") else (2,)
        v = kw.pop(name, 142.0 * deg if name == "phi_clr" else 0.0)
        vals[name] = jnp.broadcast_to(jnp.asarray(v, jnp.float32), shape)
    assert not kw, f"unknown Control fields {sorted(kw)}"
    return Control(**vals)


def make_aff(lce=None, vce=None, F=None, **legs) -> Afferent:
    """Afferent with l̃ = 1, ṽ = 0, F̃ = 0, L in stance / R in swing, α^s_tgt 70°, α^f_tgt 90°.

    ``lce``/``vce``/``F`` map a muscle index to (L, R) values; other keywords set per-leg fields.
    """

    def mus(default, over):
        a = np.full((2, 11), default, np.float32)
        for m, v in (over or {}).items():
            a[:, m] = v
        return jnp.asarray(a)

    base = dict(
        stance=(1.0, 0.0), load=(0.0, 0.0), theta=(0.0, 0.0), dtheta=(0.0, 0.0), theta_f=(0.0, 0.0),
        dtheta_f=(0.0, 0.0), alpha_tgt_s=(70 * deg, 70 * deg), alpha_tgt_f=(90 * deg, 90 * deg),
        select=(0.0, 0.0),
    )  # fmt: skip
    base.update(legs)
    per_leg = {k: jnp.broadcast_to(jnp.asarray(v, jnp.float32), (2,)) for k, v in base.items()}
    return Afferent(lce=mus(1.0, lce), vce=mus(0.0, vce), F=mus(0.0, F), **per_leg)


def make_state(latch_l=(0, 0, 0, 0), latch_r=(0, 0, 0, 0), active=(0, 1), stance=(1, 0)) -> SpinalState:
    """Previous-step state; the default is steady (L in stance, R in swing: no reset this step)."""
    return SpinalState(
        latch=jnp.asarray([latch_l, latch_r], bool),
        active=jnp.asarray(active, bool),
        stance=jnp.asarray(stance, bool),
    )


_step = jax.jit(spinal_step, static_argnames=("m4_wiring",))


def step(ctrl, aff, state=None, m4_wiring="paper", offset=None):
    state = make_state() if state is None else state
    new, out = _step(ctrl, aff, state, m4_wiring=m4_wiring, offset=offset)
    return jax.tree.map(np.asarray, new), jax.tree.map(np.asarray, out)


def expect_contrib(out, expected: dict[tuple[int, int, int], float]) -> None:
    """contrib equals ``expected`` at (leg, muscle, module) and is exactly 0 everywhere else."""
    want = np.zeros((2, 11, 10))
    for (leg, m, i), v in expected.items():
        want[leg, m, i - 1] = v
    np.testing.assert_allclose(out.contrib, want, rtol=RTOL, atol=ATOL)
    mask = want == 0
    assert np.all(out.contrib[mask] == 0.0), "nonzero contribution outside the expected entries"


# --------------------------------------------------------------------------- constants, prestim, clip


def test_conversion_constants_match_spec_table():
    for name, value in [
        ("C_RF", 0.23997), ("C_HAM", 0.32712), ("C_BFSH", 0.19880), ("C_HFL", 0.36527),
        ("C_GLU", 0.36251), ("C_HAB", 0.25396), ("C_HAD", 0.20394),
    ]:  # fmt: skip
        assert getattr(spinal, name) == pytest.approx(value, rel=2e-5), name
    for name, value in [
        ("ALPHA0_RF", 135.504), ("ALPHA0_HAM", 43.434), ("PHI_HAT_BFSH", 168.912), ("PHI_HAT_HFL", 162.720),
        ("PHI_HAT_GLU", 118.512), ("ALPHA0_HAB", 69.024), ("ALPHA0_HAD", 60.398),
    ]:  # fmt: skip
        assert getattr(spinal, name) == pytest.approx(value * deg, abs=1e-3 * deg), name


def test_prestim_phase_and_clip():
    s0st = np.full((2, 11), 0.05, np.float32)
    s0sw = np.full((2, 11), 0.02, np.float32)
    s0st[L, GLU], s0sw[R, VAS] = -0.3, 1.7  # clipped to 0.01 and 1
    _, out = step(make_ctrl(S0st=s0st, S0sw=s0sw), make_aff())
    want = np.vstack([s0st[L], s0sw[R]])  # S0 = ST·S0st + SW·S0sw, L stance, R swing
    np.testing.assert_allclose(out.prestim, want)
    np.testing.assert_allclose(out.stim, np.clip(want, 0.01, 1.0))
    assert out.stim[L, GLU] == pytest.approx(0.01) and out.stim[R, VAS] == pytest.approx(1.0)
    expect_contrib(out, {})


# --------------------------------------------------------------------------- M1, M2 and μ_st


def test_M1_single_support():
    ctrl = make_ctrl(G_GLU1=0.5829, G_VAS1=2.841, G_SOL1=1.138, G_HAB1=0.3774)
    aff = make_aff(F={GLU: 0.6, VAS: 0.4, SOL: 0.7, HAB: 0.3})
    _, out = step(ctrl, aff)
    expect_contrib(out, {  # L in stance (μ_st = μ_st^f = 1), R in swing: no M1
        (L, GLU, 1): 0.5829 * 0.6, (L, VAS, 1): 2.841 * 0.4, (L, SOL, 1): 1.138 * 0.7,
        (L, HAB, 1): 0.3774 * 0.3,
    })  # fmt: skip


def test_M1_M2_double_support_transition_mu_st():
    """TR = 1 on L: hip/knee M1/M2 scaled by μ_st = 1 − K_st F̂_c, HAB by μ_st^f; SOL, GAS by ST only."""
    ctrl = make_ctrl(
        G_GLU1=0.5829, G_VAS1=2.841, G_SOL1=1.138, G_HAB1=0.3774, G_HAM2=0.1172, G_GAS2=1.396,
        G_BFSH2=0.7573, loff_BFSH2=1.223, G_VAS2=0.06797, loff_VAS2=1.1, K_st=2.0, K_st_f=1.5,
    )  # fmt: skip
    aff = make_aff(
        F={GLU: 0.6, VAS: 0.4, SOL: 0.7, HAB: 0.3, HAM: 0.5, GAS: 0.35}, lce={BFSH: 1.3},
        stance=(1.0, 1.0), select=(1.0, 0.0), load=(0.45, 0.3),
    )  # fmt: skip
    _, out = step(ctrl, aff, make_state(active=(0, 0), stance=(1, 1)))
    np.testing.assert_array_equal(out.tr, [1.0, 0.0])
    mu_l, muf_l = 1 - 2.0 * 0.3, 1 - 1.5 * 0.3  # F̂_c of L = load of R = 0.3
    mu_r, muf_r = 1.0, 1.0  # R: TR = 0
    expected = {}
    for leg, mu, muf in ((L, mu_l, muf_l), (R, mu_r, muf_r)):
        expected.update({
            (leg, GLU, 1): mu * 0.5829 * 0.6, (leg, VAS, 1): mu * 2.841 * 0.4,
            (leg, HAB, 1): muf * 0.3774 * 0.3, (leg, SOL, 1): 1.138 * 0.7,
            (leg, HAM, 2): mu * 0.1172 * 0.5, (leg, GAS, 2): 1.396 * 0.35,
            (leg, BFSH, 2): mu * 0.7573 * (1.3 - 1.223), (leg, VAS, 2): -mu * 0.06797 * (1.3 - 1.1),
        })  # fmt: skip
    expect_contrib(out, expected)


def test_mu_st_unclipped_negative():
    ctrl = make_ctrl(G_GLU1=0.5829, K_st=15.54, S0st=0.04853)
    aff = make_aff(F={GLU: 0.6}, stance=(1.0, 1.0), select=(1.0, 0.0), load=(0.5, 0.3))
    _, out = step(ctrl, aff, make_state(active=(0, 0), stance=(1, 1)))
    mu = 1 - 15.54 * 0.3  # = −3.662, not clipped (§9.13)
    assert out.contrib[L, GLU, 0] == pytest.approx(mu * 0.5829 * 0.6, rel=RTOL)
    assert out.stim[L, GLU] == pytest.approx(0.01)  # 0.04853 − 1.28 … saturates at 0.01
    assert out.contrib[R, GLU, 0] == pytest.approx(0.5829 * 0.6, rel=RTOL)


def test_M2_single_support_and_rectification():
    ctrl = make_ctrl(G_HAM2=0.1172, G_GAS2=1.396, G_BFSH2=0.7573, loff_BFSH2=1.223, G_VAS2=0.06797,
                     loff_VAS2=1.1)  # fmt: skip
    # both legs in stance, nobody selected (TR = 0): L above both BFSH offsets, R below both
    aff = make_aff(F={HAM: 0.5, GAS: 0.35}, lce={BFSH: (1.3, 1.05)}, stance=(1.0, 1.0))
    _, out = step(ctrl, aff, make_state(stance=(1, 1), active=(0, 0)))
    expect_contrib(out, {
        (L, HAM, 2): 0.1172 * 0.5, (L, GAS, 2): 1.396 * 0.35, (L, BFSH, 2): 0.7573 * (1.3 - 1.223),
        (L, VAS, 2): -0.06797 * (1.3 - 1.1),
        (R, HAM, 2): 0.1172 * 0.5, (R, GAS, 2): 1.396 * 0.35,  # R: [1.05 − 1.223]_+ = [1.05 − 1.1]_+ = 0
    })  # fmt: skip


# --------------------------------------------------------------------------- M3 (sagittal, frontal)


def test_M3_sagittal_hfl_side():
    ctrl = make_ctrl(KP_HFL3=0.1504, KD_HFL3=0.1709, KP_GLU3=0.4729, KD_GLU3=0.1465, G_HAM3=1.271,
                     theta_tgt=0.05)  # fmt: skip
    aff = make_aff(theta=0.1, dtheta=-0.2, load=(0.8, 0.1))
    _, out = step(ctrl, aff)
    hfl = -0.1504 * (0.1 - 0.05) - 0.1709 * (-0.2)  # = 0.02666 > 0
    glu = 0.4729 * (0.1 - 0.05) + 0.1465 * (-0.2)  # = −0.005655 → rectified to 0
    assert hfl > 0 > glu
    expect_contrib(out, {(L, HFL, 3): 0.8 * hfl})  # gate ST·F̂_ℓ = 1·0.8; R in swing


def test_M3_sagittal_glu_side_and_ham_costim():
    ctrl = make_ctrl(KP_HFL3=0.1504, KD_HFL3=0.1709, KP_GLU3=0.4729, KD_GLU3=0.1465, G_HAM3=1.271,
                     theta_tgt=0.05)  # fmt: skip
    aff = make_aff(theta=0.2, dtheta=0.1, load=(0.8, 0.1))
    _, out = step(ctrl, aff)
    glu = 0.4729 * (0.2 - 0.05) + 0.1465 * 0.1  # = 0.085585
    expect_contrib(out, {(L, GLU, 3): 0.8 * glu, (L, HAM, 3): 0.8 * 1.271 * glu})


def test_M3_ham_negative_gain_spec_form():
    """S_HAM,3 = G·S_GLU,3 (spec form, §11.7): a negative G gives a negative contribution."""
    ctrl = make_ctrl(KP_GLU3=0.4729, KD_GLU3=0.1465, G_HAM3=-0.5, theta_tgt=0.05)
    _, out = step(ctrl, make_aff(theta=0.2, dtheta=0.1, load=(0.8, 0.1)))
    glu = 0.4729 * 0.15 + 0.1465 * 0.1
    expect_contrib(out, {(L, GLU, 3): 0.8 * glu, (L, HAM, 3): 0.8 * -0.5 * glu})


def test_M3_frontal_twins():
    ctrl = make_ctrl(KP_HAB3=3.564, KD_HAB3=0.7011, KP_HAD3=0.3503, KD_HAD3=0.08885)
    # trunk tilts toward L: θ_f,L = +0.05, θ_f,R = −0.05; both legs in stance
    aff = make_aff(theta_f=(0.05, -0.05), dtheta_f=(0.1, -0.1), load=(0.6, 0.4), stance=(1.0, 1.0))
    _, out = step(ctrl, aff, make_state(stance=(1, 1), active=(0, 0)))
    had_l = 0.3503 * 0.05 + 0.08885 * 0.1  # L: HAB term −0.24831 → 0
    hab_r = -3.564 * -0.05 - 0.7011 * -0.1  # R: HAD term −0.0264 → 0
    expect_contrib(out, {(L, HAD, 3): 0.6 * had_l, (R, HAB, 3): 0.4 * hab_r})


# --------------------------------------------------------------------------- M4 (both wirings)

A_S, DA, A_F = 70 * deg, 0.1, 90 * deg
THR_RF = 1 + C_RF * (A_S - A0_RF)  # RF length at the sagittal target
THR_HAM = 1 - C_HAM * (A_S + DA - A0_HAM)  # HAM length at α^{sΔ}_tgt
THR_HFL10 = 1 + C_HFL * (A_S + np.pi / 2 - PH_HFL)
THR_GLU10 = 1 - C_GLU * (A_S + np.pi / 2 - PH_GLU)
THR_HAB = 1 + C_HAB * (A_F - A0_HAB)
THR_HAD = 1 - C_HAD * (A_F - A0_HAD)

M4_GAINS = dict(
    GL_HFL6=0.8531, GV_HFL6=0.1, GL_GLU6=0.8629, GV_GLU6=0.4849, G_HFL10=0.5, G_GLU10=0.4, G_RF8=0.06471,
    G_HAM9=11.3, G_HAB6=1.132, G_HAD6=3.651, G_HFL4_GLUc=0.05408, G_HFL4_HAMc=0.01207, G_GLU4_HFLc=0.02253,
    G_GLU4_RFc=0.05459, G_HAM3=1.271, G_HAB4=2.007, G_HAD4=0.5, dalpha=DA,
)  # fmt: skip


def _m4_inputs():
    s0sw = np.zeros((2, 11), np.float32)
    s0sw[:, HAB], s0sw[:, HAD] = 0.02, 0.03
    ctrl = make_ctrl(S0sw=s0sw, **M4_GAINS)
    # R (contra of L) in swing with L1 = L2 = L4 = 1, L3 = 0 held; inputs = threshold + margin
    aff = make_aff(
        lce={RF: (1.0, THR_RF + 0.07), HAM: (1.0, THR_HAM + 0.03), HFL: (1.0, THR_HFL10 + 0.11),
             GLU: (1.0, THR_GLU10 + 0.06), HAB: (1.0, THR_HAB + 0.05), HAD: (1.0, THR_HAD + 0.04)},
        vce={RF: (0.0, -0.3), HAM: (0.0, 0.2), VAS: (0.0, 0.5)},
        alpha_tgt_s=A_S, alpha_tgt_f=A_F,
    )  # fmt: skip
    state = make_state(latch_r=(1, 1, 0, 1))
    # contralateral (R) gated swing outputs, by hand (all swing gates = 1)
    hfl = 0.8531 * 0.07 - 0.1 * 0.3 + 0.5 * 0.11  # M6 + M10
    glu = 0.8629 * 0.03 - 0.4849 * 0.0 + 0.4 * 0.06  # M6 (ṽ_HAM > 0: no damping) + M10
    rf = 0.06471 * 0.5  # M8
    ham = 11.3 * 0.03  # M9
    hab = 0.02 + 1.132 * 0.05  # S0sw + M6
    had = 0.03 + 3.651 * 0.04
    return ctrl, aff, state, dict(hfl=hfl, glu=glu, rf=rf, ham=ham, hab=hab, had=had)


def _swing_r(c):
    return {
        (R, HFL, 6): 0.8531 * 0.07 - 0.1 * 0.3, (R, HFL, 10): 0.5 * 0.11, (R, GLU, 6): 0.8629 * 0.03,
        (R, GLU, 10): 0.4 * 0.06, (R, RF, 8): c["rf"], (R, HAM, 9): c["ham"], (R, HAB, 6): 1.132 * 0.05,
        (R, HAD, 6): 3.651 * 0.04,
    }  # fmt: skip


def test_M4_paper_wiring():
    ctrl, aff, state, c = _m4_inputs()
    _, out = step(ctrl, aff, state, m4_wiring="paper")
    hfl4 = 0.05408 * c["glu"] + 0.01207 * c["ham"]  # HFL ← contra GLU, HAM
    glu4 = 0.02253 * c["hfl"] + 0.05459 * c["rf"]  # GLU ← contra HFL, RF
    expect_contrib(out, {
        (L, HFL, 4): hfl4, (L, GLU, 4): glu4, (L, HAM, 4): 1.271 * glu4,
        (L, HAB, 4): 2.007 * c["hab"], (L, HAD, 4): 0.5 * c["had"], **_swing_r(c),
    })  # fmt: skip


def test_M4_sg_code_wiring():
    ctrl, aff, state, c = _m4_inputs()
    _, out = step(ctrl, aff, state, m4_wiring="sg_code")
    hfl4 = 0.05408 * c["glu"] + 0.01207 * c["rf"]  # row 30 acts on contra RF
    glu4 = 0.02253 * c["hfl"] + 0.05459 * c["ham"]  # row 32 acts on contra HAM
    expect_contrib(out, {
        (L, HFL, 4): hfl4, (L, GLU, 4): glu4, (L, HAM, 4): 1.271 * glu4,
        (L, HAB, 4): 2.007 * c["hab"], (L, HAD, 4): 0.5 * c["had"], **_swing_r(c),
    })  # fmt: skip
    with pytest.raises(ValueError):
        spinal_step(ctrl, aff, state, m4_wiring="swapped")


def test_M4_reads_gated_sources():
    """With the contra latches clear, M8–M10 of R are gated off and do not reach L's M4 (§11.4)."""
    ctrl, aff, _, _ = _m4_inputs()
    _, out = step(ctrl, aff, make_state(latch_r=(0, 0, 0, 0)))
    hfl = 0.8531 * 0.07 - 0.1 * 0.3  # M6 only
    glu = 0.8629 * 0.03
    np.testing.assert_allclose(out.contrib[L, HFL, 3], 0.05408 * glu, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(out.contrib[L, GLU, 3], 0.02253 * hfl, rtol=RTOL, atol=ATOL)


def test_M4_gate_needs_contra_swing():
    """R in double support and selected (TR = 1): its M6 runs (weight K_sw F̂_c), but CSW_L = 0 keeps
    L's M4 off."""
    ctrl, aff, _, _ = _m4_inputs()
    ctrl = ctrl.replace(K_sw=jnp.full((2,), 1.324), K_sw_f=jnp.full((2,), 0.7357))
    aff = aff.replace(stance=jnp.array([1.0, 1.0]), select=jnp.array([0.0, 1.0]), load=jnp.array([0.3, 0.5]))
    _, out = step(ctrl, aff, make_state(stance=(1, 1), active=(0, 1)))
    assert out.tr[R] == 1.0
    np.testing.assert_allclose(out.contrib[R, HFL, 5], 1.324 * 0.3 * (0.8531 * 0.07 - 0.1 * 0.3), rtol=RTOL)
    assert np.all(out.contrib[:, :, 3] == 0.0)


# --------------------------------------------------------------------------- M5


def test_M5_stance_and_swing():
    ctrl = make_ctrl(G_TA5st=1.1, loff_TA5st=0.7, G_TA5_SOL=0.6838, G_TA5sw=0.5531, loff_TA5sw=0.8)
    _, out = step(ctrl, make_aff(lce={TA: 0.9}, F={SOL: 0.5}))
    expect_contrib(out, {
        (L, TA, 5): 1.1 * (0.9 - 0.7) - 0.6838 * 0.5,  # stance: unrectified difference (= −0.1219)
        (R, TA, 5): 0.5531 * (0.9 - 0.8),  # swing
    })  # fmt: skip
    _, out = step(ctrl, make_aff(lce={TA: 0.65}, F={SOL: 0.5}))
    expect_contrib(out, {(L, TA, 5): 0.0 - 0.6838 * 0.5})  # both length terms rectified to 0


# --------------------------------------------------------------------------- M6 (sagittal, frontal)

M6_GAINS = dict(GL_HFL6=0.8531, GV_HFL6=0.2102, GL_GLU6=0.8629, GV_GLU6=0.4849, G_HAB6=1.132, G_HAD6=3.651,
                dalpha=0.05, K_sw=1.324, K_sw_f=0.7357)  # fmt: skip


def _m6_expected(leg, w, wf):
    hfl = 0.8531 * (0.8 - (1 + 0.23997 * (1.2 - 135.504 * deg))) - 0.2102 * 0.4
    glu = 0.8629 * (0.9 - (1 - 0.32712 * (1.2 + 0.05 - 43.434 * deg))) - 0.4849 * 0.25
    hab = 1.132 * (1.1 - (1 + 0.25396 * (1.5 - 69.024 * deg)))
    had = 3.651 * (0.95 - (1 - 0.20394 * (1.5 - 60.398 * deg)))
    return {(leg, HFL, 6): w * hfl, (leg, GLU, 6): w * glu, (leg, HAB, 6): wf * hab, (leg, HAD, 6): wf * had}


def _m6_aff(**kw):
    return make_aff(lce={RF: 0.8, HAM: 0.9, HAB: 1.1, HAD: 0.95}, vce={RF: -0.4, HAM: -0.25},
                    alpha_tgt_s=1.2, alpha_tgt_f=1.5, **kw)  # fmt: skip


def test_M6_swing():
    _, out = step(make_ctrl(**M6_GAINS), _m6_aff())
    expect_contrib(out, _m6_expected(R, 1.0, 1.0))  # R in swing: μ_sw = μ_sw^f = 1


def test_M6_double_support_weight_mu_sw():
    aff = _m6_aff(stance=(1.0, 1.0), select=(1.0, 0.0), load=(0.45, 0.3))
    _, out = step(make_ctrl(**M6_GAINS), aff, make_state(stance=(1, 1), active=(0, 0)))
    # L: TR = 1, μ_sw = K_sw F̂_c = 1.324·0.3, μ_sw^f = 0.7357·0.3; R: stance, TR = 0 → 0
    expect_contrib(out, _m6_expected(L, 1.324 * 0.3, 0.7357 * 0.3))


# --------------------------------------------------------------------------- M7


def test_M7_gate_sw_not_L1():
    ctrl = make_ctrl(G_BFSH7=1.252)
    _, out = step(ctrl, make_aff(vce={RF: -0.4}))
    expect_contrib(out, {(R, BFSH, 7): 1.252 * 0.4})  # R swing, L1 = 0
    _, out = step(ctrl, make_aff(vce={RF: -0.4}), make_state(latch_r=(1, 0, 0, 0)))
    expect_contrib(out, {})  # L1 = 1 ends M7
    _, out = step(ctrl, make_aff(vce={RF: 0.4}))
    expect_contrib(out, {})  # lengthening RF: [−ṽ]_+ = 0


def test_M7_double_support_weight():
    ctrl = make_ctrl(G_BFSH7=1.252, K_sw=1.324)
    aff = make_aff(vce={RF: -0.4}, stance=(1.0, 1.0), select=(1.0, 0.0), load=(0.45, 0.3))
    _, out = step(ctrl, aff, make_state(stance=(1, 1), active=(0, 0)))
    expect_contrib(out, {(L, BFSH, 7): 1.324 * 0.3 * 1.252 * 0.4})


# --------------------------------------------------------------------------- M8


def _m8_aff(v_rf=0.1):
    return make_aff(lce={RF: 0.8}, vce={VAS: 0.5, BFSH: 0.3, RF: v_rf}, alpha_tgt_s=1.2)


def test_M8_knee_damping():
    ctrl = make_ctrl(G_RF8=0.06471, G_BFSH8=7.285)
    _, out = step(ctrl, _m8_aff(), make_state(latch_r=(1, 0, 0, 0)))
    m_l = (0.8 - (1 + 0.23997 * (1.2 - 135.504 * deg))) / 0.23997  # ≈ remaining angle (rad)
    m_v = 0.3 / 0.19880 + 0.1 / 0.23997
    expect_contrib(out, {(R, RF, 8): 0.06471 * 0.5, (R, BFSH, 8): 7.285 * 0.3 * m_l * m_v})


def test_M8_gates_and_mv_rectification():
    ctrl = make_ctrl(G_RF8=0.06471, G_BFSH8=7.285)
    _, out = step(ctrl, _m8_aff(), make_state(latch_r=(1, 0, 1, 0)))
    expect_contrib(out, {})  # L3 ends M8
    _, out = step(ctrl, _m8_aff(), make_state(latch_r=(0, 0, 0, 0)))
    expect_contrib(out, {})  # not started before L1
    _, out = step(ctrl, _m8_aff(v_rf=-0.5), make_state(latch_r=(1, 0, 0, 0)))
    assert 0.3 / 0.19880 - 0.5 / 0.23997 < 0  # M^V = [1.509 − 2.084]_+ = 0
    expect_contrib(out, {(R, RF, 8): 0.06471 * 0.5})


# --------------------------------------------------------------------------- M9

M9_GAINS = dict(G_HAM9=11.3, G_BFSH9=-1.117, G_GAS9=0.6804, dalpha=0.05)


def test_M9_stop_leg():
    ctrl = make_ctrl(S_thr=0.3, **M9_GAINS)
    _, out = step(ctrl, make_aff(lce={HAM: 0.9}, alpha_tgt_s=1.2), make_state(latch_r=(1, 1, 0, 0)))
    ham = 11.3 * (0.9 - (1 - 0.32712 * (1.2 + 0.05 - 43.434 * deg)))  # = 0.6884
    expect_contrib(out, {(R, HAM, 9): ham, (R, BFSH, 9): -1.117 * (ham - 0.3), (R, GAS, 9): 0.6804 * (ham - 0.3)})
    ctrl = make_ctrl(S_thr=0.8, **M9_GAINS)  # above S_HAM,9: co-stimulation rectified to 0
    _, out = step(ctrl, make_aff(lce={HAM: 0.9}, alpha_tgt_s=1.2), make_state(latch_r=(1, 1, 0, 0)))
    expect_contrib(out, {(R, HAM, 9): ham})


def test_M9_gate_L1_L2_with_negative_threshold():
    ctrl = make_ctrl(S_thr=-0.1, **M9_GAINS)
    aff = make_aff(lce={HAM: 0.8}, alpha_tgt_s=1.2)  # below the HAM threshold 0.8391: S_HAM,9 = 0
    _, out = step(ctrl, aff, make_state(latch_r=(1, 1, 0, 0)))
    expect_contrib(out, {(R, BFSH, 9): -1.117 * 0.1, (R, GAS, 9): 0.6804 * 0.1})  # [0 − (−0.1)]_+
    _, out = step(ctrl, aff, make_state(latch_r=(1, 0, 0, 0)))
    expect_contrib(out, {})  # L2 = 0 (and Sw2 does not fire): M9 gated off


# --------------------------------------------------------------------------- M10

M10_GAINS = dict(G_HFL10=-1.529, G_GLU10=0.09271, G_VAS10=0.2566, loff_VAS10=0.5)


def test_M10_hold_leg():
    aff = make_aff(lce={HFL: 1.1, GLU: 0.8, VAS: 0.9}, vce={HAM: 0.1}, alpha_tgt_s=1.2)
    _, out = step(make_ctrl(**M10_GAINS), aff, make_state(latch_r=(1, 1, 0, 1)))
    hfl = -1.529 * (1.1 - (1 + 0.36527 * (1.2 + np.pi / 2 - 162.72 * deg)))
    glu = 0.09271 * (0.8 - (1 - 0.36251 * (1.2 + np.pi / 2 - 118.512 * deg)))
    expect_contrib(out, {(R, HFL, 10): hfl, (R, GLU, 10): glu, (R, VAS, 10): 0.2566 * (0.9 - 0.5)})
    _, out = step(make_ctrl(**M10_GAINS), aff, make_state(latch_r=(1, 1, 0, 0)))
    expect_contrib(out, {})  # L4 = 0 and ṽ_HAM > 0 (Sw4 does not fire): M10 off


# --------------------------------------------------------------------------- triggers Sw1–Sw4

SW1_THR = 1 + 0.19880 * (142.0 * deg - 168.912 * deg)  # = 0.90662 (φ_clr = 142°, l_clr = 0.87 m)
SW2_THR = 1 - 0.32712 * (1.2 + 0.05 - 43.434 * deg)  # = 0.83908 with Δα = 0.05
SW3_THR = 1 + 0.23997 * (1.2 - 135.504 * deg)  # = 0.72043, no Δα
TRIG_CTRL = dict(dalpha=0.05)


def _latch_r(aff, state=None, **ctrl):
    new, out = step(make_ctrl(**{**TRIG_CTRL, **ctrl}), aff, state)
    np.testing.assert_array_equal(new.latch.astype(float), out.latch)
    return tuple(int(x) for x in new.latch[R])


def taff(bfsh=1.0, ham=0.5, rf=1.0, v_ham=0.1, **kw):
    """Trigger inputs: by default no condition holds (l̃_BFSH, l̃_RF high, l̃_HAM low, ṽ_HAM > 0)."""
    return make_aff(lce={BFSH: bfsh, HAM: ham, RF: rf}, vce={HAM: v_ham}, alpha_tgt_s=1.2, **kw)


def test_Sw1_threshold():
    assert _latch_r(taff(bfsh=SW1_THR - 1e-3)) == (1, 0, 0, 0)
    assert _latch_r(taff(bfsh=SW1_THR + 1e-3)) == (0, 0, 0, 0)
    # a different l_clr: 0.75 m → φ_clr = 109.2°, threshold 1 + 0.1988·(109.2° − 168.912°) = 0.79281
    thr75 = 1 + 0.19880 * (109.2 * deg - 168.912 * deg)
    assert thr75 < 0.85 < SW1_THR
    assert _latch_r(taff(bfsh=0.85), phi_clr=109.2 * deg) == (0, 0, 0, 0)
    assert _latch_r(taff(bfsh=thr75 - 1e-3), phi_clr=109.2 * deg) == (1, 0, 0, 0)
    assert _latch_r(taff(bfsh=0.85)) == (1, 0, 0, 0)


def test_Sw1_cannot_fire_in_stance_or_double_support():
    aff = taff(bfsh=0.5, stance=(1.0, 1.0), select=(0.0, 1.0), load=(0.5, 0.5))
    new, _ = step(make_ctrl(), aff, make_state(stance=(1, 1), active=(0, 1)))  # R: TR = 1
    np.testing.assert_array_equal(new.latch, np.zeros((2, 4), bool))


def test_Sw1_ends_M7_in_the_same_step():
    ctrl = make_ctrl(G_BFSH7=1.252)
    _, out = step(ctrl, make_aff(lce={BFSH: 0.85}, vce={RF: -0.4}))
    assert out.latch[R, 0] == 1.0 and out.contrib[R, BFSH, 6] == 0.0


def test_Sw2_threshold_uses_dalpha():
    st = make_state(latch_r=(1, 0, 0, 0))
    assert _latch_r(taff(ham=SW2_THR + 1e-3), st) == (1, 1, 0, 0)
    assert _latch_r(taff(ham=SW2_THR - 1e-3), st) == (1, 0, 0, 0)
    # without Δα the threshold would be 1 − 0.32712·(1.2 − 43.434°) = 0.85543 > 0.845
    assert _latch_r(taff(ham=0.845), st) == (1, 1, 0, 0)
    assert _latch_r(taff(ham=0.845), st, dalpha=0.0) == (1, 0, 0, 0)
    assert _latch_r(taff(ham=0.9)) == (0, 0, 0, 0)  # not before Sw1


def test_Sw3_threshold_without_dalpha():
    st = make_state(latch_r=(1, 0, 0, 0))
    assert _latch_r(taff(rf=SW3_THR - 1e-3), st) == (1, 0, 1, 0)
    assert _latch_r(taff(rf=SW3_THR + 1e-3), st) == (1, 0, 0, 0)
    # with Δα the threshold would be 1 + 0.23997·(1.25 − 135.504°) = 0.73243 > 0.725: must not fire
    assert _latch_r(taff(rf=0.725), st) == (1, 0, 0, 0)
    assert _latch_r(taff(rf=0.7)) == (0, 0, 0, 0)  # not before Sw1


def test_Sw4_velocity_after_Sw2():
    st = make_state(latch_r=(1, 1, 0, 0))
    assert _latch_r(taff(v_ham=-0.01), st) == (1, 1, 0, 1)
    assert _latch_r(taff(v_ham=0.0), st) == (1, 1, 0, 1)  # "≤ 0" (§9.16)
    assert _latch_r(taff(v_ham=0.01), st) == (1, 1, 0, 0)
    assert _latch_r(taff(v_ham=-0.01), make_state(latch_r=(1, 0, 0, 0))) == (1, 0, 0, 0)  # not before Sw2


def test_latch_chaining_same_step():
    """Convention (§11.5): a later latch may fire in the same step as its predecessor."""
    assert _latch_r(taff(bfsh=0.85, ham=0.9, rf=0.7, v_ham=-0.1)) == (1, 1, 1, 1)
    assert _latch_r(taff(bfsh=0.95, ham=0.9, rf=0.7, v_ham=-0.1)) == (0, 0, 0, 0)  # no Sw1: nothing
    assert _latch_r(taff(bfsh=0.85, ham=0.8, rf=0.7, v_ham=-0.1)) == (1, 0, 1, 0)  # no Sw2: no Sw4


def test_latches_hold():
    aff = taff()  # no condition true
    assert _latch_r(aff, make_state(latch_r=(1, 1, 1, 1))) == (1, 1, 1, 1)
    assert _latch_r(aff, make_state(latch_r=(1, 0, 1, 0))) == (1, 0, 1, 0)


def test_latch_reset_when_swing_block_becomes_active():
    aff = taff()
    # R: toe-off now (previously stance, swing block inactive) with stale latches → cleared
    stale = make_state(latch_r=(1, 1, 1, 1), active=(0, 0), stance=(1, 1))
    assert _latch_r(aff, stale) == (0, 0, 0, 0)
    # reset precedes the triggers: Sw1 can fire in the reset step
    aff_short = aff.replace(lce=aff.lce.at[R, BFSH].set(0.85))
    assert _latch_r(aff_short, stale) == (1, 0, 0, 0)


def test_latch_reset_on_touchdown_with_immediate_transition():
    """§11.6: R touches down and is selected (TR = 1) in the same step: the swing block stays active,
    so only the rising edge of ST resets the latches; M7 then runs with weight K_sw F̂_c."""
    ctrl = make_ctrl(G_BFSH7=1.252, K_sw=1.324, G_RF8=0.06471)
    aff = make_aff(vce={RF: -0.4, VAS: 0.5}, stance=(1.0, 1.0), select=(0.0, 1.0), load=(0.3, 0.45))
    prev = make_state(latch_r=(1, 1, 1, 1), active=(0, 1), stance=(1, 0))
    new, out = step(ctrl, aff, prev)
    assert out.tr[R] == 1.0
    np.testing.assert_array_equal(new.latch[R], [False] * 4)
    expect_contrib(out, {(R, BFSH, 7): 1.324 * 0.3 * 1.252 * 0.4})  # F̂_c of R = load of L = 0.3
    # the same step without the ST edge (R already in stance before) keeps its latches
    new, _ = step(ctrl, aff, prev.replace(stance=jnp.array([True, True])))
    np.testing.assert_array_equal(new.latch[R], [True] * 4)


def test_latch_reset_on_touchdown_single_support():
    aff = make_aff(stance=(1.0, 1.0), load=(0.3, 0.45))
    new, _ = step(make_ctrl(), aff, make_state(latch_r=(1, 1, 0, 1)))
    np.testing.assert_array_equal(new.latch, np.zeros((2, 4), bool))
    np.testing.assert_array_equal(new.stance, [True, True])
    np.testing.assert_array_equal(new.active, [False, False])


# --------------------------------------------------------------------------- offsets, sums, capacity


def test_offset_hook():
    ctrl = make_ctrl(G_GLU1=0.5829, KP_GLU3=0.4729)
    aff = make_aff(F={GLU: 0.6}, theta=0.1, load=(0.8, 0.0))
    off = zero_afferent()
    off = off.replace(F=off.F.at[:, GLU].set(0.1), theta=off.theta + 0.05, load=off.load + 0.1)
    _, out = step(ctrl, aff, offset=off)
    expect_contrib(out, {(L, GLU, 1): 0.5829 * (0.6 + 0.1), (L, GLU, 3): (0.8 + 0.1) * 0.4729 * (0.1 + 0.05)})
    _, out0 = step(ctrl, aff, offset=zero_afferent())
    _, out1 = step(ctrl, aff)
    np.testing.assert_array_equal(out0.contrib, out1.contrib)


def random_cases(seed: int, n: int):
    """``n`` random (Control, Afferent, SpinalState) triples with a leading batch axis (numpy RNG)."""
    rng = np.random.default_rng(seed)
    u = lambda lo, hi, *shape: jnp.asarray(rng.uniform(lo, hi, (n, *shape)), jnp.float32)
    vals = {name: u(-2.0, 2.0, 2) for name in FIELDS}
    vals.update(S0st=u(-0.1, 0.3, 2, 11), S0sw=u(-0.1, 0.3, 2, 11), phi_clr=u(1.5, 3.1, 2))
    vals["loff_BFSH2"], vals["loff_VAS2"] = u(0.6, 1.2, 2), u(0.6, 1.2, 2)
    for name in ("loff_TA5st", "loff_TA5sw", "loff_VAS10"):
        vals[name] = u(0.4, 1.1, 2)
    pick = rng.integers(0, 2, n)
    aff = Afferent(
        lce=u(0.4, 1.6, 2, 11), vce=u(-1.0, 1.0, 2, 11), F=u(0.0, 1.0, 2, 11),
        stance=jnp.asarray(rng.integers(0, 2, (n, 2)), jnp.float32), load=u(0.0, 1.0, 2),
        theta=jnp.repeat(u(-0.3, 0.3, 1), 2, axis=1), dtheta=jnp.repeat(u(-1.0, 1.0, 1), 2, axis=1),
        theta_f=u(-0.3, 0.3, 2), dtheta_f=u(-1.0, 1.0, 2), alpha_tgt_s=u(0.9, 1.6, 2),
        alpha_tgt_f=u(1.3, 1.8, 2), select=jnp.asarray(np.stack([pick, 1 - pick], 1), jnp.float32),
    )  # fmt: skip
    state = SpinalState(
        latch=jnp.asarray(rng.integers(0, 2, (n, 2, 4)), bool),
        active=jnp.asarray(rng.integers(0, 2, (n, 2)), bool),
        stance=jnp.asarray(rng.integers(0, 2, (n, 2)), bool),
    )
    return Control(**vals), aff, state


def test_module_membership_and_sum():
    """Modules that ever feed each muscle over many random cases = spec §4.7; the rest exactly 0."""
    out = jax.tree.map(np.asarray, jax.jit(jax.vmap(spinal_step))(*random_cases(0, 4096))[1])
    ever = np.any(out.contrib != 0.0, axis=(0, 1))  # (11, 10)
    got = {m: tuple(int(i) + 1 for i in np.flatnonzero(ever[k])) for k, m in enumerate(MUSCLES)}
    assert got == {
        "HAB": (1, 3, 4, 6), "HAD": (3, 4, 6), "HFL": (3, 4, 6, 10), "GLU": (1, 3, 4, 6, 10),
        "HAM": (2, 3, 4, 9), "RF": (8,), "VAS": (1, 2, 10), "BFSH": (2, 7, 8, 9), "GAS": (2, 9),
        "SOL": (1,), "TA": (5,),
    }  # fmt: skip
    # net stimulation = clip(prestim + Σ contrib, 0.01, 1)
    np.testing.assert_allclose(out.stim, np.clip(out.prestim + out.contrib.sum(-1), 0.01, 1.0), atol=1e-6)
    assert np.all(np.isfinite(out.contrib)) and out.stim.min() >= 0.01 and out.stim.max() <= 1.0


def test_init_state():
    s = init_spinal_state()
    assert s.latch.shape == (2, 4) and s.active.shape == (2,) and s.stance.shape == (2,)
    assert not np.any(np.asarray(s.latch))
    new, out = step(make_ctrl(), make_aff(), s)
    assert out.stim.shape == (2, 11) and out.contrib.shape == (2, 11, 10)


# --------------------------------------------------------------------------- whole controller, population

TRACES = {"n": 0}


def controller_step(ctrl, fs, phi, aff, state):
    """Supraspinal targets + swing-leg selection + spinal step (one world)."""
    TRACES["n"] += 1
    tgt_s, tgt_f = targets(ctrl, fs)
    alpha_s, alpha_f = leg_angles(phi)
    sel = select_swing_leg(tgt_s, tgt_f, alpha_s, alpha_f)
    aff = aff.replace(alpha_tgt_s=tgt_s, alpha_tgt_f=tgt_f, select=sel)
    return spinal_step(ctrl, aff, state, m4_wiring="paper")


def _population(seed, n=16):
    ctrl, aff, state = random_cases(seed, n)
    rng = np.random.default_rng(seed + 100)
    fsv = jnp.asarray(rng.uniform(-0.3, 0.3, (6, n, 2)), jnp.float32)
    fs = FootState(ds=fsv[0], vs=fsv[1] + 1.2, df=fsv[2], vf=fsv[3], theta=fsv[4][:, 0], theta_f=fsv[5])
    base = np.array([0.0, np.pi, np.pi, np.pi / 2])
    phi = jnp.asarray(base + rng.uniform(-0.5, 0.5, (n, 2, 4)), jnp.float32)
    return ctrl, fs, phi, aff, state


def test_population_compiles_once_and_matches_single():
    pop = jax.jit(jax.vmap(controller_step))
    TRACES["n"] = 0
    in1 = _population(1)
    in2 = _population(2)
    o1 = pop(*in1)
    o2 = pop(*in2)
    assert TRACES["n"] == 1 and pop._cache_size() == 1
    assert not np.array_equal(np.asarray(o1[1].stim), np.asarray(o2[1].stim))
    single = jax.jit(controller_step)
    for i in range(16):
        one = jax.tree.map(lambda x, i=i: x[i], in2)
        ref = single(*one)
        got = jax.tree.map(lambda x, i=i: x[i], o2)
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(ref), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert TRACES["n"] == 2  # the unbatched function compiled once for all 16 calls
