"""Gait analyses: reflex-module contributions (spec §8, Fig. 6) and the epidural stimulation test (§8 Fig. 8, §9.22).

``reflexjax analyse modules PARAMS`` simulates steady flat walking (the floor plane) and rough terrain (terrain
tiles) and reports the peak contribution of every reflex module M1–M10 to every muscle. ``reflexjax stim PARAMS``
splits one gait cycle of steady walking into phases; from the baseline's exact state at the start of each phase,
**one** batched call runs a pulsed and an unpulsed world per phase (a 20 ms square pulse added to every afferent
pathway) and reports each muscle's peak-to-peak activation change of the pulsed world against its control.
Method, windows and the numbers on the shipped gait: ``docs/experiments.md`` ("Module contributions and
epidural stimulation").
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from reflexjax import params as prm
from reflexjax import scenario as scn_mod
from reflexjax import spinal as sp
from reflexjax import terrain as tr
from reflexjax.errors import UserError
from reflexjax.evaluate import cached_rollout, load_run
from reflexjax.gait import find_cycle
from reflexjax.runfolder import ensure_dir

MUSCLES = sp.MUSCLES
MODULES = tuple(f"M{i}" for i in range(1, sp.N_MODULES + 1))
CONDITIONS = ("steady", "rough")
LEGS = ("L", "R")

# --- paper (spec §8): Fig. 6 module usage, Fig. 8 epidural stimulation -------------------------------------------

#: peak activation contributed by a module (max over its muscles), fraction of full activation; "<" = upper bound
PAPER_MODULES: dict[str, dict[str, tuple[str, float]]] = {
    "steady": {"M4": ("<", 0.02), "M7": ("<", 0.02), "M10": ("<", 0.02)},
    "rough": {"M4": ("=", 0.36), "M7": ("=", 1.00), "M10": ("=", 0.01)},
}
PAPER_STIM = (
    "Fig. 8 (vs Courtine et al. 2007): similar patterns to human overall; deviations for VAS and GAS in "
    "initial stance and late swing; no human data for hip muscles; amplitude not given (§9.22)"
)
_PAPER_STIM_MUSCLE = {
    "VAS": "deviates: init. stance, late swing",
    "GAS": "deviates: init. stance, late swing",
    "HAB": "no human data",
    "HAD": "no human data",
    "HFL": "no human data",
    "GLU": "no human data",
}

# --- epidural pulse (spec §9.22): amplitude = fraction × typical range of each afferent signal ----------------------

#: Typical range of each afferent signal entering the spinal cord during walking: the 5–95 % span in the shipped
#: gait's walking after 2 s, median over muscles and legs, rounded (docs/experiments.md; ``stim`` writes the spans
#: of the gait it runs beside them to ranges.csv). l̃ (l_opt), ṽ (l_opt/s), F̃ (F_max), load F̂ (m_HAT g), trunk
#: pitch θ and tilt θ_f (rad) and their rates (rad/s); one value for all 22 muscles and both legs.
TYPICAL_RANGE: dict[str, float] = {
    "lce": 0.3,
    "vce": 3.0,
    "F": 0.3,
    "load": 1.4,
    "theta": 0.15,
    "dtheta": 2.0,
    "theta_f": 0.07,
    "dtheta_f": 1.0,
}
#: afferent fields that are not sensory pathways and are never offset: contact flag, supraspinal targets, selection
NOT_PULSED = ("stance", "alpha_tgt_s", "alpha_tgt_f", "select")


def pulse_afferent(amplitude: float, ranges: dict[str, float] | None = None) -> sp.Afferent:
    """The afferent offset of one epidural pulse: ``amplitude`` × typical range on every sensory pathway (§9.22).

    Muscle l̃/ṽ/F̃ of all 22 muscles, leg load and trunk pitch/tilt and their rates of both legs get the same
    positive step; ``stance``, ``alpha_tgt_*`` and ``select`` (not afferent sensory signals) get 0.
    """
    r = TYPICAL_RANGE if ranges is None else ranges
    z = sp.zero_afferent()
    vals = {k: jnp.full_like(getattr(z, k), amplitude * r[k]) for k in TYPICAL_RANGE}
    return z.replace(**vals)


# --- recording rollouts ----------------------------------------------------------------------------------------


def _record_row(kind: str, st: Any, rec: tuple) -> dict[str, jax.Array]:
    sens, mout, out, _ = rec
    row = {"alive": st.metrics.alive, "contact": sens.contact, "A": mout.A, "x": sens.trunk_com[0]}
    if kind == "modules":
        row["contrib"] = out.contrib
    elif kind == "baseline":  # the afferent sources, to compare the typical ranges with the gait's own spans
        row.update(
            lce=mout.lce_norm,
            vce=mout.vce_norm,
            F=mout.F_norm,
            load=sens.load,
            theta=sens.theta,
            dtheta=sens.dtheta,
            theta_f=sens.theta_f,
            dtheta_f=sens.dtheta_f,
        )
    return row


@functools.lru_cache(maxsize=8)
def record_fn(rollout: Any, n_steps: int, kind: str) -> Callable:
    """Jitted ``(raw (N, 82|2×82), scn (N,)) -> dict of (N, n_steps, ...)`` arrays, one row per control step.

    Worlds are ``vmap``-ed and time is a ``lax.scan``; ``kind`` picks the recorded signals: ``"modules"``
    (module contributions), ``"baseline"`` (afferent sources too) or ``"stim"`` (activation and contact only).
    Row n describes control step n (its sensors at t = n·dt, its activation at t = (n + 1)·dt).
    """
    ro = rollout

    def world(raw: jax.Array, scn: scn_mod.Scenario) -> dict[str, jax.Array]:
        ctrl = prm.to_control(raw)
        st = ro.init(raw, ro.qpos0, ro.qvel0.at[0].add(scn.v0_offset))

        def body(s, _):
            s2, rec = ro.step(s, ctrl, scn)
            return s2, _record_row(kind, s2, rec)

        return jax.lax.scan(body, st, None, length=n_steps)[1]

    return jax.jit(jax.vmap(world))


@functools.lru_cache(maxsize=8)
def branch_fn(rollout: Any, n_steps: int, save_at: tuple[int, ...]) -> Callable:
    """Jitted ``raw (82|2×82,) -> (states (P, ...), record)``: one unbatched world run for ``n_steps`` steps,
    keeping its exact state whenever its step counter equals an entry of ``save_at`` (sorted, distinct,
    each in [0, n_steps]) and recording ``"stim"`` rows (as :func:`record_fn`, without the world axis)."""
    ro = rollout
    marks = jnp.asarray(save_at, jnp.int32)

    def world(raw: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
        ctrl = prm.to_control(raw)
        st = ro.init(raw, ro.qpos0, ro.qvel0)
        buf = jax.tree.map(lambda a: jnp.broadcast_to(a, (len(save_at), *jnp.shape(a))), st)

        def body(carry, _):
            s, b = carry
            s2, rec = ro.step(s, ctrl, ro.scenario())
            k = jnp.clip(jnp.searchsorted(marks, s2.t.astype(jnp.int32)), 0, len(save_at) - 1)
            hit = marks[k] == s2.t
            b = jax.tree.map(lambda bb, x: bb.at[k].set(jnp.where(hit, x, bb[k])), b, s2)
            return (s2, b), _record_row("stim", s2, rec)

        (_, buf), rows = jax.lax.scan(body, (st, buf), None, length=n_steps)
        return buf, rows

    return jax.jit(world)


@functools.lru_cache(maxsize=8)
def record_from_fn(rollout: Any, n_steps: int, kind: str) -> Callable:
    """As :func:`record_fn`, but world i continues from its own state: ``(states (N, ...), raw (N, ...),
    scn (N,)) -> dict of (N, n_steps, ...)``; row n of world i describes its control step states.t[i] + n."""
    ro = rollout

    def world(st: Any, raw: jax.Array, scn: scn_mod.Scenario) -> dict[str, jax.Array]:
        ctrl = prm.to_control(raw)

        def body(s, _):
            s2, rec = ro.step(s, ctrl, scn)
            return s2, _record_row(kind, s2, rec)

        return jax.lax.scan(body, st, None, length=n_steps)[1]

    return jax.jit(jax.vmap(world))


def run_worlds(
    rollout: Any, raw: np.ndarray, scns: scn_mod.Scenario, n_steps: int, kind: str
) -> tuple[dict[str, np.ndarray], float]:
    """Run the worlds of ``scns`` (N,) with the same parameters ``raw`` in one call; returns records and wall s."""
    n = int(jax.tree.leaves(scns)[0].shape[0])
    x = jnp.broadcast_to(jnp.asarray(raw, jnp.float32), (n, *np.shape(raw)))
    t0 = time.perf_counter()
    out = jax.block_until_ready(record_fn(rollout, int(n_steps), kind)(x, scns))
    return {k: np.asarray(v) for k, v in out.items()}, time.perf_counter() - t0


def _check(name: str, value: float, lo: float, hi: float, lo_open: bool = False) -> float:
    """``value`` as a float if it is finite and in [lo, hi] (``(lo, hi]`` with ``lo_open``), else a UserError."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise UserError(f"{name} must be a number, got {value!r}") from None
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
    if not ok:
        raise UserError(f"{name} must be in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {value}")
    return v


def _check_duration(duration: float | None, default: float) -> float:
    return _check("--duration", default if duration is None else duration, 0.0, 3600.0, lo_open=True)


def _rollout(cfg: Any, duration: float) -> Any:
    return cached_rollout(cfg, duration)


_make_dir = ensure_dir  # the output folder, checked writable (one-line UserError)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _num(x: Any) -> Any:
    """JSON-safe number (NaN/inf → None)."""
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(float(x)) else None
    return x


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
    duration = _check_duration(duration, 20.0)
    rough_height = _check("--rough-height", rough_height, 0.0, 0.3)
    rough_start = _check("--rough-start", rough_start, 0.0, 300.0)
    t_rough = rough_terrain(rough_height, rough_start, rough_length, seed, cfg.terrain.contact)  # the gait's own
    ro = _rollout(dataclasses.replace(cfg, terrain=t_rough), duration)
    if steady_on_tiles:
        scns = scn_mod.stack([ro.scenario(terrain=tr.TerrainCfg()), ro.scenario()])
        rec, wall = run_worlds(ro, raw, scns, ro.n_steps, "modules")
        recs = [jax.tree.map(lambda a, i=i: a[i], rec) for i in range(2)]
    else:
        ro_flat = _rollout(dataclasses.replace(cfg, terrain=tr.TerrainCfg()), duration)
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
                "t0_s": _num(t[idx[0]]) if idx.size else None,
                "t1_s": _num(t[idx[-1]] + dt) if idx.size else None,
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
    o = _make_dir(out)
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
    plt = _plt()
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
    fig.savefig(png, dpi=110)
    plt.close(fig)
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
                    "peak_act": _num(_module_peak(res, c, k)[0]),
                    "muscle": _module_peak(res, c, k)[1],
                    "peak_stim": _num(_module_peak(res, c, k, "peak_stim")[0]),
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
    dur = _check_duration(duration, 20.0)
    t0 = time.perf_counter()
    res = module_contributions(cfg, raw, dur, rough_height, rough_start)
    files = write_modules(
        out, res, {"params": str(params), "config": cfg.source, "command_wall_s": time.perf_counter() - t0}
    )
    print(modules_table(res))
    print("\nwrote " + ", ".join(str(f) for f in files))
    return 0


# --- epidural stimulation test (spec §8 Fig. 8, §9.22) -------------------------------------------------------


@dataclasses.dataclass
class StimResult:
    """Peak-to-peak activation responses to an epidural pulse at each phase of one gait cycle.

    ``ptp[k, leg, muscle]`` = max − min over the response window [onset, onset + window] of
    A_k(t) − A_control,k(t): worlds k and control k continue from the baseline's exact state one step before
    onset_k = t_hs + k T / P (on the step grid), world k pulsed at onset_k.
    """

    ptp: np.ndarray  # (P, 2, 11)
    onsets: np.ndarray  # (P,) s
    phase_pct: np.ndarray  # (P,) onset as % of the cycle
    t_hs: float
    period: float
    cycle_source: str  # "detected" | "given" | "fallback"
    amplitude: float
    pulse: float  # s (on the step grid)
    window: float  # s
    ranges: dict[str, float]
    observed_span: dict[str, float] | None  # median 5–95 % span of each signal in the baseline pre-run
    base_t: np.ndarray  # (n,) s, baseline activation over the cycle (for plots)
    base_A: np.ndarray  # (n, 2, 11)
    base_contact: np.ndarray  # (n, 2)
    pre_onset_max: float  # max |A_pulsed − A_control| at onset, before the pulse acts (0: rows of a batch agree)
    fell: list[bool]  # per world (baseline first)
    dt: float
    wall_s: dict[str, float]


def _observed_span(rec: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, float]:
    out = {}
    for k in TYPICAL_RANGE:
        a = rec[k][0][mask]
        a = a.reshape(a.shape[0], -1)
        out[k] = float(np.median(np.percentile(a, 95, axis=0) - np.percentile(a, 5, axis=0)))
    return out


def stim_test(
    cfg: Any,
    raw: np.ndarray,
    amplitude: float = 0.1,
    phases: int = 16,
    pulse: float = 0.02,
    window: float = 0.1,
    duration: float = 12.0,
    cycle: tuple[float, float] | None = None,
    fallback_cycle: tuple[float, float] | None = None,
    ranges: dict[str, float] | None = None,
) -> StimResult:
    """Epidural stimulation test (spec §8 Fig. 8, §9.22) on the config's terrain.

    The gait cycle is ``cycle`` = (t_hs, T) if given; otherwise an unstimulated baseline of ``duration`` s is
    simulated first and the cycle is the first complete left-leg cycle starting at or after ``duration / 2``
    (if there is none: ``fallback_cycle``, default (duration / 2, 1.2 s), reported as "fallback"). Then
    the baseline walks on, unbatched, to the end of the last response window, keeping its exact state one step
    before every onset, and **one** batched call runs 2 × ``phases`` worlds over the window: per phase a control
    and a world that gets :func:`pulse_afferent` (``amplitude`` × typical range) for ``pulse`` s from onset k.
    """
    amplitude = _check("--amplitude", amplitude, 0.0, 10.0)
    if isinstance(phases, bool) or not isinstance(phases, int | np.integer) or not 1 <= phases <= 64:
        raise UserError(f"--phases must be an integer in [1, 64], got {phases}")
    phases = int(phases)
    pulse = _check("--pulse", pulse, 0.0, 1.0, lo_open=True)
    window = _check("--window", window, 0.0, 2.0, lo_open=True)
    duration = _check_duration(duration, 12.0)
    rng = dict(TYPICAL_RANGE if ranges is None else ranges)
    ro = _rollout(cfg, duration)
    dt = ro.dt
    base_scn = ro.scenario()
    wall: dict[str, float] = {}
    observed = None
    if cycle is not None:
        t_hs, period = (_check("cycle start", cycle[0], 0.0, 3600.0), _check("cycle period", cycle[1], 0.0, 10.0, True))
        source = "given"
    else:
        rec0, wall["baseline_prerun_s"] = run_worlds(ro, raw, scn_mod.stack([base_scn]), ro.n_steps, "baseline")
        t = np.arange(ro.n_steps) * dt
        alive = rec0["alive"][0].astype(bool)
        found = find_cycle(t[alive], rec0["contact"][0, alive, 0], 0.5 * duration, ro.cfg.min_swing)
        observed = _observed_span(rec0, alive & (t >= min(2.0, 0.5 * duration)))
        if found is not None:
            t_hs, period, source = found.t0, found.duration, "detected"
        else:
            t_hs, period = fallback_cycle or (0.5 * duration, 1.2)
            source = "fallback"
    n_pulse = max(1, int(round(pulse / dt)))
    n_win = max(1, int(round(window / dt)))
    n0 = np.asarray([int(round((t_hs + k * period / phases) / dt)) for k in range(phases)])
    if n0[0] < 1:
        raise UserError(f"the cycle starts at {t_hs:g} s: the first pulse must start after t = 0")
    # Every phase branches from the baseline's exact state one step before its onset into two worlds of one
    # batched call, pulsed and unpulsed, for the response window only: identical worlds in different rows of
    # a batch need not stay bit-identical (on the GPU they drift apart within a second of chaotic walking), so
    # the shared walking runs once, unbatched, and each response is the pulsed minus its own control
    n_base = int(n0[-1] + n_win + 1)
    t0 = time.perf_counter()
    states, rows = jax.block_until_ready(
        branch_fn(ro, n_base, tuple(int(n) - 1 for n in n0))(jnp.asarray(raw, jnp.float32))
    )
    wall["baseline_s"] = time.perf_counter() - t0
    pulses = pulse_afferent(amplitude, rng)
    scns = [base_scn] * phases + [
        base_scn.replace(
            stim=pulses, stim_t0=jnp.float32((n - 0.5) * dt), stim_t1=jnp.float32((n + n_pulse - 0.5) * dt)
        )
        for n in n0
    ]
    x = jnp.broadcast_to(jnp.asarray(raw, jnp.float32), (2 * phases, *np.shape(raw)))
    st2 = jax.tree.map(lambda a: jnp.concatenate([a, a]), states)
    t0 = time.perf_counter()
    out = jax.block_until_ready(record_from_fn(ro, n_win + 1, "stim")(st2, x, scn_mod.stack(scns)))
    wall["batched_s"] = time.perf_counter() - t0
    rec = {k: np.asarray(v) for k, v in out.items()}
    # row r of phase k = step n0[k] − 1 + r; r = 0 is the last step before the pulse (activation at onset)
    d = rec["A"][phases:] - rec["A"][:phases]  # (P, n_win + 1, 2, 11)
    ptp = d.max(1) - d.min(1)
    pre = float(np.abs(d[:, 0]).max())
    base = {k: np.asarray(v) for k, v in rows.items()}  # unbatched baseline, row n = step n
    i0 = int(round(t_hs / dt))
    i1 = min(n_base, int(round((t_hs + period) / dt)) + 1)
    return StimResult(
        ptp=ptp,
        onsets=n0 * dt,
        phase_pct=100.0 * (n0 * dt - t_hs) / period,
        t_hs=float(t_hs),
        period=float(period),
        cycle_source=source,
        amplitude=amplitude,
        pulse=n_pulse * dt,
        window=n_win * dt,
        ranges=rng,
        observed_span=observed,
        base_t=(np.arange(i0, i1) + 1) * dt,
        base_A=base["A"][i0:i1],
        base_contact=base["contact"][i0:i1],
        pre_onset_max=pre,
        fell=[not bool(base["alive"][-1])] + [not bool(a[-1]) for a in rec["alive"][phases:]],
        dt=dt,
        wall_s=wall,
    )


def _stance_pct(res: StimResult) -> float:
    """Left toe-off as % of the cycle: start of the longest airborne stretch of the baseline cycle (a bounce
    right after the heel strike is no toe-off); NaN if the foot never leaves the ground in the record."""
    air = np.concatenate([[False], res.base_contact[:, 0] <= 0.5, [False]]).astype(int)
    edges = np.flatnonzero(np.diff(air))
    starts, ends = edges[::2], edges[1::2]
    if starts.size == 0:
        return math.nan
    i = int(starts[np.argmax(ends - starts)])
    return float(100.0 * (res.base_t[i] - res.dt - res.t_hs) / res.period)  # contact row i is at base_t[i] − dt


def stim_table(res: StimResult) -> str:
    """The printed comparison: per muscle (left leg), the largest response and its phase, stance vs swing means."""
    st = _stance_pct(res)
    in_st = res.phase_pct < st if math.isfinite(st) else np.ones(len(res.phase_pct), bool)
    lines = [
        f"Epidural stimulation (spec §8, Fig. 8): {len(res.onsets)} phases of the left cycle "
        f"t_hs = {res.t_hs:.3f} s, T = {res.period:.3f} s ({res.cycle_source}); pulse {1e3 * res.pulse:g} ms, "
        f"amplitude {res.amplitude:g} × typical range; response window {1e3 * res.window:g} ms from onset",
        f"paper: {PAPER_STIM}",
        f"left toe-off at {st:.0f} % of the cycle" if math.isfinite(st) else "left toe-off not seen",
        "",
    ]
    head = (
        f"{'muscle':<6} | {'max ΔA p-p':>10} {'at phase %':>10} | {'mean stance':>11} {'mean swing':>10} | "
        f"{'paper (Fig. 8)':<34}"
    )
    lines += [head, "-" * len(head)]
    for j, mu in enumerate(MUSCLES):
        v = res.ptp[:, 0, j]
        k = int(np.argmax(v))
        ms = f"{v[in_st].mean():.4f}" if in_st.any() else "–"
        mw = f"{v[~in_st].mean():.4f}" if (~in_st).any() else "–"
        lines.append(
            f"{mu:<6} | {v[k]:>10.4f} {res.phase_pct[k]:>10.1f} | {ms:>11} {mw:>10} | "
            f"{_PAPER_STIM_MUSCLE.get(mu, 'similar to human'):<34}"
        )
    lines.append("")
    lines.append(
        f"max |A_k − A_control,k| at onset, before the pulse acts: {res.pre_onset_max:.3g} (0 = same state); "
        f"worlds that fell: {sum(res.fell)}"
    )
    return "\n".join(lines)


def write_stim(out: str | Path, res: StimResult, meta: dict[str, Any] | None = None) -> list[Path]:
    """``stim.csv`` (left leg) and ``stim_right.csv`` (phases × 11), ``stim.png``, ``ranges.csv``, ``stim.json``."""
    o = _make_dir(out)
    files = []
    for leg, name in ((0, "stim.csv"), (1, "stim_right.csv")):
        rows = ["phase,onset_pct,onset_s," + ",".join(f"ptp_{m}" for m in MUSCLES)]
        for k in range(len(res.onsets)):
            rows.append(
                f"{k},{res.phase_pct[k]:.4f},{res.onsets[k]:.6g}," + ",".join(f"{v:.6g}" for v in res.ptp[k, leg])
            )
        (o / name).write_text("\n".join(rows) + "\n")
        files.append(o / name)
    rows = ["signal,typical_range,offset,observed_median_span_5_95"]
    for k, r in res.ranges.items():
        obs = res.observed_span.get(k, math.nan) if res.observed_span else math.nan
        rows.append(f"{k},{r:g},{res.amplitude * r:.6g},{obs:.6g}")
    (o / "ranges.csv").write_text("\n".join(rows) + "\n")
    files.append(o / "ranges.csv")
    plt = _plt()
    fig, axes = plt.subplots(3, 4, figsize=(15, 9), constrained_layout=True)
    flat = axes.ravel()
    st = _stance_pct(res)
    pct_base = 100.0 * (res.base_t - res.t_hs) / res.period
    for j, (ax, mu) in enumerate(zip(flat, MUSCLES, strict=False)):
        ax2 = ax.twinx()
        if math.isfinite(st):
            ax2.axvspan(0, st, color="0.92", zorder=0)
        ax2.plot(pct_base, res.base_A[:, 0, j], color="0.6", lw=1, ls="--")
        ax2.set_ylim(0, 1.05)
        ax2.tick_params(labelsize=7, colors="0.5")
        ax.plot(res.phase_pct, res.ptp[:, 0, j], "o-", color="C3", ms=4, zorder=3)
        ax.set_zorder(ax2.get_zorder() + 1)
        ax.patch.set_visible(False)
        ax.set_xlim(0, 100)
        ax.set_ylim(bottom=0)
        ax.set_title(mu, fontsize=10)
        ax.tick_params(labelsize=8)
        if j % 4 == 0:
            ax.set_ylabel("peak-to-peak ΔA")
        if j >= 7:
            ax.set_xlabel("pulse onset (% gait cycle)")
    leg = flat[-1]
    leg.axis("off")
    leg.text(
        0,
        0.95,
        "\n".join(
            [
                "epidural pulse, left leg",
                f"{len(res.onsets)} phases, pulse {1e3 * res.pulse:g} ms",
                f"amplitude {res.amplitude:g} × typical range",
                f"window {1e3 * res.window:g} ms from onset",
                f"cycle T = {res.period:.3f} s ({res.cycle_source})",
                "",
                "red: peak-to-peak ΔA vs baseline",
                "grey dashed (right axis): baseline A",
                "grey band: stance",
            ]
        ),
        va="top",
        fontsize=9,
    )
    fig.suptitle("Epidural stimulation test (spec §8 Fig. 8, §9.22)")
    png = o / "stim.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    files.append(png)
    summ = {
        "t_hs_s": res.t_hs,
        "period_s": res.period,
        "cycle_source": res.cycle_source,
        "phases": len(res.onsets),
        "amplitude_fraction": res.amplitude,
        "pulse_s": res.pulse,
        "window_s": res.window,
        "dt_s": res.dt,
        "window_definition": "max - min of A_stim - A_baseline over activation times [onset, onset + window]",
        "typical_range": res.ranges,
        "observed_median_span_5_95": res.observed_span,
        "left_toe_off_pct": _num(_stance_pct(res)),
        "pre_onset_max_abs_dA": res.pre_onset_max,
        "fell": res.fell,
        "wall_s": res.wall_s,
        "paper": PAPER_STIM,
        **(meta or {}),
    }
    (o / "stim.json").write_text(json.dumps(summ, indent=2) + "\n")
    files.append(o / "stim.json")
    return files


def stim_command(
    params: str,
    out: str = "out/stim",
    config: str | None = None,
    amplitude: float = 0.1,
    phases: int = 16,
    pulse: float = 0.02,
    window: float = 0.1,
    duration: float | None = None,
    cycle: Sequence[float] | None = None,
) -> int:
    """``reflexjax stim``: run, write CSV/PNG/JSON into ``out`` and print the table."""
    raw, cfg, _ = load_run(params, config)
    t0 = time.perf_counter()
    res = stim_test(
        cfg,
        raw,
        amplitude,
        phases,
        pulse,
        window,
        _check_duration(duration, 12.0),
        cycle=None if cycle is None else (float(cycle[0]), float(cycle[1])),
    )
    files = write_stim(
        out, res, {"params": str(params), "config": cfg.source, "command_wall_s": time.perf_counter() - t0}
    )
    print(stim_table(res))
    print("\nwrote " + ", ".join(str(f) for f in files))
    return 0


# --- command line ----------------------------------------------------------------------------------------------


def _cmd_analyse(a: argparse.Namespace) -> int:
    return modules_command(a.params, a.out, a.config, a.duration, a.rough_height, a.rough_start)


def _cmd_stim(a: argparse.Namespace) -> int:
    return stim_command(a.params, a.out, a.config, a.amplitude, a.phases, a.pulse, a.window, a.duration, a.cycle)


def register(sub: Any) -> None:
    """Add ``analyse modules`` and ``stim`` to an argparse subparsers object (``p.add_subparsers()``).

    Each command sets both ``func`` and ``fn`` (what ``reflexjax.cli.main`` calls) to ``f(args) -> exit code``.
    """
    q = sub.add_parser("analyse", help="gait analyses (module contributions, spec §8 Fig. 6)")
    qs = q.add_subparsers(dest="analyse_cmd", required=True)
    s = qs.add_parser("modules", help="peak activation each reflex module contributes (steady and rough terrain)")
    s.add_argument("params")
    s.add_argument("--config")
    s.add_argument("--out", default="out/modules")
    s.add_argument("--duration", type=float, default=20.0, help="simulated s per world (default 20)")
    s.add_argument(
        "--rough-height",
        type=float,
        default=0.04,
        help="rough patches uniform in ±H m (default 0.04; the paper trained on 0.10)",
    )
    s.add_argument("--rough-start", type=float, default=10.0, help="x where the 20 m rough stretch starts (m)")
    s.set_defaults(func=_cmd_analyse, fn=_cmd_analyse)
    q = sub.add_parser("stim", help="epidural stimulation test: pulse responses over the gait cycle (Fig. 8)")
    q.add_argument("params")
    q.add_argument("--config")
    q.add_argument("--out", default="out/stim")
    q.add_argument("--amplitude", type=float, default=0.1, help="pulse = A × each signal's typical range")
    q.add_argument("--phases", type=int, default=16)
    q.add_argument("--pulse", type=float, default=0.02, help="pulse length (s)")
    q.add_argument("--window", type=float, default=0.1, help="response window from pulse onset (s)")
    q.add_argument("--duration", type=float, default=12.0, help="baseline s to find a steady cycle (default 12)")
    q.add_argument(
        "--cycle", type=float, nargs=2, metavar=("T_HS", "PERIOD"), help="use this cycle (s) instead of detecting one"
    )
    q.set_defaults(func=_cmd_stim, fn=_cmd_stim)
