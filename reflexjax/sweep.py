"""Sweeps: several optimisation runs (behaviours, targets, seeds) in one batched call per generation.

A sweep file lists runs, each an ordinary experiment config::

    [sweep]
    out = "results/sweep_speeds"      # relative to the sweep file; one sub-directory per run
    [[runs]]
    name = "walk_0p8"
    config = "walk_0p8.toml"          # relative to the sweep file
    seed = 3                          # optional overrides: seed, generations, population

Every generation asks each active run's CMA-ES for its population, concatenates all worlds
(Σ runs × population × scenarios, padded with fallen worlds to :func:`batch_size`) into **one** call of
the shared rollout, splits the summaries and tells each run its own costs. Each run keeps its own
strategy state, checkpoints, ``log.jsonl`` and result exactly like ``reflexjax optimize`` (same keys, so a
run's samples are those of the single run);
``--resume`` resumes each run from its own last checkpoint. A run whose worlds all diverge only gets
worst costs; a run that raises on the host side is marked failed and the others go on.

Runs must agree on everything that is compiled (body, time step, muscle sub-steps, duration, chunk, skip_fallen,
M4 wiring, metabolic model, fall height, initial posture); the initial speed may differ (it enters as
a per-world offset), and so may terrains (the shared body holds the most tiles and obstacles of any run).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from reflexjax import config as cfgmod
from reflexjax import runfolder as rf
from reflexjax.errors import UserError
from reflexjax.evaluate import build_rollout, device_name, rollout_config
from reflexjax.optimize import Interrupted, Optimizer, StopRequest, check_memory

RUN_KEYS = {"name", "config", "seed", "generations", "population"}
SWEEP_KEYS = {"out", "generations"}
OVERRIDE_SECTIONS = {"run", "body", "initial", "controller", "evaluation", "optimizer"}


def batch_size(n: int) -> int:
    """The world count a sweep generation of ``n`` worlds runs at: ``n`` rounded up to a multiple of
    max(16, 2^⌈log₂ n⌉ / 8). A run's new population (a restart) or a run's end then seldom changes the
    compiled shape; the fallen padding is less than 16 worlds or a quarter of ``n`` (a CPU skips it in
    blocks of 16, ``[evaluation] skip_fallen``)."""
    step = max(16, (1 << max(n - 1, 1).bit_length()) // 8)
    return -(-n // step) * step


@dataclasses.dataclass(frozen=True)
class SweepRun:
    name: str
    cfg: cfgmod.Config
    generations: int


def load_sweep(path: str | Path) -> tuple[list[SweepRun], Path]:
    """Parse and validate a sweep file; returns the runs and the output directory."""
    p = Path(path)
    data = cfgmod.read_toml(p, "sweep file")
    for k in data:
        if k not in ("sweep", "runs", "overrides"):
            raise UserError(f"{p}: unknown section [{k}] (a sweep has [sweep], [overrides.*] and [[runs]])")
    overrides = data.get("overrides", {})
    if not isinstance(overrides, dict):
        raise UserError(f"{p}: overrides must be tables [overrides.SECTION], got {overrides!r}")
    for sec, body in overrides.items():
        if sec not in OVERRIDE_SECTIONS or not isinstance(body, dict):
            raise UserError(f"{p}: [overrides.{sec}]: not a config section (allowed: {sorted(OVERRIDE_SECTIONS)})")
    head = data.get("sweep", {})
    if not isinstance(head, dict):
        raise UserError(f"{p}: sweep must be a table [sweep], got {head!r}")
    for k in head:
        if k not in SWEEP_KEYS:
            raise UserError(f"{p}: unknown key '{k}' in [sweep] (allowed: {sorted(SWEEP_KEYS)})")
    out = head.get("out", f"results/{p.stem}")
    if not isinstance(out, str):
        raise UserError(f"{p}: [sweep] out: expected a string, got {out!r}")
    g_all = head.get("generations")
    if g_all is not None and (isinstance(g_all, bool) or not isinstance(g_all, int) or g_all < 1):
        raise UserError(f"{p}: [sweep] generations: expected a positive integer, got {g_all!r}")
    runs_raw = data.get("runs", [])
    if not isinstance(runs_raw, list) or not runs_raw:
        raise UserError(f"{p}: a sweep needs at least one [[runs]] entry")
    runs, names = [], set()
    for i, r in enumerate(runs_raw):
        where = f"{p}: [[runs]] #{i + 1}"
        if not isinstance(r, dict):
            raise UserError(f"{where}: expected a table of keys ([[runs]] with name = ..., config = ...), got {r!r}")
        for k in r:
            if k not in RUN_KEYS:
                raise UserError(f"{where}: unknown key '{k}' (allowed: {sorted(RUN_KEYS)})")
        name, conf = r.get("name"), r.get("config")
        if not isinstance(name, str) or cfgmod.bad_run_name(name):
            raise UserError(
                f"{where}: name must be a folder name (1-100 characters, no '/', '\\' or control "
                f"characters, not starting with '.'), got {name!r}"
            )
        if name in names:
            raise UserError(f"{where}: duplicate run name {name!r}")
        names.add(name)
        if not isinstance(conf, str):
            raise UserError(f"{where}: config must be a path string, got {conf!r}")
        cfg = cfgmod.load_config(cfgmod.resolve(conf, p.parent))
        for sec, body in overrides.items():  # every run's config, then the sweep's overrides, then the run's
            merged = cfgmod.merge(_as_data(cfg), {sec: body})
            # the source stays the run's config file: relative paths in it (init_params) resolve from there
            cfg = cfgmod.from_dict(merged, source=cfg.source, base_dir=Path(cfg.source).parent)
        for key, sec in (("seed", "run"), ("population", "optimizer"), ("generations", "optimizer")):
            if key in r:
                v = r[key]
                if isinstance(v, bool) or not isinstance(v, int):
                    raise UserError(f"{where}: {key} must be an integer, got {v!r}")
                cfg = cfgmod.override(cfg, sec, **{key: v})
        gens = int(g_all if g_all is not None and "generations" not in r else cfg.optimizer.generations)
        runs.append(SweepRun(name, cfg, gens))
    _check_compatible(runs, p)
    return runs, cfgmod.resolve(out, p.parent)


def _as_data(cfg: cfgmod.Config) -> dict[str, dict[str, Any]]:
    d = cfg.to_dict()
    return {k: {kk: (list(vv) if isinstance(vv, tuple) else vv) for kk, vv in v.items()} for k, v in d.items()}


def _compiled_part(cfg: cfgmod.Config) -> dict[str, Any]:
    ic = dataclasses.asdict(cfg.initial)
    ic.pop("speed")
    return {
        "body": dataclasses.asdict(cfg.body),
        "rollout": dataclasses.asdict(rollout_config(cfg)),
        "initial (except speed)": ic,
        "run": {"devices": cfg.run.devices},
        "schedule": {"steps": cfg.schedule.steps if cfg.schedule.active else 0},
    }


def _check_compatible(runs: list[SweepRun], p: Path) -> None:
    ref = _compiled_part(runs[0].cfg)
    for r in runs[1:]:
        cur = _compiled_part(r.cfg)
        for sec, vals in ref.items():
            for k, v in vals.items():
                if cur[sec][k] != v:
                    raise UserError(
                        f"{p}: run {r.name!r} differs from {runs[0].name!r} in {sec} {k} "
                        f"({cur[sec][k]!r} vs {v!r}); runs of one sweep share one compiled rollout"
                    )
    contacts = sorted({r.cfg.terrain.contact for r in runs if r.cfg.terrain.uses_tiles})
    if len(contacts) > 1:
        raise UserError(
            f"{p}: runs on stairs or rough ground differ in [terrain] contact ({', '.join(contacts)}); "
            "runs of one sweep share one compiled rollout"
        )


class Sweep:
    """Runs × populations evaluated together; each run an :class:`Optimizer` over a shared rollout."""

    def __init__(self, runs: list[SweepRun], out: Path):
        from reflexjax.optimize import output_dir

        self.runs, self.out = runs, output_dir(Path(out))
        n_tiles = max((r.cfg.terrain.n_tiles() for r in runs if r.cfg.terrain.uses_tiles), default=1)
        n_obs = max((len(r.cfg.terrain.obstacle_x) for r in runs if r.cfg.terrain.kind == "obstacles"), default=0)
        contacts = sorted({r.cfg.terrain.contact for r in runs if r.cfg.terrain.uses_tiles})  # one (load_sweep)
        base = runs[0].cfg
        self.rollout = build_rollout(
            base, n_tiles=n_tiles, n_obstacles=n_obs, tile_contact=contacts[0] if contacts else None
        )
        self.world = self.rollout.make_world_fn(base.run.devices)
        self.opts = [Optimizer(r.cfg, self.out / r.name, self.rollout, self.world) for r in runs]
        for o in self.opts:  # a run's own initial speed enters as a per-world offset
            dv = o.cfg.initial.speed - base.initial.speed
            o.scns = o.scns.replace(v0_offset=o.scns.v0_offset + dv)
        self.asym = any(o.asym for o in self.opts)
        self._fns: dict[tuple, Any] = {}
        self._worlds: list[int] = []  # the real worlds of every generation run by this object

    def _ask(self, i: int, population: int):
        """Run ``i``'s jitted ask at ``population``: (state, key) → (tell key, population, state, raw, scn)."""
        fn = self._fns.get(("ask", i, population))
        if fn is None:
            o = self.opts[i]

            def ask(state, key):
                k_tell, pop, state = o.ask(population, state, key)
                raw, scn = o.worlds(pop)
                if self.asym and raw.ndim == 2:
                    raw = jnp.broadcast_to(raw[:, None, :], (raw.shape[0], 2, raw.shape[1]))
                return k_tell, pop, state, raw, scn

            fn = self._fns["ask", i, population] = jax.jit(ask)
        return fn

    def _tell(self, i: int, population: int):
        """Run ``i``'s jitted score and tell: (state, tell key, population, summaries) → (state, fit, summary)."""
        fn = self._fns.get(("tell", i, population))
        if fn is None:
            o = self.opts[i]

            def tell(state, k_tell, pop, summ):
                fit, summ = o.score(summ)
                return o.tell(population, k_tell, pop, fit, state), fit, summ

            fn = self._fns["tell", i, population] = jax.jit(tell)
        return fn

    def _join(self, sizes: tuple[int, ...]):
        """Jitted (raws, scns) → (raw, scn, live) of :func:`batch_size` worlds: the runs' worlds, then fallen
        copies of the first."""
        fn = self._fns.get(("join", sizes))
        if fn is None:
            n = sum(sizes)
            pad = batch_size(n) - n

            def join(raws, scns):
                cat = lambda *a: jnp.concatenate([*a, jnp.repeat(a[0][:1], pad, axis=0)])
                return cat(*raws), jax.tree.map(cat, *scns), jnp.arange(n + pad) < n

            fn = self._fns["join", sizes] = jax.jit(join)
        return fn

    def _split(self, sizes: tuple[int, ...]):
        """Jitted summaries of the batch → one per run (the padding dropped)."""
        fn = self._fns.get(("split", sizes))
        if fn is None:
            starts = [int(k) for k in np.cumsum((0, *sizes[:-1]))]

            def split(summ):
                return tuple(
                    jax.tree.map(lambda a, k=k, n=n: a[k : k + n], summ) for k, n in zip(starts, sizes, strict=True)
                )

            fn = self._fns["split", sizes] = jax.jit(split)
        return fn

    def _generation(self, active: tuple[tuple[int, int], ...], states, keys):
        """One generation of the active runs ``((run, population), ...)``: every run's ask, one world call on
        the worlds of all (padded to :func:`batch_size`, so that a run whose population changes or that ends
        seldom recompiles the rollout), every run's tell. Returns (states, populations, fits, summaries)."""
        asked = [self._ask(i, p)(st, k) for (i, p), st, k in zip(active, states, keys, strict=True)]
        sizes = tuple(int(a[3].shape[0]) for a in asked)
        summ = self.world(*self._join(sizes)(tuple(a[3] for a in asked), tuple(a[4] for a in asked)))
        told = [
            self._tell(i, p)(a[2], a[0], a[1], part)
            for (i, p), a, part in zip(active, asked, self._split(sizes)(summ), strict=True)
        ]
        return (
            tuple(t[0] for t in told),
            tuple(a[1] for a in asked),
            tuple(t[1] for t in told),
            tuple(t[2] for t in told),
        )

    def run(
        self,
        resume: bool = False,
        finish: bool = True,
        progress_every: int = 1,
        stop_after: int | None = None,
        time_limit: float | None = None,
        overwrite: bool = False,
    ) -> dict[str, Any]:
        """Run every run to its generation count (or resume each); returns the sweep summary.

        ``time_limit`` (s) stops after the first generation that ends past it, checkpointing every run
        (continue with ``resume=True``); so does SIGINT / SIGTERM (:class:`~reflexjax.optimize.StopRequest`),
        which also defers every final selection not yet made to the resumed call. The sweep folder and each
        run's folder are locked while it runs; ``overwrite`` moves old runs aside (see
        :func:`claim_folders`)."""
        run_states, states, status = [], [], {}
        gen_walls: list[float] = []
        worlds = sum(r.cfg.optimizer.population * o.n_scen for r, o in zip(self.runs, self.opts, strict=True))
        check_memory(self.rollout, batch_size(worlds), self.runs[0].cfg.run.devices, f"sweep of {len(self.runs)} runs")
        t_start = time.perf_counter()
        lk = claim_folders(self.runs, self.out, resume, overwrite)
        try:
            with StopRequest() as stop:  # SIGINT / SIGTERM: stop after this generation, checkpointing every run
                for r, o in zip(self.runs, self.opts, strict=True):
                    rs, s = o.start(resume, overwrite)
                    run_states.append(rs), states.append(s)
                    status[r.name] = "running"
                if stop.signal is None:
                    self._loop(
                        run_states, states, status, gen_walls, stop, t_start, progress_every, stop_after, time_limit
                    )
                results = self._results(run_states, states, status, finish and stop.signal is None, stop)
            summary = {
                "runs": results,
                "device": device_name(),
                "generation_calls": len(gen_walls),
                "median_generation_s": float(np.median(gen_walls)) if gen_walls else None,
                "generation_wall_s": float(np.sum(gen_walls)),
                "total_wall_s": time.perf_counter() - t_start,
                "worlds_per_generation": self._worlds[-1] if self._worlds else worlds,
                "worlds_range": [min(self._worlds), max(self._worlds)] if self._worlds else [worlds, worlds],
                "batch_sizes": sorted({batch_size(n) for n in self._worlds}),
            }
            if stop.signal is not None:
                summary["stopped_by"] = stop.signal
            rf.write_text(self.out / "sweep_summary.json", json.dumps(summary, indent=2))
        finally:
            for o in self.opts:
                o.release()
            lk.release()
        return summary

    def _loop(
        self,
        run_states,
        states,
        status,
        gen_walls,
        stop,
        t_start,
        progress_every,
        stop_after,  # noqa: C901
        time_limit,
    ) -> None:
        """Generations until every run is done (or ``stop_after`` / ``time_limit`` / a stop signal); updates the
        lists ``run_states`` and ``states`` in place."""
        done_here = 0
        while True:
            active = tuple(
                (i, run_states[i].population)
                for i, r in enumerate(self.runs)
                if status[r.name] == "running" and not Optimizer.done(run_states[i], r.generations)
            )
            if not active:
                break
            keys = tuple(self.opts[i].key(run_states[i].restart, run_states[i].gen_in_restart) for i, _ in active)
            t0 = time.perf_counter()
            new_states, pops, fits, summs = self._generation(active, tuple(states[i] for i, _ in active), keys)
            jax.block_until_ready(fits)
            wall = time.perf_counter() - t0
            gen_walls.append(wall)
            line = []
            for (i, _), st, pop, fit, summ in zip(active, new_states, pops, fits, summs, strict=True):
                name = self.runs[i].name
                try:
                    run_states[i], states[i], stats = self.opts[i].record(
                        run_states[i], st, pop, fit, summ, wall, self.runs[i].generations
                    )
                    why = Optimizer.stop_reason(run_states[i], self.runs[i].generations)
                    line.append(f"{name} {stats.best:.4g}/{stats.steady}s" + (f" stop: {why}" if why else ""))
                except rf.FolderError:  # a full disk or a read-only folder stops the sweep (checkpoints intact)
                    raise
                except Exception as err:  # a host-side failure of one run never stops the others
                    status[name] = f"failed: {type(err).__name__}: {err}"
                    try:
                        (self.out / name).mkdir(parents=True, exist_ok=True)
                        (self.out / name / "error.txt").write_text(traceback.format_exc())
                    except OSError:
                        pass
            n_worlds = sum(p * self.opts[i].n_scen for i, p in active)
            self._worlds.append(n_worlds)
            if len(gen_walls) % progress_every == 0:
                print(
                    f"sweep gen {max(run_states[i].generation for i, _ in active)} worlds {n_worlds} "
                    f"({batch_size(n_worlds)} run) "
                    f"wall {wall:.2f}s | " + " | ".join(line),
                    file=sys.stderr,
                    flush=True,
                )
            done_here += 1
            if stop_after is not None and done_here >= stop_after:
                break
            out_of_time = time_limit is not None and time.perf_counter() - t_start > time_limit
            if out_of_time or stop.signal is not None:
                for i, _ in active:
                    if status[self.runs[i].name] == "running":
                        self.opts[i].save_checkpoint(run_states[i], states[i])
                break

    def _results(self, run_states, states, status, finish: bool, stop: StopRequest | None = None) -> dict[str, Any]:
        """Per-run status; the final selection of every finished run (if ``finish``; a stop request defers
        the selections not yet made)."""
        results = {}
        for r, o, h, s in zip(self.runs, self.opts, run_states, states, strict=True):
            if stop is not None and stop.signal is not None:
                finish = False
            if status[r.name] != "running":
                results[r.name] = {"status": status[r.name]}
                continue
            if not Optimizer.done(h, r.generations):
                results[r.name] = {"status": "interrupted", "generation": h.generation}
                continue
            if not finish:
                results[r.name] = {
                    "status": "optimised (final selection pending: rerun with --resume)",
                    "generation": h.generation,
                }
                continue
            try:
                summ = o.finish(h, s, stop)
                results[r.name] = {
                    "status": "done",
                    **{
                        k: summ.get(k)
                        for k in (
                            "fell",
                            "steady",
                            "speed_mps",
                            "distance_m",
                            "cost_of_transport",
                            "turn_radius_m",
                            "cost",
                            "generations",
                            "population",
                            "stop_reason",
                        )
                    },
                }
            except Interrupted:
                results[r.name] = {
                    "status": "optimised (final selection pending: rerun with --resume)",
                    "generation": h.generation,
                }
            except rf.FolderError:
                raise
            except Exception as err:
                results[r.name] = {"status": f"failed in final selection: {type(err).__name__}: {err}"}
        return results


def claim_folders(runs: list[SweepRun], out: Path, resume: bool = False, overwrite: bool = False):
    """Lock the sweep folder ``out`` and check each run's folder (``out/NAME``) as ``optimize`` does: locked
    while the sweep runs, no start over an old run without ``resume`` (``overwrite`` moves it aside to
    ``out/NAME.old-K``). Returns the sweep folder's lock; the runs' locks are released here (each run takes
    its own again when it starts)."""
    from reflexjax.optimize import output_dir

    out = output_dir(Path(out))
    rf.ensure_dir(out, "sweep folder")
    lk = rf.lock(out)
    try:
        for r in runs:
            rf.claim(out / r.name, resume=resume, overwrite=overwrite).release()
    except BaseException:
        lk.release()
        raise
    return lk


def sweep_command(path: str, resume: bool = False, finish: bool = True) -> dict[str, Any]:
    runs, out = load_sweep(path)
    return Sweep(runs, out).run(resume=resume, finish=finish)


__all__ = ["Sweep", "SweepRun", "claim_folders", "load_sweep", "sweep_command"]
