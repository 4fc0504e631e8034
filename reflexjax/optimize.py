"""CMA-ES (evosax) over the 82 raw control multipliers, one jitted call per generation (spec §7.3).

A generation is ``ask → clip to bounds → one batched rollout of the whole population → eqn (1) →
tell``, compiled once. The host loop only logs, checkpoints (orbax) and handles IPOP/BIPOP restarts.
Keys are derived as ``fold_in(seed_key, restart, generation)``, so a resumed run reproduces exactly
the generations an uninterrupted run would have produced.

With ``[optimizer] free`` CMA-ES searches only the named coordinates (of every set: both legs, every
transition step); :meth:`Optimizer.expand` puts a search vector back into the start vector, so that
everything a run stores or writes (host.json, best_params.json, the final candidates) is a whole parameter
vector.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import signal
import sys
import threading
import time
import weakref
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from evosax.algorithms import CMA_ES, Open_ES, Sep_CMA_ES

from reflexjax import checkpoint as ckpt
from reflexjax import params as prm
from reflexjax import runfolder as rf
from reflexjax import scenario as scn_mod
from reflexjax.checkpoint import CKPT_DIR, DamagedCheckpoint, RunState
from reflexjax.config import Config, OptCfg, init_params_path, schedule_paths
from reflexjax.cost import C0, cost_for
from reflexjax.errors import UserError
from reflexjax.evaluate import (
    build_rollout,
    device_name,
    evaluate_raw,
    evaluation_summary,
    nan_safe,
    software_versions,
)
from reflexjax.rollout import Rollout, Summary

LOG_NAME = "log.jsonl"


def initial_raw(cfg: Config) -> np.ndarray:
    """The start point of the search: (82,), or (164,) = left then right for ``controller.asymmetric``, or
    (steps·82,) = one set per transition step of a [schedule] (each starting from ``init_params``)."""
    p = init_params_path(cfg)
    raw = prm.default_raw() if p is None else prm.load_json(p)
    if cfg.schedule.active:
        if raw.ndim == 2:
            raise UserError(f"{p}: a [schedule] transition set must be one symmetric set of 82")
        return np.tile(raw, cfg.schedule.steps)
    if cfg.controller.asymmetric:
        return np.broadcast_to(raw, (2, prm.N_PARAMS)).reshape(-1).copy()
    if raw.ndim == 2:
        raise UserError(
            f"{p}: separate left/right sets cannot seed a symmetric optimisation (set [controller] asymmetric = true)"
        )
    return raw


def as_raw(x: np.ndarray | jax.Array, asymmetric: bool):
    """A search vector (82,) or (164,) (or a batch of them) as parameters (…, 82) or (…, 2, 82)."""
    if asymmetric:
        return x.reshape(*x.shape[:-1], 2, prm.N_PARAMS)
    return x


def free_names(free: tuple[str, ...] | list[str]) -> list[str]:
    """The parameter names ``[optimizer] free`` makes searchable, in code order; ``[]`` when all 82 are."""
    idx = prm.free_indices(tuple(free))
    return [] if len(idx) in (0, prm.N_PARAMS) else [prm.NAMES[i] for i in idx]


def free_coords(cfg: Config, dimensions: int) -> np.ndarray | None:
    """The coordinates of a whole search vector of ``dimensions`` = sets · 82 that CMA-ES searches under
    ``[optimizer] free`` (the free parameters of every set, set after set), or None when all are searched."""
    names = free_names(cfg.optimizer.free)
    if not names:
        return None
    idx = np.array([prm.INDEX[n] for n in names])
    return np.concatenate([s * prm.N_PARAMS + idx for s in range(dimensions // prm.N_PARAMS)])


def sigma_scales(cfg: Config, dimensions: int) -> np.ndarray | None:
    """The σ multipliers (d,) of the searched coordinates of a whole vector of ``dimensions`` = sets · 82 under
    ``[optimizer] sigma_scale`` (1 for a parameter it does not name), or None when it names none.

    CMA-ES then searches z with raw = x0 + s ⊙ (z − x0) (x0 the start, s these factors), so its initial
    distribution is N(x0, σ0² diag(s²)) in the raw parameters (pycma's ``CMA_stds``): a diagonal scaling of the
    search space that CMA-ES's covariance adaptation would otherwise have to learn."""
    if not cfg.optimizer.sigma_scale:
        return None
    per = np.ones(prm.N_PARAMS)
    for name, factor in cfg.optimizer.sigma_scale:
        per[list(prm.free_indices((name,)))] = factor
    whole = np.tile(per, dimensions // prm.N_PARAMS)
    idx = free_coords(cfg, dimensions)
    return whole if idx is None else whole[idx]


def make_strategy(cfg: Config, population: int, x0: jax.Array):
    o = cfg.optimizer
    if o.strategy == "cma_es":
        s = CMA_ES(population, x0)
        p = s.default_params.replace(std_init=o.sigma0)
    elif o.strategy == "sep_cma_es":
        s = Sep_CMA_ES(population, x0)
        p = s.default_params.replace(std_init=o.sigma0)
    else:
        pop = population + (population % 2)
        s = Open_ES(pop, x0, optimizer=optax.adam(o.learning_rate), std_schedule=optax.constant_schedule(o.sigma0))
        p = s.default_params
    return s, p


@dataclasses.dataclass
class GenStats:
    generation: int
    best: float
    median: float
    sigma: float
    fallen: int
    steady: int
    best_speed: float
    best_cot: float | None
    wall_s: float
    steps_per_s: float
    restart: int
    population: int
    device: str = ""


def output_dir(out: Path) -> Path:
    """``out`` for the first JAX process; ``out/process_K`` for the others of a multi-host run, so that
    no two processes write the same file (every process computes the same replicated CMA-ES state)."""
    k = jax.process_index()
    return Path(out) if k == 0 else Path(out) / f"process_{k}"


class Optimizer:
    """One optimisation run (CMA-ES by default) with checkpoints and a JSONL log."""

    def __init__(self, cfg: Config, out_dir: Path, rollout: Rollout | None = None, world=None):
        """``rollout``/``world`` may be shared between runs (a sweep); the final selection then builds the
        run's own rollout so that it matches ``reflexjax evaluate``."""
        self.cfg = cfg
        self.out = output_dir(Path(out_dir))
        self.shared = rollout is not None and world is not None
        self.rollout = rollout or build_rollout(cfg)
        self.world = world or self.rollout.make_world_fn(cfg.run.devices)
        self.n_scen = cfg.evaluation.scenarios
        self.scns = scn_mod.for_config(
            cfg.terrain, cfg.evaluation.speed_offsets(), self.rollout.n_tiles, self.rollout.n_obstacles
        )
        self.asym = cfg.controller.asymmetric
        self.sched = cfg.schedule if cfg.schedule.active else None
        if self.sched is not None:
            if not self.sched.before:
                raise UserError(
                    f"{cfg.source}: [schedule] before: name the parameter file of the gait before the change"
                )
            if self.sched.steps < 1:
                raise UserError(
                    f"{cfg.source}: [schedule] steps = 0 leaves nothing to optimise "
                    "(evaluate the direct switch with `reflexjax evaluate`)"
                )
            before, after = (jnp.asarray(prm.load_json(q), jnp.float32) for q in schedule_paths(cfg))
            if before.ndim != 1 or after.ndim != 1:
                raise UserError(f"{cfg.source}: [schedule] before/after must be symmetric sets of 82")
            self._ends = (before, after)
        #: the whole start vector (D,) = (sets · 82,); ``x0`` is its searched part
        self._start64 = initial_raw(cfg)
        self.start_raw = jnp.asarray(self._start64, jnp.float32)
        self.free = free_coords(cfg, int(self.start_raw.shape[0]))
        self.x0 = self.start_raw if self.free is None else self.start_raw[self.free]
        scale = sigma_scales(cfg, int(self.start_raw.shape[0]))
        #: σ multipliers of the searched coordinates ([optimizer] sigma_scale); None: the raw parameters
        self.scale = None if scale is None else jnp.asarray(scale, jnp.float32)
        self.v_tgt = cfg.evaluation.v_tgt
        self._strats: dict[int, Any] = {}
        self._gen_fns: dict[int, Any] = {}

    # -- the pieces of a generation (a sweep composes them over runs) ---------------------------------
    def strategy(self, population: int):
        if population not in self._strats:
            self._strats[population] = make_strategy(self.cfg, population, self.x0)
        return self._strats[population]

    def ask(self, population: int, state, key):
        """Sample and clip a population (P, d); returns (key for tell, population, state)."""
        strat, sparams = self.strategy(population)
        k_ask, k_tell = jax.random.split(key)
        pop, state = strat.ask(k_ask, state, sparams)
        return k_tell, self.clip(pop), state

    def clip(self, x):
        """Search vectors (…, d) clipped to the bounds of the parameters they hold."""
        full = self.expand(x)
        return self.project(prm.clip_raw(self._split(full)).reshape(full.shape))

    def expand(self, x):
        """Search vectors (…, d) → whole vectors (…, D): the start vector with the free coordinates replaced
        (the identity when all are free and none is scaled), each at x0 + s (z − x0) under ``sigma_scale``."""
        if self.scale is None and self.free is None:
            return x
        x = jnp.asarray(x)
        if self.scale is not None:
            x0 = self.x0.astype(x.dtype)
            x = x0 + self.scale.astype(x.dtype) * (x - x0)
        if self.free is None:
            return x
        full = jnp.broadcast_to(self.start_raw.astype(x.dtype), (*x.shape[:-1], self.start_raw.shape[0]))
        return full.at[..., self.free].set(x)

    def project(self, x):
        """Whole vectors (…, D) → their search vectors (…, d) (the inverse of :meth:`expand`)."""
        v = x if self.free is None else jnp.asarray(x)[..., self.free]
        if self.scale is None:
            return v
        v = jnp.asarray(v)
        x0 = self.x0.astype(v.dtype)
        return x0 + (v - x0) / self.scale.astype(v.dtype)

    def _split(self, x):
        """Whole vectors (…, D) → (…, 82) / (…, 2, 82) / (…, steps, 82)."""
        if self.sched is not None:
            return x.reshape(*x.shape[:-1], self.sched.steps, prm.N_PARAMS)
        return as_raw(x, self.asym)

    def params_of(self, x):
        """Search vectors (…, d) → the parameters a world runs (:meth:`full_params` of :meth:`expand`)."""
        return self.full_params(self.expand(x))

    def full_params(self, x):
        """Whole vectors (…, D) → the parameters a world runs: for a [schedule] the whole sequence
        (…, steps + 2, 82) = before, the transition sets, after."""
        raw = self._split(x)
        if self.sched is None:
            return raw
        before, after = (
            jnp.broadcast_to(jnp.asarray(e, raw.dtype), (*raw.shape[:-2], 1, prm.N_PARAMS)) for e in self._ends
        )
        return jnp.concatenate([before, raw, after], axis=-2)

    def worlds(self, pop: jax.Array):
        """Parameters and scenarios of the P·S worlds of a population, individual-major."""
        raw = jnp.repeat(self.params_of(pop), self.n_scen, axis=0)
        return raw, scn_mod.tile(self.scns, pop.shape[0])

    def cost(self, summ: Summary) -> jax.Array:
        """The configured objective of each world (eqn (1) or a variant, with ``min_distance``)."""
        e = self.cfg.evaluation
        return cost_for(e.cost, summ, self.v_tgt, e.yaw_weight, e.heading_tgt, e.min_distance, e.direction)

    def score(self, summ: Summary):
        """Robust fitness over an individual's S scenarios: the worst cost (``scenario_cost = "worst"``) or
        their mean (``"mean"``); the logged summary is always the worst scenario's.

        With eqn (1) the mean of sets that fall in every scenario is 2 c_0 less their mean fall distance, a
        smoother score than the shortest distance. It does not keep eqn (1)'s branch order across scenarios:
        one fall and S − 1 steady walks (≈ 2 c_0 / S) beat S unsteady crossings (≈ c_0) when S > 2.
        """
        cost = self.cost(summ).reshape(-1, self.n_scen)
        idx = jnp.arange(cost.shape[0]) * self.n_scen + jnp.argmax(cost, axis=1)
        return self.fitness(cost), jax.tree.map(lambda a: a[idx], summ)

    def fitness(self, cost: jax.Array) -> jax.Array:
        """(P, S) scenario costs → (P,) fitness: their max or mean (``scenario_cost``)."""
        return jnp.mean(cost, axis=1) if self.cfg.evaluation.scenario_cost == "mean" else jnp.max(cost, axis=1)

    def tell(self, population: int, key, pop, fit, state):
        strat, sparams = self.strategy(population)
        state, _ = strat.tell(key, pop, fit, state, sparams)
        return state

    # -- the jitted generation ---------------------------------------------------------------------
    def gen_fn(self, population: int):
        if population in self._gen_fns:
            return self._gen_fns[population]
        strat, sparams = self.strategy(population)

        def generation(state, key):
            k_tell, pop, state = self.ask(population, state, key)
            summ = self.world(*self.worlds(pop))
            fit, summ = self.score(summ)
            state = self.tell(population, k_tell, pop, fit, state)
            return state, pop, fit, summ

        fns = (strat, sparams, jax.jit(generation))
        self._gen_fns[population] = fns
        return fns

    def init_state(self, population: int, restart: int, mean: jax.Array):
        strat, sparams = self.strategy(population)
        key = jax.random.fold_in(jax.random.fold_in(jax.random.key(self.cfg.run.seed), restart), 10**6)
        # strong types: evosax's init leaves some scalars weakly typed and tell returns them strong, which
        # would compile the generation function twice (≈ 35 s on the GPU per run start)
        return jax.tree.map(
            lambda x: jnp.array(x, dtype=x.dtype) if isinstance(x, jax.Array) else x, strat.init(key, mean, sparams)
        )

    def key(self, restart: int, generation: int) -> jax.Array:
        return jax.random.fold_in(jax.random.fold_in(jax.random.key(self.cfg.run.seed), restart), generation)

    # -- checkpoints ---------------------------------------------------------------------------------
    def _ckpt_path(self) -> Path:
        return self.out / CKPT_DIR

    def save_checkpoint(self, run: RunState, state) -> None:
        """Write ``checkpoints/gen_G`` atomically and keep the last two (:func:`reflexjax.checkpoint.save`)."""
        ckpt.save(self.out, run, state)

    def _checkpoint_dirs(self) -> list[Path]:
        """Complete checkpoint folders, newest first (whether intact is checked on loading)."""
        return ckpt.folders(self.out)

    def latest_checkpoint(self) -> Path | None:
        return ckpt.latest(self.out)

    def read_host(self, path: Path) -> RunState:
        """The run state of checkpoint ``path``; raises :class:`DamagedCheckpoint` if it is not whole."""
        return ckpt.read_host(path)

    def load_checkpoint(self, path: Path, run: RunState | None = None) -> tuple[RunState, Any]:
        """(run state, strategy state) of checkpoint ``path``; raises :class:`DamagedCheckpoint`."""
        run = self.read_host(path) if run is None else run
        if run.population < 2:
            raise DamagedCheckpoint(f"host.json has population {run.population}")
        return run, ckpt.restore_state(path, self.init_state(run.population, run.restart, self.x0))

    def settings(self) -> dict[str, Any]:
        """What fixes a run's samples: population, seed, strategy and search dimensions (resume checks them)."""
        o = self.cfg.optimizer
        return {
            "population": o.population,
            "seed": self.cfg.run.seed,
            "strategy": o.strategy,
            "dimensions": int(np.size(self.x0)),
            "free": free_names(o.free),
            "sigma_scale": {name: f for name, f in o.sigma_scale},
        }

    def _check_settings(self, run: RunState) -> None:
        """Refuse to resume a run whose population, seed, strategy, dimensions, free parameters or σ scales
        differ from the checkpoint's."""
        old = dict(run.settings or {})
        if not old:  # a checkpoint from before settings were recorded: the run's config.json
            try:
                rec = json.loads((self.out / "config.json").read_text())
                old = {
                    "population": rec["optimizer"]["population"],
                    "seed": rec["run"]["seed"],
                    "strategy": rec["optimizer"]["strategy"],
                }
            except (OSError, ValueError, KeyError, TypeError):
                old = {}
            old["dimensions"] = len(run.best_params)
        old.setdefault("free", [])  # recorded before [optimizer] free existed: all 82 were searched
        old.setdefault("sigma_scale", {})  # or before sigma_scale: one σ0 for all
        new = self.settings()
        diff = [f"{k} {old[k]!r} -> {new[k]!r}" for k in new if k in old and old[k] != new[k]]
        if diff:
            raise UserError(
                f"{self.out}: cannot resume with changed {', '.join(diff)} (the checkpoint holds "
                "the old run); restore the setting, or start a new run with another --out or "
                "--overwrite"
            )

    def _resume_point(self):
        """(run state, strategy state) of the newest intact checkpoint, or None; damaged newer ones are renamed
        ``gen_G.damaged`` with a one-line warning."""
        for path in self._checkpoint_dirs():
            try:
                run = self.read_host(path)
                self._check_settings(run)
                return self.load_checkpoint(path, run)
            except DamagedCheckpoint as err:
                bad = path.with_name(path.name + ".damaged")
                try:
                    path.rename(bad)
                except OSError:
                    bad = path
                print(
                    f"reflexjax: warning: {path} is damaged ({err}); set aside as {bad.name}, trying the "
                    "previous checkpoint",
                    file=sys.stderr,
                )
        return None

    # -- main loop -------------------------------------------------------------------------------------
    def start(self, resume: bool = False, overwrite: bool = False) -> tuple[RunState, Any]:
        """Fresh (or resumed) run state and strategy state; claims the output folder (lock; no start over an
        existing run unless ``overwrite``, which moves it aside) and writes config.json."""
        o = self.cfg.optimizer
        lk = rf.claim(self.out, resume=resume, overwrite=overwrite)
        if getattr(self, "_lock", None) is None:
            self._lock = lk
        else:
            lk.release()  # one hold per Optimizer
        log_path = self.out / LOG_NAME
        run = RunState(
            generation=0,
            restart=0,
            population=o.population,
            gen_in_restart=0,
            best_cost=float("inf"),
            best_params=tuple(np.asarray(self.start_raw).tolist()),
            wall_s=0.0,
            settings=self.settings(),
        )
        state = None
        if resume:
            loaded = self._resume_point()
            if loaded is not None:
                run, state = loaded
                note = rf.trim_log(log_path, run.generation)
                if note:
                    print(f"reflexjax: warning: {note}", file=sys.stderr)
                run = self._note_changes(run)
                if run.settings is None:
                    run = dataclasses.replace(run, settings=self.settings())
                run = self._recheck_stop(run, state)
            elif rf.started(self.out):
                raise rf.FolderError(
                    f"{self._ckpt_path()}: no intact checkpoint to resume from, but the run has "
                    f"started ({rf.describe(self.out)}); nothing was changed; start over with "
                    "--overwrite (moves it aside)"
                )
            else:
                print(f"no checkpoint in {self._ckpt_path()}; starting fresh", file=sys.stderr)
                resume = False
                rf.trim_log(log_path, 0)
        rf.write_text(self.out / "config.json", json.dumps(self.cfg.to_dict(), indent=2))
        if not resume:
            state = self.init_state(run.population, 0, self.x0)
            self.save_checkpoint(run, state)  # generation 0: a started run always has a checkpoint
        return run, state

    def _note_changes(self, run: RunState) -> RunState:
        """``run`` with the config changes a resume brings recorded (each also one line on stderr)."""
        rec = self.out / "config.json"
        changed = objective_changes(rec, self.cfg.to_dict())
        if changed and np.isfinite(run.best_cost):
            # costs of the old objective do not rank against the new one: forget the best value (keep
            # its parameters as the incumbent), so that the first generation under the new one sets it
            print(
                f"{self.out.name}: objective changed since the checkpoint ({', '.join(changed)}); "
                "best cost so far reset",
                file=sys.stderr,
            )
            run = dataclasses.replace(
                run,
                best_cost=float("inf"),
                best_restart_cost=float("inf"),
                best_history=None,
                objective_changes=(*(run.objective_changes or ()), {"generation": run.generation, "changed": changed}),
            )
        other = setting_changes(rec, self.cfg.to_dict())
        if other:
            print(
                f"{self.out.name}: resumed at generation {run.generation} with changed "
                + ", ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in other.items())
                + " (recorded as config_changes in summary.json)",
                file=sys.stderr,
            )
            change = {"generation": run.generation, "changed": {k: list(v) for k, v in other.items()}}
            run = dataclasses.replace(run, config_changes=(*(run.config_changes or ()), change))
        return run

    def record(self, run: RunState, state, pop, fit, summ, wall: float, total: int) -> tuple[RunState, Any, GenStats]:
        """Log one finished generation, maybe restart, maybe checkpoint; returns (run state, strategy state,
        stats). In a sweep ``wall`` is the whole batched generation's wall time, shared by all its runs.

        The log line of the generation that ends the run names why (``"stop"``, :meth:`stop_reason`)."""
        fit = np.asarray(fit)
        stats = self._stats(run.generation + 1, run.restart, state, pop, fit, summ, wall)
        i = int(np.argmin(fit))
        better = fit[i] < run.best_cost
        devices = run.devices or ()
        full = np.asarray(self.expand(pop))
        run = dataclasses.replace(
            run,
            generation=run.generation + 1,
            gen_in_restart=run.gen_in_restart + 1,
            wall_s=run.wall_s + wall,
            best_cost=float(fit[i]) if better else run.best_cost,
            best_params=tuple(full[i].tolist()) if better else run.best_params,
            top_params=tuple(map(tuple, full[np.argsort(fit)[:3]].tolist())),
            mean=tuple(np.asarray(self.expand(state.mean)).tolist()),
            devices=devices if stats.device in devices else (*devices, stats.device),
        )
        window = self.cfg.optimizer.stop_window
        if window > 0:  # the best cost so far after each of the last stop_window + 1 generations
            run = dataclasses.replace(run, best_history=(*(run.best_history or ()), run.best_cost)[-(window + 1) :])
        run, restarted = self._maybe_restart(run, stats)
        if restarted:
            state = self.init_state(run.population, run.restart, self.project(jnp.asarray(run.best_params)))
        hit = self.cfg.optimizer.stop_at_target and run.target_generation is None and self.at_target(stats)
        if hit:  # the population/generation split study (issue 5): how long to the first target gait
            run = dataclasses.replace(run, target_generation=run.generation, target_wall_s=run.wall_s)
        rule = None if hit else self.rule_met(run, None if restarted else stats.sigma)
        if rule is not None:
            run = dataclasses.replace(run, stop_reason=rule)
        line = dataclasses.asdict(stats)
        reason = self.stop_reason(run, total)
        if reason is not None:
            line["stop"] = reason
        rf.append_line(self.out / LOG_NAME, json.dumps(line))
        if run.generation % self.cfg.optimizer.checkpoint_every == 0 or run.generation == total or reason is not None:
            self.save_checkpoint(run, state)
        return run, state, stats

    def rule_met(self, run: RunState, sigma: float | None) -> str | None:
        """The convergence rule a run meets after its last generation, or None: ``"sigma"`` when the step
        size ``sigma`` (the logged mean σ; None after a restart) is below ``stop_sigma``, ``"stalled"`` when
        the best cost so far is at most ``stop_tol`` lower than ``stop_window`` generations earlier, within
        the current restart. While ``restarts`` has restarts left, neither ends the run: it restarts
        (:meth:`_maybe_restart`)."""
        o = self.cfg.optimizer
        if o.restarts != "none" and run.restart < o.max_restarts:
            return None
        if o.stop_sigma > 0 and sigma is not None and sigma < o.stop_sigma:
            return "sigma"
        if self._stalled(run):
            return "stalled"
        return None

    def _stalled(self, run: RunState) -> bool:
        """The best cost so far has improved by at most ``stop_tol`` over the last ``stop_window`` generations,
        all of them in the current restart."""
        o, hist = self.cfg.optimizer, run.best_history or ()
        if o.stop_window <= 0 or len(hist) <= o.stop_window or hist[-o.stop_window - 1] - hist[-1] > o.stop_tol:
            return False
        return run.restart == 0 or run.gen_in_restart > o.stop_window

    def _recheck_stop(self, run: RunState, state) -> RunState:
        """A resumed run's convergence stop under the current config: a rule met at the checkpoint still
        holds (no more generations), one switched off or loosened since lets the run go on (one line)."""
        if run.stop_reason is None or run.target_generation is not None:
            return run
        fresh = run.restart > 0 and run.gen_in_restart == 0  # a restart's new state: its σ is sigma0
        rule = self.rule_met(run, None if fresh else float(np.mean(np.asarray(state.std))))
        if rule != run.stop_reason:
            print(
                f"{self.out.name}: stopped at generation {run.generation} ({run.stop_reason}); "
                + ("the current config goes on" if rule is None else f"now {rule}"),
                file=sys.stderr,
            )
            run = dataclasses.replace(run, stop_reason=rule)
        return run

    def at_target(self, stats: GenStats) -> bool:
        """The generation's best individual walks steadily (branch (c) of eqn (1) in every scenario) within
        ``target_speed_tol`` (0: ``final_speed_tol``) of v_tgt: the in-batch test of ``optimizer.stop_at_target``."""
        o = self.cfg.optimizer
        tol = o.target_speed_tol or o.final_speed_tol
        return bool(stats.best < C0) and abs(stats.best_speed - self.v_tgt) <= tol

    @staticmethod
    def stop_reason(run: RunState, total: int) -> str | None:
        """Why the run has ended, or None while it goes on: ``"target"`` (``stop_at_target``), ``"sigma"`` or
        ``"stalled"`` (``stop_sigma``, ``stop_window``; :meth:`rule_met`), ``"generations"`` (all run)."""
        if run.target_generation is not None:
            return "target"
        if run.stop_reason is not None:
            return run.stop_reason
        return "generations" if run.generation >= total else None

    @staticmethod
    def done(run: RunState, total: int) -> bool:
        """All generations run, the target reached under ``stop_at_target``, or a convergence rule met."""
        return Optimizer.stop_reason(run, total) is not None

    def run(
        self,
        generations: int | None = None,
        resume: bool = False,
        progress: bool | None = None,
        stop_after: int | None = None,
        finish: bool = True,
        overwrite: bool = False,
        time_limit: float | None = None,
    ) -> dict[str, Any]:
        """Run (or resume) the optimisation; returns the summary dict. ``stop_after`` interrupts after
        that many generations of this call (tests use it to simulate a crash); ``finish=False`` skips the
        final selection (run it later with ``--resume``); ``overwrite`` moves an old run in the folder aside.

        ``time_limit`` (s, from this call's start) stops after the first generation that ends past it, with a
        checkpoint (as the sweep's); continue with ``resume=True``. A run whose last generation ends past the
        limit still makes its final selection. SIGINT / SIGTERM (:class:`StopRequest`) stop after the current
        generation with a checkpoint, or between two candidates of the final selection, which then waits for
        ``--resume``."""
        t_start = time.perf_counter()
        out_of_time = False
        total = generations if generations is not None else self.cfg.optimizer.generations
        check_memory(
            self.rollout,
            self.cfg.optimizer.population * self.n_scen,
            self.cfg.run.devices,
            f"{self.cfg.source}: [optimizer] population {self.cfg.optimizer.population}",
        )
        try:
            with StopRequest() as stop:
                run, state = self.start(resume, overwrite)
                bar = _Progress(total, run.generation, progress)
                done_here = 0
                try:
                    while not self.done(run, total) and stop.signal is None:
                        strat, sparams, gen = self.gen_fn(run.population)
                        t0 = time.perf_counter()
                        state, pop, fit, summ = gen(state, self.key(run.restart, run.gen_in_restart))
                        fit = np.asarray(jax.block_until_ready(fit))
                        wall = time.perf_counter() - t0
                        run, state, stats = self.record(run, state, pop, fit, summ, wall, total)
                        bar.update(stats, run.best_cost, self.stop_reason(run, total))
                        done_here += 1
                        if stop.signal is not None and not self.done(run, total):
                            self.save_checkpoint(run, state)
                            break
                        if stop_after is not None and done_here >= stop_after:
                            break
                        if time_limit is not None and time.perf_counter() - t_start > time_limit:
                            if not self.done(run, total):
                                self.save_checkpoint(run, state)
                                out_of_time = True
                                break
                finally:
                    bar.close()
                if stop.signal is None and self.done(run, total):
                    if not finish:
                        return {
                            "generations": run.generation,
                            "finished": False,
                            "stop_reason": self.stop_reason(run, total),
                        }
                    try:
                        return self.finish(run, state, stop)
                    except Interrupted:
                        pass
        finally:
            self.release()
        if stop.signal is not None:  # checkpointed; a finished run's final selection waits for --resume
            out = {"interrupted_at": run.generation, "signal": stop.signal, "stop_reason": "signal"}
            if self.done(run, total):
                out["final_selection"] = "pending"
            return out
        if out_of_time:  # checkpointed
            return {"interrupted_at": run.generation, "time_limit_s": time_limit, "stop_reason": "time-limit"}
        return {"interrupted_at": run.generation}

    def release(self) -> None:
        """Give up the output folder's lock (taken by :meth:`start`)."""
        lk = getattr(self, "_lock", None)
        self._lock = None
        if lk is not None:
            lk.release()

    def _stats(self, gen_no: int, restart: int, state, pop, fit, summ: Summary, wall) -> GenStats:
        i = int(np.argmin(fit))
        std = np.asarray(state.std)
        steps = float(np.asarray(summ.steps_executed).sum())
        return GenStats(
            generation=gen_no,
            best=float(fit[i]),
            median=float(np.median(fit)),
            sigma=float(np.mean(std)),
            fallen=int(np.asarray(summ.fell).sum()),
            steady=int(np.asarray(summ.steady).sum()),
            best_speed=float(np.asarray(summ.speed)[i]),
            best_cot=nan_safe(float(np.asarray(summ.cost_of_transport)[i])),
            wall_s=wall,
            steps_per_s=steps / max(wall, 1e-9),
            restart=restart,
            population=len(fit),
            device=device_name(),
        )

    def _maybe_restart(self, run: RunState, stats: GenStats) -> tuple[RunState, bool]:
        """IPOP / BIPOP restarts (Hansen 2009) on step-size collapse (σ below 10⁻³ σ0 or ``stop_sigma``) or
        stagnation (30 generations without a new best of this restart, or the ``stop_window`` rule,
        :meth:`_stalled`): (``run`` updated, whether it restarts, i.e. the strategy state starts anew at the
        best parameters)."""
        o = self.cfg.optimizer
        if o.restarts == "none" or run.restart >= o.max_restarts:
            return run, False
        if stats.best < run.best_restart_cost - 1e-6:
            run = dataclasses.replace(run, best_restart_cost=stats.best, stagnant=0)
        else:
            run = dataclasses.replace(run, stagnant=run.stagnant + 1)
        collapsed = stats.sigma < max(1e-3 * o.sigma0, o.stop_sigma)
        if not (collapsed or run.stagnant >= 30 or self._stalled(run)):
            return run, False
        restart = run.restart + 1
        large = o.population * 2**restart
        if o.restarts == "ipop" or restart % 2 == 1:
            population = large
        else:  # BIPOP: interleave small random populations
            rng = np.random.default_rng(self.cfg.run.seed + restart)
            population = max(2, int(o.population * (large / o.population) ** (rng.uniform() ** 2)))
        run = dataclasses.replace(
            run, restart=restart, population=population, gen_in_restart=0, best_restart_cost=float("inf"), stagnant=0
        )
        return run, True

    def select_final(
        self, run: RunState, state=None, stop: StopRequest | None = None
    ) -> tuple[np.ndarray, Summary, str, list[dict[str, Any]]]:
        """:meth:`_select_final` on the device of ``[optimizer] final_device`` (:func:`final_device`)."""
        with final_device(self.cfg.optimizer):
            return self._select_final(run, state, stop)

    def _select_final(
        self, run: RunState, state=None, stop: StopRequest | None = None
    ) -> tuple[np.ndarray, Summary, str, list[dict[str, Any]]]:
        """Re-evaluate candidates one world at a time — exactly as ``reflexjax evaluate`` will — and keep one.

        Candidates: the best so far, the distribution mean, the last generation's best three, and
        ``final_samples`` populations drawn from the final distribution (keys 1000, 1001, ...). The kept one
        is, among the steady candidates whose speed is within ``final_speed_tol`` of v_tgt, the one with the
        lowest eqn-(1) cost; if there is none, the lowest cost overall.

        With ``final_scenarios = "all"`` (and S > 1 scenarios) the ranking uses every scenario instead of the
        first: a candidate is "within tolerance" only if it walks steadily within ``final_speed_tol`` in all
        S, and its cost is the run's own fitness (``scenario_cost``) over one batch of the S worlds. On rough
        ground the first seed alone lets a slow non-faller win (eqn (1) branch (b)). The shipped summary is
        still the kept set's single-world evaluation of scenario 0, the one ``reflexjax evaluate`` repeats.

        A gait on the edge of the six-steady-steps test can pass inside a batch and fail alone (float
        rounding differs with the batch shape and the dynamics are chaotic); selecting by the single-world
        evaluation makes the shipped numbers reproducible by the user's own command.

        With ``final_alone = N`` (> 0, fewer than the candidates) every candidate first runs in one batched
        call with the same ranking key (the screen), and only its best N and the best so far are then run
        alone; the others' rows hold their screen cost alone (``screened_out``).

        The single-world evaluations run on :func:`final_workers` threads side by side (after the best so far,
        whose call compiles); each is the same call whichever thread makes it, so the rows and the choice do
        not depend on the thread count. With ``final_device = "cpu"`` (the default) they run on the host's
        CPU whatever the default device: on a GPU each world costs a whole evaluation's latency, and on the
        CPU the candidates run side by side (a chaotic gait's numbers can still differ between two CPU
        models). A stop request (``stop``) between two candidates raises :class:`Interrupted`.
        """
        o, e = self.cfg.optimizer, self.cfg.evaluation
        rollout = self.final_rollout()
        fn = rollout.make_batch_fn()
        # every candidate a whole vector (D,): host.json holds whole vectors, samples are expanded
        cands = [("best_so_far", run.best_params), ("mean", run.mean)]
        if self.sched is not None:  # the search's start: for init_params = after, the direct switch
            cands.append(("start", np.asarray(self.start_raw)))
        cands += [(f"last_generation_{i}", p) for i, p in enumerate(run.top_params or ())]
        if state is not None and o.final_samples > 0:
            strat, sparams = self.strategy(run.population)
            for k in range(o.final_samples):
                pop, _ = strat.ask(jax.random.key(1000 + k), state, sparams)
                pop = np.asarray(self.expand(self.clip(pop)))
                cands += [(f"sample{k}_{i}", p) for i, p in enumerate(pop)]
        every = o.final_scenarios == "all" and self.n_scen > 1
        if every:  # the run's S scenarios, for the final rollout's tile and obstacle counts
            fn_all = rollout.make_batch_fn(
                scenarios=scn_mod.for_config(self.cfg.terrain, e.speed_offsets(), rollout.n_tiles, rollout.n_obstacles)
            )
        cands = [(n, np.asarray(self.full_params(jnp.asarray(p, jnp.float32)))) for n, p in cands if p is not None]
        screen, keep = None, range(len(cands))
        if 0 < o.final_alone < len(cands):
            screen, order = self._screen(np.stack([raw for _, raw in cands]), fn, fn_all if every else None)
            keep = {*order[: o.final_alone].tolist(), *(i for i, (n, _) in enumerate(cands) if n == "best_so_far")}

        def one(item: tuple[int, tuple[str, np.ndarray]]) -> tuple[dict[str, Any], tuple | None]:
            """Candidate ``item``'s row and ranking entry (None when screened out or stopped)."""
            i, (name, raw) = item
            if stop is not None and stop.signal is not None:
                return {}, None
            with final_device(o):  # a worker thread starts outside the caller's device context
                return evaluated(i, name, raw)

        def evaluated(i: int, name: str, raw: np.ndarray) -> tuple[dict[str, Any], tuple | None]:
            if i not in keep:
                return {"candidate": name, "screen_cost": float(screen[i]), "screened_out": True}, None
            s = evaluate_raw(rollout, raw, fn)
            c = float(self.cost(jax.tree.map(jnp.asarray, s)))
            ok = bool(s.steady) and abs(float(s.speed) - self.v_tgt) <= o.final_speed_tol
            row = {
                "candidate": name,
                "cost": c,
                "steady": bool(s.steady),
                "fell": bool(s.fell),
                "speed_mps": float(s.speed),
                "within_speed_tol": ok,
            }
            key = (not ok, c)
            if every:
                sa = fn_all(jnp.asarray(raw, jnp.float32)[None])
                costs = self.cost(sa)
                fit = float(self.fitness(costs[None])[0])
                steady, speed = np.asarray(sa.steady), np.asarray(sa.speed)
                ok_all = bool(steady.all() and (np.abs(speed - self.v_tgt) <= o.final_speed_tol).all())
                row.update(
                    {
                        "scenario_fitness": fit,
                        "scenario_costs": [float(x) for x in np.asarray(costs)],
                        "scenarios_steady": int(steady.sum()),
                        "scenarios_fell": int(np.asarray(sa.fell).sum()),
                        "scenario_distance_m": [float(d) for d in np.asarray(sa.distance)],
                        "within_speed_tol_all": ok_all,
                    }
                )
                key = (not ok_all, fit)
            if screen is not None:
                row["screen_cost"] = float(screen[i])
            return row, (key, raw, s, name)

        # the best so far first, alone (its call compiles), then the rest side by side: each world is the same
        # single-world call whichever thread runs it, so the rows do not depend on the worker count
        items = list(enumerate(cands))
        done = [one(items[0])]
        workers = final_workers(o)
        if workers > 1 and len(items) > 2:
            with ThreadPoolExecutor(workers) as pool:
                done += list(pool.map(one, items[1:]))
        else:
            done += [one(it) for it in items[1:]]
        if stop is not None and stop.signal is not None:
            raise Interrupted(stop.signal)
        rows = [row for row, _ in done]
        scored = [entry for _, entry in done if entry is not None]
        _, raw, s, name = min(scored, key=lambda t: t[0])
        return raw, s, name, rows

    def _screen(self, raws: np.ndarray, fn, fn_all=None) -> tuple[np.ndarray, np.ndarray]:
        """The final selection's screen: every candidate ``raws`` (C, ...) in one batched call (``fn``, or
        ``fn_all`` over the S scenarios), ranked by the key of :meth:`select_final`. Returns the screen costs
        (C,) and the candidates' indices from best to worst."""
        o = self.cfg.optimizer
        s = (fn if fn_all is None else fn_all)(jnp.asarray(raws, jnp.float32))
        cost = np.asarray(self.cost(s))
        ok = np.asarray(s.steady) & (np.abs(np.asarray(s.speed) - self.v_tgt) <= o.final_speed_tol)
        if fn_all is not None:  # (C·S,) individual-major -> per candidate
            cost = np.asarray(self.fitness(jnp.asarray(cost.reshape(len(raws), self.n_scen))))
            ok = ok.reshape(len(raws), self.n_scen).all(axis=1)
        return cost, np.lexsort((cost, ~ok))  # within tolerance first, then by cost

    def exact_fixed(self, raw: np.ndarray) -> np.ndarray:
        """Parameters to write, (82,) / (2, 82) / (steps + 2, 82), with the fixed coordinates of a ``free``
        subset set back to the start's own (float64) values: the float32 values the worlds ran round from them,
        so the written file differs from the start in the free parameters only."""
        if self.free is None:
            return raw
        out = np.array(raw, dtype=np.float64)
        rows = slice(1, -1) if self.sched is not None else slice(None)  # a schedule's before/after: not searched
        flat = out[rows].reshape(-1)  # the whole vector (D,) of the searched sets
        fixed = np.setdiff1d(np.arange(flat.size), self.free)
        flat[fixed] = self._start64[fixed]
        out[rows] = flat.reshape(out[rows].shape)
        return out

    def final_rollout(self) -> Rollout:
        """The rollout ``reflexjax evaluate`` builds for this config (the run's own, not a sweep's) on the final
        selection's platform (call it inside :func:`final_device`)."""
        backend = final_backend(self.cfg.optimizer)
        if not self.shared and backend == jax.default_backend():
            return self.rollout
        if getattr(self, "_final", None) is None:
            self._final = build_rollout(self.cfg, backend=backend)
        return self._final

    def made_summary(self, run: RunState) -> dict[str, Any] | None:
        """The summary.json of a final selection already made at ``run``'s generation (with its
        best_params.json), else None."""
        path = self.out / "summary.json"
        if not (path.exists() and (self.out / "best_params.json").exists()):
            return None
        try:
            summary = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        return summary if summary.get("generations") == run.generation else None

    def finish(self, run: RunState, state=None, stop: StopRequest | None = None) -> dict[str, Any]:
        """The final selection; writes best_params.json and summary.json (atomically, in that order). A run
        whose folder already holds both, made at this generation, keeps them: a resume makes no selection
        again (delete summary.json to make it again)."""
        made = self.made_summary(run)
        if made is not None:
            print(
                f"{self.out.name}: final selection of generation {run.generation} already made "
                "(delete summary.json to make it again)",
                file=sys.stderr,
            )
            return made
        e = self.cfg.evaluation
        t0 = time.perf_counter()
        best, s, chosen, rows = self.select_final(run, state, stop)
        selection_s = time.perf_counter() - t0
        best = self.exact_fixed(best)
        changes = {"objective_changes": run.objective_changes, "config_changes": run.config_changes}
        meta = {
            "source": "reflexjax optimize",
            "config_file": self.cfg.source,
            "generations": run.generation,
            "cost": float(self.cost(jax.tree.map(jnp.asarray, s))),
            "candidate": chosen,
            "config": self.cfg.to_dict(),
            "versions": software_versions(),
        }
        for k, v in changes.items():
            if v:
                meta[k] = list(v)
        prm.save_json(
            self.out / "best_params.json", prm.snap_to_bounds(best), meta=meta, sequence=self.sched is not None
        )
        summary = {
            **evaluation_summary(s, e),
            "metabolic_model": self.cfg.evaluation.metabolic,
            "generations": run.generation,
            "population": self.cfg.optimizer.population,
            "strategy": self.cfg.optimizer.strategy,
            "restarts": run.restart,
            "wall_time_s": run.wall_s,
            "optimisation_devices": list(run.devices or ()),
            "final_selection_device": device_name(final_backend(self.cfg.optimizer)),
            "final_selection_s": selection_s,
            "final_selection_versions": meta["versions"],
            "config": self.cfg.source,
            "stop_reason": self.stop_reason(run, run.generation),  # after done(): "generations" if no rule
            "best_cost_during_run": run.best_cost,
            "selected_candidate": chosen,
            "final_scenarios": self.cfg.optimizer.final_scenarios if self.n_scen > 1 else "first",
            "candidates": rows,
        }
        if self.cfg.optimizer.stop_at_target:
            summary["target_generation"] = run.target_generation
            summary["target_wall_s"] = run.target_wall_s
        for k, v in changes.items():
            if v:
                summary[k] = list(v)
        rf.write_text(self.out / "summary.json", json.dumps(summary, indent=2))
        return summary


# sections and keys of the config that do not change what a cost value means (resume may change them)
_NOT_OBJECTIVE = {"run", "optimizer"}
_NOT_OBJECTIVE_KEYS = {
    ("controller", "init_params"),
    ("body", "muscle_unroll"),
    ("body", "step_unroll"),
    ("body", "mass_factor"),
}


def final_backend(o: OptCfg) -> str:
    """The platform of the final selection's evaluations: "cpu" for ``final_device = "cpu"``, else JAX's
    default backend."""
    return "cpu" if o.final_device == "cpu" else jax.default_backend()


def final_device(o: OptCfg) -> contextlib.AbstractContextManager:
    """The context the final selection's calls run in: ``jax.default_device`` of the host CPU where
    :func:`final_backend` is the CPU and the default backend is not, else no change."""
    if final_backend(o) == "cpu" and jax.default_backend() != "cpu":
        return jax.default_device(jax.devices("cpu")[0])
    return contextlib.nullcontext()


def final_workers(o: OptCfg) -> int:
    """Threads for the final selection's single-world evaluations: ``[optimizer] final_workers``, or with 0 one
    per CPU core when they run on the CPU (at most 16; a batch-1 rollout keeps about one core busy,
    docs/performance.md) and one on a GPU, where side-by-side calls are not measured."""
    if o.final_workers:
        return o.final_workers
    return min(os.cpu_count() or 1, 16) if final_backend(o) == "cpu" else 1


class Interrupted(Exception):
    """A stop request ended the final selection early (the run resumes it with ``--resume``)."""


def _say(text: str) -> None:
    """One line on stderr from a signal handler: an unbuffered write that never raises."""
    try:
        os.write(2, (text + "\n").encode())
    except Exception:  # noqa: BLE001, S110 - a closed or full stderr must not crash the handler
        pass


class StopRequest:
    """Context manager: SIGINT, SIGTERM or SIGHUP during an optimisation asks it to stop after the current
    generation, with a checkpoint, so that an interrupted run resumes with ``--resume`` and loses nothing. A
    second signal stops at once (the process exits 130, back to the last checkpoint, which a crash at any
    moment leaves intact). The handler only sets a flag and writes one line (never raises); handlers are
    installed only in the main thread and restored on exit."""

    SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))

    def __init__(self) -> None:
        self.signal: str | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._old[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum: int, _frame: Any) -> None:
        try:
            name = signal.Signals(signum).name
        except ValueError:
            name = f"signal {signum}"
        if self.signal is not None:
            _say(f"reflexjax: {name} again: stopping now; continue with --resume (from the last checkpoint)")
            os._exit(130)
        self.signal = name
        _say(
            f"reflexjax: {name}: stopping after this generation with a checkpoint "
            "(again: stop now, back to the last checkpoint)"
        )

    def __exit__(self, *exc: Any) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


def objective_changes(old_config: Path, new: dict[str, Any]) -> list[str]:
    """``section.key`` entries whose values differ between a run's recorded ``config.json`` and ``new``,
    among those that define the objective (all but [run], [optimizer], the start vector and pure
    performance knobs); a key the record lacks counts as its default. Empty when nothing changed or no
    record exists."""
    try:
        old = json.loads(old_config.read_text())
    except (OSError, ValueError):
        return []
    new = json.loads(json.dumps(new))  # tuples -> lists, as recorded
    if not isinstance(old, dict):
        return []
    default = json.loads(json.dumps(Config().to_dict()))
    out = []
    for sec in sorted(set(old) | set(new)):
        if sec in _NOT_OBJECTIVE:
            continue
        a, b = old.get(sec, default.get(sec)) or {}, new.get(sec) or {}
        if not isinstance(a, dict) or not isinstance(b, dict):
            if a != b:
                out.append(sec)
            continue
        # a key the record lacks (added to reflexjax since) had its default value then
        a = {**(default.get(sec) or {}), **a}
        out += [
            f"{sec}.{k}"
            for k in sorted(set(a) | set(b))
            if (sec, k) not in _NOT_OBJECTIVE_KEYS and a.get(k) != b.get(k)
        ]
    return out


# keys a resume may change without a record: run length, checkpointing and pure performance knobs
_UNRECORDED = {
    ("optimizer", "generations"),
    ("optimizer", "checkpoint_every"),
    ("run", "devices"),
    ("run", "name"),
    ("body", "muscle_unroll"),
    ("body", "step_unroll"),
    ("body", "mass_factor"),
}
# keys a resume may not change (checked against the checkpoint by Optimizer._check_settings)
_FIXED = {
    ("optimizer", "population"),
    ("run", "seed"),
    ("optimizer", "strategy"),
    ("optimizer", "free"),
    ("optimizer", "sigma_scale"),
}


def setting_changes(old_config: Path, new: dict[str, Any]) -> dict[str, tuple[Any, Any]]:
    """``{section.key: (old, new)}`` for the [run] / [optimizer] settings and the start vector that differ
    between a run's recorded ``config.json`` and ``new``, except the run length, checkpointing and
    performance knobs (the objective's own changes are :func:`objective_changes`)."""
    try:
        old = json.loads(old_config.read_text())
    except (OSError, ValueError, RecursionError):
        return {}
    if not isinstance(old, dict):
        return {}
    new = json.loads(json.dumps(new))
    out = {}
    for sec, key in sorted({(s_, k) for s_ in _NOT_OBJECTIVE for k in (new.get(s_) or {})} | _NOT_OBJECTIVE_KEYS):
        if (sec, key) in _UNRECORDED or (sec, key) in _FIXED:
            continue
        a, b = (old.get(sec) or {}), (new.get(sec) or {})
        if isinstance(a, dict) and isinstance(b, dict) and key in a and a.get(key) != b.get(key):
            out[f"{sec}.{key}"] = (a.get(key), b.get(key))
    return out


#: bytes a world needs per byte of its state during a rollout (XLA's temporaries; measured ≈ 2.5–4.5 on CPU)
WORLD_MEMORY_FACTOR = 4
_WORLD_BYTES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_WORLD_BYTES_BOUND = 2**26  # a bound of world_bytes × WORLD_MEMORY_FACTOR (the flat 3D body: ≈ 0.1 MiB)


def world_bytes(rollout: Rollout) -> int:
    """Bytes of one world's rollout state (shapes only: no compile)."""
    if rollout not in _WORLD_BYTES:
        shape = jax.eval_shape(rollout.init, jax.ShapeDtypeStruct((prm.N_PARAMS,), jnp.float32))
        _WORLD_BYTES[rollout] = int(sum(np.prod(a.shape) * a.dtype.itemsize for a in jax.tree.leaves(shape)))
    return _WORLD_BYTES[rollout]


def device_memory(devices: int = 1) -> int | None:
    """Memory of the first ``devices`` JAX devices (bytes; host RAM for the CPU), or None if unknown."""
    devs = jax.devices()[: max(1, devices)]
    if devs[0].platform == "cpu":
        try:
            return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            return None
    total = 0
    for d in devs:
        try:
            stats = d.memory_stats() or {}
        except Exception:  # noqa: BLE001 - backends without memory statistics
            return None
        if "bytes_limit" not in stats:
            return None
        total += int(stats["bytes_limit"])
    return total


def check_memory(rollout: Rollout, worlds: int, devices: int, what: str) -> None:
    """Refuse (one line) a generation of ``worlds`` worlds that cannot fit the devices' memory, before any
    compile. The estimate is the world's state times :data:`WORLD_MEMORY_FACTOR`."""
    avail = device_memory(devices)
    if avail is None or worlds * _WORLD_BYTES_BOUND <= 0.9 * avail:  # clearly fits: no need to trace the state
        return
    need = worlds * world_bytes(rollout) * WORLD_MEMORY_FACTOR
    if need > 0.9 * avail:
        fit = max(0, int(0.9 * avail // (world_bytes(rollout) * WORLD_MEMORY_FACTOR)))
        raise UserError(
            f"{what}: {worlds} worlds per generation need about {_gb(need)} of memory, "
            f"{jax.devices()[0].platform} has {_gb(avail)} (at most about {fit} worlds fit)"
        )


def _gb(n: float) -> str:
    return f"{n / 2**30:.3g} GiB" if n < 2**50 else f"{n / 2**40:.3g} TiB"


class _Progress:
    """A rich progress bar on a terminal, plain log lines otherwise."""

    def __init__(self, total: int, start: int, enabled: bool | None):
        self.total = total
        self.tty = sys.stderr.isatty() if enabled is None else enabled
        self.t0 = time.perf_counter()
        self.start = start
        if self.tty:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            self.p = Progress(
                TextColumn("[bold]gen {task.completed}/{task.total}"),
                BarColumn(),
                TextColumn("{task.fields[info]}"),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
            )
            self.p.start()
            self.task = self.p.add_task("opt", total=total, completed=start, info="")

    def update(self, s: GenStats, best_so_far: float, stop: str | None = None) -> None:
        """Show one finished generation; ``stop``: why the run ends with it."""
        info = (
            f"best {best_so_far:.4g} med {s.median:.4g} σ {s.sigma:.3g} fell {s.fallen}/{s.population} "
            f"steady {s.steady} v {s.best_speed:.2f}"
        )
        end = "" if stop is None else f" stop: {stop}"
        if self.tty:
            self.p.update(self.task, completed=s.generation, info=info + end)
        else:
            el = time.perf_counter() - self.t0
            rate = el / max(s.generation - self.start, 1)
            eta = rate * (self.total - s.generation)
            print(
                f"gen {s.generation}/{self.total} {info} wall {s.wall_s:.2f}s eta {eta:.0f}s{end}",
                file=sys.stderr,
                flush=True,
            )

    def close(self) -> None:
        if self.tty:
            self.p.stop()
