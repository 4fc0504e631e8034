"""Experiment configuration: TOML files validated before anything compiles.

A config has the sections ``[run]``, ``[body]``, ``[initial]``, ``[controller]``, ``[evaluation]`` and
``[optimizer]``; every key has a default (the embedded default is CPU-sized). Unknown keys, wrong
types, impossible values and missing files raise :class:`~reflexjax.errors.UserError` with one line
that names the file and the key.

A config may start with ``extends = "other.toml"`` (relative to itself): it then holds the other file's keys
with its own replacing them, section by section; the other file may extend a third (a cycle is an error).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from reflexjax import delay as dl
from reflexjax.body import CONTACT_KINDS, JACOBIANS, MASS_FACTORS, InitialCondition, SolverSettings
from reflexjax.errors import UserError
from reflexjax.ground import GroundParams
from reflexjax.params import N_PARAMS, free_indices
from reflexjax.terrain import TerrainCfg

STRATEGIES = ("cma_es", "sep_cma_es", "open_es")
RESTARTS = ("none", "ipop", "bipop")
SCENARIO_COSTS = ("worst", "mean")  # [evaluation] scenario_cost
FINAL_SCENARIOS = ("first", "all")  # [optimizer] final_scenarios
FINAL_DEVICES = ("cpu", "default")  # [optimizer] final_device


@dataclasses.dataclass(frozen=True)
class RunCfg:
    name: str = "run"
    seed: int = 0
    devices: int = 1  # JAX devices the world axis is sharded over (all hosts' devices after jax.distributed)


@dataclasses.dataclass(frozen=True)
class BodyCfg:
    variant: str = "3d"  # "3d" or "2d" (sagittal)
    timestep: float = 0.0005  # s, control = physics step; must realise every delay of spec §3
    muscle_substeps: int = 5  # 0.1 ms explicit muscle sub-steps at the 0.5 ms default step (docs/muscle.md)
    muscle_unroll: int = 0  # sub-steps per muscle-loop iteration; 0: all in one loop body on a GPU, 1 on the CPU
    step_unroll: int = 1  # control steps per iteration of the time loop (lax.scan unroll; float rounding only)
    solver: str = "Newton"
    iterations: int = 4
    ls_iterations: int = 8
    contact_timeconst: float = 0.015
    contact_dampratio: float = 1.0  # [R] > 1: overdamped ground (a point pushed into a higher patch is not thrown)
    friction: float = 0.9
    contact: str = "paper"  # "paper" (spec §1.3 point forces, no solver) or "mujoco" (MuJoCo soft contact)
    jacobian: str = "dense"  # mass-matrix layout: "dense" (LAPACK / cuSolver Cholesky) or "sparse" (MJX's own)
    mass_factor: str = "mjx"  # paper ground, dense: "mjx" (MJX's LAPACK / cuSolver) or "jax" (plain JAX, unrolled)
    # the paper ground's constants (spec §1.3; contact = "paper")
    ground_k_n: float = GroundParams.k_n  # N/m per point, normal stiffness
    ground_v_n_max: float = GroundParams.v_n_max  # m/s, normal relaxation speed
    ground_k_t: float = GroundParams.k_t  # N/m per point, stiction stiffness
    ground_v_t_max: float = GroundParams.v_t_max  # m/s, stiction relaxation speed
    ground_mu_stick: float = GroundParams.mu_stick
    ground_mu_slide: float = GroundParams.mu_slide
    ground_v_limit: float = GroundParams.v_limit  # m/s, sliding → stiction below this speed

    def ground(self) -> GroundParams:
        return GroundParams(
            k_n=self.ground_k_n,
            v_n_max=self.ground_v_n_max,
            k_t=self.ground_k_t,
            v_t_max=self.ground_v_t_max,
            mu_stick=self.ground_mu_stick,
            mu_slide=self.ground_mu_slide,
            v_limit=self.ground_v_limit,
        )

    def settings(self) -> SolverSettings:
        return SolverSettings(
            timestep=self.timestep,
            solver=self.solver,
            iterations=self.iterations,
            ls_iterations=self.ls_iterations,
            contact_timeconst=self.contact_timeconst,
            contact_dampratio=self.contact_dampratio,
            friction=self.friction,
            contact=self.contact,
            ground=self.ground(),
            jacobian=self.jacobian,
            mass_factor=self.mass_factor,
        )


@dataclasses.dataclass(frozen=True)
class ControllerCfg:
    m4_wiring: str = "sg_code"  # "paper" or "sg_code" (spec §10.1)
    init_params: str = "default"  # "default" = shipped param_02cm, or a JSON file (relative to the config)
    asymmetric: bool = False  # optimise separate left and right sets (2 × 82; turning)


@dataclasses.dataclass(frozen=True)
class EvalCfg:
    duration: float = 20.0  # s per evaluation
    v_tgt: float = 1.2  # m/s
    metabolic: str = "umberger2003"
    fall_height: float = 0.8
    chunk: float = 1.0
    skip_fallen: str = "auto"  # skip blocks of fallen worlds: "auto" (on a CPU), "on" or "off"
    scenarios: int = 1  # robust optimisation: evaluate each set at S initial speeds (and terrain seeds)
    scenario_cost: str = "worst"  # how the S scenario costs make one: "worst" (max) or "mean"
    speed_jitter: float = 0.03  # m/s between scenario initial speeds (offsets 0, j, 2j, ...)
    cost: str = "eqn1"  # "eqn1" (spec §7.1), "turn" (|v| term, minus yaw_weight × yaw rate) or "heading"
    yaw_weight: float = 100.0  # turn: cost per rad/s of yaw rate; heading: per rad short of heading_tgt
    heading_tgt: float = 50.0  # heading: the change of walking direction sought (deg)
    turn_direction: str = "left"  # turn / heading: the side rewarded, "left" or "right"
    min_distance: float = 0.0  # m [R]: a world ending without a fall short of this CoM advance costs a fall there

    def speed_offsets(self) -> tuple[float, ...]:
        return tuple(self.speed_jitter * k for k in range(self.scenarios))

    @property
    def direction(self) -> float:
        """+1 for ``turn_direction = "left"``, −1 for "right" (the sign on yaw rate and walking direction)."""
        return -1.0 if self.turn_direction == "right" else 1.0


@dataclasses.dataclass(frozen=True)
class OptCfg:
    strategy: str = "cma_es"
    population: int = 16
    generations: int = 400
    sigma0: float = 0.05  # initial step size on the raw multipliers p (spec §6.2)
    restarts: str = "none"
    max_restarts: int = 4
    checkpoint_every: int = 10
    learning_rate: float = 0.05  # open_es: optax Adam learning rate
    final_samples: int = 0  # populations drawn from the final distribution for the final selection
    final_alone: int = 0  # 0: every candidate re-evaluated alone; N: all in one batch first, then the best N
    # of that screen (and the best so far) alone
    final_workers: int = 0  # threads running the single-world evaluations side by side; 0: one per CPU core
    # (at most 16) when they run on the CPU, one on a GPU
    final_device: str = "cpu"  # where they run: "cpu" (the host's cores, what `reflexjax evaluate` gives on a
    # CPU) or "default" (JAX's default device, e.g. the GPU)
    final_speed_tol: float = 0.05  # m/s: final selection prefers steady sets this close to v_tgt
    final_scenarios: str = "first"  # final selection ranks by scenario 0 alone ("first") or by the run's
    # fitness over all S scenarios ("all": rough ground, where one seed lets a slow non-faller win)
    stop_at_target: bool = False  # end at the first generation whose best is steady within target_speed_tol
    target_speed_tol: float = 0.0  # m/s: stop_at_target's in-batch tolerance (0 = final_speed_tol); a margin
    # inside final_speed_tol keeps the single-world re-evaluation (other batch shape, device) in the band
    free: tuple[str, ...] = ()  # parameter and group names CMA-ES searches; the others keep the start's values
    # (() = all 82)
    sigma_scale: tuple[tuple[str, float], ...] = ()  # (parameter or group name, factor): its initial step is
    # sigma0 × factor (pycma's CMA_stds); () = one σ0 for every coordinate
    stop_sigma: float = 0.0  # end after the first generation whose σ (mean step size) is below this (0 = off)
    stop_window: int = 0  # end once the best cost so far has improved by at most stop_tol over this many
    stop_tol: float = 0.0  # generations (absolute cost units; stop_window 0 = off)


@dataclasses.dataclass(frozen=True)
class ScheduleCfg:
    """Unsteady behaviours (spec §8): parameter sets switched at heel strikes.

    The model walks with ``before`` until the first touch-down at or after ``switch_time``; each of the
    next ``steps`` steps (touch-down to touch-down) uses its own parameter set, which the optimisation
    searches; from the following touch-down on it walks with ``after``. Off while ``switch_time`` is 0.
    """

    before: str = ""  # parameter file of the steady gait before the change (relative to the config)
    after: str = ""  # parameter file of the steady gait after it ("" = before)
    switch_time: float = 0.0  # s; 0 = no schedule
    steps: int = 2  # steps with their own (optimised) parameter sets

    @property
    def active(self) -> bool:
        return self.switch_time > 0

    @property
    def n_sets(self) -> int:
        """Sets in the evaluated sequence: before, one per transition step, after."""
        return self.steps + 2


@dataclasses.dataclass(frozen=True)
class Config:
    run: RunCfg = RunCfg()
    body: BodyCfg = BodyCfg()
    initial: InitialCondition = InitialCondition()
    controller: ControllerCfg = ControllerCfg()
    evaluation: EvalCfg = EvalCfg()
    optimizer: OptCfg = OptCfg()
    terrain: TerrainCfg = TerrainCfg()
    schedule: ScheduleCfg = ScheduleCfg()
    source: str = "<embedded default>"

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("source")
        return d


SECTIONS = {f.name: f.type for f in dataclasses.fields(Config) if f.name != "source"}
_SECTION_CLS = {
    "run": RunCfg,
    "body": BodyCfg,
    "initial": InitialCondition,
    "controller": ControllerCfg,
    "evaluation": EvalCfg,
    "optimizer": OptCfg,
    "terrain": TerrainCfg,
    "schedule": ScheduleCfg,
}


def _closest(name: str, options) -> str:
    m = difflib.get_close_matches(name, list(options), n=1)
    return f" (did you mean '{m[0]}'?)" if m else ""


#: (section, key) of the keys that hold a list of strings (every other list holds numbers)
STRING_LISTS = {("optimizer", "free")}
#: (section, key) of the keys that hold a table of names to numbers (recorded as [name, number] pairs)
NAME_TABLES = {("optimizer", "sigma_scale")}


def _typed(value: Any, default: Any, where: str, strings: bool = False, table: bool = False) -> Any:
    if table:
        pairs = list(value.items()) if isinstance(value, dict) else value
        if not isinstance(pairs, list) or any(
            not isinstance(kv, list | tuple)
            or len(kv) != 2
            or not isinstance(kv[0], str)
            or isinstance(kv[1], bool)
            or not isinstance(kv[1], int | float)
            for kv in pairs
        ):
            raise UserError(f"{where}: expected a table of names to numbers, got {_short(value)}")
        if len(pairs) > 1000:
            raise UserError(f"{where}: at most 1000 names, got {len(pairs)}")
        return tuple((k, _finite(v, where)) for k, v in pairs)
    if strings:
        if not isinstance(value, list) or any(not isinstance(v, str) for v in value):
            raise UserError(f"{where}: expected a list of strings, got {_short(value)}")
        if len(value) > 1000:
            raise UserError(f"{where}: at most 1000 names, got {len(value)}")
        return tuple(value)
    if isinstance(default, tuple):
        if not isinstance(value, list) or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value):
            raise UserError(f"{where}: expected a list of numbers, got {_short(value)}")
        if len(value) > 1000:
            raise UserError(f"{where}: at most 1000 numbers, got {len(value)}")
        return tuple(_finite(v, where) for v in value)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise UserError(f"{where}: expected true/false, got {_short(value)}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise UserError(f"{where}: expected an integer, got {_short(value)}")
        if not -(2**63) <= value < 2**63:
            raise UserError(f"{where}: integer out of range, got {_short(value)}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise UserError(f"{where}: expected a number, got {_short(value)}")
        return _finite(value, where)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise UserError(f"{where}: expected a string, got {_short(value)}")
        if len(value) > 4096 or "\0" in value:
            raise UserError(f"{where}: expected a string of at most 4096 characters without NUL, got {_short(value)}")
        return value
    raise UserError(f"{where}: unsupported value {_short(value)}")


def _short(value: Any) -> str:
    """``repr(value)`` cut to one short line for a message."""
    text = repr(value).replace("\n", " ")
    return text if len(text) <= 60 else text[:57] + "..."


def _finite(value: int | float, where: str) -> float:
    """A finite float from a TOML number (nan, inf and integers beyond the float range are errors)."""
    try:
        x = float(value)
    except OverflowError:
        raise UserError(f"{where}: number out of range, got {_short(value)}") from None
    if not math.isfinite(x):
        raise UserError(f"{where}: expected a finite number, got {x}")
    return x


def check_data(data: dict[str, Any], source: str) -> dict[str, dict[str, Any]]:
    """The typed sections of plain config data; an unknown section or key, or a wrong type, is a one-line
    :class:`UserError` that names ``source``."""
    sections: dict[str, dict[str, Any]] = {}
    for sec, body in data.items():
        if sec not in _SECTION_CLS:
            raise UserError(f"{source}: unknown section [{sec}]{_closest(sec, _SECTION_CLS)}")
        if not isinstance(body, dict):
            raise UserError(f"{source}: [{sec}] must be a table of keys")
        cls = _SECTION_CLS[sec]
        defaults = cls()
        names = {f.name for f in dataclasses.fields(cls)}
        vals = {}
        for key, value in body.items():
            if key not in names:
                raise UserError(f"{source}: unknown key '{key}' in [{sec}]{_closest(key, names)}")
            vals[key] = _typed(
                value,
                getattr(defaults, key),
                f"{source}: [{sec}] {key}",
                strings=(sec, key) in STRING_LISTS,
                table=(sec, key) in NAME_TABLES,
            )
        sections[sec] = vals
    return sections


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Config data ``base`` with the keys of ``over`` replacing its own, section by section."""
    merged = {sec: dict(body) for sec, body in base.items()}
    for sec, body in over.items():
        merged.setdefault(sec, {}).update(body)
    return merged


def from_dict(data: dict[str, Any], source: str = "<dict>", base_dir: Path | None = None) -> Config:
    """Build and validate a :class:`Config` from plain data (e.g. parsed TOML)."""
    sections = {sec: _SECTION_CLS[sec](**vals) for sec, vals in check_data(data, source).items()}
    cfg = Config(**sections, source=source)
    validate(cfg, base_dir)
    return cfg


def config_from_params_meta(path: str | Path) -> Config | None:
    """The config a parameter file was optimised with (``meta.config`` written by ``optimize``), if any."""
    import json

    try:
        meta = json.loads(Path(path).read_text()).get("meta", {})
    except (OSError, ValueError, AttributeError):
        return None
    data = meta.get("config") if isinstance(meta, dict) else None
    if not isinstance(data, dict):
        return None
    return from_recorded({k: v for k, v in data.items() if isinstance(v, dict)}, f"{path} (meta.config)")


def from_recorded(data: dict[str, Any], source: str) -> Config:
    """A config an optimisation recorded as plain data (``config.json``, ``meta.config``), for evaluating
    its result: the search start (init_params) and a schedule's before/after files play no part then
    (the parameters, and a schedule's whole sequence, are in the result), so their paths are dropped.

    A recording names every key; one whose ``[body]`` has no ``contact`` predates that key and was made on
    MuJoCo contact, so it is read as ``contact = "mujoco"`` (not as today's default, the paper ground)."""
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    if isinstance(data.get("body"), dict):
        data["body"].setdefault("contact", "mujoco")
    if isinstance(data.setdefault("controller", {}), dict):
        data["controller"]["init_params"] = "default"
    if isinstance(data.get("schedule"), dict):
        data["schedule"].update(before="", after="")
    return from_dict(data, source=source)


def _check_sigma_scale(o: OptCfg, searched: set[int], bad: Callable[[str], None]) -> None:
    """Names, factors and reach of ``[optimizer] sigma_scale``."""
    try:
        free_indices(tuple(k for k, _ in o.sigma_scale))
    except ValueError as err:
        bad(str(err))
    for name, f in o.sigma_scale:
        if not 1e-3 <= f <= 1e3:
            bad(f"{name} = {f:g}: a factor must be in [1e-3, 1e3]")
        if not searched & set(free_indices((name,))):
            bad(f"scales {name!r}, which [optimizer] free does not search")


def validate(cfg: Config, base_dir: Path | None = None) -> None:
    """Check values that types alone cannot (raises :class:`UserError`, one line)."""
    src = cfg.source

    def bad(sec: str, key: str, msg: str) -> None:
        raise UserError(f"{src}: [{sec}] {key} {msg}")

    b, e, o, c = cfg.body, cfg.evaluation, cfg.optimizer, cfg.controller
    for sec in SECTIONS:  # every number finite (a config built in code skips _typed)
        for f in dataclasses.fields(getattr(cfg, sec)):
            v = getattr(getattr(cfg, sec), f.name)
            vals = v if isinstance(v, tuple) else (v,)
            if any(isinstance(x, float) and not math.isfinite(x) for x in vals):
                bad(sec, f.name, f"must be finite, got {v}")
    if bad_run_name(cfg.run.name):
        bad(
            "run",
            "name",
            "must be a folder name (1-100 characters, no '/', '\\' or control characters, "
            f"not starting with '.'), got {cfg.run.name!r}",
        )
    if not 0 <= cfg.run.seed < 2**32:
        bad("run", "seed", f"must be in [0, 2^32 - 1] (JAX keys hold 32 bits), got {cfg.run.seed}")
    if not 1 <= cfg.run.devices <= 4096:
        bad("run", "devices", f"must be in [1, 4096], got {cfg.run.devices}")
    if b.variant not in ("3d", "2d"):
        bad("body", "variant", f"must be '3d' or '2d', got {b.variant!r}")
    if not b.timestep > 0:
        bad("body", "timestep", f"must be positive, got {b.timestep}")
    for delay_s in (dl.T_S, dl.T_M, dl.T_L, dl.T_SS, dl.T_SS + dl.T_S):
        try:
            dl.steps_for(delay_s, b.timestep)
        except UserError as err:
            bad("body", "timestep", f"= {b.timestep * 1e3:g} ms: {err}")
    if b.muscle_substeps < 1:
        bad("body", "muscle_substeps", f"must be >= 1, got {b.muscle_substeps}")
    if not 0 <= b.muscle_unroll <= b.muscle_substeps:
        bad(
            "body",
            "muscle_unroll",
            f"must be in [0, muscle_substeps = {b.muscle_substeps}] (0: by device), got {b.muscle_unroll}",
        )
    if not 1 <= b.step_unroll <= 64:
        bad("body", "step_unroll", f"must be in [1, 64], got {b.step_unroll}")
    if b.solver not in ("Newton", "CG"):
        bad("body", "solver", f"must be 'Newton' or 'CG', got {b.solver!r}")
    if b.iterations < 1 or b.ls_iterations < 1:
        bad("body", "iterations", "and ls_iterations must be >= 1")
    if not b.contact_timeconst > 2 * b.timestep:
        bad("body", "contact_timeconst", f"must exceed 2 x timestep ({2 * b.timestep:g} s)")
    if b.contact not in CONTACT_KINDS:
        bad("body", "contact", f"must be one of {CONTACT_KINDS}, got {b.contact!r}")
    if b.jacobian not in JACOBIANS:
        bad("body", "jacobian", f"must be one of {JACOBIANS}, got {b.jacobian!r}")
    if b.mass_factor not in MASS_FACTORS:
        bad("body", "mass_factor", f"must be one of {MASS_FACTORS}, got {b.mass_factor!r}")
    b.ground().validate(f"{cfg.source}: [body]")
    if not 0.1 <= b.contact_dampratio <= 20:
        bad("body", "contact_dampratio", f"must be in [0.1, 20], got {b.contact_dampratio}")
    if not 0 < b.friction <= 3:
        bad("body", "friction", f"must be in (0, 3], got {b.friction}")
    if c.m4_wiring not in ("paper", "sg_code"):
        bad("controller", "m4_wiring", f"must be 'paper' or 'sg_code', got {c.m4_wiring!r}")
    if c.init_params != "default":
        p = resolve(c.init_params, base_dir)
        if not p.is_file():
            bad("controller", "init_params", f"file not found: {p}")
    if not e.duration > 0:
        bad("evaluation", "duration", f"must be positive, got {e.duration}")
    if e.duration > 3600:
        bad("evaluation", "duration", f"must be at most 3600 s, got {e.duration}")
    if not 0 < e.chunk <= 3600:
        bad("evaluation", "chunk", f"must be in (0, 3600] s, got {e.chunk}")
    if e.skip_fallen not in ("auto", "on", "off"):
        bad("evaluation", "skip_fallen", f'must be "auto", "on" or "off", got {e.skip_fallen!r}')
    if not 0 <= e.v_tgt <= 10:
        bad("evaluation", "v_tgt", f"must be in [0, 10] m/s, got {e.v_tgt}")
    from reflexjax.metabolic import MODELS

    if e.metabolic not in MODELS:
        bad("evaluation", "metabolic", f"must be one of {sorted(MODELS)}, got {e.metabolic!r}")
    if not 1 <= e.scenarios <= 64:
        bad("evaluation", "scenarios", f"must be in [1, 64], got {e.scenarios}")
    if not (math.isfinite(e.min_distance) and e.min_distance >= 0):
        bad("evaluation", "min_distance", f"must be a distance >= 0 m (0 = off), got {e.min_distance}")
    if e.scenario_cost not in SCENARIO_COSTS:
        bad("evaluation", "scenario_cost", f"must be one of {SCENARIO_COSTS}, got {e.scenario_cost!r}")
    if not 0 <= e.speed_jitter <= 1:
        bad("evaluation", "speed_jitter", f"must be in [0, 1] m/s, got {e.speed_jitter}")
    if not 0.2 < e.fall_height < 1.3:
        bad("evaluation", "fall_height", f"must be in (0.2, 1.3) m, got {e.fall_height}")
    if o.strategy not in STRATEGIES:
        bad("optimizer", "strategy", f"must be one of {STRATEGIES}, got {o.strategy!r}")
    if not 2 <= o.population <= 2**24:
        bad("optimizer", "population", f"must be in [2, 2^24], got {o.population}")
    if not 1 <= o.generations <= 10**7:
        bad("optimizer", "generations", f"must be in [1, 10^7], got {o.generations}")
    if not 0 < o.sigma0 <= 10:
        bad("optimizer", "sigma0", f"must be in (0, 10] (raw multipliers), got {o.sigma0}")
    if not 0 <= o.max_restarts <= 20:
        bad("optimizer", "max_restarts", f"must be in [0, 20], got {o.max_restarts}")
    if o.restarts not in RESTARTS:
        bad("optimizer", "restarts", f"must be one of {RESTARTS}, got {o.restarts!r}")
    if not 1 <= o.checkpoint_every <= 10**7:
        bad("optimizer", "checkpoint_every", f"must be in [1, 10^7], got {o.checkpoint_every}")
    if o.final_samples < 0 or o.final_samples > 100:
        bad("optimizer", "final_samples", f"must be in [0, 100], got {o.final_samples}")
    if not 0 <= o.final_alone <= 1000:
        bad("optimizer", "final_alone", f"must be in [0, 1000] (0: every candidate alone), got {o.final_alone}")
    if not 0 <= o.final_workers <= 64:
        bad("optimizer", "final_workers", f"must be in [0, 64] (0: one per CPU core), got {o.final_workers}")
    if o.final_device not in FINAL_DEVICES:
        bad("optimizer", "final_device", f"must be one of {FINAL_DEVICES}, got {o.final_device!r}")
    if not 0 <= o.target_speed_tol <= o.final_speed_tol:
        bad(
            "optimizer",
            "target_speed_tol",
            f"must be in [0, final_speed_tol = {o.final_speed_tol}] (0 = final_speed_tol), got {o.target_speed_tol}",
        )
    if o.final_scenarios not in FINAL_SCENARIOS:
        bad("optimizer", "final_scenarios", f"must be one of {FINAL_SCENARIOS}, got {o.final_scenarios!r}")
    if not 0 < o.final_speed_tol <= 10:
        bad("optimizer", "final_speed_tol", f"must be in (0, 10] m/s, got {o.final_speed_tol}")
    if not 0 < o.learning_rate <= 10:
        bad("optimizer", "learning_rate", f"must be in (0, 10], got {o.learning_rate}")
    if not isinstance(o.free, tuple) or any(not isinstance(x, str) for x in o.free):
        bad("optimizer", "free", f"must be a list of parameter or group names, got {o.free!r}")
    try:
        free = free_indices(o.free)
    except ValueError as err:
        bad("optimizer", "free", str(err))
    _check_sigma_scale(o, set(free or range(N_PARAMS)), lambda msg: bad("optimizer", "sigma_scale", msg))
    if not 0 <= o.stop_sigma < o.sigma0:
        bad("optimizer", "stop_sigma", f"must be in [0, sigma0 = {o.sigma0:g}) (0 = off), got {o.stop_sigma}")
    if o.stop_sigma > 0 and o.strategy == "open_es":
        bad("optimizer", "stop_sigma", "cannot end an open_es run (its σ stays sigma0); set it to 0")
    if not 0 <= o.stop_window <= 10**4:
        bad("optimizer", "stop_window", f"must be in [0, 10^4] generations (0 = off), got {o.stop_window}")
    if not 0 <= o.stop_tol <= 1e6:
        bad("optimizer", "stop_tol", f"must be a cost difference in [0, 1e6], got {o.stop_tol}")
    if o.stop_tol > 0 and o.stop_window == 0:
        bad("optimizer", "stop_tol", "has no effect without stop_window > 0 (the generations it looks back over)")
    if e.cost not in ("eqn1", "turn", "heading"):
        bad("evaluation", "cost", f"must be 'eqn1', 'turn' or 'heading', got {e.cost!r}")
    if not 0 <= e.heading_tgt <= 180:
        bad("evaluation", "heading_tgt", f"must be in [0, 180] deg, got {e.heading_tgt}")
    if e.turn_direction not in ("left", "right"):
        bad("evaluation", "turn_direction", f"must be 'left' or 'right', got {e.turn_direction!r}")
    sc = cfg.schedule
    if sc.switch_time < 0 or sc.switch_time >= e.duration:
        bad("schedule", "switch_time", f"must be in [0, duration = {e.duration:g}) s, got {sc.switch_time}")
    if not 0 <= sc.steps <= 16:
        bad("schedule", "steps", f"must be in [0, 16], got {sc.steps}")
    if sc.active:
        if c.asymmetric:
            bad(
                "schedule", "switch_time", "cannot be combined with [controller] asymmetric (each step has its own set)"
            )
        for key in ("before", "after"):
            f = getattr(sc, key)
            if f and not resolve(f, base_dir).is_file():
                bad("schedule", key, f"file not found: {resolve(f, base_dir)}")
    if not 0 <= e.yaw_weight <= 1e4:
        bad("evaluation", "yaw_weight", f"must be in [0, 1e4], got {e.yaw_weight}")
    if not 0 <= cfg.terrain.seed < 2**32 - 64:
        bad("terrain", "seed", f"must be in [0, 2^32 - 65] (scenario k uses seed + k), got {cfg.terrain.seed}")
    cfg.terrain.validate(src)
    ic = cfg.initial
    if not -5 <= ic.speed <= 10:
        bad("initial", "speed", f"must be in [-5, 10] m/s, got {ic.speed}")
    if not -5 <= ic.lateral_speed <= 5:
        bad("initial", "lateral_speed", f"must be in [-5, 5] m/s, got {ic.lateral_speed}")
    for key in ("ankle_L", "knee_L", "hip_L", "ankle_R", "knee_R", "hip_R"):  # paper angles, standing 90/180
        if not 0 < getattr(ic, key) < 360:
            bad("initial", key, f"must be in (0, 360) deg, got {getattr(ic, key)}")
    for key in ("roll_L", "roll_R", "whole_roll"):
        if not -90 <= getattr(ic, key) <= 90:
            bad("initial", key, f"must be in [-90, 90] deg, got {getattr(ic, key)}")
    for key in ("ball_x", "ball_y"):
        if not -100 <= getattr(ic, key) <= 100:
            bad("initial", key, f"must be in [-100, 100] m, got {getattr(ic, key)}")


def bad_run_name(name: str) -> bool:
    """Whether ``name`` cannot be a run's folder name (a path, empty, hidden, over 100 characters)."""
    return (
        not name
        or len(name) > 100
        or name.startswith(".")
        or any(ch in name for ch in "/\\")
        or any(ord(ch) < 32 or ord(ch) == 127 for ch in name)
    )


def resolve(path: str, base_dir: Path | None) -> Path:
    p = Path(path)
    if not p.is_absolute() and base_dir is not None:
        p = base_dir / p
    return p


def read_toml(p: Path, what: str = "config file") -> dict[str, Any]:
    """Parse a TOML file; a missing, unreadable or invalid file is a one-line :class:`UserError`."""
    if not p.is_file():
        raise UserError(f"{what} not found: {p}")
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as err:
        raise UserError(f"{p}: invalid TOML ({err})") from None
    except UnicodeDecodeError:
        raise UserError(f"{p}: not a text file") from None


# keys whose value is a file path relative to the config that names it
PATH_KEYS = (("controller", "init_params"), ("schedule", "before"), ("schedule", "after"))


def load_data(p: Path, chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The checked data of config file ``p`` with its ``extends`` chain applied: the parent's keys (path
    relative to ``p``), then ``p``'s own. Relative file paths of a parent are re-based onto ``p``'s folder."""
    data = read_toml(p, "config file" if not chain else f"{chain[-1]}: extends: file")
    parent = data.pop("extends", None)
    check_data(data, str(p))  # an unknown key or a wrong type names the file that holds it
    own = {sec: dict(body) for sec, body in data.items()}
    if parent is None:
        return own
    if not isinstance(parent, str) or not parent:
        raise UserError(f"{p}: extends must be a config file path (relative to this file), got {_short(parent)}")
    here = p.resolve()
    seen = (*chain, here)
    q = resolve(parent, p.parent)
    if q.resolve() in seen:
        names = " -> ".join(str(x) for x in (*seen, q.resolve()))
        raise UserError(f"{p}: extends cycle: {names}")
    base = load_data(q, seen)
    for sec, key in PATH_KEYS:
        v = base.get(sec, {}).get(key)
        if isinstance(v, str) and v and v != "default" and not Path(v).is_absolute():
            base[sec][key] = os.path.relpath(q.parent / v, p.parent)
    return merge(base, own)


def load_config(path: str | Path) -> Config:
    """Read and validate a TOML config file (with its ``extends`` chain, see :func:`load_data`)."""
    p = Path(path)
    data = load_data(p)
    if not data:
        raise UserError(
            f"{p}: the config is empty; name at least its [optimizer] settings (an empty config "
            "would start the default 400-generation run)"
        )
    return from_dict(data, source=str(p), base_dir=p.parent)


def override(cfg: Config, section: str, **kw: Any) -> Config:
    """A copy of ``cfg`` with some keys of one section replaced (re-validated)."""
    sec = dataclasses.replace(getattr(cfg, section), **kw)
    new = dataclasses.replace(cfg, **{section: sec})
    base = Path(cfg.source).parent if cfg.source and not cfg.source.startswith("<") else None
    validate(new, base)
    return new


def schedule_paths(cfg: Config) -> tuple[Path, Path]:
    """The resolved ``before`` and ``after`` parameter files of an active [schedule]."""
    base = Path(cfg.source).parent if cfg.source and not cfg.source.startswith("<") else None
    sc = cfg.schedule
    return resolve(sc.before, base), resolve(sc.after or sc.before, base)


def init_params_path(cfg: Config) -> Path | None:
    """The resolved init_params file of a loaded config, or None for the shipped vector."""
    if cfg.controller.init_params == "default":
        return None
    base = Path(cfg.source).parent if cfg.source and not cfg.source.startswith("<") else None
    return resolve(cfg.controller.init_params, base)
