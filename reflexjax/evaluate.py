"""Evaluation: a config and parameters → a rollout → a result (spec §4.8, §7).

Every verb that simulates goes through this layer: :func:`load_run` picks the parameters and the config
of a run, :func:`build_rollout` turns the config into a :class:`~reflexjax.rollout.Rollout`,
:func:`evaluate_raw` scores one parameter set with the batched world function (as the optimiser does),
:func:`evaluation_summary` writes the JSON record of ``reflexjax evaluate`` (:func:`evaluate_run`: the whole
command for a loaded run), and :func:`run_trace` records one world's signals for the studies (report, render,
demo).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from reflexjax import params as prm
from reflexjax.body import load_body
from reflexjax.config import (
    BodyCfg,
    Config,
    EvalCfg,
    OptCfg,
    RunCfg,
    config_from_params_meta,
    from_recorded,
    load_config,
)
from reflexjax.cost import C0, cost_for
from reflexjax.errors import UserError
from reflexjax.progress import Status
from reflexjax.rollout import Rollout, RolloutConfig, Summary, Trace

SAMPLE_DT = 0.005  # s between trace rows (rounded to whole control steps)


# --- loading a run ------------------------------------------------------------------------------------------


class LoadedRun(NamedTuple):
    """The parameters and config of a run, and the parameter file they came from."""

    raw: np.ndarray  # (82,), (2, 82), or a [schedule]'s sequence (K, 82)
    cfg: Config
    params: Path


def _config_from_json(path: Path) -> Config:
    """The config a run directory recorded in ``config.json`` (its init_params plays no part here)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise UserError(f"{path}: cannot read the run's config ({err})") from None
    if not isinstance(data, dict):
        raise UserError(f"{path}: expected an object of config sections")
    return from_recorded(data, str(path))


def load_run(source: str | Path, config: str | Path | None = None) -> LoadedRun:
    """Parameters and config of a run directory or a parameter JSON file, as every verb takes them.

    A run directory holds ``best_params.json`` and maybe ``config.json``. The config is ``config`` (a
    TOML file) if given, else the run's ``config.json``, else the parameter file's ``meta.config``
    (written by ``reflexjax optimize``), else the default ``Config()``. The parameters are the file's
    ``sequence`` for a [schedule] config, else its (left/right) set. Every problem is a one-line
    :class:`UserError`; an unreadable or invalid parameter file is reported before the config is read.
    """
    p = Path(source)
    if p.is_dir():
        params = p / "best_params.json"
        if not params.is_file():
            raise UserError(f"{p}: run directory without best_params.json")
    elif p.is_file() or p.suffix.lower() == ".json":
        params = p
    else:
        raise UserError(f"{p}: no such run directory or parameter file")
    prm.read_document(params)  # unreadable, invalid or duplicate-key JSON: one line before anything else
    if config is not None:
        cfg = load_config(config)
    elif p.is_dir() and (p / "config.json").is_file():
        cfg = _config_from_json(p / "config.json")
    else:
        cfg = config_from_params_meta(params) or Config()
    return LoadedRun(prm.load_for(params, cfg.schedule.active), cfg, params)


# --- config → rollout ---------------------------------------------------------------------------------------


SKIP_BLOCK = 16  # worlds per block when fallen worlds are skipped (docs/performance.md)


def skip_block(mode: str, backend: str | None = None) -> int:
    """``RolloutConfig.skip_block`` for ``[evaluation] skip_fallen``: blocks on a CPU ("auto"), always ("on")
    or never ("off"); on a GPU a step costs the same for fewer worlds, so blocks would only add latency.
    ``backend``: the platform the rollout runs on (default: JAX's default backend)."""
    return SKIP_BLOCK if mode == "on" or (mode == "auto" and (backend or jax.default_backend()) == "cpu") else 0


def muscle_unroll(body: BodyCfg, backend: str | None = None) -> int:
    """``[body] muscle_unroll`` for ``backend`` (default: JAX's default backend); 0 means every sub-step in one
    loop body on a GPU (a rolled loop waits on the host once per iteration there) and a rolled loop on the CPU,
    where unrolling is slower (docs/performance.md). Unrolling changes no result."""
    if body.muscle_unroll:
        return body.muscle_unroll
    return body.muscle_substeps if (backend or jax.default_backend()) == "gpu" else 1


def rollout_config(cfg: Config, backend: str | None = None) -> RolloutConfig:
    """The static rollout settings of a config (``[evaluation]``, ``[body]``, ``[controller]``, ``[schedule]``)
    for a rollout on ``backend`` (default: JAX's default backend)."""
    e = cfg.evaluation
    return RolloutConfig(
        duration=e.duration,
        muscle_substeps=cfg.body.muscle_substeps,
        muscle_unroll=muscle_unroll(cfg.body, backend),
        step_unroll=cfg.body.step_unroll,
        chunk=e.chunk,
        skip_block=skip_block(e.skip_fallen, backend),
        m4_wiring=cfg.controller.m4_wiring,
        metabolic=e.metabolic,
        fall_height=e.fall_height,
        switch_time=cfg.schedule.switch_time,
    )


def build_rollout(
    cfg: Config,
    duration: float | None = None,
    n_tiles: int | None = None,
    n_obstacles: int | None = None,
    tile_contact: str | None = None,
    backend: str | None = None,
) -> Rollout:
    """The body and rollout of a config (``duration`` overrides the evaluation length; ``n_tiles`` > 1,
    ``n_obstacles`` and ``tile_contact`` force terrain tiles / obstacle boxes / the tiles' contact mode,
    as a sweep that mixes terrains needs). ``backend``: the platform it will run on (default: JAX's default
    backend); build and call it inside ``jax.default_device`` of that platform."""
    if n_tiles is None:
        n_tiles = cfg.terrain.n_tiles() if cfg.terrain.uses_tiles else 1
    if n_obstacles is None:
        n_obstacles = len(cfg.terrain.obstacle_x) if cfg.terrain.kind == "obstacles" else 0
    body = load_body(
        cfg.body.variant,
        cfg.body.settings(),
        tiles=n_tiles > 1,
        n_obstacles=n_obstacles,
        tile_contact=tile_contact or cfg.terrain.contact,
    )
    rc = rollout_config(cfg, backend)
    if duration is not None:
        rc = dataclasses.replace(rc, duration=duration)
    return Rollout(body, rc, cfg.initial, terrain=cfg.terrain, n_tiles=n_tiles)


def rollout_key(cfg: Config, duration: float) -> Config:
    """``cfg`` with every field that cannot change the rollout reset: the run name and seed, the
    optimiser, the file it came from, the target speed, the initial parameters and the duration (replaced
    by ``duration``). Configs with equal keys share one compiled rollout."""
    return dataclasses.replace(
        cfg,
        run=RunCfg(),
        optimizer=OptCfg(),
        source="",
        controller=dataclasses.replace(cfg.controller, init_params="default"),
        evaluation=dataclasses.replace(cfg.evaluation, duration=float(duration), v_tgt=0.0),
    )


def cached_rollout(cfg: Config, duration: float) -> Rollout:
    """``build_rollout(cfg, duration)``, built once per process for each :func:`rollout_key`."""
    return _build_rollout(rollout_key(cfg, duration), float(duration))


@functools.lru_cache(maxsize=4)
def _build_rollout(cfg: Config, duration: float) -> Rollout:
    return build_rollout(cfg, duration)


def device_name(backend: str | None = None) -> str:
    """``platform:device kind`` of the first JAX device of ``backend`` (default: the default backend; e.g.
    ``cpu``, ``gpu:NVIDIA H100``)."""
    d = jax.devices(backend)[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '')}".rstrip(":")


def software_versions() -> dict[str, str]:
    """The versions a result depends on (python, jax, jaxlib, mujoco, mujoco-mjx, numpy, evosax, reflexjax):
    a chaotic gait's outcome can move with the float rounding of another jax build, so results record them."""
    import platform
    from importlib import metadata

    out = {"python": platform.python_version()}
    for dist in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "evosax", "reflexjax"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


# --- rollout → result ---------------------------------------------------------------------------------------


def evaluate_raw(rollout: Rollout, raw: np.ndarray | jax.Array, fn=None) -> Summary:
    """Evaluate one parameter set (82,) or (2, 82) in one world; returns an unbatched Summary."""
    fn = fn or rollout.make_batch_fn()
    s = fn(jnp.asarray(raw, jnp.float32)[None])
    return jax.tree.map(lambda a: np.asarray(a)[0], s)


def nan_safe(x: float | None) -> float | None:
    """``x``, or None where it is missing or not finite (JSON has no NaN)."""
    return None if (x is None or not math.isfinite(x)) else x


def _branch_name(cost: float) -> str:
    return "steady" if cost < C0 else ("not_steady" if cost < 2 * C0 - 1e4 else "fell")


def summary_dict(
    s: Summary,
    v_tgt: float,
    cost_kind: str = "eqn1",
    yaw_weight: float = 0.0,
    heading_tgt: float = 0.0,
    min_distance: float = 0.0,
    direction: float = 1.0,
) -> dict[str, Any]:
    """The JSON record of one evaluation (``reflexjax evaluate --json``)."""
    summ = jax.tree.map(jnp.asarray, s)
    cost = float(cost_for(cost_kind, summ, v_tgt, yaw_weight, heading_tgt, min_distance, direction))
    yaw_rate = float(np.asarray(s.yaw_rate))
    speed = float(np.asarray(s.speed))

    f = lambda x: nan_safe(float(np.asarray(x)))

    return {
        "fell": bool(s.fell),
        "diverged": bool(s.diverged),
        "fall_time_s": f(s.fall_time) if bool(s.fell) else None,
        "distance_m": f(s.distance),
        "duration_s": f(s.duration),
        "steady": bool(s.steady),
        "steps": int(s.steps),
        "speed_mps": f(s.speed),
        "v_avg_mps": [f(v) for v in np.asarray(s.v_avg)],
        "cost_of_transport": f(s.cost_of_transport),
        "cot_total": f(s.cot_total),
        "energy_J": f(s.energy),
        "d_steady_m": f(s.d_steady),
        "cost": cost,
        "cost_branch": _branch_name(cost),
        "v_tgt": v_tgt,
        "yaw_rate_rad_s": f(yaw_rate),
        "heading_change_deg": f(np.degrees(np.asarray(s.heading_change))),
        "walking_direction_deg": f(np.degrees(np.asarray(s.walk_direction))) if bool(s.steady) else None,
        "turn_radius_m": (nan_safe(speed / abs(yaw_rate)) if bool(s.steady) and abs(yaw_rate) > 1e-3 else None),
    }


def evaluation_summary(s: Summary, e: EvalCfg) -> dict[str, Any]:
    """``summary_dict`` scored with the config's ``[evaluation]`` (cost kind, yaw weight, heading, min_distance,
    turn direction)."""
    return summary_dict(s, e.v_tgt, e.cost, e.yaw_weight, e.heading_tgt, e.min_distance, e.direction)


def evaluate_run(run: LoadedRun, duration: float | None = None) -> dict[str, Any]:
    """The record ``reflexjax evaluate --json`` prints for a loaded run (without its ``params`` key): the
    config's rollout (``duration`` overrides its length), one world, scored with its ``[evaluation]``."""
    ro = build_rollout(run.cfg, duration=duration)
    res = evaluation_summary(evaluate_raw(ro, run.raw), run.cfg.evaluation)
    res["metabolic_model"] = run.cfg.evaluation.metabolic
    return res


# --- traced runs --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class TraceRun:
    """One traced rollout: the rollout object, its summary and the record (NumPy arrays)."""

    rollout: Rollout
    summary: Summary  # of NumPy scalars
    trace: Trace  # of NumPy arrays, cut at the fall
    every: int
    compile_s: float
    run_s: float
    n_sets: int = 1  # parameter sets of a [schedule] run (before, transition sets, after)


@functools.lru_cache(maxsize=8)
def compiled_trace_fn(rollout: Rollout, every: int, shape: tuple[int, ...]) -> Callable:
    """The rollout's trace function compiled ahead of time for raw parameters of ``shape``."""
    fn = rollout.make_trace_fn(every)
    return fn.lower(jax.ShapeDtypeStruct(shape, jnp.float32)).compile()


def record_every(dt: float) -> int:
    """Control steps between trace rows for ~:data:`SAMPLE_DT` sampling."""
    return max(1, int(round(SAMPLE_DT / dt)))


def check_duration(duration: float | None, default: float) -> float:
    """``duration`` (or ``default`` when None) after checking it is a sane simulated time."""
    d = default if duration is None else float(duration)
    if not (math.isfinite(d) and 0 < d <= 3600):
        raise UserError(f"--duration must be in (0, 3600] s, got {duration}")
    return d


def run_trace(cfg: Config, raw: np.ndarray, duration: float | None = None, status: Status | None = None) -> TraceRun:
    """Simulate ``raw`` under ``cfg`` for ``duration`` s (default: the config's) and record a trace."""
    status = status or Status()
    dur = check_duration(duration, cfg.evaluation.duration)
    with status.stage(f"building the {cfg.body.variant} body and rollout"):
        ro = cached_rollout(cfg, dur)
    every = record_every(ro.dt)
    if ro.n_steps // every < 2:
        raise UserError(f"--duration {dur:g} s is too short for a trace (need >= {2 * every * ro.dt:g} s)")
    x = jnp.asarray(raw, jnp.float32)
    t0 = time.perf_counter()
    with status.stage(f"compiling the {dur:g} s rollout (one XLA program)"):
        fn = compiled_trace_fn(ro, every, tuple(x.shape))
    t1 = time.perf_counter()
    with status.stage(f"simulating {dur:g} s ({ro.n_steps} steps of {ro.dt * 1e3:g} ms)"):
        summ, tr = jax.block_until_ready(fn(x))
    t2 = time.perf_counter()
    summ = jax.tree.map(np.asarray, summ)
    tr = jax.tree.map(np.asarray, tr)
    alive = np.asarray(tr.t) <= float(summ.duration) + 0.5 * ro.dt
    alive[0] = True
    tr = jax.tree.map(lambda a: a[alive], tr)
    n_sets = int(x.shape[0]) if ro.switch_steps else 1
    return TraceRun(rollout=ro, summary=summ, trace=tr, every=every, compile_s=t1 - t0, run_s=t2 - t1, n_sets=n_sets)
