"""Rough-terrain robustness of a gait (spec §8, paper Table 1A): ``reflexjax robustness terrain``.

The share of random test terrains crossed without a fall, per maximum step height. The track is 40 m; its
middle 20 m (x from 10 to 30 m) has constant-height patches of 0.5 m with heights uniform in ±h. A trial is
crossed when the whole-body CoM passes x = 31 m (the rough end + 1 m) before any fall. Every trial of every
height runs in **one** batched jitted call. Writes CSV + PNG and prints ours beside the paper's
(docs/robustness.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from reflexjax import scenario as sc
from reflexjax import terrain as tr
from reflexjax.errors import UserError
from reflexjax.evaluate import build_rollout, device_name, load_run
from reflexjax.studies.batch import Timed, batch_raw, parse_numbers
from reflexjax.studies.output import output_dir, paper_value, pyplot, save_figure, write_csv

# --- the paper's numbers (spec §8, Table 1A) ------------------------------------------------------------

PAPER_TERRAIN: dict[float, float] = {0.0: 100.0, 2.0: 90.0, 4.0: 80.0, 6.0: 55.0, 8.0: 15.0, 10.0: 0.0}  # %

# --- the test track (spec §8: 40 m, random height changes in the middle 20 m) -------------------------------

ROUGH_START = 10.0  # m
ROUGH_LENGTH = 20.0  # m
ROUGH_TILE = 0.5  # m per constant-height patch
TRACK_LENGTH = 70.0  # m of heightfield (from terrain.X_START); static grid shared by every height
CROSS_MARGIN = 1.0  # m beyond the rough end that the CoM must pass
CONTACT_NOTE = {
    "box": "patch edges are vertical walls a foot can hit",
    "point": "each foot sphere meets the ground height under its centre, as in the paper",
}


def _trial_terrain(h_m: float, contact: str = "box") -> tr.TerrainCfg:
    return tr.TerrainCfg(
        kind="rough",
        rough_height=h_m,
        start=ROUGH_START,
        rough_length=ROUGH_LENGTH,
        tile=ROUGH_TILE,
        length=TRACK_LENGTH,
        contact=contact,
    )


def x_cross() -> float:
    """x (m) the whole-body CoM must pass for a crossed trial: the rough end + 1 m = 31 m."""
    return ROUGH_START + ROUGH_LENGTH + CROSS_MARGIN


# --- rough terrain (Table 1A) ------------------------------------------------------------------------------


@dataclasses.dataclass
class TerrainResult:
    """Outcome of the terrain test: arrays (H, K) over heights × trials."""

    heights_cm: np.ndarray  # (H,)
    seeds: np.ndarray  # (K,) terrain seed of trial k (the same K terrain shapes, scaled, at every height)
    duration: float  # s simulated per trial
    x0: float  # m, initial whole-body CoM x
    x_cross: float  # m, the CoM must pass this x
    distance: np.ndarray  # (H, K) CoM displacement until the fall or the end (m)
    fell: np.ndarray  # (H, K) bool
    fall_time: np.ndarray  # (H, K) s (duration if not fallen)
    crossed: np.ndarray  # (H, K) bool
    profile_max: np.ndarray  # (H, K) max |h(x)| of the trial's profile (m)
    calls: list[dict[str, float]]

    @property
    def survival_pct(self) -> np.ndarray:
        return 100.0 * self.crossed.mean(axis=1)

    @property
    def survival_ci95(self) -> tuple[np.ndarray, np.ndarray]:
        """95 % Wilson interval (%) of each height's survival share (:func:`wilson_interval`)."""
        return wilson_interval(self.crossed.sum(axis=1), self.crossed.shape[1])


def wilson_interval(k: np.ndarray, n: int, z: float = 1.959964) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval (default 95 %) of a share ``k / n`` of binomial trials, in %.

    With 20 trials a measured 80 % is [58.4, 91.9] %: the paper's Table 1A (also from 20 terrains per
    height) is matched where its value lies inside this interval.
    """
    k = np.asarray(k, float)
    p, z2 = k / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return 100.0 * np.clip(centre - half, 0.0, 1.0), 100.0 * np.clip(centre + half, 0.0, 1.0)


def terrain_profiles(heights_cm: Sequence[float], trials: int, seed: int = 0) -> np.ndarray:
    """Height profiles (H, K, ncol) in m on the test track's grid: trial k of height h uses seed + k."""
    t = _trial_terrain(0.0)
    return np.stack(
        [np.stack([tr.profile(t, seed=seed + k, rough_height=h / 100.0) for k in range(trials)]) for h in heights_cm]
    )


def default_terrain_duration(cfg: Any) -> float:
    """40 m / v_tgt: the whole track's length at the target speed (31 m at ≥ 0.78 v_tgt mean speed)."""
    return 40.0 / float(cfg.evaluation.v_tgt)


def run_terrain(
    raw: np.ndarray,
    cfg: Any,
    heights_cm: Sequence[float] = tuple(PAPER_TERRAIN),
    trials: int = 20,
    duration: float | None = None,
    seed: int = 0,
    verbose: bool = True,
    contact: str | None = None,
) -> TerrainResult:
    """Run every trial of every height in one batched call (spec §8, Table 1A). ``contact`` is the
    tiles' contact mode (terrain.CONTACTS; default the config's ``[terrain] contact``)."""
    heights = np.asarray(list(heights_cm), float)
    if heights.size == 0 or np.any(~np.isfinite(heights)) or np.any(heights < 0) or np.any(heights > 30.0):
        raise UserError(f"heights must be finite and in [0, 30] cm, got {list(heights_cm)}")
    if trials < 1:
        raise UserError(f"--trials must be at least 1, got {trials}")
    duration = default_terrain_duration(cfg) if duration is None else float(duration)
    if not duration > 0:
        raise UserError(f"--duration must be positive, got {duration}")
    t = _trial_terrain(float(heights.max()) / 100.0, contact or cfg.terrain.contact)
    t.validate("robustness terrain")
    ro = build_rollout(dataclasses.replace(cfg, terrain=t), duration=duration)
    prof = terrain_profiles(heights, trials, seed)  # (H, K, ncol)
    H, K = prof.shape[:2]
    scns = sc.stack(
        [ro.scenario(t, 0.0, seed=seed + k, rough_height=float(heights[i]) / 100.0) for i in range(H) for k in range(K)]
    )
    fn = Timed(ro.make_world_fn(), "terrain", ro.n_steps * ro.dt)
    s = fn(batch_raw(raw, H * K), scns, verbose=verbose)
    x0 = initial_com_x(ro)
    dist = s.distance.reshape(H, K).astype(float)
    fell = s.fell.reshape(H, K).astype(bool)
    xc = x_cross()
    return TerrainResult(
        heights_cm=heights,
        seeds=seed + np.arange(K),
        duration=ro.n_steps * ro.dt,
        x0=x0,
        x_cross=xc,
        distance=dist,
        fell=fell,
        fall_time=s.fall_time.reshape(H, K).astype(float),
        crossed=(x0 + dist >= xc) & np.isfinite(dist),
        profile_max=np.abs(prof).max(axis=2),
        calls=fn.calls,
    )


def initial_com_x(ro: Any) -> float:
    """Whole-body CoM x (m) of the rollout's initial posture (as ``Summary.distance`` starts from it)."""
    import mujoco

    m = ro.body.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(ro.qpos0, np.float64)
    mujoco.mj_forward(m, d)
    return float(d.subtree_com[ro.body.trunk_id][0])


def write_terrain(res: TerrainResult, out: str | Path, meta: dict[str, Any] | None = None) -> list[Path]:
    """``terrain.csv`` (per height), ``terrain_trials.csv`` (per trial), ``terrain.png``, ``terrain.json``."""
    out = output_dir(out)
    f_sum, f_tr, f_png, f_js = (out / n for n in ("terrain.csv", "terrain_trials.csv", "terrain.png", "terrain.json"))
    rows: list[list[Any]] = []
    header = [
        "height_cm",
        "trials",
        "crossed",
        "fell_before_crossing",
        "timeout",
        "fell_after_crossing",
        "survival_pct",
        "paper_pct",
        "mean_x_reached_m",
        "survival_ci95_lo_pct",
        "survival_ci95_hi_pct",
    ]
    lo, hi = res.survival_ci95
    for i, h in enumerate(res.heights_cm):
        c, f = res.crossed[i], res.fell[i]
        paper = PAPER_TERRAIN.get(float(h))
        rows.append(
            [
                f"{h:g}",
                c.size,
                int(c.sum()),
                int((f & ~c).sum()),
                int((~c & ~f).sum()),
                int((f & c).sum()),
                f"{100.0 * c.mean():.1f}",
                "" if paper is None else f"{paper:g}",
                f"{res.x0 + res.distance[i].mean():.3f}",
                f"{lo[i]:.1f}",
                f"{hi[i]:.1f}",
            ]
        )
    write_csv(f_sum, header, rows)
    rows: list[list[Any]] = []
    header = [
        "height_cm",
        "trial",
        "seed",
        "crossed",
        "fell",
        "fall_time_s",
        "distance_m",
        "x_reached_m",
        "profile_max_abs_m",
    ]
    for i, h in enumerate(res.heights_cm):
        for k in range(res.crossed.shape[1]):
            rows.append(
                [
                    f"{h:g}",
                    k,
                    int(res.seeds[k]),
                    int(res.crossed[i, k]),
                    int(res.fell[i, k]),
                    f"{res.fall_time[i, k]:.4f}",
                    f"{res.distance[i, k]:.4f}",
                    f"{res.x0 + res.distance[i, k]:.4f}",
                    f"{res.profile_max[i, k]:.4f}",
                ]
            )
    write_csv(f_tr, header, rows)
    _terrain_png(res, f_png)
    info = {
        "x0_m": res.x0,
        "x_cross_m": res.x_cross,
        "duration_s": res.duration,
        "calls": res.calls,
        "device": device_name(),
        **(meta or {}),
    }
    f_js.write_text(json.dumps(info, indent=2))
    return [f_sum, f_tr, f_png, f_js]


def _terrain_png(res: TerrainResult, path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    lo, hi = res.survival_ci95
    ax.fill_between(res.heights_cm, lo, hi, color="C0", alpha=0.15, lw=0, label="95 % interval (Wilson)")
    ax.plot(res.heights_cm, res.survival_pct, "o-", color="C0", label=f"reflexjax ({res.crossed.shape[1]} trials)")
    ph = sorted(PAPER_TERRAIN)
    ax.plot(ph, [PAPER_TERRAIN[h] for h in ph], "s--", color="k", alpha=0.6, label="paper (Table 1A)")
    ax.set_xlabel("max step height ± (cm)")
    ax.set_ylabel("terrains crossed (%)")
    ax.set_ylim(-5, 105)
    ax.set_title("rough terrain: 20 m of ±h patches, crossed = CoM past x = 31 m")
    ax.title.set_fontsize(9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


def terrain_table(res: TerrainResult) -> str:
    """The printed table: ours beside the paper's."""
    lines = [
        f"rough terrain (x {ROUGH_START:g}–{ROUGH_START + ROUGH_LENGTH:g} m, crossed = CoM past x = "
        f"{res.x_cross:g} m within {res.duration:.1f} s)",
        f"{'max step (cm)':>14} {'crossed':>8} {'fell':>5} {'timeout':>8} {'ours %':>7} {'paper %':>8} "
        f"{'fell later':>10} {'95 % interval':>14}",
    ]
    lo, hi = res.survival_ci95
    for i, h in enumerate(res.heights_cm):
        c, f = res.crossed[i], res.fell[i]
        lines.append(
            f"{'±' + format(h, 'g'):>14} {int(c.sum()):>4}/{c.size:<3} {int((f & ~c).sum()):>5} "
            f"{int((~c & ~f).sum()):>8} {100 * c.mean():>7.0f} {paper_value(PAPER_TERRAIN.get(float(h))):>8} "
            f"{int((f & c).sum()):>10} {f'{lo[i]:.0f}–{hi[i]:.0f}':>14}"
        )
    lines.append(
        "(crossed + fell + timeout = trials; 'fell later': crossed, then fell before the end; "
        "95 % interval: Wilson score interval of ours %)"
    )
    return "\n".join(lines)


def terrain_command(a: argparse.Namespace) -> int:
    """``reflexjax robustness terrain PARAMS ...``"""
    heights = parse_numbers(a.heights, "--heights", 0.0, 30.0)
    if a.trials < 1:
        raise UserError(f"--trials must be at least 1, got {a.trials}")
    if a.duration is not None and not a.duration > 0:
        raise UserError(f"--duration must be positive, got {a.duration}")
    raw, cfg, _ = load_run(a.params, a.config)
    t0 = time.perf_counter()
    contact = a.contact or cfg.terrain.contact
    res = run_terrain(raw, cfg, heights, a.trials, a.duration, a.seed, contact=contact)
    if cfg.body.contact == "paper":  # no MuJoCo contact: the tiles are the ground's height function alone
        contact = "paper"
        print("ground: paper (spec §1.3: point forces on the terrain's height function; tile contact does not apply)")
    else:
        print(f"tile contact: {contact} ({CONTACT_NOTE[contact]})")
    files = write_terrain(
        res,
        a.out,
        {
            "params": a.params,
            "config": cfg.source,
            "seed": a.seed,
            "contact": contact,
            "wall_s": time.perf_counter() - t0,
        },
    )
    print(terrain_table(res))
    print("wrote " + ", ".join(str(f) for f in files))
    return 0
