"""The paper ground (spec §1.3, reflexjax.ground): force laws, switches, standing, drops, step-ups, terrains."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reflexjax import ground as gr
from reflexjax import terrain as tr

P = gr.GroundParams()
W = 80.0 * 9.81  # body weight (N)
FLAT = (jnp.asarray([-tr.FAR_EDGE]), jnp.zeros(1), jnp.zeros((0, 3)), jnp.zeros((0, 3)))


# --- the laws, against hand arithmetic ------------------------------------------------------------------------


def test_constants_are_the_papers():
    assert P.k_n == pytest.approx(80 * 9.81 / 0.01 / 2) and P.k_n == pytest.approx(39240.0)
    assert P.k_t == pytest.approx(3924.0)
    assert (P.v_n_max, P.v_t_max, P.mu_stick, P.mu_slide, P.v_limit) == (0.03, 0.03, 0.9, 0.8, 0.01)


def test_normal_force_law():
    f = lambda depth, uz: float(gr.normal_force(P, jnp.asarray(depth), jnp.asarray(uz)))
    assert f(0.002, 0.0) == pytest.approx(39240 * 0.002)  # 78.48 N
    assert f(0.002, -0.015) == pytest.approx(39240 * 0.002 * 1.5)  # sinking at v_max/2: 117.72 N
    assert f(0.002, 0.015) == pytest.approx(39240 * 0.002 * 0.5)  # rising at v_max/2: 39.24 N
    assert f(0.002, 0.06) == 0.0  # rising faster than v_max: the spring never pulls
    assert f(-0.001, -1.0) == 0.0  # above the ground


def test_stiction_and_sliding_force_laws():
    fs = np.asarray(gr.stiction_force(P, jnp.asarray([0.003, 0.0]), jnp.asarray([0.01, 0.0])))
    np.testing.assert_allclose(fs, [-3924 * 0.003 * (1 + 0.01 / 0.03), 0.0], rtol=1e-6)  # −15.696 N
    fs = np.asarray(gr.stiction_force(P, jnp.asarray([0.0, -0.002]), jnp.asarray([0.0, 0.0])))
    np.testing.assert_allclose(fs, [0.0, 3924 * 0.002], rtol=1e-6)  # back towards the anchor
    fl = np.asarray(gr.sliding_force(P, jnp.asarray(100.0), jnp.asarray([0.3, -0.4])))
    np.testing.assert_allclose(fl, [-0.8 * 100 * 0.6, 0.8 * 100 * 0.8], rtol=1e-6)  # μ_slide F_n against û


def test_settings_are_validated():
    from reflexjax.errors import UserError

    with pytest.raises(UserError, match="ground_mu_slide"):
        gr.GroundParams(mu_slide=0.95).validate("x.toml: [body]")
    with pytest.raises(UserError, match="ground_k_n must be a positive"):
        gr.GroundParams(k_n=-1.0).validate("x.toml: [body]")
    with pytest.raises(UserError, match="ground_v_limit"):
        gr.GroundParams(v_limit=math.nan).validate("x.toml: [body]")


@pytest.mark.parametrize(
    "bad, msg",
    [
        ('contact = "rigid"', "contact must be one of"),
        ("ground_k_n = -5.0", "ground_k_n must be a positive"),
        ("ground_mu_slide = 0.95", "must not exceed ground_mu_stick"),
    ],
)
def test_bad_ground_settings_one_line_exit_2(tmp_path, bad, msg):
    from conftest import call_cli

    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[body]\ncontact = "paper"\n{bad}\n' if "contact =" not in bad else f"[body]\n{bad}\n")
    r = call_cli("evaluate", "experiments/results/walk_1p2/best_params.json", "--config", str(cfg))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and msg in r.stderr


# --- terrain as a height function ----------------------------------------------------------------------------


def _height(t: tr.TerrainCfg, x: np.ndarray, y: np.ndarray | None = None, n_obs: int = 0) -> np.ndarray:
    e, h = tr.tiles(t)
    op, osz = tr.obstacle_boxes(t, n_obs)
    xy = jnp.stack([jnp.asarray(x), jnp.zeros(len(x)) if y is None else jnp.asarray(y)], -1)
    return np.asarray(gr.height(jnp.asarray(e), jnp.asarray(h), jnp.asarray(op), jnp.asarray(osz), xy))


def test_height_function_of_stairs():
    t = tr.TerrainCfg(kind="stairs", start=3.0, riser=0.1, tread=0.4, steps=10)
    x = np.asarray([0.0, 2.99, 3.01, 3.39, 3.41, 6.5, 100.0])
    np.testing.assert_allclose(_height(t, x), [0, 0, 0.1, 0.1, 0.2, 0.9, 1.0], atol=1e-6)
    down = tr.TerrainCfg(kind="stairs", start=3.0, riser=0.1, tread=0.4, steps=10, descend=True)
    np.testing.assert_allclose(_height(down, x), [0, 0, -0.1, -0.1, -0.2, -0.9, -1.0], atol=1e-6)


def test_height_function_of_rough_ground():
    t = tr.TerrainCfg(kind="rough", start=3.0, rough_length=20.0, tile=0.5, rough_height=0.04, seed=7)
    patches = np.random.default_rng(7).uniform(-0.04, 0.04, 40)  # the definition: uniform in ±h per 0.5 m patch
    x = 3.0 + 0.5 * np.arange(40) + 0.25
    np.testing.assert_allclose(_height(t, x), patches, atol=1e-6)
    np.testing.assert_allclose(_height(t, np.asarray([2.9, 23.1, 50.0])), 0.0, atol=1e-7)  # flat around it


def test_height_function_of_obstacles():
    t = tr.TerrainCfg(
        kind="obstacles", obstacle_x=(4.0, 7.0), obstacle_height=(0.10, 0.05), obstacle_length=(0.10, 0.75)
    )
    x = np.asarray([3.99, 4.01, 4.09, 4.11, 7.2, 7.74, 7.76])
    np.testing.assert_allclose(_height(t, x, n_obs=2), [0, 0.1, 0.1, 0, 0.05, 0.05, 0], atol=1e-6)
    far_side = _height(t, np.asarray([4.05]), np.asarray([tr.OBSTACLE_HALF_WIDTH + 0.1]), n_obs=2)
    np.testing.assert_allclose(far_side, 0.0)  # beside the box, not on it


# --- the whole body on the paper ground ------------------------------------------------------------------------


def _standing(body):
    from reflexjax.body import InitialCondition, initial_qpos_qvel

    ic = InitialCondition(
        speed=0.0,
        lateral_speed=0.0,
        ankle_L=90,
        knee_L=180,
        hip_L=180,
        ankle_R=90,
        knee_R=180,
        hip_R=180,
        roll_L=0,
        roll_R=0,
        whole_roll=0,
        ball_x=0.16,
        ball_y=0.1,
    )
    return initial_qpos_qvel(body, ic)


def _simulate(body, n: int = 400):
    """PD-held standing pose on the paper ground, a push (3,) shared by the two feet: (ΣF of the ground per
    step, final state)."""
    from mujoco import mjx

    from reflexjax.body import PHI_STANDING, generalized_force, joint_angles

    m = body.mjx_model
    phi0 = jnp.asarray(PHI_STANDING, jnp.float32)

    def step(carry, _):
        d, g, push = carry
        phi, dphi = joint_angles(body, d.qpos, d.qvel)
        tau = -400.0 * (phi - phi0) - 4.0 * dphi
        xfrc = jnp.zeros_like(d.xfrc_applied).at[jnp.asarray(body.foot_ids), :3].set(0.5 * push)
        d = mjx.forward(m, d.replace(qfrc_applied=generalized_force(body, tau), xfrc_applied=xfrc))
        qacc, g, _ = gr.contact_step(body.settings.ground, body.points, m, d, g, FLAT)
        d = mjx.euler(m, d.replace(qacc=qacc))
        return (d, g, push), jnp.sum(g.force, axis=(0, 1))

    @jax.jit
    def run(qpos, qvel, push):
        d = mjx.make_data(m).replace(qpos=qpos, qvel=qvel)
        (d, g, _), f = jax.lax.scan(step, (d, gr.init_state(), push), None, length=n)
        return f, d.qpos, d.qvel, g

    return run


@pytest.fixture(scope="module")
def paper_body():
    from reflexjax.body import SolverSettings, load_body

    return load_body("3d", SolverSettings(timestep=0.0025, contact="paper"))


@pytest.fixture(scope="module")
def paper_sim(paper_body):
    return _simulate(paper_body)


def test_paper_body_has_no_mujoco_contact(paper_body):
    import mujoco

    mm = paper_body.mj_model
    assert not mm.geom_contype.any() and not mm.geom_conaffinity.any()
    assert mm.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert mm.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    np.testing.assert_allclose(
        paper_body.points.local[0],
        [[0.16, 0.05, -0.08], [0.16, -0.05, -0.08], [-0.04, 0.025, -0.08], [-0.04, -0.025, -0.08]],
        atol=1e-6,
    )


def test_static_standing_weight_and_penetration(paper_body, paper_sim):
    """Standing still: the vertical GRF is the weight and Σδ = W / k_n (mean penetration 2.5 mm over 8 points);
    every point sticks and the horizontal GRF vanishes."""
    q0, v0 = _standing(paper_body)
    f, _, qv, g = paper_sim(jnp.asarray(q0), jnp.asarray(v0), jnp.zeros(3))
    fz = np.asarray(f[-100:, 2])
    assert np.abs(fz / W - 1).max() < 0.01
    assert float(jnp.sum(jnp.maximum(g.depth, 0))) == pytest.approx(W / P.k_n, rel=0.03)  # 0.02 m
    assert bool(jnp.all(g.stick)) and bool(jnp.all(g.depth > 0))
    assert np.abs(np.asarray(f[-100:, :2])).max() < 0.02 * W


def test_drop_onto_flat_ground_stays_finite(paper_body, paper_sim):
    """Dropped from 5 cm at 1 m/s down: finite, no point deeper than 3 cm, at rest on its weight after 1 s."""
    q0, v0 = _standing(paper_body)
    q0 = q0.copy()
    v0 = v0.copy()
    q0[2] += 0.05
    v0[2] = -1.0
    f, qp, qv, g = paper_sim(jnp.asarray(q0), jnp.asarray(v0), jnp.zeros(3))
    assert bool(jnp.all(jnp.isfinite(qp))) and bool(jnp.all(jnp.isfinite(f)))
    assert float(g.depth.max()) < 0.03
    assert float(f[-1, 2]) == pytest.approx(W, rel=0.02)


@pytest.fixture(scope="module")
def point_xyz():
    from benchmarks.contact_step_up import point_on_ground

    return point_on_ground(10.0, 0.0025, "xyz")  # 40 kg on four coincident points, free to slide in x, y


@pytest.mark.parametrize("push", [300.0, 380.0])
def test_stiction_holds_and_sliding_friction(point_xyz, push):
    """40 kg (W = 392.4 N) on the ground, pushed along x by a force ramped up over 0.5 s from 1 s on (slowly
    against the stiction spring's 3.2 Hz, so its force follows the push). Below μ_stick W = 353 N the points stick
    and the ground holds the push (F_x = −P, no motion); above it they slide with F_x = −μ_slide W = −313.9 N and
    the body accelerates at (P − μ_slide W) / m."""
    n = 1200
    ramp = jnp.clip((jnp.arange(n) - 400) / 200.0, 0.0, 1.0)
    qpos, qvel, f, stick = point_xyz(jnp.zeros(n), jnp.zeros((n, 3)).at[:, 0].set(push * ramp))
    wgt = 40 * 9.81
    assert float(f[-1, 2]) == pytest.approx(wgt, rel=1e-3)
    if push < P.mu_stick * wgt:
        assert bool(jnp.all(stick[400:]))
        np.testing.assert_allclose(np.asarray(f[-100:, 0]), -push, rtol=2e-3)
        assert abs(float(qvel[-1, 0])) < 0.01
    else:
        assert not bool(jnp.any(stick[-150:]))
        np.testing.assert_allclose(np.asarray(f[-100:, 0]), -P.mu_slide * wgt, rtol=5e-3)
        a = (float(qvel[-1, 0]) - float(qvel[-101, 0])) / (100 * 0.0025)
        assert a == pytest.approx((push - P.mu_slide * wgt) / 40, rel=0.05)  # 1.65 m/s²


def test_a_sudden_push_below_the_cone_slips_on_the_spring_overshoot(point_xyz):
    """GC4 compares the force stiction asks for with μ_stick F_n: a 300 N step (0.76 W, below μ_stick W) makes the
    stiction spring overshoot its static 1.9 cm, the demand reaches μ_stick F_n within 0.1 s and the points slip;
    the same push ramped (above) never does."""
    n = 480
    qpos, qvel, f, stick = point_xyz(jnp.zeros(n), jnp.zeros((n, 3)).at[400:, 0].set(300.0))
    assert bool(jnp.all(stick[399])) and not bool(jnp.all(stick[400:440]))
    ratio = np.abs(np.asarray(f[400:440, 0])) / np.asarray(f[400:440, 2])
    assert ratio.max() == pytest.approx(P.mu_stick, rel=1e-4)  # the applied force never leaves the cone


def test_sliding_point_sticks_again_once_slow(point_xyz):
    """Pushed above μ_stick W for 0.25 s, then released: sliding friction stops the point (never reversing it)
    and it sticks again below v_limit."""
    n = 800
    push = jnp.zeros((n, 3)).at[400:500, 0].set(380.0)
    qpos, qvel, f, stick = point_xyz(jnp.zeros(n), push)
    v = np.asarray(qvel[:, 0])
    assert v[499] > 0.1 and not bool(stick[499])
    sliding = ~np.asarray(stick)
    assert v[sliding].min() > -1e-4  # sliding friction never reverses the motion
    assert bool(jnp.all(stick[-100:])) and np.abs(v[-100:]).max() < P.v_limit  # stuck: only the spring's rebound


def test_step_up_rises_slowly_on_the_paper_ground():
    """benchmarks/contact_step_up.py's patch edge: a 10 kg share whose ground jumps up 4 cm rises at the
    paper spring's ≤ 0.03 m/s (MuJoCo contact, damping ratio 1: thrown out at 1.02 m/s, tests/test_body.py)."""
    from benchmarks.contact_step_up import ground_step_up

    r = ground_step_up(10.0, 0.04, 0.0025)
    assert r["static_pen_mm"] == pytest.approx(2.5, rel=0.02)  # 10 g / k_n
    assert 0.0 < r["rise_mps"] <= 0.05
    assert r["above_mm"] < 0.0  # never airborne above the new surface
    assert r["end_mm"] == pytest.approx(-40.0 + 2.5 + 1e3 * 0.03 * 0.1 - 5.0, abs=5.0)  # ≈ −40 + 3 mm at 0.1 s


# --- terrains per world in one call --------------------------------------------------------------------------


def test_worlds_with_different_terrains_match_each_alone():
    """Flat, stairs, rough and obstacle worlds of the paper ground in one batched call give each world's result
    alone (a batch of its copies, the same compiled function): the terrain is data, not geometry."""
    from reflexjax import params as prm
    from reflexjax import scenario as scn_mod
    from reflexjax.body import SolverSettings, load_body
    from reflexjax.rollout import Rollout, RolloutConfig

    terrains = [
        tr.TerrainCfg(),
        tr.TerrainCfg(kind="stairs", start=0.4, riser=0.05, tread=0.4, steps=4),
        tr.TerrainCfg(kind="rough", start=0.3, rough_length=2.0, tile=0.5, rough_height=0.03, seed=3),
        tr.TerrainCfg(kind="obstacles", obstacle_x=(0.5,), obstacle_height=(0.02,), obstacle_length=(0.3,)),
    ]
    body = load_body("3d", SolverSettings(timestep=0.0025, contact="paper"), n_obstacles=1)
    ro = Rollout(body, RolloutConfig(duration=0.6, muscle_substeps=2, chunk=0.6), n_tiles=8)
    scns = [ro.scenario(t) for t in terrains]
    raw = jnp.broadcast_to(jnp.asarray(prm.default_raw(), jnp.float32), (4, prm.N_PARAMS))
    world = ro.make_world_fn()
    batch = world(raw, scn_mod.stack(scns))
    dist = np.asarray(batch.distance)
    assert len(set(np.round(dist, 4))) == 4  # the terrains differ
    for k in range(4):
        alone = world(raw, scn_mod.repeat(scns[k], 4))
        assert float(alone.distance[0]) == float(dist[k]) and bool(alone.fell[0]) == bool(batch.fell[k])
        assert int(alone.steps[0]) == int(batch.steps[k])


def test_hip_load_sensor_sees_the_paper_ground(paper_body):
    """Quiet standing: the hip-load sensor (rne_postconstraint, spec §1.4) reads about 0.5 per leg with the
    ground's wrenches in xfrc_applied as the rollout writes them, the stance flags are set and each foot
    carries half the weight."""
    from mujoco import mjx

    from reflexjax.body import PHI_STANDING, generalized_force, joint_angles
    from reflexjax.sensors import read_sensors

    body, m = paper_body, paper_body.mjx_model
    phi0 = jnp.asarray(PHI_STANDING, jnp.float32)
    feet = jnp.asarray(body.points.foot_ids)

    def step(carry, _):
        d, g = carry
        phi, dphi = joint_angles(body, d.qpos, d.qvel)
        d = mjx.forward(
            m,
            d.replace(
                qfrc_applied=generalized_force(body, -400.0 * (phi - phi0) - 4.0 * dphi),
                xfrc_applied=jnp.zeros_like(d.xfrc_applied),
            ),
        )
        qacc, g, wrench = gr.contact_step(body.settings.ground, body.points, m, d, g, FLAT)
        d = mjx.euler(m, d.replace(qacc=qacc, xfrc_applied=d.xfrc_applied.at[feet].add(wrench)))
        return (d, g), None

    q0, v0 = _standing(body)
    d0 = mjx.make_data(m).replace(qpos=jnp.asarray(q0), qvel=jnp.asarray(v0))
    d, g = jax.jit(lambda d: jax.lax.scan(step, (d, gr.init_state()), None, length=200)[0])(d0)
    s = read_sensors(body, d, True, g)
    np.testing.assert_allclose(np.asarray(s.load), 0.5, atol=0.02)  # (W − 2 leg weights)/2 over m_HAT g ≈ 0.5
    np.testing.assert_allclose(np.asarray(s.contact), 1.0)
    np.testing.assert_allclose(np.asarray(s.grf[:, 2]), W / 2, rtol=0.01)
