"""Rollouts: one pure control/physics step, ``lax.scan`` over time, ``vmap`` over worlds (spec §4.8).

Per step (spec §4.8): sensors → delay lines → supraspinal → spinal → efferent delays → muscles →
generalised forces → ``mjx.step`` → metrics. A world that falls (or whose state stops being finite)
is frozen at its last good state and stops accumulating; the batched run proceeds in chunks and stops
early once every world has fallen.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from reflexjax import delay as dl
from reflexjax import ground as gr
from reflexjax import muscle as mus
from reflexjax import params as prm
from reflexjax import scenario as scn_mod
from reflexjax import spinal as sp
from reflexjax import supraspinal as ss
from reflexjax import terrain as tr
from reflexjax.body import (
    Body,
    InitialCondition,
    generalized_force,
    initial_qpos_qvel,
    soft_limit_terms,
    soft_limit_torque,
)
from reflexjax.metabolic import MODELS as METABOLIC_MODELS
from reflexjax.sensors import Sensors, filter_load, read_sensors

N_RING = 7  # touch-downs kept: six steps need seven touch-downs
MAX_SPEED = 8.0  # m/s: a trunk faster than this means the simulation diverged


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Static settings of a rollout (hashable; changing one recompiles)."""

    duration: float = 20.0  # s of simulated time per evaluation
    muscle_substeps: int = 5  # explicit muscle sub-steps per control step (0.1 ms at 0.5 ms, docs/muscle.md)
    muscle_unroll: int = 1  # sub-steps per iteration of the muscle loop (= muscle_substeps: no inner loop)
    chunk: float = 1.0  # s per scan chunk between early-stop checks
    m4_wiring: str = "sg_code"
    metabolic: str = "umberger2003"
    fall_height: float = 0.8  # trunk CoM below this height above the ground = fall (m)
    min_swing: float = 0.1  # s a leg must be airborne before a new contact counts as a touch-down
    steady_tol: float = 0.10  # m, landmark-distance sum below which a step is steady (spec §7.1)
    steady_steps: int = 6
    hip_load: bool = True  # leg load from the hip reaction force (else GRF − leg weight)
    switch_time: float = 0.0  # s: > 0 = parameter schedule (raw (K, 82) per world, switched at heel strikes)

    def n_steps(self, dt: float) -> int:
        return int(round(self.duration / dt))


@struct.dataclass
class Metrics:
    """Per-world accumulators (spec §7)."""

    alive: jax.Array  # bool
    diverged: jax.Array  # bool: non-finite or non-physical state (a fall; distance up to the last good state)
    fall_step: jax.Array  # int32, step index of the fall (−1 if none)
    steps: jax.Array  # int32, steps simulated while alive
    xy0: jax.Array  # (2,) whole-body CoM at the start
    xy: jax.Array  # (2,) whole-body CoM at the last alive step
    energy: jax.Array  # J, metabolic energy of all 22 muscles
    prev_contact: jax.Array  # (2,)
    air_time: jax.Array  # (2,) s since the leg left the ground
    n_td: jax.Array  # int32, touch-downs
    last_lm: jax.Array  # (10, 3) landmarks at the previous touch-down (heading frame, mirrored)
    steady_count: jax.Array  # int32, consecutive steady steps up to the last touch-down
    dist_ring: jax.Array  # (steady_steps,) last landmark-distance sums
    td_t: jax.Array  # (N_RING,) time of the last touch-downs
    td_xy: jax.Array  # (N_RING, 2) whole-body CoM at them
    td_E: jax.Array  # (N_RING,) metabolic energy at them
    td_leg: jax.Array  # (N_RING,) int32 leg that touched down
    yaw: jax.Array  # unwrapped trunk heading (rad)
    yaw0: jax.Array  # heading at the start
    td_yaw: jax.Array  # (N_RING,) unwrapped heading at the touch-downs


@struct.dataclass
class RolloutState:
    """Everything one world carries from step to step."""

    data: mjx.Data
    muscle: mus.MuscleState
    mus_sig: jax.Array  # (3, 2, 11) l̃, ṽ, F̃ of the previous step (sources of the afferent lines)
    spinal: sp.SpinalState
    aff: dl.DelayLine
    eff: dl.DelayLine
    load_f: jax.Array  # (2,) filtered leg load
    ground: gr.GroundState  # the paper ground's contact state (unused with MuJoCo contact)
    t: jax.Array  # int32 step counter
    metrics: Metrics


@struct.dataclass
class Summary:
    """What one evaluation produced (per world)."""

    fell: jax.Array
    diverged: jax.Array
    fall_time: jax.Array  # s (duration if not fallen)
    duration: jax.Array  # s simulated while alive
    distance: jax.Array  # forward displacement of the whole-body CoM (m)
    steady: jax.Array
    steps: jax.Array  # touch-downs
    v_avg: jax.Array  # (2,) average velocity over the last six steady steps (m/s)
    speed: jax.Array  # |v_avg| if steady, else mean forward speed
    cost_of_transport: jax.Array  # J/(kg m) over the last six steady steps (else whole run)
    cot_total: jax.Array  # J/(kg m) over the whole run
    energy: jax.Array  # J
    d_steady: jax.Array  # mean landmark-distance sum of the last six steps (m)
    yaw_rate: jax.Array  # rad/s, heading change over the last six steady steps (left turn > 0; 0 if unsteady)
    heading_change: jax.Array  # rad, trunk yaw at the end minus at the start (instantaneous: swings ±15° per step)
    walk_direction: jax.Array  # rad, direction of v_avg over the last six steady steps (0 = +x; 0 if unsteady)
    steps_executed: jax.Array  # control steps the batched call computed for this world (alive or not)


@struct.dataclass
class Trace:
    """Recorded signals (one row per record interval) for reports and plots."""

    t: jax.Array
    phi: jax.Array  # (2, 4)
    torque: jax.Array  # (2, 4) muscle joint torques
    grf: jax.Array  # (2, 3)
    contact: jax.Array  # (2,)
    A: jax.Array  # (2, 11)
    stim: jax.Array  # (2, 11) delivered (delayed) stimulation
    contrib: jax.Array  # (2, 11, 10) module contributions
    prestim: jax.Array  # (2, 11)
    trunk: jax.Array  # (3,) pitch, roll, yaw
    com: jax.Array  # (3,) whole-body CoM
    qpos: jax.Array


# --- afferent channel layout --------------------------------------------------------------------------


def _aff_layout(dt: float) -> tuple[tuple[int, ...], np.ndarray, dict[str, slice]]:
    """Channel delays (steps), initial values and slices of the afferent delay line (spec §3)."""
    md = np.tile(np.asarray(dl.muscle_delay_steps(dt)), 2)  # 22, L then R
    s_trunk = dl.steps_for(dl.T_TRUNK, dt, "t_ss + t_s")
    s_tgt = dl.steps_for(dl.T_TARGET, dt, "t_ss + t_s")
    s_ss = dl.steps_for(dl.T_SS, dt, "t_ss")
    s_m = dl.steps_for(dl.T_M, dt, "t_m")
    s_s = dl.steps_for(dl.T_S, dt, "t_s")
    parts = [  # name, size, delay(s), init
        ("lce", 22, md, 1.0),
        ("vce", 22, md, 0.0),
        ("F", 22, md, 0.0),
        ("stance", 2, s_m, 0.0),
        ("load", 2, s_s, 0.0),
        ("theta", 2, s_trunk, 0.0),
        ("dtheta", 2, s_trunk, 0.0),
        ("theta_f", 2, s_trunk, 0.0),
        ("dtheta_f", 2, s_trunk, 0.0),
        ("alpha_tgt_s", 2, s_tgt, math.radians(70)),
        ("alpha_tgt_f", 2, s_tgt, math.radians(90)),
        ("sel_tgt_s", 2, s_ss, math.radians(70)),
        ("sel_tgt_f", 2, s_ss, math.radians(90)),
        ("sel_alpha_s", 2, s_m, math.radians(90)),
        ("sel_alpha_f", 2, s_m, math.radians(90)),
    ]
    delays, inits, slices, k = [], [], {}, 0
    for name, n, d, v in parts:
        delays.extend(np.broadcast_to(np.asarray(d), (n,)).tolist())
        inits.extend([v] * n)
        slices[name] = slice(k, k + n)
        k += n
    return tuple(int(x) for x in delays), np.asarray(inits, np.float32), slices


def _heading_landmarks(s: Sensors, leg: jax.Array) -> jax.Array:
    """Landmarks (10, 3) relative to the trunk CoM in the heading frame, right steps mirrored (§7.1)."""
    fwd = jnp.stack([jnp.cos(s.yaw), jnp.sin(s.yaw), 0.0 * s.yaw])
    left = jnp.stack([-jnp.sin(s.yaw), jnp.cos(s.yaw), 0.0 * s.yaw])
    rel = s.landmarks - s.trunk_com  # (2, 5, 3)
    loc = jnp.stack([rel @ fwd, rel @ left, rel[..., 2]], axis=-1)
    mirrored = loc[::-1] * jnp.asarray([1.0, -1.0, 1.0])
    return jnp.where(leg == 1, mirrored, loc).reshape(10, 3)


def scheduled_control(seq: prm.Control, k: jax.Array) -> prm.Control:
    """Set ``clip(k, 0, K − 1)`` of a schedule ``seq`` (leading axis K; batched: leading axes N, K and k (N,))."""
    if jnp.ndim(k) == 0:
        n_sets = jax.tree.leaves(seq)[0].shape[0]
        return jax.tree.map(lambda a: a[jnp.clip(k, 0, n_sets - 1)], seq)
    return jax.vmap(scheduled_control)(seq, k)


class Rollout:
    """Compiled-once rollout functions for one body and one static configuration."""

    def __init__(
        self,
        body: Body,
        cfg: RolloutConfig,
        ic: InitialCondition | None = None,
        terrain: tr.TerrainCfg | None = None,
        n_tiles: int = 1,
    ):
        if cfg.metabolic not in METABOLIC_MODELS:
            from reflexjax.errors import UserError

            raise UserError(f"unknown metabolic model {cfg.metabolic!r}; choose one of {sorted(METABOLIC_MODELS)}")
        self.body = body
        self.cfg = cfg
        self.dt = float(body.mj_model.opt.timestep)
        self.aff_delays, self.aff_init, self.sl = _aff_layout(self.dt)
        self.eff_delays = tuple(int(x) for x in np.tile(np.asarray(dl.muscle_delay_steps(self.dt)), 2))
        self.n_steps = cfg.n_steps(self.dt)
        self.chunk_steps = max(1, min(self.n_steps, int(round(cfg.chunk / self.dt))))
        self.ic = ic or InitialCondition()
        q0, v0 = initial_qpos_qvel(body, self.ic)
        self.qpos0 = jnp.asarray(q0, jnp.float32)
        self.qvel0 = jnp.asarray(v0, jnp.float32)
        self.metabolic = METABOLIC_MODELS[cfg.metabolic]
        self.mass = body.mass
        self.terrain = terrain or tr.TerrainCfg()
        self.paper = body.contact == "paper"  # the ground is reflexjax.ground's forces on a height function
        self.has_tiles = len(body.tile_ids) > 0
        self.point_contact = self.has_tiles and body.tile_ids.shape[1] == 4  # terrain contact = "point"
        self.n_obstacles = len(body.obstacle_ids)
        if self.terrain.uses_tiles and not (self.has_tiles or self.paper):
            raise ValueError("stairs and rough ground need a body with terrain tiles (load_body(..., tiles=True))")
        self.n_tiles = n_tiles if (self.has_tiles or self.paper) else 1
        if self.has_tiles or (self.paper and (self.terrain.uses_tiles or n_tiles > 1)):
            self.n_tiles = max(self.n_tiles, self.terrain.n_tiles(), 2)

    def scenario(
        self,
        terrain: tr.TerrainCfg | None = None,
        v0_offset: float = 0.0,
        seed: int | None = None,
        rough_height: float | None = None,
    ) -> scn_mod.Scenario:
        """An unbatched scenario on ``terrain`` (default: this rollout's) that fits this rollout's body."""
        return scn_mod.make(terrain or self.terrain, v0_offset, self.n_tiles, self.n_obstacles, seed, rough_height)

    # -- initial state ---------------------------------------------------------------------------------
    def init(self, raw: jax.Array, qpos0: jax.Array | None = None, qvel0: jax.Array | None = None) -> RolloutState:
        """Initial state of one world for raw parameters ``raw`` (82,) or (2, 82)."""
        ctrl = prm.to_control(raw)
        m = self.body.mjx_model
        d = mjx.make_data(m)
        d = d.replace(qpos=self.qpos0 if qpos0 is None else qpos0, qvel=self.qvel0 if qvel0 is None else qvel0)
        d = mjx.forward(m, d)
        ground = self._observe_ground(d)
        s = read_sensors(self.body, d, self.cfg.hip_load, ground)
        mstate = mus.init_state(s.phi)
        A0 = mstate.A
        lmtu_sig = jnp.stack([mstate.lce / jnp.asarray(mus.L_OPT, A0.dtype), jnp.zeros_like(A0), jnp.zeros_like(A0)])
        # efferent buffers: left leg stance prestims, right leg swing prestims (spec §6.2)
        eff_init = jnp.stack([ctrl.S0st[0], ctrl.S0sw[1]]).reshape(22)
        eff_init = jnp.clip(eff_init, 0.01, 1.0)
        xy = s.body_com[:2]
        met = Metrics(
            alive=jnp.array(True),
            diverged=jnp.array(False),
            fall_step=jnp.array(-1, jnp.int32),
            steps=jnp.array(0, jnp.int32),
            xy0=xy,
            xy=xy,
            energy=jnp.array(0.0),
            prev_contact=s.contact,
            air_time=jnp.where(s.contact > 0, 0.0, 1.0),
            n_td=jnp.array(0, jnp.int32),
            last_lm=jnp.zeros((10, 3)),
            steady_count=jnp.array(0, jnp.int32),
            dist_ring=jnp.full((self.cfg.steady_steps,), 10.0),
            td_t=jnp.zeros(N_RING),
            td_xy=jnp.zeros((N_RING, 2)),
            td_E=jnp.zeros(N_RING),
            td_leg=jnp.zeros(N_RING, jnp.int32),
            yaw=s.yaw,
            yaw0=s.yaw,
            td_yaw=jnp.zeros(N_RING),
        )
        return RolloutState(
            data=d,
            muscle=mstate,
            mus_sig=lmtu_sig,
            spinal=sp.init_spinal_state(),
            aff=dl.delay_init(self.aff_delays, jnp.asarray(self.aff_init)),
            eff=dl.delay_init(self.eff_delays, eff_init),
            load_f=jnp.zeros(2),
            ground=ground,
            t=jnp.array(0, jnp.int32),
            metrics=met,
        )

    def _observe_ground(self, d: mjx.Data) -> gr.GroundState:
        """The paper ground's state of the initial pose (every terrain is flat ground at the start)."""
        if not self.paper:
            return gr.init_state()
        flat = (jnp.full((1,), -tr.FAR_EDGE), jnp.zeros(1), jnp.zeros((0, 3)), jnp.zeros((0, 3)))
        return gr.observe(self.body.settings.ground, self.body.points, d, flat)

    # -- one step --------------------------------------------------------------------------------------
    def step(
        self,
        st: RolloutState,
        ctrl: prm.Control,
        scn: scn_mod.Scenario | None = None,
        offset: sp.Afferent | None = None,
    ) -> tuple[RolloutState, tuple]:
        """Advance one world by one control step; returns the new state and step outputs.

        ``scn`` sets gravity, the heightfield, a pelvis push and an epidural pulse for this world (the
        default scenario if None); ``offset`` is an extra afferent offset applied at every step.
        """
        cfg, sl, dt, body = self.cfg, self.sl, self.dt, self.body
        scn = self.scenario() if scn is None else scn
        time_now = st.t.astype(jnp.float32) * dt
        model = body.mjx_model
        model = model.replace(opt=model.opt.replace(gravity=scn.gravity))
        gpos, gsize = model.geom_pos, model.geom_size
        if self.point_contact:  # one box per foot sphere, its top at the ground under it (terrain.point_boxes)
            xy = st.data.geom_xpos[jnp.asarray(body.contact_geoms)][..., :2]  # (2, 4, 2)
            ids = jnp.asarray(body.tile_ids).reshape(-1)
            gpos = gpos.at[ids].set(tr.point_boxes(scn.tile_x, scn.tile_h, xy).reshape(-1, 3))
        elif self.has_tiles:  # the three tiles under and around each foot (terrain.tile_boxes)
            x_feet = st.data.geom_xpos[jnp.asarray(body.contact_geoms)][..., 0].mean(axis=-1)  # (2,)
            for leg in range(2):
                p, z = tr.tile_boxes(scn.tile_x, scn.tile_h, x_feet[leg])
                ids = jnp.asarray(body.tile_ids[leg])
                gpos, gsize = gpos.at[ids].set(p), gsize.at[ids].set(z)
        if self.n_obstacles:
            ids = jnp.asarray(body.obstacle_ids)
            gpos, gsize = gpos.at[ids].set(scn.obs_pos), gsize.at[ids].set(scn.obs_size)
        if (self.has_tiles or self.n_obstacles) and not self.paper:
            model = model.replace(geom_pos=gpos, geom_size=gsize)
        stim_on = (time_now >= scn.stim_t0) & (time_now < scn.stim_t1)
        pulse = jax.tree.map(lambda a: jnp.where(stim_on, a, jnp.zeros_like(a)), scn.stim)
        offset = pulse if offset is None else jax.tree.map(jnp.add, offset, pulse)
        s = read_sensors(body, st.data, cfg.hip_load, st.ground)
        load_f = filter_load(st.load_f, s.load, dt)
        alpha_s, alpha_f = ss.leg_angles(s.phi)
        tgt_s, tgt_f = ss.targets(
            ctrl, ss.FootState(ds=s.ds, vs=s.vs, df=s.df, vf=s.vf, theta=s.theta, theta_f=s.theta_f)
        )
        two = jnp.ones(2)
        x = jnp.concatenate(
            [
                st.mus_sig[0].reshape(22),
                st.mus_sig[1].reshape(22),
                st.mus_sig[2].reshape(22),
                s.contact,
                load_f,
                s.theta * two,
                s.dtheta * two,
                s.theta_f,
                s.dtheta_f,
                tgt_s,
                tgt_f,
                tgt_s,
                tgt_f,
                alpha_s,
                alpha_f,
            ]
        ).astype(jnp.float32)
        aff_line, y = dl.delay_step(st.aff, x)
        g = lambda k: y[sl[k]]
        select = ss.select_swing_leg(g("sel_tgt_s"), g("sel_tgt_f"), g("sel_alpha_s"), g("sel_alpha_f"))
        aff = sp.Afferent(
            lce=g("lce").reshape(2, 11),
            vce=g("vce").reshape(2, 11),
            F=g("F").reshape(2, 11),
            stance=g("stance"),
            load=g("load"),
            theta=g("theta"),
            dtheta=g("dtheta"),
            theta_f=g("theta_f"),
            dtheta_f=g("dtheta_f"),
            alpha_tgt_s=g("alpha_tgt_s"),
            alpha_tgt_f=g("alpha_tgt_f"),
            select=select,
        )
        spinal, out = sp.spinal_step(ctrl, aff, st.spinal, m4_wiring=cfg.m4_wiring, offset=offset)
        if body.planar:  # sagittal model: HAB/HAD inactive
            stim_now = out.stim.at[:, :2].set(0.01)
        else:
            stim_now = out.stim
        eff_line, stim_d = dl.delay_step(st.eff, stim_now.reshape(22))
        stim_d = stim_d.reshape(2, 11)
        mstate, mout = mus.step(st.muscle, stim_d, s.phi, s.dphi, dt, cfg.muscle_substeps, cfg.muscle_unroll)
        # the paper ground integrates the soft joint limits implicitly with the contact forces (_physics)
        tau = mout.torque if self.paper else mout.torque + soft_limit_torque(s.phi, s.dphi)
        push_on = (time_now >= scn.push_t0) & (time_now < scn.push_t1)
        # the push acts at the pelvis (trunk frame origin, hip height); MuJoCo applies xfrc at the body CoM,
        # so add the moment (pelvis − CoM) × F
        f_push = jnp.where(push_on, scn.push_force, 0.0)
        lever = st.data.xpos[body.trunk_id] - st.data.xipos[body.trunk_id]
        xfrc = (
            jnp.zeros_like(st.data.xfrc_applied)
            .at[body.trunk_id]
            .set(jnp.concatenate([f_push, jnp.cross(lever, f_push)]))
        )
        d = st.data.replace(qfrc_applied=generalized_force(body, tau), xfrc_applied=xfrc)
        d, ground = self._physics(model, d, st.ground, scn, s)
        mus_sig = jnp.stack([mout.lce_norm, mout.vce_norm, mout.F_norm])
        power = jnp.sum(self.metabolic(mout, stim_d))
        power = jnp.where(jnp.isfinite(power), power, 0.0)
        met = self._metrics(st.metrics, s, power, st.t)
        # fall and divergence checks on the new state
        new_ok = (
            jnp.all(jnp.isfinite(d.qpos))
            & jnp.all(jnp.isfinite(d.qvel))
            & jnp.all(jnp.isfinite(mstate.lce))
            & jnp.all(jnp.isfinite(mstate.A))
        )
        # the trunk's height counts above the mean ground under the two ankles (on stairs the ground under
        # the trunk itself is a step ahead of the stance foot); hip and knee must stay above their ground
        g_trunk = jnp.mean(tr.ground_height(scn.tile_x, scn.tile_h, s.landmarks[:, 2, 0]))
        g_lm = tr.ground_height(scn.tile_x, scn.tile_h, s.landmarks[:, :2, 0])
        upright = (s.trunk_com[2] - g_trunk > cfg.fall_height) & jnp.all(s.landmarks[:, :2, 2] - g_lm > -0.02)
        # a non-finite state, or one no walker can reach (trunk faster than MAX_SPEED, or far above the
        # ground), is a diverged simulation: it ends like a fall at its last good state
        physical = (jnp.linalg.norm(s.trunk_vel) < MAX_SPEED) & (s.trunk_com[2] - g_trunk < 3.0)
        ok = new_ok & s.finite & physical
        alive_next = st.metrics.alive & ok & upright
        met = met.replace(
            alive=alive_next,
            diverged=st.metrics.diverged | (st.metrics.alive & ~ok),
            fall_step=jnp.where(st.metrics.alive & ~alive_next, st.t, st.metrics.fall_step),
        )
        new = RolloutState(
            data=d,
            muscle=mstate,
            mus_sig=mus_sig,
            spinal=spinal,
            aff=aff_line,
            eff=eff_line,
            load_f=load_f,
            ground=ground,
            t=st.t + 1,
            metrics=met,
        )
        # a fallen or diverged world keeps its last good state (never poisons anything)
        keep_new = alive_next
        frozen = jax.tree.map(lambda a, b: jnp.where(keep_new, a, b), new, st)
        frozen = frozen.replace(metrics=jax.tree.map(lambda a, b: jnp.where(st.metrics.alive, a, b), met, st.metrics))
        rec = (s, mout, out, stim_d)
        return frozen, rec

    def _physics(
        self, model: mjx.Model, d: mjx.Data, ground: gr.GroundState, scn: scn_mod.Scenario, s: Sensors
    ) -> tuple[mjx.Data, gr.GroundState]:
        """Advance the body by one step: ``mjx.step`` (MuJoCo contact), or for the paper ground
        ``mjx.forward`` (no collision, no solver) → ground forces and soft joint limits, implicit in
        velocity (reflexjax.ground) → ``mjx.euler``."""
        if not self.paper:
            return mjx.step(model, d), ground
        body = self.body
        d = mjx.forward(model, d)
        terrain = (scn.tile_x, scn.tile_h, scn.obs_pos, scn.obs_size)
        limits = soft_limit_terms(body, s.phi, s.dphi, self.dt)
        qacc, ground, wrench = gr.contact_step(body.settings.ground, body.points, model, d, ground, terrain, limits)
        # the feet's ground wrenches go into xfrc_applied only after the dynamics (rne_postconstraint reads
        # them for the hip-load sensor; the next step rebuilds xfrc_applied from zero)
        xfrc = d.xfrc_applied.at[jnp.asarray(body.points.foot_ids)].add(wrench)
        d = mjx.euler(model, d.replace(qacc=qacc, xfrc_applied=xfrc))
        return d, ground

    def _metrics(self, m: Metrics, s: Sensors, power: jax.Array, t: jax.Array) -> Metrics:
        """Energy, distance and touch-down bookkeeping for one step (spec §7.1, §7.2)."""
        cfg, dt = self.cfg, self.dt
        time = (t + 1).astype(jnp.float32) * dt
        energy = m.energy + power * dt
        rising = (s.contact > 0) & (m.prev_contact <= 0) & (m.air_time >= cfg.min_swing)
        td = jnp.any(rising)
        leg = jnp.where(rising[0], 0, 1).astype(jnp.int32)
        lm = _heading_landmarks(s, leg)
        dist = jnp.sum(jnp.linalg.norm(lm - m.last_lm, axis=-1))
        dist = jnp.where(m.n_td > 0, dist, 10.0)
        steady_step = dist < cfg.steady_tol
        k = jnp.mod(m.n_td, N_RING)
        xy = s.body_com[:2]
        yaw = m.yaw + jnp.mod(s.yaw - m.yaw + jnp.pi, 2 * jnp.pi) - jnp.pi  # unwrapped heading

        def on_td(m: Metrics) -> Metrics:
            return m.replace(
                n_td=m.n_td + 1,
                last_lm=lm,
                steady_count=jnp.where(steady_step, m.steady_count + 1, 0),
                dist_ring=jnp.roll(m.dist_ring, 1).at[0].set(jnp.minimum(dist, 100.0)),
                td_t=m.td_t.at[k].set(time),
                td_xy=m.td_xy.at[k].set(xy),
                td_E=m.td_E.at[k].set(energy),
                td_leg=m.td_leg.at[k].set(leg),
                td_yaw=m.td_yaw.at[k].set(yaw),
            )

        m2 = jax.tree.map(lambda a, b: jnp.where(td, a, b), on_td(m), m)
        air = jnp.where(s.contact > 0, 0.0, m.air_time + dt)
        return m2.replace(energy=energy, prev_contact=s.contact, air_time=air, xy=xy, steps=m.steps + 1, yaw=yaw)

    # -- summaries --------------------------------------------------------------------------------------
    def summarize(self, m: Metrics, executed: jax.Array | None = None) -> Summary:
        """Turn accumulators into the quantities of spec §7 (per world)."""
        cfg, dt = self.cfg, self.dt
        fell = ~m.alive
        duration = m.steps.astype(jnp.float32) * dt
        # a diverged world keeps the distance of its last good (finite, physical) state: metrics freeze there
        distance = m.xy[0] - m.xy0[0]
        last = jnp.mod(m.n_td - 1, N_RING)
        first = jnp.mod(m.n_td - 1 - cfg.steady_steps, N_RING)
        dT = m.td_t[last] - m.td_t[first]
        dxy = m.td_xy[last] - m.td_xy[first]
        dE = m.td_E[last] - m.td_E[first]
        recent = (duration - m.td_t[last]) < 1.5
        steady = (~fell) & (m.steady_count >= cfg.steady_steps) & (m.n_td > cfg.steady_steps) & recent
        v_avg = jnp.where(steady, dxy / jnp.maximum(dT, 1e-6), jnp.zeros(2))
        dist6 = jnp.linalg.norm(dxy)
        cot_steady = dE / (self.mass * jnp.maximum(dist6, 1e-3))
        # cost of transport is undefined for a walker that barely moved (NaN, reported as null)
        cot_total = jnp.where(
            jnp.abs(distance) > 0.5, m.energy / (self.mass * jnp.maximum(jnp.abs(distance), 1e-3)), jnp.nan
        )
        speed = jnp.where(steady, jnp.linalg.norm(v_avg), distance / jnp.maximum(duration, dt))
        yaw_rate = jnp.where(steady, (m.td_yaw[last] - m.td_yaw[first]) / jnp.maximum(dT, 1e-6), 0.0)
        return Summary(
            fell=fell,
            diverged=m.diverged,
            fall_time=jnp.where(fell, duration, cfg.duration),
            duration=duration,
            distance=distance,
            steady=steady,
            steps=m.n_td,
            v_avg=v_avg,
            speed=speed,
            cost_of_transport=jnp.where(steady, cot_steady, cot_total),
            cot_total=cot_total,
            energy=m.energy,
            d_steady=jnp.mean(m.dist_ring),
            yaw_rate=yaw_rate,
            heading_change=m.yaw - m.yaw0,
            walk_direction=jnp.where(steady, jnp.arctan2(v_avg[1], v_avg[0]), 0.0),
            steps_executed=m.steps if executed is None else executed,
        )

    # -- batched evaluation ---------------------------------------------------------------------------
    def make_world_fn(self, devices: int = 1) -> Callable[[jax.Array, scn_mod.Scenario], Summary]:
        """``(raw (N, 82|2×82), scn (N,)) -> Summary (N,)``: one jitted call for N independent worlds.

        Every world has its own parameters and scenario; the call runs in chunks of ``cfg.chunk`` s and
        stops early once every world has fallen. With ``devices`` > 1 the world axis is sharded over a
        1-D mesh of the first ``devices`` JAX devices (``jax.shard_map``; N is padded to a multiple with
        copies of world 0, which are dropped again); each device stops early on its own worlds.
        """
        local = self._local_world_fn()
        if devices <= 1:
            return jax.jit(local)
        devs = jax.devices()
        if devices > len(devs):
            from reflexjax.errors import UserError

            raise UserError(f"--devices {devices}: only {len(devs)} JAX device(s) visible ({devs[0].platform})")
        from jax.sharding import Mesh, PartitionSpec

        mesh = Mesh(np.asarray(devs[:devices]), ("world",))
        spec = PartitionSpec("world")
        sharded = jax.shard_map(local, mesh=mesh, in_specs=(spec, spec), out_specs=spec, check_vma=False)

        def run(raw: jax.Array, scn: scn_mod.Scenario) -> Summary:
            n = raw.shape[0]
            pad = (-n) % devices
            if pad:
                fill = lambda a: jnp.concatenate([a, jnp.repeat(a[:1], pad, axis=0)])
                raw, scn = fill(raw), jax.tree.map(fill, scn)
            out = sharded(raw, scn)
            return jax.tree.map(lambda a: a[:n], out)

        return jax.jit(run)

    def advance(
        self, st: RolloutState, ctrls: prm.Control, scn: scn_mod.Scenario, n_steps: int, td0: jax.Array | None = None
    ) -> RolloutState:
        """Batched worlds advanced by exactly ``n_steps`` steps: whole chunks of ``cfg.chunk`` in a
        ``while_loop`` that stops early once every world has fallen, then the remainder. Trace in ``jit``.

        With ``td0`` (N,) ``ctrls`` carries a schedule of K sets per world (leading axes N, K): each step
        uses set ``clip(n_td − td0, 0, K − 1)`` (:func:`scheduled_control`)."""
        chunk = max(1, min(n_steps, self.chunk_steps))
        n_full, rem = divmod(n_steps, chunk)
        if td0 is None:
            vstep = jax.vmap(lambda s, c, e: self.step(s, c, e)[0])
        else:
            vstep = jax.vmap(lambda s, c, e, k: self.step(s, scheduled_control(c, s.metrics.n_td - k), e)[0])

        def steps(st, length):
            args = (ctrls, scn) if td0 is None else (ctrls, scn, td0)
            return jax.lax.scan(lambda s, _: (vstep(s, *args), None), st, None, length=length)[0]

        def body_fn(carry):
            st, k = carry
            return steps(st, chunk), k + 1

        def cond(carry):
            st, k = carry
            return (k < n_full) & jnp.any(st.metrics.alive)

        st = jax.lax.while_loop(cond, body_fn, (st, jnp.array(0, jnp.int32)))[0]
        if rem:
            st = jax.lax.cond(jnp.any(st.metrics.alive), lambda s: steps(s, rem), lambda s: s, st)
        return st

    @property
    def switch_steps(self) -> int:
        """Control steps before a schedule may switch (0 = no schedule)."""
        return int(round(self.cfg.switch_time / self.dt)) if self.cfg.switch_time > 0 else 0

    def _local_world_fn(self) -> Callable[[jax.Array, scn_mod.Scenario], Summary]:
        def run(raw: jax.Array, scn: scn_mod.Scenario) -> Summary:
            n = raw.shape[0]
            qvel0 = jnp.broadcast_to(self.qvel0, (n, self.qvel0.shape[0]))
            qvel0 = qvel0.at[:, 0].add(scn.v0_offset)
            qpos0 = jnp.broadcast_to(self.qpos0, (n, self.qpos0.shape[0]))
            if not self.switch_steps:
                ctrls = jax.vmap(prm.to_control)(raw)
                st = jax.vmap(self.init)(raw, qpos0, qvel0)
                st = self.advance(st, ctrls, scn, self.n_steps)
                return jax.vmap(self.summarize)(st.metrics, st.t)
            if raw.ndim != 3:
                raise ValueError(f"a schedule rollout needs raw (N, K, 82), got {raw.shape}")
            # spec §8 unsteady behaviours: set 0 until switch_time, then one more set per touch-down
            seq = jax.vmap(jax.vmap(prm.to_control))(raw)
            st = jax.vmap(self.init)(raw[:, 0], qpos0, qvel0)
            st = self.advance(st, scheduled_control(seq, jnp.zeros(n, jnp.int32)), scn, self.switch_steps)
            st = self.advance(st, seq, scn, self.n_steps - self.switch_steps, td0=st.metrics.n_td)
            return jax.vmap(self.summarize)(st.metrics, st.t)

        return run

    def default_scenarios(self, speed_offsets: tuple[float, ...] = (0.0,)) -> scn_mod.Scenario:
        """The (S,) scenarios of this rollout's terrain at initial-speed offsets (rough: seed + k)."""
        return scn_mod.for_config(self.terrain, speed_offsets, self.n_tiles, self.n_obstacles)

    def make_batch_fn(
        self, speed_offsets: tuple[float, ...] = (0.0,), scenarios: scn_mod.Scenario | None = None
    ) -> Callable[[jax.Array], Summary]:
        """``raw (B, 82|2×82) -> Summary (B·S,)``: one jitted call for a whole population.

        Each parameter set is evaluated in S scenarios (``scenarios`` (S,), else this rollout's terrain at
        the initial-speed offsets); worlds are ordered individual-major (b·S + s).
        """
        scns = self.default_scenarios(speed_offsets) if scenarios is None else scenarios
        n_scen = int(jax.tree.leaves(scns)[0].shape[0])
        world = self.make_world_fn()

        def run(raw: jax.Array) -> Summary:
            return world(jnp.repeat(raw, n_scen, axis=0), scn_mod.tile(scns, raw.shape[0]))

        return jax.jit(run)

    def make_trace_fn(
        self, every: int, scn: scn_mod.Scenario | None = None
    ) -> Callable[[jax.Array], tuple[Summary, Trace]]:
        """``raw (82,) | (2, 82) | schedule (K, 82) -> (Summary, Trace)`` for one world, recording every
        ``every`` steps."""
        n_rec = self.n_steps // every
        scn = self.scenario() if scn is None else scn

        n_sw = self.switch_steps

        def run(raw: jax.Array):
            sched = n_sw > 0
            ctrl = jax.vmap(prm.to_control)(raw) if sched else prm.to_control(raw)
            st = self.init(raw[0] if sched else raw)

            def inner(carry, _):
                s, td0 = carry
                if sched:  # as in the world function: set 0 until switch_time, then one more per touch-down
                    td0 = jnp.where(s.t == n_sw, s.metrics.n_td, td0)
                    c = scheduled_control(ctrl, jnp.where(s.t < n_sw, 0, s.metrics.n_td - td0))
                else:
                    c = ctrl
                s2, (sens, mout, out, stim_d) = self.step(s, c, scn)
                return (s2, td0), (sens, mout, out, stim_d)

            def outer(carry, _):
                carry, recs = jax.lax.scan(inner, carry, None, length=every)
                s = carry[0]
                sens, mout, out, stim_d = jax.tree.map(lambda a: a[-1], recs)
                row = Trace(
                    t=s.t.astype(jnp.float32) * self.dt,
                    phi=sens.phi,
                    torque=mout.torque,
                    grf=sens.grf,
                    contact=sens.contact,
                    A=mout.A,
                    stim=stim_d,
                    contrib=out.contrib,
                    prestim=out.prestim,
                    trunk=jnp.stack([sens.theta, sens.theta_roll, sens.yaw]),
                    com=sens.body_com,
                    qpos=s.data.qpos,
                )
                return carry, row

            (st, _), trace = jax.lax.scan(outer, (st, jnp.array(0, jnp.int32)), None, length=n_rec)
            return self.summarize(st.metrics, st.t), trace

        return jax.jit(run)
