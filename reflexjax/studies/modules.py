"""Reflex-module contributions of a gait (spec §8, Fig. 6): ``reflexjax analyse modules PARAMS``.

Simulates steady flat walking (the floor plane) and rough terrain (terrain tiles) and reports the peak
contribution of every reflex module M1–M10 to every muscle, beside the paper's. Method, windows and the numbers
on the CPU-route and MuJoCo-contact gaits: ``docs/experiments.md`` ("Module contributions and epidural stimulation").
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from reflexjax import muscle as mus
from reflexjax import scenario as scn_mod
from reflexjax import spinal as sp
from reflexjax import terrain as tr
from reflexjax.evaluate import cached_rollout, load_run
from reflexjax.studies.batch import check_duration, check_number, json_number
from reflexjax.studies.output import output_dir, pyplot, save_figure
from reflexjax.studies.recording import run_worlds

MUSCLES = mus.NAMES
MODULES = tuple(f"M{i}" for i in range(1, sp.N_MODULES + 1))
CONDITIONS = ("steady", "rough")
LEGS = ("L", "R")

# --- paper (spec §8, Fig. 6) --------------------------------------------------------------------------------

#: peak activation contributed by a module (max over its muscles), fraction of full activation; "<" = upper bound
PAPER_MODULES: dict[str, dict[str, tuple[str, float]]] = {
    "steady": {"M4": ("<", 0.02), "M7": ("<", 0.02), "M10": ("<", 0.02)},
    "rough": {"M4": ("=", 0.36), "M7": ("=", 1.00), "M10": ("=", 0.01)},
}


# --- module contributions (spec §8, Fig. 6) ------------------------------------------------------------------


@dataclasses.dataclass
class ModuleResult:
    """Peak module contributions per condition (steady, rough), leg, muscle and module M1–M10.

    ``peak_act`` is the peak over the condition's window of the module's share of the *activation*: its
    stimulation contribution passed through the muscle's activation dynamics (τ dA/dt = S − A, spec §2.1),
    which is the exact linear split of the activation before the [0.01, 1] clip; the efferent delay only
    shifts it. ``peak_stim`` / ``min_stim`` are the largest / most negative raw stimulation contributions.
    """

    peak_act: np.ndarray  # (2 conditions, 2 legs, 11, 10)
    peak_stim: np.ndarray
    min_stim: np.ndarray
    windows: list[dict[str, Any]]  # per condition: what the window is, its times and sample count
    fell: list[bool]
    fall_time: list[float | None]
    x_end: list[float]
    terrain: dict[str, Any]
    duration: float
    dt: float
    wall_s: float

    def combined(self, what: str = "peak_act") -> np.ndarray:
        """(2, 11, 10): the max of both legs."""
        return np.max(getattr(self, what), axis=1)


def rough_terrain(
    rough_height: float, rough_start: float, rough_length: float, seed: int = 0, contact: str = "box"
) -> tr.TerrainCfg:
    """The rough-terrain stretch of ``analyse modules``: ±``rough_height`` patches (0.5 m) from ``rough_start``,
    tile contact ``contact`` (terrain.CONTACTS)."""
    t = tr.TerrainCfg(
        kind="rough",
        rough_height=rough_height,
        start=rough_start,
        rough_length=rough_length,
        seed=seed,
        contact=contact,
    )
    t.validate("analyse modules")
    return t


def _activation_filter(c: np.ndarray, dt: float) -> np.ndarray:
    """First-order activation dynamics (τ = TAU_ACT, exact for a step-wise constant input) along axis 1."""
    from reflexjax.muscle import TAU_ACT

    k = -math.expm1(-dt / TAU_ACT)
    c = np.where(np.abs(c) < 1e-30, 0.0, np.asarray(c, np.float64))  # no float32 denormals in the output
    out = np.empty_like(c)
    a = np.zeros_like(c[:, 0])
    for n in range(c.shape[1]):
        a = a + (c[:, n] - a) * k
        out[:, n] = a
    return out


def module_contributions(
    cfg: Any,
    raw: np.ndarray,
    duration: float = 20.0,
    rough_height: float = 0.04,
    rough_start: float = 10.0,
    rough_length: float = 20.0,
    steady_from: float | None = None,
    fall_margin: float = 0.5,
    seed: int = 0,
    steady_on_tiles: bool = False,
) -> ModuleResult:
    """Peak contribution of each module to each muscle in steady flat walking and on rough terrain (Fig. 6).

    Two calls of ``duration`` s: steady = the config's body on flat ground (the floor plane, as ``evaluate``),
    rough = the same config on terrain tiles with the :func:`rough_terrain` stretch. With ``steady_on_tiles``
    both worlds run in **one** call of the tile body, the steady world on one flat tile (one compile instead of
    two; a flat tile gives the plane's one contact per sphere, but the numbers are not bit-equal). Windows:
    steady = alive and t ≥ ``steady_from`` (default duration / 2); rough = alive with the trunk CoM over the rough
    stretch. A world that falls loses its last ``fall_margin`` s before the fall (the collapse is not walking).
    """
    duration = check_duration(duration, 20.0)
    rough_height = check_number("--rough-height", rough_height, 0.0, 0.3)
    rough_start = check_number("--rough-start", rough_start, 0.0, 300.0)
    t_rough = rough_terrain(rough_height, rough_start, rough_length, seed, cfg.terrain.contact)  # the gait's own
    ro = cached_rollout(dataclasses.replace(cfg, terrain=t_rough), duration)
    if steady_on_tiles:
        scns = scn_mod.stack([ro.scenario(terrain=tr.TerrainCfg()), ro.scenario()])
        rec, wall = run_worlds(ro, raw, scns, ro.n_steps, "modules")
        recs = [jax.tree.map(lambda a, i=i: a[i], rec) for i in range(2)]
    else:
        ro_flat = cached_rollout(dataclasses.replace(cfg, terrain=tr.TerrainCfg()), duration)
        recs, wall = [], 0.0
        for r in (ro_flat, ro):
            rec, w = run_worlds(r, raw, scn_mod.stack([r.scenario()]), r.n_steps, "modules")
            recs.append(jax.tree.map(lambda a: a[0], rec))
            wall += w
    dt = ro.dt
    t = np.arange(ro.n_steps) * dt  # sensor time of each row
    alive = np.stack([r["alive"] for r in recs]).astype(bool)  # (2, n)
    x = np.stack([r["x"] for r in recs])
    fell = [not bool(alive[w, -1]) for w in range(2)]
    fall_time = [float(np.argmin(alive[w]) * dt) if fell[w] else None for w in range(2)]
    t_steady = 0.5 * duration if steady_from is None else float(steady_from)
    masks = [alive[0] & (t >= t_steady), alive[1] & (x[1] >= t_rough.start) & (x[1] < t_rough.feature_end())]
    for c in range(2):
        if fell[c]:
            masks[c] &= t < fall_time[c] - fall_margin
    contrib = np.stack([r["contrib"] for r in recs])  # (2 conditions, n, 2 legs, 11, 10)
    act = _activation_filter(contrib, dt)
    shape = (2, 2, sp.N_MUSCLES, sp.N_MODULES)
    peak_act, peak_stim, min_stim = (np.full(shape, np.nan) for _ in range(3))
    windows = []
    for c, m in enumerate(masks):
        if m.any():
            peak_act[c] = act[c][m].max(0)
            peak_stim[c] = contrib[c][m].max(0)
            min_stim[c] = contrib[c][m].min(0)
        idx = np.flatnonzero(m)
        what = (
            f"alive and t >= {t_steady:g} s on flat ground"
            if c == 0
            else f"alive with the trunk CoM over the rough stretch x in [{t_rough.start:g}, "
            f"{t_rough.feature_end():g}) m"
        )
        if fell[c]:
            what += f", up to {fall_margin:g} s before the fall"
        windows.append(
            {
                "condition": CONDITIONS[c],
                "window": what,
                "samples": int(m.sum()),
                "t0_s": json_number(t[idx[0]]) if idx.size else None,
                "t1_s": json_number(t[idx[-1]] + dt) if idx.size else None,
            }
        )
    x_end = [float(x[w][alive[w]][-1]) if alive[w].any() else float(x[w][0]) for w in range(2)]
    terr = {
        "kind": "rough",
        "rough_height_m": rough_height,
        "start_m": t_rough.start,
        "rough_length_m": t_rough.rough_length,
        "tile_m": t_rough.tile,
        "seed": seed,
        "contact": t_rough.contact,
        "steady_world": (
            "the rough world's tile body, one flat tile"
            if steady_on_tiles
            else "the config's body on the flat floor plane"
        ),
    }
    return ModuleResult(
        peak_act=peak_act,
        peak_stim=peak_stim,
        min_stim=min_stim,
        windows=windows,
        fell=fell,
        fall_time=fall_time,
        x_end=x_end,
        terrain=terr,
        duration=duration,
        dt=dt,
        wall_s=wall,
    )


def _module_peak(res: ModuleResult, cond: int, module: int, what: str = "peak_act") -> tuple[float, str]:
    """Largest contribution of ``module`` (0-based) over all muscles (max of both legs) and that muscle."""
    v = res.combined(what)[cond, :, module]
    if not np.isfinite(v).any():
        return math.nan, "–"
    j = int(np.nanargmax(v))
    return float(v[j]), MUSCLES[j]


def _paper_text(cond: str, module: str) -> str:
    p = PAPER_MODULES[cond].get(module)
    return "–" if p is None else f"{'< ' if p[0] == '<' else ''}{100 * p[1]:g}"


def _pct(v: float) -> str:
    """A share in %; above 100 % (saturated by the [0.01, 1] stimulation clip) prints as 100+."""
    if not math.isfinite(v):
        return "nan"
    return "100+" if v > 1.0 else f"{100 * v:.1f}"


def modules_table(res: ModuleResult) -> str:
    """The printed comparison: per module, its peak activation share (max over muscles, max of both legs)."""
    lines = [
        "Module usage (spec §8, Fig. 6): peak activation contributed by each module, % of full activation",
        "(max over the module's muscles, max of both legs; act = through activation dynamics, stim = raw;",
        " 100+ = the contribution alone exceeds full stimulation, which the [0.01, 1] clip saturates)",
        "",
    ]
    head = (
        f"{'module':<6} | {'steady: paper':>13} {'ours act':>8} {'stim':>6} {'muscle':<6} | "
        f"{'rough: paper':>12} {'ours act':>8} {'stim':>6} {'muscle':<6}"
    )
    lines += [head, "-" * len(head)]
    for k, m in enumerate(MODULES):
        row = f"{m:<6} |"
        for c, cond in enumerate(CONDITIONS):
            a, mu = _module_peak(res, c, k)
            s, _ = _module_peak(res, c, k, "peak_stim")
            w = 13 if c == 0 else 12
            row += f" {_paper_text(cond, m):>{w}} {_pct(a):>8} {_pct(s):>6} {mu:<6} |"
        lines.append(row.rstrip(" |"))
    lines.append("")
    for c, w in enumerate(res.windows):
        f = f"fell at {res.fall_time[c]:.2f} s" if res.fell[c] else "did not fall"
        lines.append(
            f"{w['condition']}: {w['window']}; {w['samples']} samples "
            f"({w['samples'] * res.dt:.2f} s); {f}; trunk x at end {res.x_end[c]:.1f} m"
        )
    return "\n".join(lines)


def write_modules(out: str | Path, res: ModuleResult, meta: dict[str, Any] | None = None) -> list[Path]:
    """``modules.csv`` (2 × 11 × 10 rows), ``modules.png`` (heatmaps) and ``modules.json`` into ``out``."""
    o = output_dir(out)
    member = {(mu, i) for mu, mods in sp.MEMBERSHIP.items() for i in mods}
    rows = [
        "condition,muscle,module,member,peak_act,peak_act_L,peak_act_R,peak_stim,peak_stim_L,peak_stim_R,"
        "min_stim_L,min_stim_R"
    ]
    comb_a, comb_s = res.combined("peak_act"), res.combined("peak_stim")
    for c, cond in enumerate(CONDITIONS):
        for j, mu in enumerate(MUSCLES):
            for k, mod in enumerate(MODULES):
                vals = [
                    comb_a[c, j, k],
                    res.peak_act[c, 0, j, k],
                    res.peak_act[c, 1, j, k],
                    comb_s[c, j, k],
                    res.peak_stim[c, 0, j, k],
                    res.peak_stim[c, 1, j, k],
                    res.min_stim[c, 0, j, k],
                    res.min_stim[c, 1, j, k],
                ]
                vals = [0.0 if abs(v) < 1e-12 else float(v) for v in vals]  # no float dust (e.g. -1e-79)
                rows.append(f"{cond},{mu},{mod},{int((mu, k + 1) in member)}," + ",".join(f"{v:.6g}" for v in vals))
    csv = o / "modules.csv"
    csv.write_text("\n".join(rows) + "\n")
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.2), constrained_layout=True)
    mask = np.asarray([[(mu, k + 1) not in member for k in range(sp.N_MODULES)] for mu in MUSCLES])
    cmap = plt.get_cmap("viridis").with_extremes(bad="white")
    for c, ax in enumerate(axes):
        v = 100 * comb_a[c]
        im = ax.imshow(
            np.ma.masked_array(np.clip(v, 0, 100), mask | ~np.isfinite(v)), vmin=0, vmax=100, cmap=cmap, aspect="auto"
        )
        for j in range(sp.N_MUSCLES):
            for k in range(sp.N_MODULES):
                if not mask[j, k] and math.isfinite(v[j, k]):
                    x = max(v[j, k], 0.0)
                    txt = "100+" if x > 100 else (f"{x:.0f}" if x >= 1 else f"{x:.1f}")
                    ax.text(k, j, txt, ha="center", va="center", fontsize=7, color="w" if x < 60 else "k")
        ax.set_xticks(range(sp.N_MODULES), MODULES)
        ax.set_yticks(range(sp.N_MUSCLES), MUSCLES)
        w = res.windows[c]
        ttl = "steady flat walking" if c == 0 else f"rough terrain ±{100 * res.terrain['rough_height_m']:g} cm"
        ax.set_title(f"{ttl}\n{w['samples'] * res.dt:.1f} s window{', fell' if res.fell[c] else ''}", fontsize=10)
    fig.colorbar(im, ax=axes, label="peak activation contributed (%), max of both legs")
    fig.suptitle("Reflex-module contributions (spec §8, Fig. 6); blank = no pathway")
    png = o / "modules.png"
    save_figure(fig, png)
    summ = {
        "duration_s": res.duration,
        "dt_s": res.dt,
        "wall_s": res.wall_s,
        "terrain": res.terrain,
        "windows": res.windows,
        "fell": res.fell,
        "fall_time_s": res.fall_time,
        "x_end_m": res.x_end,
        "legs": "max of both legs (per-leg values in modules.csv)",
        "paper": {c: {m: {"relation": r, "value": v} for m, (r, v) in d.items()} for c, d in PAPER_MODULES.items()},
        "ours": {
            cond: {
                m: {
                    "peak_act": json_number(_module_peak(res, c, k)[0]),
                    "muscle": _module_peak(res, c, k)[1],
                    "peak_stim": json_number(_module_peak(res, c, k, "peak_stim")[0]),
                }
                for k, m in enumerate(MODULES)
            }
            for c, cond in enumerate(CONDITIONS)
        },
        **(meta or {}),
    }
    js = o / "modules.json"
    js.write_text(json.dumps(summ, indent=2) + "\n")
    return [csv, png, js]


def modules_command(
    params: str,
    out: str = "out/modules",
    config: str | None = None,
    duration: float | None = None,
    rough_height: float = 0.04,
    rough_start: float = 10.0,
) -> int:
    """``reflexjax analyse modules``: run, write CSV/PNG/JSON into ``out`` and print the table."""
    raw, cfg, _ = load_run(params, config)
    dur = check_duration(duration, 20.0)
    t0 = time.perf_counter()
    res = module_contributions(cfg, raw, dur, rough_height, rough_start)
    files = write_modules(
        out, res, {"params": str(params), "config": cfg.source, "command_wall_s": time.perf_counter() - t0}
    )
    print(modules_table(res))
    print("\nwrote " + ", ".join(str(f) for f in files))
    return 0
