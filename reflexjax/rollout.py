"""Rollouts: one pure control/physics step, one world runner over time, ``vmap`` over worlds (spec §4.8).

Per step (:meth:`Rollout.step`, spec §4.8): sensors → supraspinal targets → afferent delay lines → swing-leg
selection → spinal → efferent delays → muscles → generalised forces → physics → metrics. A world that
falls (or whose state stops being finite) is frozen at its last good state and stops accumulating.
:meth:`Rollout.run` is the only loop over time: it records rows, switches parameter schedules, carries a
watch, and runs in chunks that stop early once every world has fallen.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from reflexjax import delay as dl
from reflexjax import dynamics as dyn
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
    step_unroll: int = 1  # control steps per iteration of the time loop
    chunk: float = 1.0  # s per scan chunk between early-stop checks
    skip_block: int = 0  # > 0: worlds per block whose chunk is skipped once all of them fell (Rollout.run)
    m4_wiring: str = "sg_code"  # M4 rows 30 and 32 as in [SG]'s code (spec §10.1; spinal.spinal_step)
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


class StepRecord(NamedTuple):
    """What one control step reports besides the new state (one world)."""

    sensors: Sensors  # read at the start of the step
    muscles: mus.MuscleOut  # the muscles over the step
    spinal: sp.SpinalOut  # the spinal layer's output (net stimulation, module contributions)
    stim: jax.Array  # (2, 11) stimulation delivered to the muscles (efferent-delayed)


class Run(NamedTuple):
    """The result of :meth:`Rollout.run`."""

    state: RolloutState  # the state after the last step (per world)
    rows: Any  # the ``record`` rows, leading axes (worlds,) n // every; None without ``record``
    watch: Any  # the ``watch`` carry after the last step; None without ``watch``


class Watch(NamedTuple):
    """A carry that :meth:`Rollout.run` updates after every step, and may stop the run early."""

    init: Any  # the carry before the first step
    update: Callable[[Any, RolloutState, RolloutState], Any]  # (carry, state before, state after) -> carry
    done: Callable[[Any], jax.Array] | None = None  # carry -> bool: stop at the end of the chunk once true


# --- afferent channels ----------------------------------------------------------------------------------

#: The afferent delay line's channels (spec §3), each a named signal: (name, size, delay, initial value);
#: the delay is a muscle's level delay ("muscle"), the trunk's or the targets' t_ss + t_s, or t_ss, t_m, t_s.
#: Delays: muscle signals by their muscle's level (hip t_s, knee t_m, ankle t_l); the stance flag t_m; the
#: leg load t_s; the trunk signals and the body-frame targets fed to the spinal modules t_ss + t_s; the
#: selector's targets t_ss and its leg angles t_m (docs/ARCHITECTURE.md, "Delays": a known deviation from
#: spec §5.2, which delays the hip part of the leg angles by t_s).
AFFERENT_CHANNELS: tuple[tuple[str, int, str, float], ...] = (
    ("lce", 22, "muscle", 1.0),
    ("vce", 22, "muscle", 0.0),
    ("F", 22, "muscle", 0.0),
    ("stance", 2, "t_m", 0.0),
    ("load", 2, "t_s", 0.0),
    ("theta", 2, "trunk", 0.0),
    ("dtheta", 2, "trunk", 0.0),
    ("theta_f", 2, "trunk", 0.0),
    ("dtheta_f", 2, "trunk", 0.0),
    ("alpha_tgt_s", 2, "target", math.radians(70)),
    ("alpha_tgt_f", 2, "target", math.radians(90)),
    ("sel_tgt_s", 2, "t_ss", math.radians(70)),
    ("sel_tgt_f", 2, "t_ss", math.radians(90)),
    ("sel_alpha_s", 2, "t_m", math.radians(90)),
    ("sel_alpha_f", 2, "t_m", math.radians(90)),
)


def _aff_layout(dt: float) -> tuple[tuple[int, ...], np.ndarray, dict[str, slice]]:
    """Per-channel delays (steps), initial values and each named signal's slice of the afferent delay line."""
    steps = {
        "muscle": np.tile(np.asarray(dl.muscle_delay_steps(dt)), 2),  # 22, L then R
        "trunk": dl.steps_for(dl.T_TRUNK, dt, "t_ss + t_s"),
        "target": dl.steps_for(dl.T_TARGET, dt, "t_ss + t_s"),
        "t_ss": dl.steps_for(dl.T_SS, dt, "t_ss"),
        "t_m": dl.steps_for(dl.T_M, dt, "t_m"),
        "t_s": dl.steps_for(dl.T_S, dt, "t_s"),
    }
    delays, inits, slices, k = [], [], {}, 0
    for name, n, d, v in AFFERENT_CHANNELS:
        delays.extend(np.broadcast_to(np.asarray(steps[d]), (n,)).tolist())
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


MATMUL_PRECISION = "highest"  # float32 dots at full precision on every device (see _full_float32)


def _full_float32(fn: Callable) -> Callable:
    """``fn`` traced under ``jax.default_matmul_precision(MATMUL_PRECISION)``: every dot of the step, MJX's
    included, is computed in float32. With JAX's default precision a recent GPU may compute float32 dots in
    TF32 (inputs rounded to a 10-bit mantissa, relative error up to 2⁻¹¹); a CPU computes them in float32
    either way."""

    @functools.wraps(fn)
    def wrapped(*args: Any, **kwargs: Any) -> Any:
        with jax.default_matmul_precision(MATMUL_PRECISION):
            return fn(*args, **kwargs)

    return wrapped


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
        self._batch_fns: dict[tuple[float, ...], Callable[[jax.Array], Summary]] = {}  # make_batch_fn's, by offsets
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
    @_full_float32
    def init(self, raw: jax.Array, qpos0: jax.Array | None = None, qvel0: jax.Array | None = None) -> RolloutState:
        """Initial state of one world for raw parameters ``raw`` (82,) or (2, 82)."""
        ctrl = prm.to_control(raw)
        m = self.body.mjx_model
        d = mjx.make_data(m)
        d = d.replace(qpos=self.qpos0 if qpos0 is None else qpos0, qvel=self.qvel0 if qvel0 is None else qvel0)
        d = dyn.forward(m, d, self.body.settings.mass_factor) if self.paper else mjx.forward(m, d)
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
    @_full_float32
    def step(
        self,
        st: RolloutState,
        ctrl: prm.Control,
        scn: scn_mod.Scenario | None = None,
        offset: sp.Afferent | None = None,
    ) -> tuple[RolloutState, StepRecord]:
        """Advance one world by one control step (spec §4.8); returns the new state and the step's record.

        Phases: sense → supraspinal targets → afferent delays → swing-leg selection → spinal → efferent
        delays → muscles → physics → metrics and fall checks. ``scn`` sets gravity, the heightfield, a
        pelvis push and an epidural pulse for this world (the default scenario if None); ``offset`` is an
        extra afferent offset applied at every step.
        """
        scn = self.scenario() if scn is None else scn
        time_now = st.t.astype(jnp.float32) * self.dt
        model = self._world_model(st.data, scn)
        offset = self._epidural(scn, time_now, offset)
        s, load_f = self._sense(st)
        targets = self._supraspinal(ctrl, s)
        aff_line, delayed = self._delay_afferents(st, s, load_f, targets)
        aff = self._afferent(delayed)
        spinal, out = sp.spinal_step(ctrl, aff, st.spinal, m4_wiring=self.cfg.m4_wiring, offset=offset)
        eff_line, stim_d = self._delay_efferents(st, out)
        mstate, mout = mus.step(
            st.muscle, stim_d, s.phi, s.dphi, self.dt, self.cfg.muscle_substeps, self.cfg.muscle_unroll
        )
        d, ground = self._physics(model, self._apply_forces(st.data, scn, time_now, s, mout), st.ground, scn, s)
        mus_sig = jnp.stack([mout.lce_norm, mout.vce_norm, mout.F_norm])
        power = jnp.sum(self.metabolic(mout, stim_d))
        power = jnp.where(jnp.isfinite(power), power, 0.0)
        met = self._metrics(st.metrics, s, power, st.t)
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
        return self._freeze_fallen(st, new, scn, s), StepRecord(sensors=s, muscles=mout, spinal=out, stim=stim_d)

    def _world_model(self, data: mjx.Data, scn: scn_mod.Scenario) -> mjx.Model:
        """The MJX model of this world's step: its gravity, and (MuJoCo contact) the terrain boxes under the
        feet and the obstacle boxes of its scenario."""
        body = self.body
        model = body.mjx_model
        model = model.replace(opt=model.opt.replace(gravity=scn.gravity))
        gpos, gsize = model.geom_pos, model.geom_size
        if self.point_contact:  # one box per foot sphere, its top at the ground under it (terrain.point_boxes)
            xy = data.geom_xpos[jnp.asarray(body.contact_geoms)][..., :2]  # (2, 4, 2)
            ids = jnp.asarray(body.tile_ids).reshape(-1)
            gpos = gpos.at[ids].set(tr.point_boxes(scn.tile_x, scn.tile_h, xy).reshape(-1, 3))
        elif self.has_tiles:  # the three tiles under and around each foot (terrain.tile_boxes)
            x_feet = data.geom_xpos[jnp.asarray(body.contact_geoms)][..., 0].mean(axis=-1)  # (2,)
            for leg in range(2):
                p, z = tr.tile_boxes(scn.tile_x, scn.tile_h, x_feet[leg])
                ids = jnp.asarray(body.tile_ids[leg])
                gpos, gsize = gpos.at[ids].set(p), gsize.at[ids].set(z)
        if self.n_obstacles:
            ids = jnp.asarray(body.obstacle_ids)
            gpos, gsize = gpos.at[ids].set(scn.obs_pos), gsize.at[ids].set(scn.obs_size)
        if (self.has_tiles or self.n_obstacles) and not self.paper:
            model = model.replace(geom_pos=gpos, geom_size=gsize)
        return model

    def _epidural(self, scn: scn_mod.Scenario, time_now: jax.Array, offset: sp.Afferent | None) -> sp.Afferent:
        """The afferent offset of this step: the scenario's epidural pulse while it is on, plus ``offset``."""
        stim_on = (time_now >= scn.stim_t0) & (time_now < scn.stim_t1)
        pulse = jax.tree.map(lambda a: jnp.where(stim_on, a, jnp.zeros_like(a)), scn.stim)
        return pulse if offset is None else jax.tree.map(jnp.add, offset, pulse)

    def _sense(self, st: RolloutState) -> tuple[Sensors, jax.Array]:
        """Sensors of the current state (spec §1.4) and the filtered leg load."""
        s = read_sensors(self.body, st.data, self.cfg.hip_load, st.ground)
        return s, filter_load(st.load_f, s.load, self.dt)

    def _supraspinal(self, ctrl: prm.Control, s: Sensors) -> dict[str, jax.Array]:
        """Body-frame foot-placement targets (spec §5.1) and the leg angles the swing-leg selector compares
        them with (spec §5.2), each (2,), undelayed."""
        alpha_s, alpha_f = ss.leg_angles(s.phi)
        tgt_s, tgt_f = ss.targets(
            ctrl, ss.FootState(ds=s.ds, vs=s.vs, df=s.df, vf=s.vf, theta=s.theta, theta_f=s.theta_f)
        )
        return {"tgt_s": tgt_s, "tgt_f": tgt_f, "alpha_s": alpha_s, "alpha_f": alpha_f}

    def _delay_afferents(
        self, st: RolloutState, s: Sensors, load_f: jax.Array, sup: dict[str, jax.Array]
    ) -> tuple[dl.DelayLine, dict[str, jax.Array]]:
        """Push this step's afferent signals into the afferent delay line; returns the line and every
        channel of :data:`AFFERENT_CHANNELS` as it arrives now (spec §3)."""
        two = jnp.ones(2)
        signals = {
            "lce": st.mus_sig[0].reshape(22),
            "vce": st.mus_sig[1].reshape(22),
            "F": st.mus_sig[2].reshape(22),
            "stance": s.contact,
            "load": load_f,
            "theta": s.theta * two,
            "dtheta": s.dtheta * two,
            "theta_f": s.theta_f,
            "dtheta_f": s.dtheta_f,
            "alpha_tgt_s": sup["tgt_s"],
            "alpha_tgt_f": sup["tgt_f"],
            "sel_tgt_s": sup["tgt_s"],
            "sel_tgt_f": sup["tgt_f"],
            "sel_alpha_s": sup["alpha_s"],
            "sel_alpha_f": sup["alpha_f"],
        }
        x = jnp.concatenate([signals[name] for name in self.sl]).astype(jnp.float32)
        line, y = dl.delay_step(st.aff, x)
        return line, {name: y[sl] for name, sl in self.sl.items()}

    def _afferent(self, y: dict[str, jax.Array]) -> sp.Afferent:
        """The spinal layer's input from the delayed channels, with the swing-leg selection (spec §5.2)."""
        select = ss.select_swing_leg(y["sel_tgt_s"], y["sel_tgt_f"], y["sel_alpha_s"], y["sel_alpha_f"])
        return sp.Afferent(
            lce=y["lce"].reshape(2, 11),
            vce=y["vce"].reshape(2, 11),
            F=y["F"].reshape(2, 11),
            stance=y["stance"],
            load=y["load"],
            theta=y["theta"],
            dtheta=y["dtheta"],
            theta_f=y["theta_f"],
            dtheta_f=y["dtheta_f"],
            alpha_tgt_s=y["alpha_tgt_s"],
            alpha_tgt_f=y["alpha_tgt_f"],
            select=select,
        )

    def _delay_efferents(self, st: RolloutState, out: sp.SpinalOut) -> tuple[dl.DelayLine, jax.Array]:
        """Push the net stimulation into the efferent delay line (spec §3); returns it and the delivered
        (2, 11) stimulation. The sagittal body's HAB/HAD get the minimum stimulation."""
        stim_now = out.stim.at[:, :2].set(0.01) if self.body.planar else out.stim
        line, stim_d = dl.delay_step(st.eff, stim_now.reshape(22))
        return line, stim_d.reshape(2, 11)

    def _apply_forces(
        self, data: mjx.Data, scn: scn_mod.Scenario, time_now: jax.Array, s: Sensors, mout: mus.MuscleOut
    ) -> mjx.Data:
        """``data`` with the muscles' joint torques (plus the soft joint limits with MuJoCo contact) and the
        scenario's pelvis push applied."""
        body = self.body
        # the paper ground integrates the soft joint limits implicitly with the contact forces (_physics)
        tau = mout.torque if self.paper else mout.torque + soft_limit_torque(s.phi, s.dphi)
        push_on = (time_now >= scn.push_t0) & (time_now < scn.push_t1)
        # the push acts at the pelvis (trunk frame origin, hip height); MuJoCo applies xfrc at the body CoM,
        # so add the moment (pelvis − CoM) × F
        f_push = jnp.where(push_on, scn.push_force, 0.0)
        lever = data.xpos[body.trunk_id] - data.xipos[body.trunk_id]
        xfrc = (
            jnp.zeros_like(data.xfrc_applied).at[body.trunk_id].set(jnp.concatenate([f_push, jnp.cross(lever, f_push)]))
        )
        return data.replace(qfrc_applied=generalized_force(body, tau), xfrc_applied=xfrc)

    def _freeze_fallen(self, st: RolloutState, new: RolloutState, scn: scn_mod.Scenario, s: Sensors) -> RolloutState:
        """Fall and divergence checks on the new state (spec §7.1); a fallen or diverged world keeps its
        last good state (it never poisons anything) and stops accumulating."""
        cfg, d, mstate = self.cfg, new.data, new.muscle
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
        met = new.metrics.replace(
            alive=alive_next,
            diverged=st.metrics.diverged | (st.metrics.alive & ~ok),
            fall_step=jnp.where(st.metrics.alive & ~alive_next, st.t, st.metrics.fall_step),
        )
        new = new.replace(metrics=met)
        frozen = jax.tree.map(lambda a, b: jnp.where(alive_next, a, b), new, st)
        return frozen.replace(metrics=jax.tree.map(lambda a, b: jnp.where(st.metrics.alive, a, b), met, st.metrics))

    def _physics(
        self, model: mjx.Model, d: mjx.Data, ground: gr.GroundState, scn: scn_mod.Scenario, s: Sensors
    ) -> tuple[mjx.Data, gr.GroundState]:
        """Advance the body by one step: ``mjx.step`` (MuJoCo contact), or for the paper ground
        ``dynamics.forward`` (no collision, no solver) → ground forces and soft joint limits, implicit in
        velocity (reflexjax.ground) → ``mjx.euler``."""
        if not self.paper:
            return mjx.step(model, d), ground
        body = self.body
        factor = body.settings.mass_factor
        d = dyn.forward(model, d, factor)
        terrain = (scn.tile_x, scn.tile_h, scn.obs_pos, scn.obs_size)
        limits = soft_limit_terms(body, s.phi, s.dphi, self.dt)
        qacc, ground, wrench = gr.contact_step(
            body.settings.ground, body.points, model, d, ground, terrain, limits, mass_factor=factor
        )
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
    def make_world_fn(self, devices: int = 1) -> Callable[..., Summary]:
        """``(raw (N, 82|2×82), scn (N,), live (N,) bool = all) -> Summary (N,)``: one jitted call for N
        independent worlds.

        Every world has its own parameters and scenario; the call runs in chunks of ``cfg.chunk`` s and
        stops early once every world has fallen. A world with ``live`` false starts fallen: it never runs
        (padding that keeps a batch's shape, and so its compiled program, when the real worlds change).
        With ``devices`` > 1 the world axis is sharded over a 1-D mesh of the first ``devices`` JAX devices
        (``jax.shard_map``; N is padded to a multiple with fallen copies of world 0, which are dropped
        again); each device stops early on its own worlds.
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
        sharded = jax.shard_map(local, mesh=mesh, in_specs=(spec, spec, spec), out_specs=spec, check_vma=False)

        def run(raw: jax.Array, scn: scn_mod.Scenario, live: jax.Array | None = None) -> Summary:
            n = raw.shape[0]
            live = jnp.ones((n,), bool) if live is None else live
            raw, scn = _pad((raw, scn), devices)
            live = jnp.concatenate([live, jnp.zeros(((-n) % devices,), bool)])
            out = sharded(raw, scn, live)
            return jax.tree.map(lambda a: a[:n], out)

        return jax.jit(run)

    # -- the world runner ------------------------------------------------------------------------------
    def run(
        self,
        st: RolloutState,
        ctrl: prm.Control,
        scn: scn_mod.Scenario,
        n: int,
        *,
        record: Callable[[RolloutState, StepRecord], Any] | None = None,
        every: int = 1,
        schedule: int = 0,
        chunk: int = 0,
        watch: Watch | None = None,
    ) -> Run:
        """Advance worlds by ``n`` control steps (:meth:`step`); trace inside ``jit``.

        ``st`` is one world, or N worlds with a leading axis (then ``ctrl`` and ``scn`` have it too and the
        step is ``vmap``-ed). Options:

        * ``record(state_after, record) -> row``: one row per ``every`` steps, of the last step of each
          group; the rows have a leading axis ``n // every`` (after the world axis), and ``n`` must be a
          multiple of ``every``.
        * ``schedule`` > 0: ``ctrl`` is a schedule of K sets (leading axis K after the world axis); a step
          before control step ``schedule`` uses set 0, a later one set ``n_td − n_td(schedule)`` (touch-downs
          since the switch step, clipped to K − 1; :func:`scheduled_control`, spec §8, docs/unsteady.md).
          A run with a schedule must start at or before step ``schedule``.
        * ``chunk`` > 0: the steps run in ``while_loop`` chunks of ``chunk`` steps (then the remainder) that
          stop early once every world has fallen, or once ``watch.done`` holds. No ``record`` then. With
          ``cfg.skip_block`` > 0 and N worlds but no ``watch``, a chunk in which most blocks of about
          ``skip_block`` worlds have fallen runs the blocks with a living world only, and a batch of many
          blocks runs in groups (:func:`_skipping_fallen`, :func:`_n_blocks`).
        * ``watch``: a carry updated after every step (:class:`Watch`; its functions see the states as ``st``
          is, with the world axis if batched), returned in :attr:`Run.watch`.
        """
        if record is not None and (chunk or n % every):
            raise ValueError("run: record needs chunk = 0 and n a multiple of every")
        batched = jnp.ndim(st.t) == 1

        def one(s: RolloutState, c: prm.Control, e: scn_mod.Scenario, td0: jax.Array):
            if schedule:  # the touch-down count at the switch step, then one more set per touch-down
                td0 = jnp.where(s.t == schedule, s.metrics.n_td, td0)
                c = scheduled_control(c, jnp.where(s.t < schedule, 0, s.metrics.n_td - td0))
            new, rec = self.step(s, c, e)
            return new, rec, td0

        stepper = jax.vmap(one) if batched else one
        td0 = jnp.zeros(jnp.shape(st.t), jnp.int32)

        def advance(carry, _, ctrl=ctrl, scn=scn):
            s, td, w = carry
            new, rec, td = stepper(s, ctrl, scn, td)
            w = None if watch is None else watch.update(w, s, new)
            return (new, td, w), rec

        def steps(carry, length: int, ctrl=ctrl, scn=scn):
            step = lambda c, x: (advance(c, x, ctrl, scn)[0], None)
            unroll = max(1, min(self.cfg.step_unroll, length))
            return jax.lax.scan(step, carry, None, length=length, unroll=unroll)[0]  # time loop

        blocks, groups = (1, 1)
        if batched and chunk and watch is None:
            blocks, groups = _n_blocks(int(st.t.shape[0]), self.cfg.skip_block)
        n_worlds = int(st.t.shape[0]) if batched else 1
        if blocks > 1:
            steps = _skipping_fallen(steps, ctrl, scn, blocks, groups)
            st, td0 = _pad_dead(st, blocks), _pad(td0, blocks)
        carry = (st, td0, None if watch is None else watch.init)
        rows = None
        if record is not None:

            def group(carry, _):
                if every > 1:
                    carry = steps(carry, every - 1)
                carry, rec = advance(carry, None)
                return carry, (jax.vmap(record) if batched else record)(carry[0], rec)

            carry, rows = jax.lax.scan(group, carry, None, length=n // every)  # record loop: a row per `every`
            if batched:
                rows = jax.tree.map(lambda a: jnp.swapaxes(a, 0, 1), rows)
        elif chunk:
            size = max(1, min(n, chunk))
            n_full, rem = divmod(n, size)

            def going(c) -> jax.Array:
                on = jnp.any(c[0].metrics.alive)
                return on if watch is None or watch.done is None else on & ~watch.done(c[2])

            def body(cc):
                c, k = cc
                return steps(c, size), k + 1

            carry = jax.lax.while_loop(  # the chunks, stopping early
                lambda cc: (cc[1] < n_full) & going(cc[0]), body, (carry, jnp.array(0, jnp.int32))
            )[0]
            if rem:
                carry = jax.lax.cond(jnp.any(carry[0].metrics.alive), lambda c: steps(c, rem), lambda c: c, carry)
        else:
            carry = steps(carry, n)
        if blocks > 1:  # drop the padding worlds
            carry = jax.tree.map(lambda a: a[:n_worlds], carry)
        return Run(state=carry[0], rows=rows, watch=carry[2])

    @property
    def switch_steps(self) -> int:
        """Control steps before a schedule may switch (0 = no schedule)."""
        return int(round(self.cfg.switch_time / self.dt)) if self.cfg.switch_time > 0 else 0

    def _local_world_fn(self) -> Callable[..., Summary]:
        n_sw = self.switch_steps

        def start(st: RolloutState, live: jax.Array | None) -> RolloutState:
            if live is None:
                return st
            return st.replace(metrics=st.metrics.replace(alive=st.metrics.alive & live))

        def run(raw: jax.Array, scn: scn_mod.Scenario, live: jax.Array | None = None) -> Summary:
            n = raw.shape[0]
            qvel0 = jnp.broadcast_to(self.qvel0, (n, self.qvel0.shape[0]))
            qvel0 = qvel0.at[:, 0].add(scn.v0_offset)
            qpos0 = jnp.broadcast_to(self.qpos0, (n, self.qpos0.shape[0]))
            if not n_sw:
                ctrls = jax.vmap(prm.to_control)(raw)
                st = start(jax.vmap(self.init)(raw, qpos0, qvel0), live)
                st = self.run(st, ctrls, scn, self.n_steps, chunk=self.chunk_steps).state
                return jax.vmap(self.summarize)(st.metrics, st.t)
            if raw.ndim != 3:
                raise ValueError(f"a schedule rollout needs raw (N, K, 82), got {raw.shape}")
            # spec §8 unsteady behaviours: set 0 until switch_time, then one more set per touch-down; the
            # early-stop chunks restart at the switch
            seq = jax.vmap(jax.vmap(prm.to_control))(raw)
            st = start(jax.vmap(self.init)(raw[:, 0], qpos0, qvel0), live)
            st = self.run(st, seq, scn, n_sw, schedule=n_sw, chunk=self.chunk_steps).state
            st = self.run(st, seq, scn, self.n_steps - n_sw, schedule=n_sw, chunk=self.chunk_steps).state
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
        the initial-speed offsets); worlds are ordered individual-major (b·S + s). Without ``scenarios`` the
        function is made once per offsets and kept, so its compiles are shared by every caller.
        """
        if scenarios is None:
            key = tuple(float(v) for v in speed_offsets)
            if key not in self._batch_fns:
                self._batch_fns[key] = self.make_batch_fn(speed_offsets, self.default_scenarios(speed_offsets))
            return self._batch_fns[key]
        scns = scenarios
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

        def row(s: RolloutState, rec: StepRecord) -> Trace:
            sens = rec.sensors
            return Trace(
                t=s.t.astype(jnp.float32) * self.dt,
                phi=sens.phi,
                torque=rec.muscles.torque,
                grf=sens.grf,
                contact=sens.contact,
                A=rec.muscles.A,
                stim=rec.stim,
                contrib=rec.spinal.contrib,
                prestim=rec.spinal.prestim,
                trunk=jnp.stack([sens.theta, sens.theta_roll, sens.yaw]),
                com=sens.body_com,
                qpos=s.data.qpos,
            )

        def run(raw: jax.Array):
            ctrl = jax.vmap(prm.to_control)(raw) if n_sw else prm.to_control(raw)
            st = self.init(raw[0] if n_sw else raw)
            out = self.run(st, ctrl, scn, n_rec * every, record=row, every=every, schedule=n_sw)
            return self.summarize(out.state.metrics, out.state.t), out.rows

        return jax.jit(run)


# --- skipping fallen worlds (Rollout.run, cfg.skip_block) ---------------------------------------------------


BLOCKED_BELOW = 0.8  # a block of 16 worlds costs ≈ 1.25× their share of a batch of 80 (docs/performance.md)


MAX_GROUP = 8  # blocks per call when all run: at most 8 × 16 = 128 worlds meet one LAPACK custom call


def _n_blocks(n: int, block: int) -> tuple[int, int]:
    """(blocks, groups) for ``n`` worlds: blocks of about ``block`` worlds (at least ``block``, or a little
    fewer where the block count must grow to split evenly), and the groups of at most :data:`MAX_GROUP` blocks
    that run one after another when every block runs. Under jaxlib 0.10 on a CPU a batched LAPACK call of
    a few hundred matrices (MJX factorises M with one) splits its batch over XLA's thread pool and waits
    for the parts, which can deadlock a two-core pool (docs/performance.md: 256 and 384 worlds stopped,
    208 ran for hours)."""
    blocks = max(1, n // block) if block > 0 else 1
    if blocks <= MAX_GROUP:
        return blocks, 1
    while blocks % -(-blocks // MAX_GROUP):
        blocks += 1
    return blocks, -(-blocks // MAX_GROUP)


def _pad(tree: Any, blocks: int) -> Any:
    """Leading axis padded with copies of world 0 to a multiple of ``blocks``."""
    n = int(jax.tree.leaves(tree)[0].shape[0])
    pad = (-n) % blocks
    return tree if not pad else jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[:1], pad, axis=0)]), tree)


def _pad_dead(st: RolloutState, blocks: int) -> RolloutState:
    """:func:`_pad` for states: the padding worlds have fallen, so they never run."""
    n = int(st.t.shape[0])
    st = _pad(st, blocks)
    alive = st.metrics.alive.at[n:].set(False)
    return st.replace(metrics=st.metrics.replace(alive=alive))


def _skipping_fallen(steps: Callable, ctrl: Any, scn: Any, blocks: int, groups: int = 1) -> Callable:
    """``steps(carry, length)`` for N batched worlds that skips fallen ones: when fewer than
    :data:`BLOCKED_BELOW` of the ``blocks`` equal blocks would hold a living world, it orders the worlds
    alive first and runs the blocks one after another (``lax.map``), skipping every block whose worlds
    have all fallen; otherwise it runs all N at once (in ``groups`` equal groups one after another). A
    fallen world's step returns its state unchanged (:meth:`Rollout._freeze_fallen`), so skipping it
    changes nothing; on a CPU, where a step's cost grows with the worlds it advances, it saves their time
    (docs/performance.md)."""
    ctrl, scn = _pad(ctrl, blocks), _pad(scn, blocks)

    def by_blocks(carry, length: int):
        st, td, _ = carry
        n = int(st.t.shape[0])
        order = jnp.argsort(jnp.where(st.metrics.alive, 0, 1), stable=True)  # alive first
        split = lambda a: a[order].reshape(blocks, n // blocks, *a.shape[1:])

        def block(x):
            s, t, c, e = x
            go = lambda: steps((s, t, None), length, c, e)[:2]
            return jax.lax.cond(jnp.any(s.metrics.alive), go, lambda: (s, t))

        out = jax.lax.map(block, jax.tree.map(split, (st, td, ctrl, scn)))
        back = jnp.argsort(order)
        st, td = jax.tree.map(lambda a: a.reshape(n, *a.shape[2:])[back], out)
        return st, td, None

    def run(carry, length: int):
        st = carry[0]
        size = int(st.t.shape[0]) // blocks
        live_blocks = (jnp.sum(st.metrics.alive) + size - 1) // size
        few = live_blocks < BLOCKED_BELOW * blocks
        return jax.lax.cond(few, lambda c: by_blocks(c, length), lambda c: all_of(c, length), carry)

    def all_of(carry, length: int):
        if groups == 1:
            return steps(carry, length, ctrl, scn)
        st, td, _ = carry
        n = int(st.t.shape[0])
        split = lambda a: a.reshape(groups, n // groups, *a.shape[1:])
        out = jax.lax.map(
            lambda x: steps((x[0], x[1], None), length, x[2], x[3])[:2], jax.tree.map(split, (st, td, ctrl, scn))
        )
        st, td = jax.tree.map(lambda a: a.reshape(n, *a.shape[2:]), out)
        return st, td, None

    return run
