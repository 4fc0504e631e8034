"""Body (spec §1): mass, joints and their signs, initial pose, contacts, MJX against C MuJoCo."""

from __future__ import annotations

import copy
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from reflexjax.body import (
    PHI_STANDING,
    InitialCondition,
    generalized_force,
    initial_qpos_qvel,
    joint_angles,
    load_body,
    soft_limit_torque,
)
from reflexjax.sensors import read_sensors


def test_mass_and_dofs(body3d):
    m = body3d.mj_model
    assert body3d.mass == pytest.approx(80.0, abs=1e-9)
    names = [m.joint(j).name for j in range(m.njnt)]
    assert names == ["root", "hip_roll_L", "hip_L", "knee_L", "ankle_L", "hip_roll_R", "hip_R", "knee_R", "ankle_R"]
    assert m.nv == 14
    b2 = load_body("2d")
    assert b2.mass == pytest.approx(80.0)
    assert b2.mj_model.nv == 9 and (b2.qadr[:, 0] == -1).all()


def test_only_foot_spheres_collide(body3d):
    m = body3d.mj_model
    colliding = {m.geom(g).name for g in range(m.ngeom) if m.geom_contype[g]}
    assert colliding == {f"{p}_{s}" for p in ("ball1", "ball2", "heel1", "heel2") for s in "LR"}
    ground = {m.geom(g).name for g in range(m.ngeom) if m.geom_conaffinity[g]}
    assert ground == {"floor"}


def test_contact_sphere_positions(body3d):
    m = body3d.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    for s in "LR":
        ankle = d.xpos[m.body(f"foot_{s}").id]
        rel = {p: d.geom_xpos[m.geom(f"{p}_{s}").id] - ankle for p in ("ball1", "ball2", "heel1", "heel2")}
        np.testing.assert_allclose(rel["ball1"], [0.16, 0.05, -0.07], atol=1e-9)
        np.testing.assert_allclose(rel["ball2"], [0.16, -0.05, -0.07], atol=1e-9)
        np.testing.assert_allclose(rel["heel1"], [-0.04, 0.025, -0.07], atol=1e-9)
        np.testing.assert_allclose(rel["heel2"], [-0.04, -0.025, -0.07], atol=1e-9)
        # sphere bottoms on the sole, 8 cm below the ankle, ankle 8 cm above the ground when standing
        assert ankle[2] == pytest.approx(0.08)


def _accel_of_torque(body, leg: int, joint: int) -> np.ndarray:
    """Joint accelerations (2, 4) after a +10 N m generalised force on one hinge, no gravity."""
    m2 = copy.deepcopy(body.mj_model)
    m2.opt.gravity[:] = 0
    d = mujoco.MjData(m2)
    tau = np.zeros((2, 4))
    tau[leg, joint] = 10.0
    d.qfrc_applied[:] = np.asarray(generalized_force(body, jnp.asarray(tau)))
    mujoco.mj_forward(m2, d)
    acc = np.zeros((2, 4))
    for i in range(2):
        for j in range(4):
            if body.dadr[i, j] >= 0:
                acc[i, j] = d.qacc[body.dadr[i, j]]
    return acc, d


@pytest.mark.parametrize("leg", [0, 1])
def test_generalised_force_is_paper_torque(body3d, leg):
    """+τ extends hip/knee, plantarflexes the ankle and abducts the hip (spec §1.2)."""
    m = body3d.mj_model
    for joint in range(4):
        acc, _ = _accel_of_torque(body3d, leg, joint)
        assert acc[leg, joint] > 0
    # geometry of those motions: small positive rotation of each hinge
    s = "LR"[leg]
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    knee0 = d.xpos[m.body(f"shank_{s}").id].copy()
    ankle0 = d.xpos[m.body(f"foot_{s}").id].copy()
    toe0 = d.site_xpos[m.site(f"toe_{s}").id].copy()
    for joint, check in [
        (1, lambda d: d.xpos[m.body(f"shank_{s}").id][0] < knee0[0]),  # hip extension: knee moves back
        (2, lambda d: d.xpos[m.body(f"foot_{s}").id][0] > ankle0[0]),  # knee extension (+q): ankle forward
        (3, lambda d: d.site_xpos[m.site(f"toe_{s}").id][2] < toe0[2]),  # plantarflexion: toe goes down
        (0, lambda d: (d.xpos[m.body(f"foot_{s}").id][1] - ankle0[1]) * (1 if leg == 0 else -1) > 0),  # abduction
    ]:
        d.qpos[:] = m.qpos0
        d.qpos[body3d.qadr[leg, joint]] = 0.05
        mujoco.mj_kinematics(m, d)
        assert check(d), (leg, joint)


def test_joint_angles_standing(body3d):
    d = mujoco.MjData(body3d.mj_model)
    phi, _ = joint_angles(body3d, jnp.asarray(d.qpos), jnp.asarray(d.qvel))
    np.testing.assert_allclose(np.asarray(phi), np.broadcast_to(PHI_STANDING, (2, 4)), atol=1e-6)


def test_soft_limits():
    deg = math.pi / 180
    phi = jnp.asarray([[0.0, math.pi, 180 * deg, 140 * deg], [-20 * deg, 235 * deg, 170 * deg, 60 * deg]])
    tau = np.asarray(soft_limit_torque(phi, jnp.zeros((2, 4))))
    k = 0.3 / deg
    assert tau[0, 2] == pytest.approx(-k * 5 * deg, rel=1e-5)  # knee 5° past 175°
    assert tau[0, 3] == pytest.approx(-k * 10 * deg, rel=1e-5)  # ankle 10° past 130°
    assert tau[1, 0] == pytest.approx(k * 5 * deg, rel=1e-5)  # roll 5° below −15°
    assert tau[1, 1] == pytest.approx(-k * 5 * deg, rel=1e-5)  # hip 5° past 230°
    assert tau[1, 3] == pytest.approx(k * 10 * deg, rel=1e-5)  # ankle 10° below 70°
    assert tau[0, 0] == 0 and tau[0, 1] == 0 and tau[1, 2] == 0
    # moving back into the range faster than 1°/s switches the stop off
    tau2 = np.asarray(soft_limit_torque(phi, jnp.full((2, 4), -2 * deg)))
    assert tau2[0, 2] == 0.0


def test_initial_condition_matches_spec(body3d):
    """Spec §6.2: trunk pitch ≈ 9.7°, hip ≈ 0.98 m, trunk CoM 0.129 m behind, 0.084 m right of the left ankle."""
    q, v = initial_qpos_qvel(body3d, InitialCondition())
    m = body3d.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    R = d.xmat[body3d.trunk_id].reshape(3, 3)
    assert math.degrees(math.atan2(R[0, 2], R[2, 2])) == pytest.approx(9.7, abs=0.1)
    assert d.xpos[body3d.trunk_id][2] == pytest.approx(0.98, abs=0.005)
    rel = d.xipos[body3d.trunk_id] - d.xpos[body3d.foot_ids[0]]
    assert rel[0] == pytest.approx(-0.129, abs=0.002) and rel[1] == pytest.approx(-0.084, abs=0.002)
    assert d.site_xpos[m.site("toe_R").id][2] == pytest.approx(0.011, abs=0.002)
    assert d.site_xpos[m.site("heel_R").id][2] == pytest.approx(0.080, abs=0.002)
    np.testing.assert_allclose(v[:3], [1.3, 0.2, 0.0])


@pytest.fixture(scope="module")
def drop_traces(body3d):
    """A passive 2 cm drop of the standing body for 0.12 s in MJX and in C MuJoCo."""
    m = body3d.mj_model
    n = 240
    q0 = m.qpos0.copy()
    q0[2] += 0.02
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    fz_c = []
    for _ in range(n):
        mujoco.mj_step(m, d)
        f = np.zeros(6)
        tot = 0.0
        for i in range(d.ncon):
            mujoco.mj_contactForce(m, d, i, f)
            tot += f[0]
        fz_c.append(tot)
    mx = body3d.mjx_model
    dx = mjx.make_data(mx).replace(qpos=jnp.asarray(q0, jnp.float32))

    def step(dx, _):
        dx = mjx.step(mx, dx)
        return dx, read_sensors(body3d, dx).grf[:, 2].sum()

    _, fz_x = jax.jit(lambda dx: jax.lax.scan(step, dx, None, length=n))(dx)
    return np.asarray(fz_c), np.asarray(fz_x)


def test_drop_contact_forces_match_c_mujoco(drop_traces):
    fz_c, fz_x = drop_traces
    dt = 0.0005
    assert fz_c.max() > 784.8  # the impact exceeds body weight
    assert fz_x.max() == pytest.approx(fz_c.max(), rel=0.05)
    assert (fz_x.sum() * dt) == pytest.approx(fz_c.sum() * dt, rel=0.03)  # impulse
    assert np.argmax(fz_x) == pytest.approx(np.argmax(fz_c), abs=4)


def test_standing_sensors(body3d):
    """Quiet standing: GRF ≈ half the body weight per leg and leg load F̂ ≈ 0.5 (spec §1.4 sign check)."""
    mx = body3d.mjx_model
    dx = mjx.make_data(mx)
    f = jax.jit(
        lambda dx: read_sensors(body3d, jax.lax.scan(lambda d, _: (mjx.step(mx, d), None), dx, None, length=400)[0])
    )
    s = f(dx)
    np.testing.assert_allclose(np.asarray(s.grf[:, 2]), 80 * 9.81 / 2, rtol=0.02)
    np.testing.assert_allclose(np.asarray(s.load), 0.5, atol=0.02)
    np.testing.assert_array_equal(np.asarray(s.contact), [1.0, 1.0])
    assert abs(float(s.theta)) < 0.01 and abs(float(s.theta_roll)) < 0.01


def test_constant_stimulation_one_second_no_nan(body3d):
    """Driven by constant stimulations (0.01, 0.3, 1.0) the body stands or falls for 1 s without NaN."""
    from reflexjax import muscle as mus

    mx = body3d.mjx_model
    dt = float(body3d.mj_model.opt.timestep)
    q0 = jnp.asarray(body3d.mj_model.qpos0, jnp.float32)

    def world(u):
        d = mjx.make_data(mx).replace(qpos=q0)
        phi, _ = joint_angles(body3d, d.qpos, d.qvel)
        ms = mus.init_state(phi)

        def step(carry, _):
            d, ms = carry
            phi, dphi = joint_angles(body3d, d.qpos, d.qvel)
            ms, out = mus.step(ms, jnp.full((2, 11), u), phi, dphi, dt, 1)
            tau = out.torque + soft_limit_torque(phi, dphi)
            d = mjx.step(mx, d.replace(qfrc_applied=generalized_force(body3d, tau)))
            return (d, ms), d.xipos[body3d.trunk_id, 2]

        (d, ms), z = jax.lax.scan(step, (d, ms), None, length=int(round(1.0 / dt)))
        return d.qpos, ms.A, ms.lce, z

    qpos, A, lce, z = jax.jit(jax.vmap(world))(jnp.asarray([0.01, 0.3, 1.0]))
    for x in (qpos, A, lce, z):
        assert np.all(np.isfinite(np.asarray(x)))
    np.testing.assert_allclose(np.asarray(A)[:, 0, 0], [0.01, 0.3, 1.0], rtol=1e-3)  # A → u after 1 s
    assert np.all(np.asarray(z) > -0.5)  # nothing tunnels through the floor


_STEP_XML = """<mujoco><option integrator="Euler" cone="pyramidal"><flag eulerdamp="disable"/></option>
<worldbody><body name="ground" mocap="true"><geom type="box" size="1 1 0.5" pos="0 0 -0.5" contype="0"
conaffinity="1"/></body><body pos="0 0 0.01"><joint type="slide" axis="0 0 1"/>
<geom type="sphere" size="0.01" mass="10" contype="1" conaffinity="0"/></body></worldbody></mujoco>"""


@pytest.mark.parametrize("dampratio", [1.0, 5.0])
def test_step_up_launch_depends_on_contact_damping(dampratio):
    """A foot sphere (10 kg share) at rest whose ground jumps up 4 cm (a point-contact patch edge): the
    critically damped contact (dampratio 1) throws it out at about 1 m/s into a flight above the new surface;
    dampratio 5 pushes it out at a few cm/s, as the paper's rate-limited spring (v_max 0.03 m/s, spec §1.3)."""
    from reflexjax.body import SolverSettings, load_mj_model

    m = load_mj_model(
        settings=SolverSettings(timestep=0.0025, contact_dampratio=dampratio, contact="mujoco"), xml=_STEP_XML
    )
    assert m.geom_solref[1, 1] == dampratio
    d = mujoco.MjData(m)
    for _ in range(800):  # 2 s: settle on the ground
        mujoco.mj_step(m, d)
    rest = float(d.qpos[0])
    assert -0.005 < rest < 0.0
    d.mocap_pos[0, 2] = 0.04
    z, v = [], []
    for _ in range(40):  # 0.1 s
        mujoco.mj_step(m, d)
        z.append(float(d.qpos[0]))
        v.append(float(d.qvel[0]))
    if dampratio == 1.0:
        assert max(v) > 0.7 and max(z) > 0.04 + 0.01  # launched: 1 cm and more above the surface
    else:
        assert max(v) < 0.1 and max(z) < 0.04  # still rising out of the patch, never airborne


def test_sparse_mass_matrix_gives_the_dense_accelerations():
    """``[body] jacobian = "sparse"`` (MJX's own factorisation) and "dense" (LAPACK) solve M q̈ = τ alike."""
    from reflexjax.body import SolverSettings
    from reflexjax.errors import UserError

    tau = np.random.default_rng(3).normal(0.0, 30.0, 14)
    out = {}
    for jac in ("dense", "sparse"):
        body = load_body("3d", SolverSettings(timestep=0.0025, jacobian=jac))
        assert body.mj_model.opt.jacobian == getattr(mujoco.mjtJacobian, f"mjJAC_{jac.upper()}")
        d = mjx.make_data(body.mjx_model)
        q, v = initial_qpos_qvel(body, InitialCondition())
        d = d.replace(
            qpos=jnp.asarray(q, jnp.float32),
            qvel=jnp.asarray(v, jnp.float32),
            qfrc_applied=jnp.asarray(tau, jnp.float32),
        )
        out[jac] = np.asarray(jax.jit(mjx.forward)(body.mjx_model, d).qacc)
    assert np.all(np.isfinite(out["dense"])) and np.abs(out["dense"]).max() > 1.0
    np.testing.assert_allclose(out["sparse"], out["dense"], rtol=1e-3, atol=1e-3)
    with pytest.raises(UserError, match="body jacobian must be one of"):
        load_body("3d", SolverSettings(jacobian="banded"))
