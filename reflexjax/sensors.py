"""Body-level sensory quantities from MJX data (spec §1.4).

``read_sensors`` is pure and per world (vmap it). Everything is expressed in the heading frame of the
trunk: forward = the horizontal direction perpendicular to the hip line, left = +90° from it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct
from mujoco import mjx
from mujoco.mjx._src import support

from reflexjax.body import MASS_HAT, Body, G, joint_angles
from reflexjax.ground import GroundState

LOAD_FILTER_TAU = 0.02  # s, leg-load low-pass filter 1/(0.02 s + 1) (spec §1.4)


@struct.dataclass
class Sensors:
    """What the body reports at one instant (undelayed). Per-leg arrays have a leading axis 2 (L, R)."""

    phi: jax.Array  # (2, 4) paper joint angles (rad)
    dphi: jax.Array  # (2, 4) joint rates (rad/s)
    contact: jax.Array  # (2,) 1.0 if any of the leg's four spheres touches the ground
    grf: jax.Array  # (2, 3) ground reaction force on each foot, world frame (N)
    load: jax.Array  # (2,) unfiltered compressive hip reaction force along the thigh / (m_HAT g)
    theta: jax.Array  # trunk pitch (forward lean > 0), heading frame (rad)
    dtheta: jax.Array
    theta_roll: jax.Array  # trunk roll (lean to the right > 0)
    dtheta_roll: jax.Array
    yaw: jax.Array  # heading ψ of the hip line
    theta_f: jax.Array  # (2,) trunk tilt toward each leg's side: L = −roll, R = +roll
    dtheta_f: jax.Array  # (2,)
    ds: jax.Array  # (2,) forward trunk-CoM position relative to the contralateral ankle (m)
    vs: jax.Array  # (2,) forward trunk-CoM velocity (m/s)
    df: jax.Array  # (2,) lateral, positive toward the leg's own side
    vf: jax.Array  # (2,)
    trunk_com: jax.Array  # (3,) trunk CoM, world
    trunk_vel: jax.Array  # (3,) trunk CoM velocity, world
    body_com: jax.Array  # (3,) whole-body CoM, world
    landmarks: jax.Array  # (2, 5, 3) hip, knee, ankle, heel, toe of each leg, world
    finite: jax.Array  # () True when the state is finite


def heading_axes(R: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Forward and left horizontal unit vectors of the trunk heading, and the yaw ψ."""
    y = R[:, 1]  # hip line (trunk +y, pointing left)
    fwd = jnp.stack([y[1], -y[0], 0.0 * y[0]])
    fwd = fwd / jnp.maximum(jnp.linalg.norm(fwd), 1e-9)
    left = jnp.stack([-fwd[1], fwd[0], 0.0 * fwd[0]])
    return fwd, left, jnp.arctan2(fwd[1], fwd[0])


def contact_forces(body: Body, d: mjx.Data) -> jax.Array:
    """Per-contact force in world frame acting on the foot sphere (ncon, 3)."""
    ncon = len(body.contact_leg)
    if ncon == 0:
        return jnp.zeros((0, 3))
    return jnp.stack([support.contact_force(body.mjx_model, d, i, to_world_frame=True)[:3] for i in range(ncon)])


def read_sensors(body: Body, d: mjx.Data, with_hip_load: bool = True, ground: GroundState | None = None) -> Sensors:
    """All body-level quantities of spec §1.4 for one world (after ``mjx.step``). With the paper ground
    (``body.contact == "paper"``) the stance flags and GRF come from its state ``ground``."""
    m = body.mjx_model
    phi, dphi = joint_angles(body, d.qpos, d.qvel)
    # --- contacts and GRF per leg
    if body.contact == "paper":
        if ground is None:
            raise ValueError("the paper ground's sensors need its GroundState")
        contact, grf = ground.contact, ground.grf
    else:
        fc = contact_forces(body, d)  # (ncon, 3)
        leg = jnp.asarray(body.contact_leg)
        onehot = (leg[:, None] == jnp.arange(2)[None, :]).astype(fc.dtype)  # (ncon, 2)
        touching = (d._impl.contact.dist < 0.0).astype(fc.dtype)
        contact = (jnp.einsum("c,cl->l", touching, onehot) > 0).astype(fc.dtype)
        grf = jnp.einsum("ck,cl->lk", fc, onehot)
    # --- leg load: compressive hip reaction along the thigh (spec §1.4 [R])
    R_thigh = d.xmat[body.thigh_ids]  # (2, 3, 3)
    z_thigh = R_thigh[:, :, 2]
    if with_hip_load:
        dd = mjx.rne_postconstraint(m, d)
        f_int = dd._impl.cfrc_int[body.thigh_ids, 3:6]  # force of the trunk on each thigh, world orientation
    else:  # quasi-static substitute: GRF minus the leg's weight
        f_int = -(grf - jnp.asarray([0.0, 0.0, 1.0]) * body.leg_mass * G)
    load = jnp.maximum(0.0, -jnp.sum(f_int * z_thigh, axis=-1)) / (MASS_HAT * G)
    # --- trunk attitude in the heading frame
    R = d.xmat[body.trunk_id]
    fwd, left, yaw = heading_axes(R)
    z = R[:, 2]
    up = z[2]
    theta = jnp.arctan2(jnp.dot(z, fwd), up)
    theta_roll = jnp.arctan2(-jnp.dot(z, left), up)
    trunk_com = d.xipos[body.trunk_id]
    jacp, jacr = mjx.jac(m, d, trunk_com, body.trunk_id)
    trunk_vel = jacp.T @ d.qvel
    omega = jacr.T @ d.qvel
    dtheta = jnp.dot(omega, left)
    dtheta_roll = jnp.dot(omega, fwd)
    theta_f = jnp.stack([-theta_roll, theta_roll])
    dtheta_f = jnp.stack([-dtheta_roll, dtheta_roll])
    # --- foot-placement state: trunk CoM relative to the contralateral ankle (spec §1.4)
    ankle = d.xpos[body.foot_ids]  # (2, 3)
    rel = trunk_com[None, :] - ankle[::-1]  # for leg X, relative to the contralateral ankle
    side = jnp.asarray([1.0, -1.0])  # lateral sign positive toward the leg's own side
    ds = rel @ fwd
    df = (rel @ left) * side
    vs = jnp.broadcast_to(trunk_vel @ fwd, (2,))
    vf = (trunk_vel @ left) * side
    landmarks = d.site_xpos[jnp.asarray(body.landmark_sites)]
    body_com = d.subtree_com[body.trunk_id]
    finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
    return Sensors(
        phi=phi,
        dphi=dphi,
        contact=contact,
        grf=grf,
        load=load,
        theta=theta,
        dtheta=dtheta,
        theta_roll=theta_roll,
        dtheta_roll=dtheta_roll,
        yaw=yaw,
        theta_f=theta_f,
        dtheta_f=dtheta_f,
        ds=ds,
        vs=vs,
        df=df,
        vf=vf,
        trunk_com=trunk_com,
        trunk_vel=trunk_vel,
        body_com=body_com,
        landmarks=landmarks,
        finite=finite,
    )


def filter_load(prev: jax.Array, raw: jax.Array, dt: float) -> jax.Array:
    """One explicit step of the 20 ms first-order leg-load filter (spec §1.4)."""
    a = min(dt / LOAD_FILTER_TAU, 1.0)
    return prev + a * (raw - prev)
