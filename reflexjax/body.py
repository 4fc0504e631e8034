"""The 7-segment, 8-DOF human body in MuJoCo/MJX (spec §1).

This module is the only place that reads ``mjcf/human3d.xml`` / ``mjcf/human2d.xml``. It knows the
joint, body, site and contact-geom indices, maps MuJoCo coordinates to the paper's joint angles
(φ = q + (0, π, π, π/2), spec §1.2 and §2.3), applies the soft joint limits of §1.2 as torques and
builds the initial state of spec §6.2 (``paramIC_02cm``) by forward kinematics.
"""

from __future__ import annotations

import dataclasses
import math
from importlib import resources
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from reflexjax import ground as gr
from reflexjax.errors import UserError

G = 9.81
MASS_HAT = 53.5  # kg, trunk ("head-arms-trunk"), spec Table 2
LEGS = ("L", "R")
JOINTS = ("roll", "hip", "knee", "ankle")
PHI_OFFSET = np.array([0.0, math.pi, math.pi, math.pi / 2])  # φ = q + offset (spec §2.3)
PHI_STANDING = PHI_OFFSET.copy()

# Soft joint limits (spec §1.2, from [SG]/[GH]): (lower, upper) in paper angles, rad; nan = none.
_DEG = math.pi / 180
LIMIT_LO = np.array([-15.0, np.nan, np.nan, 70.0]) * _DEG
LIMIT_HI = np.array([50.0, 230.0, 175.0, 130.0]) * _DEG
K_STOP = 0.3 / _DEG  # 0.3 N m/deg = 17.19 N m/rad
W_MAX = 1.0 * _DEG  # 1 deg/s


def mjcf_dir() -> Path:
    """Folder holding the MJCF files (``mjcf/`` of the checkout, or the installed copy)."""
    here = Path(__file__).resolve().parent
    for cand in (here.parent / "mjcf", here / "mjcf"):
        if cand.is_dir():
            return cand
    return Path(str(resources.files("reflexjax") / "mjcf"))


@dataclasses.dataclass(frozen=True)
class SolverSettings:
    """MJX solver settings (docs/body.md gives the measured study behind the defaults)."""

    timestep: float = 0.0005
    solver: str = "Newton"
    iterations: int = 4
    ls_iterations: int = 8
    integrator: str = "Euler"
    contact_timeconst: float = 0.015
    contact_dampratio: float = 1.0
    friction: float = 0.9
    contact: str = "paper"  # "paper" (spec §1.3 forces, reflexjax.ground) or "mujoco" (soft contact constraints)
    ground: gr.GroundParams = gr.GroundParams()  # constants of the paper ground
    jacobian: str = "dense"  # the mass matrix's layout: "dense" (LAPACK / cuSolver Cholesky) or "sparse" (MJX's own)
    mass_factor: str = "mjx"  # the paper ground's dense factorisation: "mjx" (MJX's) or "jax" (reflexjax.dynamics)


CONTACT_KINDS = ("mujoco", "paper")
JACOBIANS = ("dense", "sparse")
MASS_FACTORS = ("mjx", "jax")


@dataclasses.dataclass(frozen=True, eq=False)
class Body:
    """A compiled body: C MuJoCo model, MJX model and every index the controller needs.

    Not a pytree: it is closed over (static) by the jitted rollout.
    """

    variant: str
    mj_model: mujoco.MjModel
    mjx_model: object
    qadr: np.ndarray  # (2, 4) qpos address of each leg joint, -1 where absent (2-D roll)
    dadr: np.ndarray  # (2, 4) dof address of each leg joint, -1 where absent
    trunk_id: int
    thigh_ids: np.ndarray  # (2,)
    foot_ids: np.ndarray  # (2,)
    contact_geoms: np.ndarray  # (2, 4) geom ids of the foot spheres
    floor_geoms: np.ndarray  # geoms the feet can touch (terrain)
    landmark_sites: np.ndarray  # (2, 5) hip, knee, ankle, heel, toe site ids per leg
    trunk_site: int
    contact_leg: np.ndarray  # (ncon,) leg (0/1) of each MJX contact slot's foot sphere, -1 if none
    leg_mass: float  # mass of one leg (thigh + shank + foot), kg
    settings: SolverSettings
    # tile boxes: (2, 3) for tile contact "box", (2, 4) for "point" (one per foot sphere)
    tile_ids: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3), np.int32))
    obstacle_ids: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int32))  # box geoms
    points: gr.PointSet | None = None  # the paper ground's contact points (contact = "paper")

    @property
    def planar(self) -> bool:
        return self.variant == "2d"

    @property
    def contact(self) -> str:
        """Ground contact: "mujoco" (MuJoCo contact constraints) or "paper" (explicit forces, spec §1.3)."""
        return self.settings.contact

    @property
    def mass(self) -> float:
        return float(self.mj_model.body_mass.sum())


def load_mj_model(
    variant: str = "3d", settings: SolverSettings | None = None, xml: str | None = None
) -> mujoco.MjModel:
    """Load the MJCF of ``variant`` ("3d" or "2d") and apply ``settings``."""
    settings = settings or SolverSettings()
    if xml is None:
        if variant not in ("3d", "2d"):
            raise UserError(f"body variant must be '3d' or '2d', got {variant!r}")
        path = mjcf_dir() / ("human3d.xml" if variant == "3d" else "human2d.xml")
        if not path.is_file():
            raise UserError(f"MJCF file not found: {path}")
        model = mujoco.MjModel.from_xml_path(str(path))
    else:
        model = mujoco.MjModel.from_xml_string(xml)
    model.opt.timestep = settings.timestep
    model.opt.iterations = settings.iterations
    model.opt.ls_iterations = settings.ls_iterations
    try:
        model.opt.solver = getattr(mujoco.mjtSolver, f"mjSOL_{settings.solver.upper()}")
        model.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{settings.integrator.upper()}")
    except AttributeError as e:
        raise UserError(f"unknown solver or integrator in solver settings: {e}") from None
    if settings.jacobian not in JACOBIANS:
        raise UserError(f"body jacobian must be one of {JACOBIANS}, got {settings.jacobian!r}")
    model.opt.jacobian = getattr(mujoco.mjtJacobian, f"mjJAC_{settings.jacobian.upper()}")
    if settings.mass_factor not in MASS_FACTORS:
        raise UserError(f"body mass_factor must be one of {MASS_FACTORS}, got {settings.mass_factor!r}")
    if settings.contact not in CONTACT_KINDS:
        raise UserError(f"body contact must be one of {CONTACT_KINDS}, got {settings.contact!r}")
    for gid in range(model.ngeom):
        if model.geom_contype[gid] or model.geom_conaffinity[gid]:
            model.geom_solref[gid] = (settings.contact_timeconst, settings.contact_dampratio)
            model.geom_friction[gid, 0] = settings.friction
    if settings.contact == "paper":  # no collision, no constraint solver: the ground is reflexjax.ground's forces
        model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT) | int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
        model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)  # mjx.euler then takes d.qacc as given
    return model


def with_tiles(xml: str, contact: str = "box") -> str:
    """The MJCF ``xml`` with its floor plane replaced by the moving tile boxes (terrain.tile_geoms)."""
    import re

    from reflexjax import terrain as tr

    xml, n = re.subn(r'<geom name="floor"[^>]*/>', tr.tile_geoms(contact), xml)
    if n != 1:
        raise UserError('MJCF has no single <geom name="floor" .../> to replace by the terrain tiles')
    return xml


def load_body(
    variant: str = "3d",
    settings: SolverSettings | None = None,
    xml: str | None = None,
    tiles: bool = False,
    n_obstacles: int = 0,
    tile_contact: str = "box",
) -> Body:
    """Compile the body for MJX. ``xml`` overrides the MJCF; ``tiles`` replaces the floor plane by the
    moving tile boxes (stairs, rough ground: six for ``tile_contact = "box"``, eight for ``"point"``);
    ``n_obstacles`` adds that many obstacle boxes (both placed per world by the scenario)."""
    from mujoco import mjx  # imported here: MJX prints "Failed to import warp" on import

    from reflexjax import terrain as tr

    settings = settings or SolverSettings()
    paper = settings.contact == "paper"
    tiles = tiles and not paper  # the paper ground reads the tiles as a height function (no tile geoms)
    if tiles or n_obstacles:
        if xml is None:
            xml = (mjcf_dir() / ("human3d.xml" if variant == "3d" else "human2d.xml")).read_text()
    if tiles:
        xml = with_tiles(xml, tile_contact)
    if n_obstacles:
        xml = xml.replace("<worldbody>", "<worldbody>\n    " + tr.obstacle_geoms(n_obstacles), 1)
    model = load_mj_model(variant, settings, xml)

    def jid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

    qadr = np.full((2, 4), -1, dtype=np.int32)
    dadr = np.full((2, 4), -1, dtype=np.int32)
    for i, s in enumerate(LEGS):
        for j, nm in enumerate(("hip_roll", "hip", "knee", "ankle")):
            k = jid(f"{nm}_{s}")
            if k >= 0:
                qadr[i, j] = model.jnt_qposadr[k]
                dadr[i, j] = model.jnt_dofadr[k]

    def bid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)

    def gid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

    def sid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)

    contact = np.array([[gid(f"{g}_{s}") for g in ("ball1", "ball2", "heel1", "heel2")] for s in LEGS])
    # collision bits: every foot sphere touches the floor/obstacles (bit 0); left spheres also the left
    # tile boxes (bit 1), right spheres the right ones (bit 2)
    model.geom_contype[contact[0]] = 1 | 2
    model.geom_contype[contact[1]] = 1 | 4
    point = tiles and tile_contact == "point"
    if point:  # each sphere only its own point-contact box (terrain.point_bit)
        for leg in range(2):
            for k in range(4):
                model.geom_contype[contact[leg, k]] = 1 | tr.point_bit(leg, k)
    if paper:  # no geom collides: every MJX contact slot would be wasted work
        model.geom_contype[:] = 0
        model.geom_conaffinity[:] = 0
    foot_bodies = {bid(f"foot_{s}") for s in LEGS}
    floor = np.array(
        [g for g in range(model.ngeom) if model.geom_conaffinity[g] and model.geom_bodyid[g] not in foot_bodies],
        dtype=np.int32,
    )
    sites = np.array([[sid(f"{n}_{s}") for n in ("hip", "knee", "ankle", "heel", "toe")] for s in LEGS])
    mx = mjx.put_model(model)
    geoms = np.asarray(jax.jit(mjx.forward)(mx, mjx.make_data(mx))._impl.contact.geom).reshape(-1, 2)
    contact_leg = np.full(len(geoms), -1, dtype=np.int32)
    for leg in range(2):
        contact_leg[np.isin(geoms, contact[leg]).any(axis=1)] = leg
    thighs = [bid(f"thigh_{s}") for s in LEGS]
    points = _point_set(model, contact, [bid(f"foot_{s}") for s in LEGS]) if paper else None
    leg_mass = float(
        sum(
            model.body_mass[b]
            for b in range(model.nbody)
            if model.body_rootid[b] and _is_descendant(model, b, thighs[0])
        )
    )
    return Body(
        variant=variant,
        mj_model=model,
        mjx_model=mx,
        qadr=qadr,
        dadr=dadr,
        trunk_id=bid("trunk"),
        thigh_ids=np.array([bid(f"thigh_{s}") for s in LEGS]),
        foot_ids=np.array([bid(f"foot_{s}") for s in LEGS]),
        contact_geoms=contact,
        floor_geoms=floor,
        landmark_sites=sites,
        trunk_site=sid("trunk_com"),
        contact_leg=contact_leg,
        leg_mass=leg_mass,
        settings=settings,
        tile_ids=(
            np.array([[gid(f"tile_{s}{k}") for k in range(4 if point else 3)] for s in LEGS], dtype=np.int32)
            if tiles
            else np.zeros((0, 3), np.int32)
        ),
        obstacle_ids=np.array([gid(f"obstacle_{k}") for k in range(n_obstacles)], dtype=np.int32),
        points=points,
    )


def _point_set(model: mujoco.MjModel, spheres: np.ndarray, feet: list[int]) -> gr.PointSet:
    """The paper ground's points: the sphere bottoms of spec §1.3 (on the sole, 8 cm below the ankle)."""
    local = model.geom_pos[spheres].copy()
    local[..., 2] -= model.geom_size[spheres, 0]
    mask = np.zeros((2, model.nv), bool)
    for leg, f in enumerate(feet):
        for j in range(model.nv):
            mask[leg, j] = _is_descendant(model, f, int(model.dof_bodyid[j])) or model.dof_bodyid[j] == 0
    return gr.PointSet(
        local=local.astype(np.float32),
        foot_ids=np.asarray(feet, np.int32),
        dof_mask=mask,
        root_id=int(model.body_rootid[feet[0]]),
    )


def _is_descendant(model: mujoco.MjModel, b: int, root: int) -> bool:
    while b > 0:
        if b == root:
            return True
        b = model.body_parentid[b]
    return False


def joint_angles(body: Body, qpos: jax.Array, qvel: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Paper joint angles φ (2, 4) and rates φ̇ (2, 4) from MuJoCo coordinates (spec §1.2, §2.3)."""
    qa = jnp.asarray(np.maximum(body.qadr, 0))
    da = jnp.asarray(np.maximum(body.dadr, 0))
    present = jnp.asarray(body.qadr >= 0)
    q = jnp.where(present, qpos[qa], 0.0)
    dq = jnp.where(present, qvel[da], 0.0)
    return q + jnp.asarray(PHI_OFFSET, q.dtype), dq


def generalized_force(body: Body, tau: jax.Array) -> jax.Array:
    """Scatter joint torques (2, 4) into a generalised-force vector (nv,). Absent joints are dropped."""
    nv = body.mj_model.nv
    da = body.dadr.reshape(-1)
    keep = np.where(da >= 0)[0]
    return jnp.zeros(nv, tau.dtype).at[da[keep]].set(tau.reshape(-1)[keep])


def soft_limit_torque(phi: jax.Array, dphi: jax.Array) -> jax.Array:
    """Soft joint-limit torques (2, 4) of spec §1.2 ([SG] ``nms_MechInit``; same law as [GH]).

    Above an upper limit τ = −k Δ (1 + φ̇/ω_max) while that factor is positive; below a lower limit
    τ = −k Δ (1 − φ̇/ω_max) while positive; Δ = φ − φ_limit, k = 0.3 N m/deg, ω_max = 1 deg/s.
    """
    lo = jnp.asarray(np.nan_to_num(LIMIT_LO, nan=-1e9), phi.dtype)
    hi = jnp.asarray(np.nan_to_num(LIMIT_HI, nan=1e9), phi.dtype)
    d_hi = phi - hi
    d_lo = phi - lo
    f_hi = jnp.maximum(1.0 + dphi / W_MAX, 0.0)
    f_lo = jnp.maximum(1.0 - dphi / W_MAX, 0.0)
    tau_hi = jnp.where(d_hi > 0, -K_STOP * d_hi * f_hi, 0.0)
    tau_lo = jnp.where(d_lo < 0, -K_STOP * d_lo * f_lo, 0.0)
    return tau_hi + tau_lo


def soft_limit_terms(body: Body, phi: jax.Array, dphi: jax.Array, dt: float) -> gr.JointTerms:
    """The soft joint limits of :func:`soft_limit_torque` as one-sided implicit terms per dof
    (``ground.JointTerms``): τ = −k Δ − (k |Δ| / ω_max + k dt) q̇⁺, active where a limit is passed, and
    only pushing back (the law's factor (1 ± φ̇/ω_max) > 0 becomes the sign condition on τ)."""
    lo = jnp.asarray(np.nan_to_num(LIMIT_LO, nan=-1e9), phi.dtype)
    hi = jnp.asarray(np.nan_to_num(LIMIT_HI, nan=1e9), phi.dtype)
    d_hi = phi - hi
    d_lo = phi - lo
    over, under = d_hi > 0, d_lo < 0
    delta = jnp.where(over, d_hi, jnp.where(under, d_lo, 0.0))
    tau = -K_STOP * delta
    c = K_STOP * jnp.abs(delta) / W_MAX + K_STOP * dt
    sign = jnp.where(over, -1.0, jnp.where(under, 1.0, 0.0))
    nv = body.mj_model.nv
    da = body.dadr.reshape(-1)
    keep = np.where(da >= 0)[0]

    def scatter(x: jax.Array) -> jax.Array:
        return jnp.zeros(nv, x.dtype).at[da[keep]].set(x.reshape(-1)[keep])

    return gr.JointTerms(tau=scatter(tau), c=scatter(jnp.where(over | under, c, 0.0)), sign=scatter(sign))


# ---------------------------------------------------------------------------------------------
# Initial state (spec §6.2: paramIC_02cm via setInitPar.m)
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class InitialCondition:
    """Initial pose and velocity. Angles in degrees (paper convention), as spec §6.2 prints them."""

    speed: float = 1.3  # forward speed of every body (m/s)
    lateral_speed: float = 0.2  # toward the left (m/s)
    ankle_L: float = 100.09
    knee_L: float = 176.61
    hip_L: float = 156.78
    ankle_R: float = 85.59
    knee_R: float = 179.12
    hip_R: float = 194.08
    roll_L: float = -1.0
    roll_R: float = -1.0
    whole_roll: float = -1.0  # rotation of the whole model about the left ball (deg, about +x)
    ball_x: float = 0.2  # left ball midpoint position (m)
    ball_y: float = 0.1


def _quat_from_mat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, R.reshape(-1))
    return q


def initial_qpos_qvel(
    body: Body, ic: InitialCondition | None = None, ground_z: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics of spec §6.2's initial state: the left foot is the root.

    The left foot is placed flat, rolled ``whole_roll`` about +x, with its ball midpoint (16 cm in front
    of the ankle, on the sole) at (ball_x, ball_y, ground_z); the trunk pose follows from the joint angles.
    """
    ic = ic or InitialCondition()
    m = body.mj_model
    d = mujoco.MjData(m)
    qpos = m.qpos0.copy()
    angles = {
        (0, 0): ic.roll_L,
        (0, 1): ic.hip_L,
        (0, 2): ic.knee_L,
        (0, 3): ic.ankle_L,
        (1, 0): ic.roll_R,
        (1, 1): ic.hip_R,
        (1, 2): ic.knee_R,
        (1, 3): ic.ankle_R,
    }
    for (i, j), deg in angles.items():
        if body.qadr[i, j] >= 0:
            qpos[body.qadr[i, j]] = deg * _DEG - PHI_OFFSET[j]
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    fid = body.foot_ids[0]
    R_f, p_f = d.xmat[fid].reshape(3, 3).copy(), d.xpos[fid].copy()
    R_t, p_t = d.xmat[body.trunk_id].reshape(3, 3).copy(), d.xpos[body.trunk_id].copy()
    # Desired foot frame: flat, rolled about +x (3-D only).
    a = ic.whole_roll * _DEG if not body.planar else 0.0
    R_des = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ball_local = np.array([0.16, 0.0, -0.08])
    p_des = np.array([ic.ball_x, ic.ball_y, ground_z]) - R_des @ ball_local
    # T_trunk_new = T_des · T_foot⁻¹ · T_trunk
    R_rel = R_f.T @ R_t
    p_rel = R_f.T @ (p_t - p_f)
    R_new = R_des @ R_rel
    p_new = p_des + R_des @ p_rel
    qvel = np.zeros(m.nv)
    if body.planar:
        # root_x, root_z slides relative to the body's default position, root_pitch about +y.
        pitch = math.atan2(R_new[0, 2], R_new[2, 2])
        qpos[0] = p_new[0] - m.body_pos[body.trunk_id][0]
        qpos[1] = p_new[2] - m.body_pos[body.trunk_id][2]
        qpos[2] = pitch
        qvel[0] = ic.speed
    else:
        qpos[0:3] = p_new
        qpos[3:7] = _quat_from_mat(R_new)
        qvel[0:3] = (ic.speed, ic.lateral_speed, 0.0)
    return qpos, qvel


def ground_height_fn(body: Body):
    """Ground height under a point (x, y); flat ground unless a terrain module overrides it."""
    return lambda xy: jnp.zeros(xy.shape[:-1], xy.dtype)
