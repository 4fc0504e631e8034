"""Pelvis-push robustness of a gait (spec §8, paper Table 1B): ``reflexjax robustness push``.

The largest pelvis impulse survived (force constant over a 200 ms window, impulse = F × 0.2 s) per push onset
(% of the gait cycle from a left heel strike of steady walking) and direction, by batched bisection: each
round evaluates every cell (onsets × directions) in **one** call. Writes CSV + PNG and prints ours beside the
paper's (docs/robustness.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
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
from reflexjax.rollout import N_RING, Watch
from reflexjax.studies.batch import Timed, batch_raw, parse_numbers
from reflexjax.studies.output import output_dir, paper_value, pyplot, save_figure, write_csv

# --- the paper's numbers (spec §8, Table 1B) ------------------------------------------------------------

PAPER_ONSETS: tuple[float, ...] = (0.0, 10.0, 20.0, 30.0, 40.0)  # % of the gait cycle
PAPER_PUSH: dict[str, tuple[float, ...]] = {  # N·s, per onset of PAPER_ONSETS
    "forward": (54, 32, 52, 54, 72),
    "backward": (50, 36, 54, 86, 82),
    "medial": (26, 12, 10, 24, 18),
    "lateral": (12, 8, 10, 32, 50),
}
DIRECTIONS: tuple[str, ...] = ("forward", "backward", "medial", "lateral")
PUSH_WINDOW = 0.2  # s, the paper's fixed push window


def parse_directions(text: str) -> list[str]:
    """``"forward,medial"`` → ``["forward", "medial"]`` (unknown names are a UserError)."""
    out = [s.strip().lower() for s in str(text).split(",")]
    for d in out:
        if d not in DIRECTIONS:
            raise UserError(f"--directions: unknown direction {d!r} (choose from {', '.join(DIRECTIONS)})")
    if len(set(out)) != len(out):
        raise UserError(f"--directions: directions must be distinct, got {text!r}")
    return out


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
    step counter, spec §7.1) at or after step ``settle_steps``, at most ``max_steps`` steps (whole chunks
    of 0.25 s).
    """
    chunk = max(1, int(round(0.25 / ro.dt)))
    n_chunks = int(math.ceil(max_steps / chunk))

    def seen(c, old, new):
        saved, k1, k2, x1, x2 = c
        m0, m1 = old.metrics, new.metrics
        leg = m1.td_leg[jnp.mod(m1.n_td - 1, N_RING)]
        left = (m1.n_td > m0.n_td) & (leg == 0) & (new.t >= settle_steps) & m1.alive
        first, second = left & (k1 < 0), left & (k1 >= 0) & (k2 < 0)
        saved = jax.tree.map(lambda a, b: jnp.where(first, a, b), new, saved)
        return (
            saved,
            jnp.where(first, new.t, k1),
            jnp.where(second, new.t, k2),
            jnp.where(first, m1.xy, x1),
            jnp.where(second, m1.xy, x2),
        )

    def run(raw: jax.Array):
        st = ro.init(raw)
        neg = jnp.array(-1, jnp.int32)
        z2 = jnp.zeros(2, st.metrics.xy.dtype)
        watch = Watch((st, neg, neg, z2, z2), seen, done=lambda c: c[2] >= 0)
        out = ro.run(st, prm.to_control(raw), ro.scenario(), n_chunks * chunk, chunk=chunk, watch=watch)
        saved, k1, k2, x1, x2 = out.watch
        return saved, k1, k2, x1, x2, out.state.metrics.alive, out.state.t

    return jax.jit(run)


def _continue_fn(ro: Any, n_steps: int) -> Any:
    """Jitted ``(state (unbatched), raw (N, ...), scn (N,)) -> Summary (N,)``: N worlds continued from one
    state for ``n_steps`` steps (in chunks, stopping once all fell), as ``Rollout.make_world_fn`` does."""

    def run(st0: Any, raw: jax.Array, scn: sc.Scenario):
        n = raw.shape[0]
        ctrls = jax.vmap(prm.to_control)(raw)
        st = jax.tree.map(lambda a: jnp.broadcast_to(a, (n, *jnp.shape(a))), st0)
        st = ro.run(st, ctrls, scn, n_steps, chunk=ro.chunk_steps).state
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
        self.fn = Timed(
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
        s = self.fn(self.state0, batch_raw(self.raw, n), self.scenarios(imp), verbose=self.verbose)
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
    out = output_dir(out)
    f_csv, f_png, f_js = out / "push.csv", out / "push.png", out / "push.json"
    rows: list[list[Any]] = []
    header = ["onset_pct", "direction", "onset_s", "impulse_Ns", "force_N", "fall_impulse_Ns", "censored", "paper_Ns"]
    for i, (p, d) in enumerate(res.cells):
        paper = _paper_push(p, d)
        rows.append(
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
    write_csv(f_csv, header, rows)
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
    plt = pyplot()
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
    save_figure(fig, path, dpi=120)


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
            row += f"{ours + ' / ' + paper_value(_paper_push(p, d)):>14}"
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
