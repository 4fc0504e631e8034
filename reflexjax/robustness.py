"""Robustness tests of a gait (spec /work/shared/spec/MODEL.md §8, paper Table 1): rough terrain and pelvis pushes.

* ``reflexjax robustness terrain``: share of random test terrains crossed without a fall, per maximum step
  height. The track is 40 m; its middle 20 m (x from 10 to 30 m) has constant-height patches of 0.5 m with
  heights uniform in ±h. A trial is crossed when the whole-body CoM passes x = 31 m (the rough end + 1 m)
  before any fall. Every trial of every height runs in **one** batched jitted call.
* ``reflexjax robustness push``: the largest pelvis impulse survived (force constant over a 200 ms window,
  impulse = F × 0.2 s) per push onset (% of the gait cycle from a left heel strike of steady walking) and
  direction, by batched bisection: each round evaluates every cell (onsets × directions) in **one** call.

Both write CSV + PNG into ``--out`` and print our numbers beside the paper's. See docs/robustness.md.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from reflexjax import params as prm
from reflexjax import scenario as sc
from reflexjax import terrain as tr
from reflexjax.errors import UserError
from reflexjax.evaluate import build_rollout, device_name, load_run
from reflexjax.rollout import N_RING
from reflexjax.runfolder import ensure_dir

# --- the paper's numbers (spec §8, Table 1) ------------------------------------------------------------------

PAPER_TERRAIN: dict[float, float] = {0.0: 100.0, 2.0: 90.0, 4.0: 80.0, 6.0: 55.0, 8.0: 15.0, 10.0: 0.0}  # %
PAPER_ONSETS: tuple[float, ...] = (0.0, 10.0, 20.0, 30.0, 40.0)  # % of the gait cycle
PAPER_PUSH: dict[str, tuple[float, ...]] = {  # N·s, per onset of PAPER_ONSETS
    "forward": (54, 32, 52, 54, 72),
    "backward": (50, 36, 54, 86, 82),
    "medial": (26, 12, 10, 24, 18),
    "lateral": (12, 8, 10, 32, 50),
}
DIRECTIONS: tuple[str, ...] = ("forward", "backward", "medial", "lateral")

# --- the test track (spec §8: 40 m, random height changes in the middle 20 m) -------------------------------

ROUGH_START = 10.0  # m
ROUGH_LENGTH = 20.0  # m
ROUGH_TILE = 0.5  # m per constant-height patch
TRACK_LENGTH = 70.0  # m of heightfield (from terrain.X_START); static grid shared by every height
CROSS_MARGIN = 1.0  # m beyond the rough end that the CoM must pass
PUSH_WINDOW = 0.2  # s, the paper's fixed push window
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


# --- shared helpers -----------------------------------------------------------------------------------------


def parse_numbers(text: str, option: str, lo: float = 0.0, hi: float = math.inf) -> list[float]:
    """``"0,2,4"`` → ``[0.0, 2.0, 4.0]``; anything non-numeric, non-finite or outside [lo, hi] is a UserError."""
    items = [s.strip() for s in str(text).split(",")]
    if not items or any(s == "" for s in items):
        raise UserError(f"{option}: expected a comma-separated list of numbers, got {text!r}")
    out = []
    for s in items:
        try:
            v = float(s)
        except ValueError:
            raise UserError(f"{option}: {s!r} is not a number") from None
        if not math.isfinite(v) or not lo <= v <= hi:
            raise UserError(f"{option}: {s!r} must lie in [{lo:g}, {hi:g}]")
        out.append(v)
    if len(set(out)) != len(out):
        raise UserError(f"{option}: values must be distinct, got {text!r}")
    return out


def parse_directions(text: str) -> list[str]:
    """``"forward,medial"`` → ``["forward", "medial"]`` (unknown names are a UserError)."""
    out = [s.strip().lower() for s in str(text).split(",")]
    for d in out:
        if d not in DIRECTIONS:
            raise UserError(f"--directions: unknown direction {d!r} (choose from {', '.join(DIRECTIONS)})")
    if len(set(out)) != len(out):
        raise UserError(f"--directions: directions must be distinct, got {text!r}")
    return out


def _batch_raw(raw: np.ndarray, n: int) -> jax.Array:
    r = jnp.asarray(raw, jnp.float32)
    return jnp.broadcast_to(r, (n, *r.shape))


class _Timed:
    """A jitted batched function compiled once per argument shapes; every call is timed (compile and run apart).

    The batch size is the leading dimension of the first argument that is a parameter array (``raw``).
    """

    def __init__(self, fn: Any, label: str, sim_s: float):
        self.fn = fn
        self.label = label
        self.sim_s = sim_s
        self._compiled: dict[int, Any] = {}
        self.calls: list[dict[str, float]] = []

    def __call__(self, *args: Any, verbose: bool = True) -> Any:
        n = int(next(a for a in args if isinstance(a, jax.Array) and a.ndim >= 2).shape[0])
        t0 = time.perf_counter()
        if n not in self._compiled:
            self._compiled[n] = self.fn.lower(*args).compile()
        t1 = time.perf_counter()
        out = jax.tree.map(np.asarray, self._compiled[n](*args))
        t2 = time.perf_counter()
        rec = {"worlds": n, "compile_s": t1 - t0, "run_s": t2 - t1, "sim_s": self.sim_s}
        self.calls.append(rec)
        if verbose:
            print(
                f"[{self.label}] one batched call: {n} worlds × {self.sim_s:.2f} s simulated, "
                f"compile {rec['compile_s']:.1f} s, run {rec['run_s']:.1f} s ({device_name()})",
                flush=True,
            )
        return out


_make_out = ensure_dir  # the output folder, checked writable (one-line UserError)


def _fmt(v: float | None, spec: str = ".0f") -> str:
    return "–" if v is None or not math.isfinite(v) else format(v, spec)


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
    fn = _Timed(ro.make_world_fn(), "terrain", ro.n_steps * ro.dt)
    s = fn(_batch_raw(raw, H * K), scns, verbose=verbose)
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
    out = _make_out(out)
    f_sum, f_tr, f_png, f_js = (out / n for n in ("terrain.csv", "terrain_trials.csv", "terrain.png", "terrain.json"))
    with f_sum.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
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
        )
        lo, hi = res.survival_ci95
        for i, h in enumerate(res.heights_cm):
            c, f = res.crossed[i], res.fell[i]
            paper = PAPER_TERRAIN.get(float(h))
            w.writerow(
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
    with f_tr.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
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
        )
        for i, h in enumerate(res.heights_cm):
            for k in range(res.crossed.shape[1]):
                w.writerow(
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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    fig.savefig(path, dpi=120)
    plt.close(fig)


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
            f"{int((~c & ~f).sum()):>8} {100 * c.mean():>7.0f} {_fmt(PAPER_TERRAIN.get(float(h))):>8} "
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


# --- pelvis pushes (Table 1B) ------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class BaselineCycle:
    """The gait cycle the push onsets refer to (from the unpushed baseline)."""

    t_hs: float  # s, the left heel strike that opens the cycle
    period: float  # s, to the next left heel strike
    heading: float  # rad, direction of the CoM's mean velocity over the cycle (0 = +x)


def _baseline_fn(ro: Any, settle_steps: int, max_steps: int) -> Any:
    """Jitted ``raw -> (state at the heel strike, k_hs, k_next, CoM xy at both, alive)`` for one unpushed world.

    Walks from the initial condition until the second left heel strike (a left touch-down of the rollout's
    step counter, spec §7.1) at or after step ``settle_steps``, at most ``max_steps`` steps.
    """
    chunk = max(1, int(round(0.25 / ro.dt)))
    n_chunks = int(math.ceil(max_steps / chunk))

    def run(raw: jax.Array):
        ctrl = prm.to_control(raw)
        scn = ro.scenario()
        st = ro.init(raw)
        neg = jnp.array(-1, jnp.int32)
        z2 = jnp.zeros(2, st.metrics.xy.dtype)

        def one(c, _):
            st, saved, k1, k2, x1, x2 = c
            new, _ = ro.step(st, ctrl, scn)
            m0, m1 = st.metrics, new.metrics
            leg = m1.td_leg[jnp.mod(m1.n_td - 1, N_RING)]
            left = (m1.n_td > m0.n_td) & (leg == 0) & (new.t >= settle_steps) & m1.alive
            first, second = left & (k1 < 0), left & (k1 >= 0) & (k2 < 0)
            saved = jax.tree.map(lambda a, b: jnp.where(first, a, b), new, saved)
            return (
                new,
                saved,
                jnp.where(first, new.t, k1),
                jnp.where(second, new.t, k2),
                jnp.where(first, m1.xy, x1),
                jnp.where(second, m1.xy, x2),
            ), None

        def body(cc):
            c, k = cc
            return jax.lax.scan(one, c, None, length=chunk)[0], k + 1

        def cond(cc):
            c, k = cc
            return (k < n_chunks) & (c[3] < 0) & c[0].metrics.alive

        c, _ = jax.lax.while_loop(cond, body, ((st, st, neg, neg, z2, z2), jnp.array(0, jnp.int32)))
        st, saved, k1, k2, x1, x2 = c
        return saved, k1, k2, x1, x2, st.metrics.alive, st.t

    return jax.jit(run)


def _continue_fn(ro: Any, n_steps: int) -> Any:
    """Jitted ``(state (unbatched), raw (N, ...), scn (N,)) -> Summary (N,)``: N worlds continued from one
    state for ``n_steps`` steps (in chunks, stopping once all fell), as ``Rollout.make_world_fn`` does."""

    def run(st0: Any, raw: jax.Array, scn: sc.Scenario):
        n = raw.shape[0]
        ctrls = jax.vmap(prm.to_control)(raw)
        st = jax.tree.map(lambda a: jnp.broadcast_to(a, (n, *jnp.shape(a))), st0)
        st = ro.advance(st, ctrls, scn, n_steps)
        met = st.metrics.replace(steps=jnp.minimum(st.metrics.steps, ro.n_steps))
        return jax.vmap(ro.summarize)(met, st.t)

    return jax.jit(run)


def baseline_cycle(ro: Any, raw: np.ndarray, settle: float, verbose: bool = True) -> tuple[BaselineCycle, Any]:
    """Walk the unpushed gait on flat ground to the first left heel strike at t ≥ ``settle`` and the next one.

    Returns the cycle and the world's exact state at that heel strike (the pushed worlds start from it).
    """
    dt = ro.dt
    settle_steps, max_steps = int(round(settle / dt)), int(round((settle + 4.0) / dt))
    t0 = time.perf_counter()
    out = _baseline_fn(ro, settle_steps, max_steps)(jnp.asarray(raw, jnp.float32))
    saved, k1, k2, x1, x2, alive, t_end = out
    k1, k2, alive = int(k1), int(k2), bool(alive)
    if verbose:
        print(
            f"[push] baseline: 1 world × {int(t_end) * dt:.2f} s simulated, compile + run "
            f"{time.perf_counter() - t0:.1f} s",
            flush=True,
        )
    if k2 < 0:
        why = f"it fell at {int(t_end) * dt:.2f} s" if not alive else "fewer than two left heel strikes in 4 s"
        raise UserError(
            f"push: no complete left gait cycle after {settle:g} s of unpushed walking ({why}); "
            "use a walking gait or a smaller --settle"
        )
    d = np.asarray(x2) - np.asarray(x1)
    return BaselineCycle(t_hs=k1 * dt, period=(k2 - k1) * dt, heading=float(math.atan2(d[1], d[0]))), saved


def direction_vector(direction: str, heading: float) -> np.ndarray:
    """Unit force direction (3,), world frame: forward = heading, lateral = to the left (+y at heading 0)."""
    f = np.array([math.cos(heading), math.sin(heading), 0.0])
    left = np.array([-math.sin(heading), math.cos(heading), 0.0])
    return {"forward": f, "backward": -f, "lateral": left, "medial": -left}[direction].astype(np.float32)


class PushExperiment:
    """Pushed worlds on flat ground: cells = onsets × directions, evaluated in one batched call per round.

    All worlds of a round start from the baseline's exact state at the cycle's left heel strike (see
    :func:`baseline_cycle`); world 0 of every call is an unpushed control. ``t_hs`` / ``period`` (s) override the
    cycle (then no baseline runs, the worlds start from the initial condition at t = 0 and the heading is
    ``heading``, default 0 = +x). A cell survives if it does not fall before its onset + ``post`` s.
    """

    def __init__(
        self,
        raw: np.ndarray,
        cfg: Any,
        onsets_pct: Sequence[float] = PAPER_ONSETS,
        directions: Sequence[str] = DIRECTIONS,
        post: float = 5.0,
        settle: float = 5.0,
        t_hs: float | None = None,
        period: float | None = None,
        heading: float = 0.0,
        verbose: bool = True,
    ):
        from reflexjax.rollout import Rollout

        if not post > PUSH_WINDOW:
            raise UserError(f"--post must exceed the {PUSH_WINDOW} s push window, got {post}")
        if not settle >= 0:
            raise UserError(f"--settle must be >= 0, got {settle}")
        for d in directions:
            if d not in DIRECTIONS:
                raise UserError(f"unknown push direction {d!r} (choose from {', '.join(DIRECTIONS)})")
        if not onsets_pct or any(not 0.0 <= p <= 100.0 for p in onsets_pct):
            raise UserError(f"push onsets must lie in [0, 100] % of the gait cycle, got {list(onsets_pct)}")
        self.raw = raw
        self.cfg = dataclasses.replace(cfg, terrain=tr.TerrainCfg())  # pushes on flat ground
        self.verbose = verbose
        self.onsets = [float(p) for p in onsets_pct]
        self.directions = list(directions)
        self.post = float(post)
        base = build_rollout(self.cfg, duration=settle + 4.0)
        if t_hs is None or period is None:
            self.cycle, self.state0 = baseline_cycle(base, raw, settle, verbose)
            self.k0 = int(round(self.cycle.t_hs / base.dt))
        else:
            if not (t_hs >= 0 and period > 0):
                raise UserError(f"push: t_hs must be >= 0 and period > 0, got {t_hs}, {period}")
            self.cycle = BaselineCycle(float(t_hs), float(period), float(heading))
            self.state0 = jax.jit(base.init)(jnp.asarray(raw, jnp.float32))
            self.k0 = 0
        c = self.cycle
        self.cells = [(p, d) for p in self.onsets for d in self.directions]
        dt = base.dt
        # onsets on whole control steps; the window covers exactly n_win steps (half-step margins against the
        # float32 rounding of t = step × dt), so impulse = F × n_win × dt exactly
        self.k_on = np.array([int(round((c.t_hs + p / 100.0 * c.period) / dt)) for p, _ in self.cells])
        self.t_on = self.k_on * dt
        self.n_win = max(1, int(round(PUSH_WINDOW / dt)))
        self.window = self.n_win * dt
        self.unit = np.stack([direction_vector(d, c.heading) for _, d in self.cells])
        self.t_end = self.t_on + self.post
        self.ro = Rollout(
            base.body,
            dataclasses.replace(base.cfg, duration=float(self.t_end.max()) + base.dt),
            self.cfg.initial,
            terrain=self.cfg.terrain,
        )
        self.base = self.ro.scenario()
        self.fn = _Timed(
            _continue_fn(self.ro, self.ro.n_steps - self.k0), "push", (self.ro.n_steps - self.k0) * self.ro.dt
        )
        self.control_falls: list[float | None] = []  # per call: when the unpushed control world fell (None: never)

    def scenarios(self, impulses: np.ndarray) -> sc.Scenario:
        """Batched scenarios (1 + C,): the unpushed control, then cell c pushed with ``impulses[c]`` N·s over
        [onset, onset + 0.2 s)."""
        f = np.asarray(impulses, float)[:, None] / self.window * self.unit
        dt = self.ro.dt
        return sc.stack(
            [self.base]
            + [
                self.base.replace(
                    push_force=jnp.asarray(f[i], jnp.float32),
                    push_t0=jnp.asarray((self.k_on[i] - 0.5) * dt, jnp.float32),
                    push_t1=jnp.asarray((self.k_on[i] + self.n_win - 0.5) * dt, jnp.float32),
                )
                for i in range(len(self.cells))
            ]
        )

    def survived(self, impulses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One batched call: (survived (C,) bool, fall time (C,) s or NaN) for the cells' impulses (N·s)."""
        imp = np.broadcast_to(np.asarray(impulses, float), (len(self.cells),))
        n = 1 + len(self.cells)
        s = self.fn(self.state0, _batch_raw(self.raw, n), self.scenarios(imp), verbose=self.verbose)
        fell = s.fell.astype(bool)
        ctrl_fall = float(s.fall_time[0]) if fell[0] and s.fall_time[0] < self.t_end.max() - 1e-4 else None
        self.control_falls.append(ctrl_fall)
        if ctrl_fall is not None and self.verbose:
            print(f"[push] WARNING: the unpushed control world fell at {ctrl_fall:.2f} s", flush=True)
        fell, ft = fell[1:], s.fall_time[1:].astype(float)
        ok = ~fell | (ft >= self.t_end - 1e-4)
        return ok, np.where(fell, ft, np.nan)


@dataclasses.dataclass
class PushResult:
    """Bisection outcome per cell (onset, direction)."""

    cells: list[tuple[float, str]]
    t_on: np.ndarray  # (C,) s
    cycle: BaselineCycle
    survived_ns: np.ndarray  # (C,) largest impulse survived among those tried (0 if none)
    failed_ns: np.ndarray  # (C,) smallest impulse that made it fall (max_impulse if none: censored)
    censored: np.ndarray  # (C,) bool: never fell up to max_impulse
    iters: int
    max_impulse: float
    post: float
    window: float  # s, the push window (0.2 s rounded to whole control steps)
    calls: list[dict[str, float]]
    control_falls: list[float | None]


def bisect_pushes(exp: PushExperiment, iters: int = 8, max_impulse: float = 150.0) -> PushResult:
    """Batched bisection on [0, max_impulse] N·s: ``iters`` rounds, each one call over every cell."""
    if iters < 1:
        raise UserError(f"--iters must be at least 1, got {iters}")
    if not max_impulse > 0 or not math.isfinite(max_impulse):
        raise UserError(f"--max-impulse must be positive, got {max_impulse}")
    C = len(exp.cells)
    lo, hi = np.zeros(C), np.full(C, float(max_impulse))
    failed_any = np.zeros(C, bool)
    for r in range(iters):
        mid = 0.5 * (lo + hi)
        ok, _ = exp.survived(mid)
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
        failed_any |= ~ok
        if exp.verbose:
            print(f"[push] round {r + 1}/{iters}: {int(ok.sum())}/{C} cells survived", flush=True)
    return PushResult(
        cells=exp.cells,
        t_on=exp.t_on,
        cycle=exp.cycle,
        survived_ns=lo,
        failed_ns=hi,
        censored=~failed_any,
        iters=iters,
        max_impulse=float(max_impulse),
        post=exp.post,
        window=exp.window,
        calls=exp.fn.calls,
        control_falls=list(exp.control_falls),
    )


def _paper_push(pct: float, d: str) -> float | None:
    return float(PAPER_PUSH[d][PAPER_ONSETS.index(pct)]) if pct in PAPER_ONSETS else None


def write_push(res: PushResult, out: str | Path, meta: dict[str, Any] | None = None) -> list[Path]:
    """``push.csv`` (per cell), ``push.png`` and ``push.json`` (cycle, wall times) into ``out``."""
    out = _make_out(out)
    f_csv, f_png, f_js = out / "push.csv", out / "push.png", out / "push.json"
    with f_csv.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            ["onset_pct", "direction", "onset_s", "impulse_Ns", "force_N", "fall_impulse_Ns", "censored", "paper_Ns"]
        )
        for i, (p, d) in enumerate(res.cells):
            paper = _paper_push(p, d)
            w.writerow(
                [
                    f"{p:g}",
                    d,
                    f"{res.t_on[i]:.4f}",
                    f"{res.survived_ns[i]:.3f}",
                    f"{res.survived_ns[i] / res.window:.2f}",
                    f"{res.failed_ns[i]:.3f}",
                    int(res.censored[i]),
                    "" if paper is None else f"{paper:g}",
                ]
            )
    _push_png(res, f_png)
    info = {
        "cycle": dataclasses.asdict(res.cycle),
        "window_s": res.window,
        "post_s": res.post,
        "iters": res.iters,
        "max_impulse_Ns": res.max_impulse,
        "control_falls_s": res.control_falls,
        "calls": res.calls,
        "device": device_name(),
        **(meta or {}),
    }
    f_js.write_text(json.dumps(info, indent=2))
    return [f_csv, f_png, f_js]


def _push_png(res: PushResult, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    dirs = list(dict.fromkeys(d for _, d in res.cells))
    for j, d in enumerate(dirs):
        idx = [i for i, (_, dd) in enumerate(res.cells) if dd == d]
        ons = [res.cells[i][0] for i in idx]
        ax.plot(ons, res.survived_ns[idx], "o-", color=f"C{j}", label=f"{d} (ours)")
        ax.plot(PAPER_ONSETS, PAPER_PUSH[d], "s--", color=f"C{j}", alpha=0.5, label=f"{d} (paper)")
    ax.set_xlabel("push onset (% gait cycle from left heel strike)")
    ax.set_ylabel("largest impulse survived (N·s)")
    ax.set_title(f"pelvis push, {PUSH_WINDOW * 1e3:.0f} ms window, survived = no fall within {res.post:g} s of onset")
    ax.title.set_fontsize(9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def push_table(res: PushResult) -> str:
    """The printed table: ours / paper (N·s) per direction and onset (``≥`` = never fell up to the maximum)."""
    onsets = list(dict.fromkeys(p for p, _ in res.cells))
    dirs = list(dict.fromkeys(d for _, d in res.cells))
    c = res.cycle
    lines = [
        f"pelvis push (N·s, ours / paper), cycle from left heel strike at {c.t_hs:.3f} s, period "
        f"{c.period:.3f} s, heading {math.degrees(c.heading):.1f}°, resolution "
        f"{res.max_impulse / 2**res.iters:.2g} N·s",
        f"{'onset %':>10}" + "".join(f"{p:>14g}" for p in onsets),
    ]
    for d in dirs:
        row = f"{d:>10}"
        for p in onsets:
            i = res.cells.index((p, d))
            ours = ("≥" if res.censored[i] else "") + f"{res.survived_ns[i]:.0f}"
            row += f"{ours + ' / ' + _fmt(_paper_push(p, d)):>14}"
        lines.append(row)
    falls = [f for f in res.control_falls if f is not None]
    if falls:
        lines.append(
            f"WARNING: the unpushed control world fell (at {min(falls):.2f} s) in {len(falls)} of "
            f"{len(res.control_falls)} calls: the gait is not steady enough for these numbers"
        )
    return "\n".join(lines)


def push_command(a: argparse.Namespace) -> int:
    """``reflexjax robustness push PARAMS ...``"""
    onsets = parse_numbers(a.onsets, "--onsets", 0.0, 100.0)
    dirs = parse_directions(a.directions)
    if a.iters < 1:
        raise UserError(f"--iters must be at least 1, got {a.iters}")
    if not a.max_impulse > 0 or not math.isfinite(a.max_impulse):
        raise UserError(f"--max-impulse must be positive, got {a.max_impulse}")
    raw, cfg, _ = load_run(a.params, a.config)
    t0 = time.perf_counter()
    exp = PushExperiment(raw, cfg, onsets, dirs, post=a.post, settle=a.settle)
    res = bisect_pushes(exp, a.iters, a.max_impulse)
    files = write_push(res, a.out, {"params": a.params, "config": cfg.source, "wall_s": time.perf_counter() - t0})
    print(push_table(res))
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


# --- command line ------------------------------------------------------------------------------------------


def register(sub: Any) -> None:
    """Add ``robustness {terrain, push}`` to an argparse subparsers object (``func``/``fn``: args -> int)."""
    q = sub.add_parser("robustness", help="rough-terrain and push robustness of a gait (paper Table 1)")
    rs = q.add_subparsers(dest="robustness_cmd", required=True)
    t = rs.add_parser("terrain", help="share of random rough terrains crossed per max step height (Table 1A)")
    t.add_argument("params", help="parameter file (JSON)")
    t.add_argument("--config", help="TOML config (default: the parameter file's meta.config, else the default)")
    t.add_argument("--trials", type=int, default=20, help="random terrains per height (default 20)")
    t.add_argument("--heights", default="0,2,4,6,8,10", help="max step heights ±h in cm (default 0,2,4,6,8,10)")
    t.add_argument("--out", default="out/robustness_terrain")
    t.add_argument("--duration", type=float, help="simulated s per trial (default 40 m / v_tgt)")
    t.add_argument("--seed", type=int, default=0, help="terrain seed of trial 0 (trial k uses seed + k)")
    t.add_argument(
        "--contact",
        choices=tr.CONTACTS,
        help="tile contact: box (risers are walls) or point (ground "
        "height under each foot sphere, the paper's contact); default the config's [terrain] contact",
    )
    t.set_defaults(func=terrain_command, fn=terrain_command)
    p = rs.add_parser("push", help="largest pelvis impulse survived per onset and direction (Table 1B)")
    p.add_argument("params", help="parameter file (JSON)")
    p.add_argument("--config", help="TOML config (default: the parameter file's meta.config, else the default)")
    p.add_argument("--onsets", default="0,10,20,30,40", help="push onsets, %% of the gait cycle (default 0,...,40)")
    p.add_argument("--directions", default=",".join(DIRECTIONS), help="forward, backward, medial, lateral")
    p.add_argument("--iters", type=int, default=8, help="bisection rounds (default 8)")
    p.add_argument("--max-impulse", type=float, default=150.0, help="upper end of the bisection, N·s (default 150)")
    p.add_argument("--post", type=float, default=5.0, help="survived = no fall within this many s of onset")
    p.add_argument(
        "--settle",
        type=float,
        default=5.0,
        help="the cycle starts at the first left heel strike after this many s of unpushed walking (default 5)",
    )
    p.add_argument("--out", default="out/robustness_push")
    p.set_defaults(func=push_command, fn=push_command)


def main(argv: list[str] | None = None) -> int:
    """``python -m reflexjax.robustness {terrain,push} ...`` (the same as ``reflexjax robustness ...``)."""
    import reflexjax  # noqa: F401  (silences MJX's import message)

    parser = argparse.ArgumentParser(prog="reflexjax")
    register(parser.add_subparsers(dest="cmd", required=True))
    a = parser.parse_args(["robustness", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(a.func(a) or 0)
    except UserError as e:
        print(f"reflexjax: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
