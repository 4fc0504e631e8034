"""Physics tests of reflexjax.muscle (spec §2, docs/ARCHITECTURE.md)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reflexjax import muscle as M

STAND = np.broadcast_to(M.PHI_STANDING, (2, 4)).astype(np.float32)
ZERO_DPHI = np.zeros((2, 4), np.float32)
DEG = math.pi / 180.0

step = jax.jit(M.step, static_argnames=("n_sub", "unroll"))
step_lmtu = jax.jit(M.step_lmtu, static_argnames=("n_sub", "unroll"))


def _rollout(state: M.MuscleState, stim, phi, dphi, n_steps: int, dt: float, n_sub: int):
    """n_steps control steps with constant stim and the path φ(t) = phi + dphi·t; returns final + outs."""

    def body(s, k):
        s, out = M.step(s, stim, phi + dphi * (k * dt), dphi, dt, n_sub)
        return s, out

    return jax.lax.scan(body, state, jnp.arange(n_steps, dtype=jnp.float32))


rollout = jax.jit(_rollout, static_argnames=("n_steps", "dt", "n_sub"))


# --- constants and tables ----------------------------------------------------------------------------


def test_names_indices_and_parameter_tables() -> None:
    assert M.NAMES == ("HAB", "HAD", "HFL", "GLU", "HAM", "RF", "VAS", "BFSH", "GAS", "SOL", "TA")
    assert [getattr(M, n) for n in M.NAMES] == list(range(11))
    for table in (M.F_MAX, M.V_MAX, M.L_OPT, M.L_SLACK, M.MASS, M.TYPE1):
        assert isinstance(table, np.ndarray) and table.shape == (11,)
    assert M.F_MAX[M.VAS] == 6000.0 and M.V_MAX[M.SOL] == 6.0 and M.L_SLACK[M.GAS] == 0.40
    assert len(M.ATTACHMENTS) == 14 and int(M.SPANS.sum()) == 14
    expected = {
        "HAB": {"roll"}, "HAD": {"roll"}, "HFL": {"hip"}, "GLU": {"hip"}, "HAM": {"hip", "knee"},
        "RF": {"hip", "knee"}, "VAS": {"knee"}, "BFSH": {"knee"}, "GAS": {"knee", "ankle"},
        "SOL": {"ankle"}, "TA": {"ankle"},
    }  # fmt: skip
    for m, name in enumerate(M.NAMES):
        assert {M.JOINTS[j] for j in range(4) if M.SPANS[m, j]} == expected[name]


def test_cosine_arm_k_values() -> None:
    """k of spec §2.3: VAS & RF-knee −0.40158, GAS-knee −0.69918, GAS-ankle & SOL 0.88161, TA 0.75522."""
    k = {(M.NAMES[a.muscle], M.JOINTS[a.joint]): a.k for a in M.ATTACHMENTS if a.variable}
    assert k[("VAS", "knee")] == pytest.approx(-0.40158, abs=1e-5)
    assert k[("RF", "knee")] == pytest.approx(-0.40158, abs=1e-5)
    assert k[("GAS", "knee")] == pytest.approx(-0.69918, abs=1e-5)
    assert k[("GAS", "ankle")] == pytest.approx(0.88161, abs=1e-5)
    assert k[("SOL", "ankle")] == pytest.approx(0.88161, abs=1e-5)
    assert k[("TA", "ankle")] == pytest.approx(0.75522, abs=1e-5)


# --- geometry check values (spec §2.3) ---------------------------------------------------------------

LCE_STANDING = {
    "HAB": 1.081, "HAD": 0.921, "HFL": 1.127, "GLU": 0.619, "HAM": 0.791, "RF": 0.696,
    "VAS": 0.535, "BFSH": 1.081, "GAS": 1.026, "SOL": 1.000, "TA": 0.843,
}  # fmt: skip


def test_standing_normalised_ce_lengths_both_legs() -> None:
    s = M.init_state(STAND)
    lce_norm = np.asarray(s.lce) / M.L_OPT
    for leg in range(2):
        for m, name in enumerate(M.NAMES):
            assert lce_norm[leg, m] == pytest.approx(LCE_STANDING[name], abs=1e-3), (leg, name)
    np.testing.assert_allclose(np.asarray(s.A), 0.01)
    # tendon exactly at slack: no force at t = 0
    np.testing.assert_allclose(np.asarray(M.mtu_length(STAND) - s.lce), np.broadcast_to(M.L_SLACK, (2, 11)), atol=1e-6)


def test_standing_moment_arms_both_legs() -> None:
    """|r| at standing: VAS & RF-knee 5.97 cm, GAS-knee 4.42, GAS-ankle & SOL 5.93, TA 3.97.

    Tolerance 0.005 cm = half the last printed digit: TA is 4 cos(0.75522 · 10°) = 3.9653 cm, which the
    spec prints rounded half-up as 3.97 (1.2e-3 relative).
    """
    r = np.abs(np.asarray(M.moment_arms(STAND))) * 100.0
    checks = [
        (M.VAS, 2, 5.97),
        (M.RF, 2, 5.97),
        (M.GAS, 2, 4.42),
        (M.GAS, 3, 5.93),
        (M.SOL, 3, 5.93),
        (M.TA, 3, 3.97),
    ]
    for leg in range(2):
        for m, j, cm in checks:
            assert r[leg, m, j] == pytest.approx(cm, abs=5e-3), (leg, M.NAMES[m], M.JOINTS[j])
        assert r[leg, M.TA, 3] == pytest.approx(3.9653, abs=1e-3)
        assert r[leg, M.HAM, 1] == pytest.approx(8.0) and r[leg, M.HAM, 2] == pytest.approx(5.0)
        assert r[leg, M.HAB, 0] == pytest.approx(6.0) and r[leg, M.HAD, 0] == pytest.approx(3.0)
        assert np.all(r[leg][~M.SPANS] == 0.0)


def test_standing_card() -> None:
    card = M.standing_card()
    assert len(card) == 22
    assert [c["side"] for c in card] == ["L"] * 11 + ["R"] * 11
    assert [c["name"] for c in card] == list(M.NAMES) * 2
    keys = {
        "name",
        "side",
        "F_max",
        "v_max",
        "l_opt",
        "l_slack",
        "lce_norm_standing",
        "moment_arm_cm_standing",
    }
    for c in card:
        assert set(c) == keys
        assert c["lce_norm_standing"] == pytest.approx(LCE_STANDING[c["name"]], abs=1e-3)
        m = M.NAMES.index(c["name"])
        assert set(c["moment_arm_cm_standing"]) == {M.JOINTS[j] for j in range(4) if M.SPANS[m, j]}
    assert card[M.GAS]["moment_arm_cm_standing"]["knee"] == pytest.approx(4.42, rel=1e-3)


def test_mtu_length_is_rest_length_at_phi0() -> None:
    """l_mtu = l_opt + l_slack when every spanned joint is at that muscle's φ_0 (spec §2.3)."""
    phi = np.tile(STAND, (11, 1, 1))  # one pose per muscle
    for a in M.ATTACHMENTS:
        phi[a.muscle, :, a.joint] = a.phi0_deg * DEG
    l = np.asarray(M.mtu_length(phi))
    for m in range(11):
        np.testing.assert_allclose(l[m, :, m], M.L_OPT[m] + M.L_SLACK[m], atol=1e-6)


def test_length_derivative_is_rho_times_signed_arm() -> None:
    """∂l_mtu/∂φ_j = ρ σ r(φ_j): the cosine-arm length formula integrates the moment arm."""
    rng = np.random.default_rng(0)
    lo = np.array([-15.0, 90.0, 30.0, 70.0]) * DEG
    hi = np.array([50.0, 230.0, 175.0, 130.0]) * DEG
    rho = np.zeros((11, 4))
    for a in M.ATTACHMENTS:
        rho[a.muscle, a.joint] = a.rho
    jac = jax.jit(jax.vmap(jax.jacfwd(lambda p: M.mtu_length(p[None, :])[0])))
    phi = rng.uniform(lo, hi, size=(16, 4)).astype(np.float32)
    d = np.asarray(jac(phi))  # (16, 11, 4)
    r = np.asarray(M.moment_arms(phi[:, None, :]))[:, 0]  # (16, 11, 4)
    np.testing.assert_allclose(d, rho * r, atol=1e-6)


# --- torque signs (τ = −Σ σ r F; positive = extension / plantarflexion / abduction) ------------------

EXPECTED_SIGNS = {
    "HAB": {"roll": +1}, "HAD": {"roll": -1}, "HFL": {"hip": -1}, "GLU": {"hip": +1},
    "HAM": {"hip": +1, "knee": -1}, "RF": {"hip": -1, "knee": +1}, "VAS": {"knee": +1},
    "BFSH": {"knee": -1}, "GAS": {"knee": -1, "ankle": +1}, "SOL": {"ankle": +1}, "TA": {"ankle": -1},
}  # fmt: skip


@pytest.mark.parametrize(
    "pose_deg", [(0.0, 180.0, 180.0, 90.0), (-15.0, 90.0, 30.0, 70.0), (50.0, 230.0, 175.0, 130.0)]
)
def test_joint_torque_signs_each_muscle(pose_deg: tuple[float, ...]) -> None:
    phi = np.broadcast_to(np.array(pose_deg) * DEG, (2, 4)).astype(np.float32)
    for m, name in enumerate(M.NAMES):
        F = np.zeros((2, 11), np.float32)
        F[:, m] = 1000.0
        tau = np.asarray(M.joint_torques(F, phi))
        for j, jn in enumerate(M.JOINTS):
            want = EXPECTED_SIGNS[name].get(jn, 0)
            assert np.all(np.sign(tau[:, j]) == want), (name, jn, tau[:, j])


@pytest.mark.parametrize("muscle", ["SOL", "VAS", "HFL", "HAB", "TA", "GLU"])
def test_active_muscle_torque_sign_through_step(muscle: str) -> None:
    """Stimulating one muscle (others at 0.01) shifts the step-mean torque in its physical direction."""
    m = M.NAMES.index(muscle)
    base = jnp.full((2, 11), 0.01)
    s0 = M.init_state(STAND)
    s_base, o_base = rollout(s0, base, STAND, ZERO_DPHI, n_steps=100, dt=1e-3, n_sub=10)
    s_act, o_act = rollout(s0, base.at[:, m].set(1.0), STAND, ZERO_DPHI, n_steps=100, dt=1e-3, n_sub=10)
    dtau = np.asarray(o_act.torque[-1] - o_base.torque[-1])
    ((jn, sign),) = EXPECTED_SIGNS[muscle].items()
    j = M.JOINTS.index(jn)
    assert np.all(sign * dtau[:, j] > 1.0), (muscle, dtau)
    assert float(o_act.F[-1, 0, m]) > 0.05 * M.F_MAX[m]


# --- force laws (spec §2.1) --------------------------------------------------------------------------


def test_force_length_and_elasticities() -> None:
    w, c = M.W_FL, M.C_FL
    assert float(M.f_l(1.0)) == pytest.approx(1.0)
    assert float(M.f_l(1.0 + w)) == pytest.approx(c, rel=1e-5)
    assert float(M.f_l(1.0 - w)) == pytest.approx(c, rel=1e-5)
    assert float(M.f_pe(1.0)) == 0.0 and float(M.f_pe(0.5)) == 0.0
    assert float(M.f_pe(1.0 + w)) == pytest.approx(1.0)
    assert float(M.f_be(1.0 - w)) == 0.0 and float(M.f_be(1.0)) == 0.0
    assert float(M.f_be(1.0 - 1.5 * w)) == pytest.approx(1.0)
    assert float(M.f_se(1.0)) == 0.0 and float(M.f_se(0.9)) == 0.0
    assert float(M.f_se(1.0 + M.EPS_REF)) == pytest.approx(1.0, rel=1e-5)


def test_force_velocity_continuity_at_branch_joins() -> None:
    d = 1e-4
    fwd = lambda v: np.asarray(M.fv_forward(jnp.asarray(v, jnp.float32)))
    inv = lambda f: np.asarray(M.fv_inverse(jnp.asarray(f, jnp.float32)))
    assert fwd(0.0) == pytest.approx(1.0) and fwd(1.0) == pytest.approx(M.N_ECC) and fwd(-1.0) == 0.0
    for v0 in (-1.0, 0.0, 1.0):
        lo, hi = fwd(v0 - d), fwd(v0 + d)
        assert abs(hi - lo) < 0.05, (v0, lo, hi)  # bounded jump ~ slope·2d, no step discontinuity
        assert lo <= fwd(v0) <= hi  # monotone through the join
    assert inv(1.0) == pytest.approx(0.0, abs=1e-7) and inv(M.N_ECC) == pytest.approx(1.0)
    for f0 in (1.0, M.N_ECC):
        assert abs(inv(f0 + d) - inv(f0 - d)) < 0.02, f0
    # exact limits of each branch at the joins
    assert np.asarray(M.fv_forward(jnp.nextafter(0.0, 1.0))) == pytest.approx(1.0, abs=1e-6)
    assert np.asarray(M.fv_forward(jnp.float32(1.0) + 1e-6)) == pytest.approx(M.N_ECC, abs=2e-4)
    f = np.linspace(0.0, 5.0, 5001, dtype=np.float32)
    assert np.all(np.diff(inv(f)) >= 0.0)  # monotone inverse
    v = np.linspace(-1.0, 2.0, 3001, dtype=np.float32)
    assert np.all(np.diff(fwd(v)) >= 0.0)


def test_force_velocity_round_trip_float64() -> None:
    """inverse(forward(ṽ*)) = ṽ* and forward(inverse(f)) = f to < 1e-6, in float64 (jax.enable_x64)."""
    with jax.enable_x64(True):
        v = jnp.linspace(-1.0, 3.0, 40001, dtype=jnp.float64)
        assert v.dtype == jnp.float64
        assert float(jnp.max(jnp.abs(M.fv_inverse(M.fv_forward(v)) - v))) < 1e-6
        f = jnp.linspace(0.0, 50.0, 50001, dtype=jnp.float64)
        assert float(jnp.max(jnp.abs(M.fv_forward(M.fv_inverse(f)) - f))) < 1e-6


def test_force_velocity_round_trip_float32() -> None:
    """float32: forward(inverse(f)) = f to < 1e-5 relative (the well-conditioned direction)."""
    f = jnp.linspace(0.0, 50.0, 50001, dtype=jnp.float32)
    err = jnp.abs(M.fv_forward(M.fv_inverse(f)) - f) / jnp.maximum(f, 1.0)
    assert float(jnp.max(err)) < 1e-5


# --- dynamics ----------------------------------------------------------------------------------------


def test_isometric_equilibrium_at_full_activation() -> None:
    """A = 1, l̃ = 1, tendon strained by ε_ref ⇒ F = F_max, v = 0, and step keeps it there."""
    lce = jnp.broadcast_to(jnp.asarray(M.L_OPT, jnp.float32), (2, 11))
    lmtu = lce + jnp.asarray(M.L_SLACK * (1.0 + M.EPS_REF), jnp.float32)
    s = M.MuscleState(A=jnp.ones((2, 11)), lce=lce)
    ones = jnp.ones((2, 11))
    s1, out = step_lmtu(s, ones, lmtu, jnp.zeros((2, 11)), 1e-3, n_sub=10)
    np.testing.assert_allclose(np.asarray(out.F), np.broadcast_to(M.F_MAX, (2, 11)), rtol=2e-5)
    np.testing.assert_allclose(np.asarray(out.vce_norm), 0.0, atol=1e-4)
    np.testing.assert_allclose(np.asarray(out.F_ce), np.asarray(out.F), rtol=2e-5)
    np.testing.assert_allclose(np.asarray(out.f_l), 1.0, rtol=1e-6)
    for _ in range(50):
        s1, out = step_lmtu(s1, ones, lmtu, jnp.zeros((2, 11)), 1e-3, n_sub=10)
    np.testing.assert_allclose(np.asarray(out.lce_norm), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(out.F_norm), 1.0, atol=1e-4)
    assert float(jnp.max(jnp.abs(out.torque))) == 0.0


def test_activation_time_constant() -> None:
    """τ dA/dt = S − A: after τ = 10 ms a unit step has covered 1 − e^{−1} (exact discretisation)."""
    s = M.init_state(STAND)
    for n_sub, dt, n in ((1, 1e-3, 10), (5, 2.5e-3, 4), (10, 0.5e-3, 20)):
        si = s
        for _ in range(n):
            si, out = step(si, jnp.ones((2, 11)), STAND, ZERO_DPHI, dt, n_sub=n_sub)
        frac = (np.asarray(out.A) - M.A0) / (1.0 - M.A0)
        np.testing.assert_allclose(frac, 1.0 - math.exp(-1.0), atol=1e-5)
    # and back down: deactivation has the same time constant
    s_hi = M.MuscleState(A=jnp.ones((2, 11)), lce=s.lce)
    for _ in range(10):
        s_hi, out = step(s_hi, jnp.zeros((2, 11)), STAND, ZERO_DPHI, 1e-3, n_sub=1)
    np.testing.assert_allclose(np.asarray(out.A), math.exp(-1.0), atol=1e-5)


def test_step_equals_chained_substeps() -> None:
    """step(dt, n) ≡ n × step(dt/n, 1) along φ + φ̇ t: same state, end signals and mean torque."""
    rng = np.random.default_rng(3)
    phi = (STAND + rng.uniform(-0.2, 0.2, (2, 4))).astype(np.float32)
    dphi = rng.uniform(-5.0, 5.0, (2, 4)).astype(np.float32)
    stim = jnp.asarray(rng.uniform(0.01, 1.0, (2, 11)), jnp.float32)
    s0, _ = rollout(M.init_state(phi), stim, phi, ZERO_DPHI, n_steps=50, dt=1e-3, n_sub=10)
    n, dt = 5, 2.5e-3
    s_big, o_big = step(s0, stim, phi, dphi, dt, n_sub=n)
    s, taus = s0, []
    for i in range(n):
        s, o = step(s, stim, phi + dphi * (i * dt / n), dphi, dt / n, n_sub=1)
        taus.append(np.asarray(o.torque))
    np.testing.assert_allclose(np.asarray(s_big.lce), np.asarray(s.lce), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(s_big.A), np.asarray(s.A), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(o_big.F), np.asarray(o.F), rtol=1e-4, atol=1e-2)
    np.testing.assert_allclose(np.asarray(o_big.torque), np.mean(taus, axis=0), rtol=1e-4, atol=1e-3)
    # end-of-step signals are those of the returned state at φ(dt)
    F_end = M.F_MAX * M.f_se((M.mtu_length(phi + dphi * dt) - s_big.lce) / M.L_SLACK)
    np.testing.assert_allclose(np.asarray(o_big.F), np.asarray(F_end), rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(np.asarray(o_big.lce_norm), np.asarray(s_big.lce) / M.L_OPT, rtol=1e-6)


def test_batching_leading_axes_and_vmap() -> None:
    rng = np.random.default_rng(4)
    phi = (STAND + rng.uniform(-0.3, 0.3, (3, 2, 4))).astype(np.float32)
    stim = jnp.asarray(rng.uniform(0.01, 1.0, (3, 2, 11)), jnp.float32)
    dphi = jnp.asarray(rng.uniform(-3.0, 3.0, (3, 2, 4)), jnp.float32)
    s = M.init_state(phi)
    sb, ob = step(s, stim, phi, dphi, 1e-3, n_sub=2)
    sv, ov = jax.vmap(lambda s_, u, p, dp: M.step(s_, u, p, dp, 1e-3, 2))(s, stim, phi, dphi)
    assert ob.torque.shape == (3, 2, 4) and ob.F.shape == (3, 2, 11)
    np.testing.assert_allclose(np.asarray(sb.lce), np.asarray(sv.lce), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ob.torque), np.asarray(ov.torque), rtol=1e-5, atol=1e-4)
    for leaf in jax.tree_util.tree_leaves(ob):
        assert leaf.shape[0] == 3


def test_no_nan_over_grid_of_states_angles_and_stimulations() -> None:
    """Finite outputs, l_ce inside its clip range, A in [0, 1] for extreme states, angles and motion."""
    rng = np.random.default_rng(5)
    g = [np.linspace(lo, hi, 3) * DEG for lo, hi in ((-15, 50), (90, 230), (30, 175), (70, 130))]
    poses = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 4)  # 81 poses
    phi = np.stack([poses, poses[::-1]], 1)  # (81, 2, 4)
    phi = np.concatenate([phi] * 4).astype(np.float32)  # 324 worlds
    B = len(phi)
    stim = np.concatenate([np.zeros((81, 2, 11)), np.ones((81, 2, 11)), rng.uniform(0, 1, (162, 2, 11))]).astype(
        np.float32
    )
    dphi = np.concatenate([np.zeros((162, 2, 4)), rng.choice([-20.0, 20.0], (162, 2, 4))]).astype(np.float32)
    lce_norm = rng.choice([0.1, 0.3, 1.0, 2.0, 3.0], (B, 2, 11))
    A = rng.choice([0.0, 0.01, 1.0], (B, 2, 11))
    s0 = M.MuscleState(A=jnp.asarray(A, jnp.float32), lce=jnp.asarray(lce_norm * M.L_OPT, jnp.float32))

    # reverse the motion every 25 ms so the angles stay near the grid
    def body(s, k):
        sign = jnp.where((k // 25) % 2 == 0, 1.0, -1.0)
        t = jnp.where(sign > 0, k % 25, 25 - k % 25) * 1e-3
        s, out = M.step(s, stim, phi + dphi * t, sign * dphi, 1e-3, 4)
        return s, (out, jnp.min(s.lce / M.L_OPT), jnp.max(s.lce / M.L_OPT))

    run = jax.jit(lambda s: jax.lax.scan(body, s, jnp.arange(150)))
    s, (out, lo, hi) = run(s0)
    for leaf in jax.tree_util.tree_leaves((s, out)):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    assert float(jnp.min(lo)) >= M.LCE_MIN_NORM * (1 - 1e-6)
    assert float(jnp.max(hi)) <= M.LCE_MAX_NORM * (1 + 1e-6)
    assert float(jnp.min(out.A)) >= 0.0 and float(jnp.max(out.A)) <= 1.0
    # out-of-range stimulation is clipped, not propagated
    s2, o2 = step(s0, jnp.full((B, 2, 11), 7.0), phi, jnp.asarray(dphi), 1e-3, n_sub=4)
    assert float(jnp.max(o2.stim)) == 1.0 and bool(jnp.all(jnp.isfinite(o2.F)))


def test_isometric_force_builds_up_and_settles_without_oscillation() -> None:
    """At the recommended sub-step, full stimulation at standing: monotone rise, then a steady force."""
    s0 = M.init_state(STAND)
    _, out = rollout(s0, jnp.ones((2, 11)), STAND, ZERO_DPHI, n_steps=1000, dt=1e-3, n_sub=10)
    F = np.asarray(out.F_norm)  # (1000, 2, 11); SOL (slow, long tendon) settles with τ ≈ 0.1 s
    assert np.all(np.isfinite(F))
    np.testing.assert_allclose(F[-1], F[-2], atol=1e-4)  # settled
    assert np.all(np.diff(F[:40], axis=0) >= -1e-4)  # rise without overshoot chatter
    np.testing.assert_allclose(np.asarray(out.vce_norm[-1]), 0.0, atol=1e-3)
    # settled isometric force is A f_l F_max with A → 1 (f_v = 1, no PE/BE below l̃ = 1)
    fl = np.asarray(out.f_l[-1])
    short = np.asarray(out.lce_norm[-1]) < 1.0
    np.testing.assert_allclose(F[-1][short], (np.asarray(out.A[-1]) * fl)[short], rtol=2e-3)
