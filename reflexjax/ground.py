"""The paper's ground (spec §1.3): explicit point-contact forces on a terrain height function.

Four points per foot (spec §1.3 table) meet the ground h(x, y) of their world. Per point, with penetration
δ = h(x, y) − z and point velocity u:

* normal force (eqn GC1): F_n = k_n δ (1 + δ̇ / v_n,max) for δ > 0 while that factor is positive, else 0
  (never pulling; δ̇ = −u_z);
* stiction (eqn GC2): a spring–damper towards the anchor a where the point stuck,
  F_t = −k_t Δ (1 + (Δ̂ · u_t) / v_t,max), Δ = p_xy − a ([GH]: the 2-D law −k Δx (1 + sgn(Δx) ẋ / v_max),
  written along Δ̂ in the ground plane);
* sliding (eqn GC3): F_t = −μ_slide F_n û_t.
* switches (eqn GC4): stiction → sliding when |F_t| > μ_stick F_n; sliding → stiction when |u_t| < v_limit
  (the anchor is set where the point is then); a point that leaves the ground slides on its next touch-down.

No MuJoCo contact or constraint is involved: the body's model has both disabled, ``dynamics.forward`` gives
the smooth acceleration, this module adds the ground's generalised force, and ``mjx.euler`` integrates.
The stiff parts are integrated implicitly in velocity (docs/body.md, "The paper ground"): with J the
(3·8) × nv point Jacobian and C the per-point damping of GC1–GC3 (plus k·dt for the springs, i.e.
backward Euler in position), the new velocity solves the nv × nv SPD system

    (M + dt Jᵀ C J) v⁺ = M v + dt (τ_smooth + Jᵀ F_e),      F = F_e − C J v⁺,

where F_e holds the explicit spring parts. Two passes fix the active set (points whose normal factor or
force is not positive carry nothing) and the sliding force's normal load.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from reflexjax import dynamics as dyn
from reflexjax.errors import UserError

G = 9.81
BODY_MASS = 80.0  # kg, spec §1.1
N_PASSES = 2


@dataclasses.dataclass(frozen=True)
class GroundParams:
    """Constants of spec §1.3 ([GH] ``nms_model_MechInit`` §4, split over the two points of each 2-D point)."""

    k_n: float = BODY_MASS * G / 0.01 / 2  # 39 240 N/m per point
    v_n_max: float = 0.03  # m/s, max relaxation speed of the normal spring
    k_t: float = BODY_MASS * G / 0.1 / 2  # 3 924 N/m per point
    v_t_max: float = 0.03  # m/s, max relaxation speed of the stiction spring
    mu_stick: float = 0.9
    mu_slide: float = 0.8
    v_limit: float = 0.01  # m/s, sliding → stiction below this tangential speed

    def validate(self, where: str) -> None:
        for name in ("k_n", "v_n_max", "k_t", "v_t_max", "mu_stick", "mu_slide", "v_limit"):
            v = getattr(self, name)
            if not (isinstance(v, float | int) and np.isfinite(v) and v > 0):
                raise UserError(f"{where} ground_{name} must be a positive finite number, got {v}")
        if self.mu_slide > self.mu_stick:
            raise UserError(
                f"{where} ground_mu_slide ({self.mu_slide}) must not exceed ground_mu_stick ({self.mu_stick})"
            )


@struct.dataclass
class GroundState:
    """Per-point contact state carried from step to step (points: (2 legs, 4): ball 1, ball 2, heel 1, heel 2)."""

    stick: jax.Array  # (2, 4) bool: in stiction (else sliding or airborne)
    anchor: jax.Array  # (2, 4, 2) where each stuck point stuck (x, y)
    force: jax.Array  # (2, 4, 3) force of the ground on each point in the last step, world frame (N)
    depth: jax.Array  # (2, 4) penetration δ in the last step (m; ≤ 0 = airborne)

    @property
    def contact(self) -> jax.Array:
        """(2,) stance flag per leg: any of its points below the ground (spec §1.4)."""
        return jnp.any(self.depth > 0.0, axis=-1).astype(self.depth.dtype)

    @property
    def grf(self) -> jax.Array:
        """(2, 3) ground reaction force on each foot (N)."""
        return jnp.sum(self.force, axis=1)


def init_state() -> GroundState:
    return GroundState(
        stick=jnp.zeros((2, 4), bool),
        anchor=jnp.zeros((2, 4, 2)),
        force=jnp.zeros((2, 4, 3)),
        depth=jnp.full((2, 4), -1.0),
    )


# --- terrain as a height function -------------------------------------------------------------------------


def height(tile_x: jax.Array, tile_h: jax.Array, obs_pos: jax.Array, obs_size: jax.Array, xy: jax.Array) -> jax.Array:
    """Ground height h(x, y) (…,) under horizontal positions ``xy`` (…, 2) of one world.

    Tiles (flat ground, stairs, rough patches: ``terrain.tiles``) give h as a step function of x; each
    obstacle box (centre ``obs_pos``, half-size ``obs_size``, ``terrain.obstacle_boxes``) raises it to the
    box top over its footprint. The ground normal is +z everywhere (slopes tilt gravity: ``terrain.gravity``).
    """
    # compare_all: no while loop (the default "scan" method is one, a host round trip per iteration on a GPU)
    j = jnp.clip(jnp.searchsorted(tile_x, xy[..., 0], side="right", method="compare_all") - 1, 0, tile_x.shape[0] - 1)
    h = tile_h[j]
    if obs_pos.shape[0]:
        inside = jnp.all(jnp.abs(xy[..., None, :] - obs_pos[:, :2]) < obs_size[:, :2], axis=-1)  # (…, n_obs)
        top = obs_pos[:, 2] + obs_size[:, 2]
        h = jnp.maximum(h, jnp.max(jnp.where(inside, top, -jnp.inf), axis=-1))
    return h


# --- force laws (per point, explicit form) ------------------------------------------------------------------


def normal_force(p: GroundParams, depth: jax.Array, u_z: jax.Array) -> jax.Array:
    """Eqn GC1: F_n = k_n δ (1 + δ̇/v_n,max), δ̇ = −u_z; zero unless δ > 0 and the factor is positive."""
    factor = 1.0 - u_z / p.v_n_max
    return jnp.where((depth > 0.0) & (factor > 0.0), p.k_n * depth * factor, 0.0)


def stiction_force(p: GroundParams, delta: jax.Array, u_t: jax.Array) -> jax.Array:
    """Eqn GC2: F_t = −k_t Δ (1 + (Δ̂·u_t)/v_t,max) for displacement Δ (…, 2) from the anchor."""
    n = jnp.linalg.norm(delta, axis=-1, keepdims=True)
    dhat = delta / jnp.maximum(n, 1e-12)
    return -p.k_t * delta * (1.0 + jnp.sum(dhat * u_t, axis=-1, keepdims=True) / p.v_t_max)


def sliding_force(p: GroundParams, f_n: jax.Array, u_t: jax.Array) -> jax.Array:
    """Eqn GC3: F_t = −μ_slide F_n û_t (û_t = u_t / max(|u_t|, v_limit))."""
    s = jnp.linalg.norm(u_t, axis=-1, keepdims=True)
    return -p.mu_slide * f_n[..., None] * u_t / jnp.maximum(s, p.v_limit)


# --- the step ------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PointSet:
    """Static geometry of the eight contact points of a body."""

    local: np.ndarray  # (2, 4, 3) positions in the foot frames (m)
    foot_ids: np.ndarray  # (2,) foot body ids
    dof_mask: np.ndarray  # (2, nv) dofs that move each foot
    root_id: int  # root body of the feet (the trunk): its subtree CoM is the origin of cdof


def positions(ps: PointSet, d: mjx.Data) -> jax.Array:
    """World positions (2, 4, 3) of the contact points."""
    R = d.xmat[ps.foot_ids]  # (2, 3, 3)
    return d.xpos[ps.foot_ids][:, None, :] + jnp.einsum("lij,lkj->lki", R, jnp.asarray(ps.local, R.dtype))


def jacobian(ps: PointSet, d: mjx.Data, pts: jax.Array) -> jax.Array:
    """Translational Jacobians (2, 4, 3, nv) of the points (``d.cdof`` of the current pose)."""
    off = pts - d.subtree_com[ps.root_id]  # (2, 4, 3)
    ang, lin = d.cdof[:, :3], d.cdof[:, 3:]  # (nv, 3)
    jp = lin[None, None] + jnp.cross(ang[None, None], off[:, :, None, :])  # (2, 4, nv, 3)
    jp = jp * jnp.asarray(ps.dof_mask, jp.dtype)[:, None, :, None]
    return jnp.swapaxes(jp, -1, -2)


def _damping(p: GroundParams, dt: float, depth, u, delta, stick, active, f_n_est):
    """Explicit forces F_e (2, 4, 3) and damping blocks C (2, 4, 3, 3) of GC1–GC3 at the current state."""
    eye2 = jnp.eye(2, dtype=u.dtype)
    # GC1: F_n = k δ − (k δ / v_max + k dt) u_z⁺
    fe_n = jnp.where(active, p.k_n * depth, 0.0)
    c_n = jnp.where(active, p.k_n * depth / p.v_n_max + p.k_n * dt, 0.0)
    # GC2: F_t = −k_t Δ − (k_t |Δ| / v_max) Δ̂ Δ̂ᵀ u_t⁺ − k_t dt u_t⁺
    nd = jnp.linalg.norm(delta, axis=-1)
    dhat = delta / jnp.maximum(nd, 1e-12)[..., None]
    c_st = (p.k_t * nd / p.v_t_max)[..., None, None] * dhat[..., :, None] * dhat[..., None, :] + p.k_t * dt * eye2
    # GC3 (implicit in velocity, so that friction can stop a point but never reverse it within a step):
    # F_t = −μ F_n u_t⁺ / max(|u_t|, v_limit)
    sp = jnp.linalg.norm(u[..., :2], axis=-1)
    c_sl = (p.mu_slide * f_n_est / jnp.maximum(sp, p.v_limit))[..., None, None] * eye2
    st = (stick & active)[..., None, None]  # friction needs a normal force: none without one
    c_t = jnp.where(st, c_st, jnp.where(active[..., None, None], c_sl, 0.0))
    fe_t = jnp.where((stick & active)[..., None], -p.k_t * delta, 0.0)
    fe = jnp.concatenate([fe_t, fe_n[..., None]], axis=-1)
    C = jnp.zeros((*depth.shape, 3, 3), u.dtype).at[..., :2, :2].set(c_t).at[..., 2, 2].set(c_n)
    return fe, C


def _admissible(p: GroundParams, F: jax.Array) -> jax.Array:
    """F (…, 3) with a non-negative normal part and the tangential part inside μ_stick F_n."""
    fz = jnp.maximum(F[..., 2], 0.0)
    ft = F[..., :2]
    n = jnp.linalg.norm(ft, axis=-1)
    scale = jnp.minimum(1.0, p.mu_stick * fz / jnp.maximum(n, 1e-9))
    return jnp.concatenate([ft * scale[..., None], fz[..., None]], axis=-1)


def spd_solve(A: jax.Array, b: jax.Array) -> jax.Array:
    """x = A⁻¹ b for one small symmetric positive definite A (n, n) by Cholesky, unrolled over n in plain JAX
    (:mod:`reflexjax.dynamics`: no LAPACK custom call). Leading batch axes are allowed."""
    return dyn.solve_columns(dyn.cholesky_columns(A), b)


@struct.dataclass
class JointTerms:
    """One-sided stiff joint torques integrated with the ground (the soft joint limits, body.soft_limit_terms):
    τ = τ_e − c q̇⁺ per dof, kept only where ``sign`` · τ > 0 (``sign`` = 0: none)."""

    tau: jax.Array  # (nv,) explicit part
    c: jax.Array  # (nv,) damping, ≥ 0
    sign: jax.Array  # (nv,) +1 pushes positive only, −1 negative only, 0 inactive

    @staticmethod
    def none(nv: int) -> JointTerms:
        z = jnp.zeros(nv)
        return JointTerms(tau=z, c=z, sign=z)


def contact_step(
    p: GroundParams,
    ps: PointSet,
    m: mjx.Model,
    d: mjx.Data,
    state: GroundState,
    terrain: tuple[jax.Array, jax.Array, jax.Array, jax.Array],
    joints: JointTerms | None = None,
    mass_factor: str = "mjx",
) -> tuple[jax.Array, GroundState, jax.Array]:
    """The ground's part of one step, after ``mjx.forward`` (contacts and constraints disabled).

    Returns the total acceleration ``qacc`` (smooth + ground + ``joints``) for ``mjx.euler``, the new
    ground state and the ground's wrench on each foot (2, 6) about the foot's CoM (for ``xfrc_applied``,
    so that ``mjx.rne_postconstraint`` sees it). ``terrain`` = (tile_x, tile_h, obs_pos, obs_size) of this
    world; ``joints`` are stiff one-sided joint torques solved together with the ground; ``mass_factor`` is
    the factorisation ``d`` holds (:func:`reflexjax.dynamics.forward`).
    """
    joints = JointTerms.none(m.nv) if joints is None else joints
    dt = m.opt.timestep
    pts = positions(ps, d)
    J = jacobian(ps, d, pts)  # (2, 4, 3, nv)
    u = jnp.einsum("lkcv,v->lkc", J, d.qvel)
    depth = height(*terrain, pts[..., :2]) - pts[..., 2]
    delta = pts[..., :2] - state.anchor
    stick = state.stick
    M = mjx.full_m(m, d)
    Jf = J.reshape(-1, J.shape[-1])  # (24, nv)
    rhs0 = M @ d.qvel + dt * d.qfrc_smooth
    active = depth > 0.0  # pass 1: every touching point; pass 2: those that pushed in pass 1
    j_on = joints.sign != 0.0
    f_n = normal_force(p, depth, u[..., 2])
    v_new, F, tau = d.qvel, jnp.zeros_like(pts), jnp.zeros_like(joints.tau)
    for _ in range(N_PASSES):
        fe, C = _damping(p, dt, depth, u, delta, stick, active, f_n)
        CJ = jnp.einsum("lkcd,lkdv->lkcv", C, J).reshape(-1, J.shape[-1])  # C J, block by block
        cj = jnp.where(j_on, joints.c, 0.0)
        A = M + dt * (Jf.T @ CJ + jnp.diag(cj))
        rhs = rhs0 + dt * (Jf.T @ fe.reshape(-1) + jnp.where(j_on, joints.tau, 0.0))
        v_new = spd_solve(A, rhs)
        u_new = jnp.einsum("lkcv,v->lkc", J, v_new)
        F = fe - jnp.einsum("lkcd,lkd->lkc", C, u_new)
        tau = jnp.where(j_on, joints.tau - cj * v_new, 0.0)
        f_n = jnp.maximum(F[..., 2], 0.0)
        active = active & (F[..., 2] > 0.0)
        j_on = j_on & (joints.sign * tau > 0.0)
    # project onto what a ground can do (push, within the friction cone) and a limit can do (push back) and
    # apply that: where the passes left nothing pulling, this is the implicit solution itself
    F_need = F  # what the spring–dampers ask of the ground: GC4 compares this with μ_stick F_n
    F = _admissible(p, F)
    tau = jnp.where(joints.sign * tau > 0.0, tau, 0.0)
    qacc = d.qacc + dyn.solve_m(m, d, Jf.T @ F.reshape(-1) + tau, mass_factor)
    u_new = u + dt * jnp.einsum("lkcv,v->lkc", J, qacc)
    # GC4: switches for the next step
    touching = depth > 0.0
    # (not the applied F: it is inside the cone by construction, so testing it would leave the switch to
    # the last bit of a float)
    ft = jnp.linalg.norm(F_need[..., :2], axis=-1)
    slips = stick & ((ft > p.mu_stick * F_need[..., 2]) | (F_need[..., 2] <= 0.0))
    sticks = ~stick & (jnp.linalg.norm(u_new[..., :2], axis=-1) < p.v_limit)
    new_stick = touching & ((stick & ~slips) | sticks)
    anchor = jnp.where((sticks & touching)[..., None], pts[..., :2] + dt * u_new[..., :2], state.anchor)
    # wrench on each foot about its CoM
    com = d.xipos[ps.foot_ids]  # (2, 3)
    force = jnp.sum(F, axis=1)
    torque = jnp.sum(jnp.cross(pts - com[:, None, :], F), axis=1)
    new = GroundState(stick=new_stick, anchor=anchor, force=F, depth=depth)
    return qacc, new, jnp.concatenate([force, torque], axis=-1)


def observe(p: GroundParams, ps: PointSet, d: mjx.Data, terrain) -> GroundState:
    """The ground state of a pose without stepping (initial contact flags; explicit GC1 forces)."""
    pts = positions(ps, d)
    J = jacobian(ps, d, pts)
    u = jnp.einsum("lkcv,v->lkc", J, d.qvel)
    depth = height(*terrain, pts[..., :2]) - pts[..., 2]
    f_n = normal_force(p, depth, u[..., 2])
    F = jnp.zeros_like(pts).at[..., 2].set(f_n)
    return GroundState(stick=jnp.zeros(depth.shape, bool), anchor=pts[..., :2], force=F, depth=depth)
