"""``reflexjax results``: the behaviour table (spec §8) regenerated from result folders, so that no number in it
is typed by hand (docs/results_table.md).

A TOML spec lists the behaviours (``[[behaviour]]``: name, behaviour, paper, result folder, target). Each row's
numbers are the result's ``best_params.json`` re-evaluated alone with :func:`reflexjax.evaluate.evaluate_run`,
the call of ``reflexjax evaluate RESULT/best_params.json --json`` (the file's recorded config), and the run's
``log.jsonl``: generations, population, and the wall time summed per device. A folder without a final result
but with a checkpoint is evaluated on the checkpoint's best so far, labelled in-progress; a missing folder is a
row that says "no result yet".
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import json
import math
import re
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from reflexjax import evaluate as ev
from reflexjax import params as prm
from reflexjax import runfolder as rf
from reflexjax.errors import UserError
from reflexjax.progress import Status
from reflexjax.studies.output import output_dir

BEGIN = "<!-- results:begin -->"
END = "<!-- results:end -->"
LOG = "log.jsonl"
UNRECORDED = "unrecorded"  # the device of log lines written before the log had a device field
FLIGHT_AFTER_S = 1.0  # flight phases are counted after the start-up from the initial condition
FLIGHT_MIN_S = 0.01  # shortest interval with neither foot on the ground that counts as a flight phase
_NAME = re.compile(r"[A-Za-z0-9_.-]+")
_CKPT = re.compile(r"gen_(\d{6,})")

__all__ = [
    "Target",
    "Behaviour",
    "load_spec",
    "read_logs",
    "latest_checkpoint",
    "check_target",
    "count_flight_phases",
    "outcome_text",
    "target_text",
    "wall_text",
    "evaluate_row",
    "build_rows",
    "markdown_table",
    "replace_section",
    "results_command",
    "register",
]


# --- the spec ---------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Target:
    """What a behaviour must show to count as reached; every given condition must hold (none given: no target)."""

    steady: bool = False  # ends steady (six steady touch-downs, spec §7.1)
    duration: float | None = None  # s walked without a fall
    speed: float | str | None = None  # m/s, or "v_tgt": the result's recorded [evaluation] v_tgt
    speed_tol: float = 0.05  # m/s around speed
    max_cot: float | None = None  # J/(kg m)
    min_distance: float | None = None  # m of forward CoM travel
    max_turn_radius: float | None = None  # m (steady turning)
    min_direction_change: float | None = None  # deg: |walking direction| at the end
    side: str | None = None  # "left" / "right": the side of the steady turn (yaw rate), or of the direction
    # change (walking direction) when min_direction_change is given
    past_obstacles: bool = False  # CoM beyond the end of the last obstacle of the recorded terrain
    flight_phases: int | None = None  # intervals with neither foot on the ground (a traced rollout)

    @property
    def empty(self) -> bool:
        return self == Target()


#: target keys → (accepted types, check of the value, what the value must be)
_TARGET_KEYS: dict[str, tuple[tuple[type, ...], Any, str]] = {
    "steady": ((bool,), lambda v: True, "true or false"),
    "duration": ((int, float), lambda v: 0 < v <= 3600, "a time in (0, 3600] s"),
    "speed": ((int, float, str), lambda v: v == "v_tgt" if isinstance(v, str) else 0 <= v <= 20, 'm/s or "v_tgt"'),
    "speed_tol": ((int, float), lambda v: 0 < v <= 10, "a positive speed (m/s)"),
    "max_cot": ((int, float), lambda v: v > 0, "a positive J/(kg m)"),
    "min_distance": ((int, float), lambda v: v > 0, "a positive distance (m)"),
    "max_turn_radius": ((int, float), lambda v: v > 0, "a positive radius (m)"),
    "min_direction_change": ((int, float), lambda v: 0 < v <= 180, "an angle in (0, 180] deg"),
    "side": ((str,), lambda v: v in ("left", "right"), "'left' or 'right'"),
    "past_obstacles": ((bool,), lambda v: True, "true or false"),
    "flight_phases": ((int,), lambda v: 1 <= v <= 1000, "a whole number in [1, 1000]"),
}
_ROW_KEYS = ("name", "behaviour", "paper", "result", "logs", "target")


@dataclasses.dataclass(frozen=True)
class Behaviour:
    """One row of the spec: a behaviour, the paper's figure for it, its result folder and target."""

    name: str
    behaviour: str
    paper: str
    result: Path  # the run folder (the spec's path joined to the spec file's folder)
    logs: tuple[str, ...]  # logs of the run, relative to the folder, summed in order
    target: Target


def _closest(key: str, options: tuple[str, ...] | list[str]) -> str:
    near = difflib.get_close_matches(key, options, n=1)
    return f" (did you mean {near[0]!r}?)" if near else f" (known: {', '.join(options)})"


def _target(data: Any, where: str) -> Target:
    if not isinstance(data, dict):
        raise UserError(f"{where}: target must be a table of conditions, e.g. {{ steady = true }}")
    kw: dict[str, Any] = {}
    for k, v in data.items():
        if k not in _TARGET_KEYS:
            raise UserError(f"{where}: unknown target key {k!r}{_closest(k, list(_TARGET_KEYS))}")
        types, ok, what = _TARGET_KEYS[k]
        good = isinstance(v, types) and not (isinstance(v, bool) and bool not in types)
        if good and isinstance(v, float):
            good = math.isfinite(v)
        if not good or not ok(v):
            raise UserError(f"{where}: target.{k} must be {what}, got {v!r}")
        kw[k] = float(v) if isinstance(v, int) and not isinstance(v, bool) and float in types else v
    if "speed_tol" in kw and "speed" not in kw:
        raise UserError(f"{where}: target.speed_tol needs target.speed")
    return Target(**kw)


def _text(entry: dict[str, Any], key: str, where: str) -> str:
    v = entry.get(key)
    if not isinstance(v, str) or not v.strip() or "\n" in v:
        raise UserError(f"{where}: {key} must be a non-empty one-line string, got {v!r}")
    return v.strip()


def load_spec(path: str | Path) -> list[Behaviour]:
    """The behaviours of a results spec (TOML ``[[behaviour]]`` tables); every problem is a one-line UserError."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UserError(f"{p}: no such results spec") from None
    except (OSError, UnicodeDecodeError) as err:
        raise UserError(f"{p}: cannot read the results spec ({rf.reason(err)})") from None
    except tomllib.TOMLDecodeError as err:
        raise UserError(f"{p}: invalid TOML ({str(err).splitlines()[0]})") from None
    extra = sorted(set(data) - {"behaviour"})
    if extra:
        raise UserError(f"{p}: unknown top-level key {extra[0]!r} (a results spec holds [[behaviour]] tables only)")
    rows = data.get("behaviour")
    if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
        raise UserError(f"{p}: expected one or more [[behaviour]] tables")
    out: list[Behaviour] = []
    seen: set[str] = set()
    for i, entry in enumerate(rows, 1):
        where = f"{p}: behaviour {i}"
        name = entry.get("name")
        if not isinstance(name, str) or not _NAME.fullmatch(name):
            raise UserError(f"{where}: name must be letters, digits, '_', '.' or '-', got {name!r}")
        where = f"{p}: behaviour {i} ({name})"
        if name in seen:
            raise UserError(f"{where}: duplicate name")
        seen.add(name)
        for k in entry:
            if k not in _ROW_KEYS:
                raise UserError(f"{where}: unknown key {k!r}{_closest(k, _ROW_KEYS)}")
        result = _text(entry, "result", where)
        logs = entry.get("logs", [LOG])
        if not isinstance(logs, list) or not logs or not all(isinstance(x, str) and x.strip() for x in logs):
            raise UserError(f"{where}: logs must be a non-empty list of file names in the result folder")
        out.append(
            Behaviour(
                name=name,
                behaviour=_text(entry, "behaviour", where),
                paper=_text(entry, "paper", where),
                result=p.parent / result,
                logs=tuple(logs),
                target=_target(entry.get("target", {}), where),
            )
        )
    return out


def select(rows: list[Behaviour], only: str | None, spec: str | Path) -> list[Behaviour]:
    """The rows named in ``--only NAME,NAME`` (all without it), in the spec's order."""
    if not only:
        return rows
    keep = [s.strip() for s in only.split(",")]
    unknown = sorted(set(keep) - {r.name for r in rows})
    if "" in keep or unknown:
        bad = unknown[0] if unknown else "''"
        raise UserError(f"{spec}: --only names unknown behaviour {bad}{_closest(bad, [r.name for r in rows])}")
    return [r for r in rows if r.name in keep]


# --- what a run folder holds -----------------------------------------------------------------------------------


def read_logs(folder: Path, logs: tuple[str, ...] = (LOG,)) -> dict[str, Any]:
    """Generations, populations and generation wall time per device of a run's logs (summed over the logs).

    A log's generations are its last record's generation (a resumed run's log is trimmed to its checkpoint,
    so it has one line per generation); lines without a device field count under ``"unrecorded"``."""
    per: list[dict[str, Any]] = []
    total: dict[str, float] = {}
    for name in logs:
        path = folder / name
        recs, dropped = rf.read_log(path)
        wall: dict[str, float] = {}
        for r in recs:
            dev = r.get("device") or UNRECORDED
            w = r.get("wall_s")
            if isinstance(w, int | float) and not isinstance(w, bool) and math.isfinite(w):
                wall[dev] = wall.get(dev, 0.0) + float(w)
        pops = sorted({r["population"] for r in recs if isinstance(r.get("population"), int)})
        per.append(
            {
                "log": name,
                "exists": path.is_file(),
                "generations": max((r["generation"] for r in recs), default=0),
                "population": pops,
                "wall_s_by_device": wall,
                "dropped_lines": dropped,
            }
        )
        for dev, w in wall.items():
            total[dev] = total.get(dev, 0.0) + w
    return {
        "logs": per,
        "generations": sum(x["generations"] for x in per),
        "population": sorted({p for x in per for p in x["population"]}),
        "wall_s_by_device": total,
        "wall_s": sum(total.values()),
    }


def latest_checkpoint(folder: Path) -> tuple[Path, dict[str, Any]] | None:
    """The newest checkpoint ``checkpoints/gen_G`` whose ``host.json`` reads whole (generation, best_params,
    best_cost), and that record; None without one."""
    d = folder / "checkpoints"
    if not d.is_dir():
        return None
    cands = sorted((p for p in d.iterdir() if _CKPT.fullmatch(p.name)), key=lambda p: int(p.name[4:]), reverse=True)
    for c in cands:
        try:
            rec = json.loads((c / "host.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue  # being written or removed by a running optimisation, or damaged: the one before
        if (
            isinstance(rec, dict)
            and rec.get("generation") == int(c.name[4:])
            and isinstance(rec.get("best_params"), list)
            and isinstance(rec.get("best_cost"), int | float)
        ):
            return c, rec
    return None


def _summary_json(folder: Path) -> dict[str, Any] | None:
    """What a finished run's ``summary.json`` says of its generations, wall time and devices (None without)."""
    try:
        data = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict):
        return None
    keys = ("generations", "population", "wall_time_s", "generation_wall_time_s", "optimisation_devices", "device")
    return {k: data[k] for k in keys if k in data}


def _checkpoint_params(b: Behaviour, ckpt: Path, host: dict[str, Any], out: Path) -> Path:
    """The checkpoint's best so far as ``OUT/in_progress/NAME/best_params.json``, with the run's ``config.json``
    as its ``meta.config`` (the config ``reflexjax evaluate`` then reads, as it reads a final result's)."""
    try:
        cfg = json.loads((b.result / "config.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise UserError(f"{b.result}: a checkpoint without a readable config.json ({err})") from None
    if not isinstance(cfg, dict):
        raise UserError(f"{b.result}/config.json: expected an object of config sections")
    switch = cfg["schedule"].get("switch_time") if isinstance(cfg.get("schedule"), dict) else 0
    if isinstance(switch, int | float) and switch > 0:
        raise UserError(f"{ckpt}: the checkpoint of a [schedule] run holds only its transition sets")
    best = np.asarray(host["best_params"], dtype=np.float64)
    if best.shape == (2 * prm.N_PARAMS,):
        best = best.reshape(2, prm.N_PARAMS)  # separate left/right sets ([controller] asymmetric)
    folder = output_dir(out / "in_progress" / b.name)
    path = folder / "best_params.json"
    meta = {
        "source": "reflexjax results: the best so far of a checkpoint (no final selection)",
        "checkpoint": str(ckpt),
        "generations": host["generation"],
        "best_cost_in_batch": json_safe(host["best_cost"]),
        "config": cfg,
    }
    prm.save_json(path, prm.snap_to_bounds(best), meta=meta)
    return path


# --- targets ------------------------------------------------------------------------------------------------------


def _obstacles_end(cfg: Any) -> float | None:
    t = cfg.terrain
    if t.kind != "obstacles" or not t.obstacle_x:
        return None
    return max(x + length for x, length in zip(t.obstacle_x, t.obstacle_length, strict=False))


def count_flight_phases(t: np.ndarray, contact: np.ndarray) -> int:
    """Intervals of at least :data:`FLIGHT_MIN_S` with neither foot on the ground, after :data:`FLIGHT_AFTER_S`."""
    t = np.asarray(t, dtype=float)
    if len(t) < 2:
        return 0
    dt = float(t[1] - t[0])
    air = (np.asarray(contact).sum(axis=-1) == 0) & (t >= FLIGHT_AFTER_S)
    edges = np.diff(np.concatenate([[0], air.astype(np.int8), [0]]))
    lengths = (np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)) * dt
    return int(np.sum(lengths >= FLIGHT_MIN_S - 1e-9))


def target_speed(t: Target, res: dict[str, Any] | None) -> float | None:
    """The target speed: the spec's number, or the evaluated config's v_tgt for ``"v_tgt"``."""
    if t.speed == "v_tgt":
        return None if res is None else float(res["v_tgt"])
    return None if t.speed is None else float(t.speed)


def check_target(
    t: Target, res: dict[str, Any], obstacles_end: float | None = None, flight: int | None = None
) -> list[dict[str, Any]]:
    """Each condition of ``t`` on an evaluation record ``res``: ``{"condition", "met", "why"}`` (why: "" if met).

    ``obstacles_end`` is the x where the recorded terrain's last obstacle ends; ``flight`` the flight phases of a
    traced rollout (None: not traced, the condition is not met)."""
    fell, steady = bool(res["fell"]), bool(res["steady"]) and not bool(res["fell"])
    fall = f"falls at {_f(res['fall_time_s'], '.1f')} s" if fell else ""
    out: list[dict[str, Any]] = []

    def add(key: str, cond: str, met: bool, why: str) -> None:
        out.append({"key": key, "condition": cond, "met": bool(met), "why": "" if met else why})

    if t.steady:
        add("steady", "steady", steady, fall or "not steady")
    if t.duration is not None:
        ok = not fell and float(res["duration_s"]) >= t.duration - 1e-3
        add("duration", f"{t.duration:.1f} s without a fall", ok, fall or f"{_f(res['duration_s'], '.1f')} s")
    v = target_speed(t, res)
    if v is not None:
        sp = res["speed_mps"]
        ok = sp is not None and abs(float(sp) - v) <= t.speed_tol
        add("speed", f"{v:.3f} ± {t.speed_tol:.3f} m/s", ok, f"speed {_f(sp, '.3f')} m/s")
    if t.max_cot is not None:
        c = res["cost_of_transport"]
        add("max_cot", f"CoT ≤ {t.max_cot:.2f} J/(kg m)", c is not None and c <= t.max_cot, f"CoT {_f(c, '.2f')}")
    if t.min_distance is not None:
        d = res["distance_m"]
        ok = d is not None and d >= t.min_distance
        add(
            "min_distance",
            f"≥ {t.min_distance:.1f} m",
            ok,
            f"falls after {_f(d, '.1f')} m" if fell else f"{_f(d, '.1f')} m",
        )
    if t.max_turn_radius is not None:
        r = res["turn_radius_m"]
        ok = steady and r is not None and r <= t.max_turn_radius
        add(
            "max_turn_radius",
            f"turn radius ≤ {t.max_turn_radius:.1f} m",
            ok,
            fall or (f"turn radius {_f(r, '.1f')} m" if steady and r is not None else "no steady turn"),
        )
    if t.min_direction_change is not None:
        a = res["walking_direction_deg"]
        ok = steady and a is not None and abs(a) >= t.min_direction_change
        add(
            "min_direction_change",
            f"path direction ≥ {t.min_direction_change:.1f}°",
            ok,
            fall or (f"path direction {a:+.1f}°" if steady and a is not None else "not steady"),
        )
    if t.side is not None:
        heading = t.min_direction_change is not None
        a = res["walking_direction_deg"] if heading else res["yaw_rate_rad_s"]
        ok = steady and a is not None and (a > 0) == (t.side == "left") and a != 0
        what = "path direction" if heading else "yaw rate"
        got = f"{what} {a:+.2f}{'°' if heading else ' rad/s'}" if steady and a is not None else "not steady"
        add("side", f"to the {t.side}", ok, fall or got)
    if t.past_obstacles:
        d = res["distance_m"]
        ok = obstacles_end is not None and not fell and d is not None and d >= obstacles_end
        cond = f"past the obstacles (x ≥ {obstacles_end:.2f} m)" if obstacles_end is not None else "past the obstacles"
        add(
            "past_obstacles",
            cond,
            ok,
            "no obstacles in the run's terrain" if obstacles_end is None else fall or f"reaches x = {_f(d, '.1f')} m",
        )
    if t.flight_phases is not None:
        ok = flight is not None and flight >= t.flight_phases
        add(
            "flight_phases",
            f"≥ {t.flight_phases} flight phases",
            ok,
            "not traced (the other conditions fail)" if flight is None else f"{flight} flight phases",
        )
    return out


def target_text(t: Target, res: dict[str, Any] | None) -> str:
    """The target in words (a ``"v_tgt"`` speed named by its value once evaluated)."""
    if t.empty:
        return "—"
    parts = []
    if t.steady:
        parts.append("steady")
    if t.duration is not None:
        parts.append(f"{t.duration:.1f} s without a fall")
    if t.speed is not None:
        v = target_speed(t, res) if res is not None or t.speed != "v_tgt" else None
        sp = f"{v:.3f}" if v is not None else "the run's v_tgt"
        parts.append(f"{sp} ± {t.speed_tol:.3f} m/s")
    if t.max_cot is not None:
        parts.append(f"CoT ≤ {t.max_cot:.2f} J/(kg m)")
    if t.min_distance is not None:
        parts.append(f"≥ {t.min_distance:.1f} m")
    if t.max_turn_radius is not None:
        parts.append(f"turn radius ≤ {t.max_turn_radius:.1f} m")
    if t.min_direction_change is not None:
        parts.append(f"path direction ≥ {t.min_direction_change:.1f}°")
    if t.side is not None:
        parts.append(f"to the {t.side}")
    if t.past_obstacles:
        parts.append("past the obstacles")
    if t.flight_phases is not None:
        parts.append(f"≥ {t.flight_phases} flight phases")
    return ", ".join(parts)


# --- rows -----------------------------------------------------------------------------------------------------------


def json_safe(x: Any) -> Any:
    """``x`` with every non-finite float replaced by None (JSON has no NaN or infinity)."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _f(x: Any, spec: str) -> str:
    """A number for the table ("–" where there is none)."""
    return "–" if x is None or not math.isfinite(float(x)) else format(float(x), spec)


def outcome_text(res: dict[str, Any], t: Target, flight: int | None = None) -> str:
    """How far an evaluation got, in words: fall, steady walk, or walk without a fall; and what the target asks."""
    if res["fell"]:
        s = f"falls after {_f(res['distance_m'], '.1f')} m at {_f(res['fall_time_s'], '.1f')} s"
        if res.get("diverged"):
            s += " (diverged)"
    elif res["steady"]:
        s = (
            f"steady {_f(res['duration_s'], '.1f')} s, {_f(res['speed_mps'], '.3f')} m/s, "
            f"CoT {_f(res['cost_of_transport'], '.2f')} J/(kg m)"
        )
    else:
        s = (
            f"walks {_f(res['duration_s'], '.1f')} s without a fall, not steady, {_f(res['speed_mps'], '.3f')} m/s, "
            f"{_f(res['distance_m'], '.1f')} m"
        )
    extra = []
    if (t.min_distance is not None or t.past_obstacles) and res["steady"] and not res["fell"]:
        extra.append(f"{_f(res['distance_m'], '.1f')} m")
    if t.max_turn_radius is not None:
        r = res["turn_radius_m"]
        extra.append(f"turn radius {_f(r, '.1f')} m" if r is not None else "no steady turn")
    if t.min_direction_change is not None and res["walking_direction_deg"] is not None:
        extra.append(f"path direction {res['walking_direction_deg']:+.1f}°")
    if flight is not None:
        extra.append(f"{flight} flight phases")
    extra.append(f"cost {_f(res['cost'], '.2f')}")
    return s + "; " + ", ".join(extra)


def _device_label(dev: str) -> str:
    if dev == UNRECORDED:
        return "device not logged"
    return "CPU" if dev.startswith("cpu") else dev.split(":", 1)[-1]


def wall_text(by_device: dict[str, float]) -> str:
    """Generation wall time per device: ``8890 s CPU``, ``406 s NVIDIA H200 + 313 s NVIDIA H100 …``."""
    if not by_device:
        return "–"
    return " + ".join(f"{w:.0f} s {_device_label(d)}" for d, w in by_device.items())


def _trace_flight(run: ev.LoadedRun) -> int:
    tr = ev.run_trace(run.cfg, run.raw, status=Status(quiet=True))
    return count_flight_phases(np.asarray(tr.trace.t), np.asarray(tr.trace.contact))


def evaluate_row(b: Behaviour, out: Path, status: Status | None = None, label: str = "") -> dict[str, Any]:
    """One row's record: what the folder holds, the evaluation (the call of ``reflexjax evaluate --json``), the
    target's conditions, and the generations, population and wall time of its logs (``label`` prefixes the
    progress lines)."""
    status = status or Status()
    row: dict[str, Any] = {
        "name": b.name,
        "behaviour": b.behaviour,
        "paper": b.paper,
        "result": str(b.result),
        "target": {k: v for k, v in dataclasses.asdict(b.target).items() if v != getattr(Target(), k)},
    }
    if not b.result.is_dir():
        return row | {"status": "no result yet", "target_met": None}
    try:
        row["run"] = read_logs(b.result, b.logs)
    except UserError as err:
        return row | {"status": "not evaluated", "error": str(err), "target_met": None}
    row["in_sweep"] = in_sweep(b.result)
    row["summary_json"] = _summary_json(b.result)
    params = b.result / "best_params.json"
    if params.is_file():
        row["status"] = "final"
    else:
        found = latest_checkpoint(b.result)
        if found is None:
            return row | {"status": "no result yet", "target_met": None}
        ckpt, host = found
        row["status"] = "in progress"
        row["checkpoint"] = {
            "path": str(ckpt),
            "generation": host["generation"],
            "best_cost": json_safe(host["best_cost"]),
        }
        try:
            params = _checkpoint_params(b, ckpt, host, out)
        except UserError as err:
            return row | {"status": "not evaluated", "error": str(err), "target_met": None}
    row["params"] = str(params)
    try:
        with status.stage(f"{label}{b.name}: reflexjax evaluate {params} --json (compiles its rollout)"):
            run = ev.load_run(params)
            res = ev.evaluate_run(run)
    except UserError as err:
        return row | {"status": "not evaluated", "error": str(err), "target_met": None}
    res["params"] = str(params)
    row["evaluation"] = res
    row["evaluation_device"] = ev.device_name()
    row["scenarios"] = run.cfg.evaluation.scenarios
    row["ground"] = run.cfg.body.contact
    t = b.target
    obst = _obstacles_end(run.cfg)
    checks = check_target(t, res, obst)
    if t.flight_phases is not None and all(c["met"] for c in checks if c["key"] != "flight_phases"):
        with status.stage(f"{label}{b.name}: a traced rollout for the flight phases"):
            row["flight_phases"] = _trace_flight(run)
        checks = check_target(t, res, obst, row["flight_phases"])
    row["target_checks"] = checks
    row["target_met"] = None if t.empty else all(c["met"] for c in checks)
    return row


def in_sweep(folder: Path) -> bool:
    """Whether ``folder`` is a run of a sweep: its parent holds a ``sweep_summary.json`` that lists it (a run of
    its own may share the sweep's parent folder)."""
    try:
        runs = json.loads((folder.parent / "sweep_summary.json").read_text(encoding="utf-8")).get("runs", {})
    except (OSError, ValueError, AttributeError):
        return False
    return isinstance(runs, dict | list) and folder.name in runs


def effort_row(b: Behaviour) -> dict[str, Any]:
    """A row's optimisation effort from its folder alone, nothing evaluated: the state (final result, newest
    checkpoint, log only), and the generations, population and wall time per device of its logs."""
    row: dict[str, Any] = {"name": b.name, "behaviour": b.behaviour, "result": str(b.result)}
    if not b.result.is_dir():
        return row | {"state": "no result yet"}
    try:
        row["run"] = read_logs(b.result, b.logs)
    except UserError as err:
        return row | {"state": "unreadable", "error": str(err)}
    row["in_sweep"] = in_sweep(b.result)
    if (b.result / "best_params.json").is_file():
        row["state"] = "final"
    else:
        found = latest_checkpoint(b.result)
        row["state"] = f"checkpoint {found[1]['generation']}" if found else "log only"
    return row


def effort_table(recs: list[dict[str, Any]], spec: str) -> str:
    """The generated effort section (``reflexjax results SPEC --effort``): one caption line and the table."""
    lines = [
        f"Generated by `reflexjax results {spec} --effort` from the runs' logs (docs/results_table.md): generations, "
        "population and the generation wall time per device; a sweep's time is that of its batched generations, "
        "shared by its runs.",
        "",
        "| behaviour | state | generations | population | generation wall time | result |",
        "|---|---|---|---|---|---|",
    ]
    for rec in recs:
        run = rec.get("run") or {}
        gens = str(run["generations"]) if run.get("generations") else "–"
        pop = " / ".join(str(p) for p in run.get("population", [])) or "–"
        wall = wall_text(run.get("wall_s_by_device", {}))
        if rec.get("in_sweep") and wall != "–":
            wall += " (sweep)"
        cells = (rec["behaviour"], rec["state"], gens, pop, wall, f"`{rec['result']}`")
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"


def build_rows(rows: list[Behaviour], out: Path, status: Status | None = None) -> list[dict[str, Any]]:
    """The record of every row, evaluated one after another (each evaluation compiles its rollout)."""
    status = status or Status()
    return [evaluate_row(b, out, status, f"[{k}/{len(rows)}] ") for k, b in enumerate(rows, 1)]


# --- output ---------------------------------------------------------------------------------------------------------


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def row_cells(rec: dict[str, Any], spec_target: Target) -> list[str]:
    """The markdown cells of one row record."""
    run = rec.get("run") or {}
    res = rec.get("evaluation")
    status = rec["status"]
    if res is not None:
        ours = outcome_text(res, spec_target, rec.get("flight_phases"))
        if status == "in progress":
            c = rec["checkpoint"]
            ours = f"in progress, the best so far of checkpoint generation {c['generation']}: {ours}"
        checks = rec["target_checks"]
        if rec["target_met"] is None:
            met = "—"
        elif rec["target_met"]:
            met = "**yes**"
        else:
            met = "no: " + "; ".join(dict.fromkeys(c["why"] for c in checks if not c["met"]))
    else:
        ours = "no result yet" if status == "no result yet" else f"not evaluated: {rec.get('error', '')}"
        if run.get("generations"):
            ours += f" (its log holds {run['generations']} generations)"
        met = "—"
    gens = str(run["generations"]) if run.get("generations") else "–"
    pop = " / ".join(str(p) for p in run.get("population", [])) or "–"
    if rec.get("scenarios", 1) > 1 and pop != "–":
        pop += f" × {rec['scenarios']} scenarios"
    wall = wall_text(run.get("wall_s_by_device", {}))
    if rec.get("in_sweep") and wall != "–":
        wall += " (sweep, shared by its runs)"
    src = f"`{rec['result']}`"
    if status == "in progress" and rec.get("params"):
        src += f" (evaluated: `{rec['params']}`)"
    ground = {"paper": "paper", "mujoco": "MuJoCo"}.get(rec.get("ground", ""), "–")
    return [
        rec["behaviour"],
        ground,
        rec["paper"],
        target_text(spec_target, res),
        ours,
        met,
        gens,
        pop,
        wall,
        src,
    ]


HEADER = (
    "behaviour",
    "ground",
    "paper (spec §8)",
    "target",
    "ours: re-evaluated alone",
    "target met",
    "generations",
    "population",
    "generation wall time",
    "result",
)


def markdown_table(recs: list[dict[str, Any]], rows: list[Behaviour], spec: str, device: str) -> str:
    """The generated section: one caption line and the table."""
    targets = {b.name: b.target for b in rows}
    lines = [
        f"Generated by `reflexjax results {spec}` (docs/results_table.md). Each row is its result's "
        f"`best_params.json` evaluated alone on {_device_label(device)} with the config it records, as "
        "`reflexjax evaluate RESULT/best_params.json --json` does; generations, population and the generation wall "
        "time (per device) come from the run's log.",
        "",
        "| " + " | ".join(HEADER) + " |",
        "|" + "---|" * len(HEADER),
    ]
    for rec in recs:
        lines.append("| " + " | ".join(_cell(c) for c in row_cells(rec, targets[rec["name"]])) + " |")
    return "\n".join(lines) + "\n"


def replace_section(text: str, section: str, where: str = "document") -> str:
    """``text`` with what lies between the :data:`BEGIN` and :data:`END` lines replaced by ``section``; every byte
    outside the markers stays as it was."""
    if text.count(BEGIN) != 1 or text.count(END) != 1:
        raise UserError(f"{where}: needs exactly one {BEGIN} and one {END} line around the generated table")
    i, j = text.index(BEGIN) + len(BEGIN), text.index(END)
    if j < i:
        raise UserError(f"{where}: {END} comes before {BEGIN}")
    return text[:i] + "\n" + section.rstrip("\n") + "\n" + text[j:]


def _read_doc(path: Path) -> str:
    try:
        return path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise UserError(f"{path}: no such document (--write-doc)") from None
    except (OSError, UnicodeDecodeError) as err:
        raise UserError(f"{path}: cannot read the document ({rf.reason(err)})") from None


def results_command(
    spec: str,
    out: str,
    only: str | None = None,
    write_doc: str | None = None,
    as_json: bool = False,
    effort: bool = False,
) -> int:
    """``reflexjax results SPEC``: evaluate the rows, write ``OUT/results.md`` and ``OUT/results.json``, print the
    table (or the JSON), and with ``write_doc`` replace the document's generated section. ``effort``: the
    logs-only effort table instead, nothing evaluated."""
    rows = select(load_spec(spec), only, spec)
    doc = Path(write_doc) if write_doc else None
    if doc is not None:
        replace_section(_read_doc(doc), "", str(doc))  # the markers are checked before anything is evaluated
    out_dir = output_dir(out)
    if effort:
        recs = [effort_row(b) for b in rows]
        table = effort_table(recs, str(spec))
        data = json_safe({"spec": str(spec), "rows": recs})
    else:
        recs = build_rows(rows, out_dir)
        device = ev.device_name()
        table = markdown_table(recs, rows, str(spec), device)
        data = json_safe({"spec": str(spec), "evaluation_device": device, "rows": recs})
    rf.write_text(out_dir / "results.md", table)
    rf.write_text(out_dir / "results.json", json.dumps(data, indent=2, allow_nan=False) + "\n")
    if doc is not None:
        rf.write_text(doc, replace_section(_read_doc(doc), table, str(doc)))
    for rec in recs:
        if rec.get("status") == "not evaluated" or rec.get("state") == "unreadable":
            print(f"reflexjax: {rec['name']}: not evaluated: {rec['error']}", file=sys.stderr)
    print(json.dumps(data) if as_json else table, end="\n" if as_json else "")
    print(f"wrote {out_dir / 'results.md'}, {out_dir / 'results.json'}" + (f", {doc}" if doc else ""), file=sys.stderr)
    return 0


# --- command line ---------------------------------------------------------------------------------------------------


def _cmd_results(a: argparse.Namespace) -> int:
    return results_command(a.spec, a.out, a.only, a.write_doc, a.json, a.effort)


def register(sub: Any) -> None:
    """Add ``results`` to an argparse subparsers object (``func``/``fn``: args -> exit code)."""
    q = sub.add_parser("results", help="the behaviour table, every number from result folders (docs/results_table.md)")
    q.add_argument(
        "spec", help="results spec (TOML [[behaviour]] tables), e.g. experiments/results/behaviour_table.toml"
    )
    q.add_argument("--out", default="out/results", help="folder for results.md and results.json")
    q.add_argument("--only", help="comma-separated behaviour names")
    q.add_argument("--write-doc", help=f"replace the section between {BEGIN} and {END} of this markdown file")
    q.add_argument("--json", action="store_true", help="print the JSON record instead of the table")
    q.add_argument(
        "--effort", action="store_true", help="the effort table from the logs alone (generations, wall time per device)"
    )
    q.set_defaults(func=_cmd_results, fn=_cmd_results)
