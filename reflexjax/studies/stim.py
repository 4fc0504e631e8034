"""Epidural stimulation test of a gait (spec §8 Fig. 8, §9.22): ``reflexjax stim PARAMS``.

Splits one gait cycle of steady walking into phases; from the baseline's exact state at the start of each phase,
**one** batched call runs a pulsed and an unpulsed world per phase (a 20 ms square pulse added to every afferent
pathway) and reports each muscle's peak-to-peak activation change of the pulsed world against its control.
Method and the numbers on the CPU-route and MuJoCo-contact gaits: ``docs/experiments.md``.
"""

from __future__ import annotations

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

from reflexjax import muscle as mus
from reflexjax import scenario as scn_mod
from reflexjax import spinal as sp
from reflexjax.errors import UserError
from reflexjax.evaluate import cached_rollout, load_run
from reflexjax.gait import find_cycle
from reflexjax.studies.batch import check_duration, check_number, json_number
from reflexjax.studies.output import output_dir, pyplot, save_figure
from reflexjax.studies.recording import branch_fn, record_from_fn, run_worlds

MUSCLES = mus.NAMES

# --- paper (spec §8, Fig. 8) --------------------------------------------------------------------------------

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

#: Typical range of each afferent signal entering the spinal cord during walking: the 5–95 % span in the CPU-route
#: gait's walking after 2 s (``experiments/results/walk_1p2_cpu/``), median over muscles and legs, rounded
#: (docs/experiments.md; ``stim`` writes the spans of the gait it runs beside them to ranges.csv). l̃ (l_opt),
#: ṽ (l_opt/s), F̃ (F_max), load F̂ (m_HAT g), trunk pitch θ and tilt θ_f (rad) and their rates (rad/s); one value
#: for all 22 muscles and both legs.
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
    amplitude = check_number("--amplitude", amplitude, 0.0, 10.0)
    if isinstance(phases, bool) or not isinstance(phases, int | np.integer) or not 1 <= phases <= 64:
        raise UserError(f"--phases must be an integer in [1, 64], got {phases}")
    phases = int(phases)
    pulse = check_number("--pulse", pulse, 0.0, 1.0, lo_open=True)
    window = check_number("--window", window, 0.0, 2.0, lo_open=True)
    duration = check_duration(duration, 12.0)
    rng = dict(TYPICAL_RANGE if ranges is None else ranges)
    ro = cached_rollout(cfg, duration)
    dt = ro.dt
    base_scn = ro.scenario()
    wall: dict[str, float] = {}
    observed = None
    if cycle is not None:
        t_hs, period = (
            check_number("cycle start", cycle[0], 0.0, 3600.0),
            check_number("cycle period", cycle[1], 0.0, 10.0, True),
        )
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
    o = output_dir(out)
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
    plt = pyplot()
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
    save_figure(fig, png)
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
        "left_toe_off_pct": json_number(_stance_pct(res)),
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
        check_duration(duration, 12.0),
        cycle=None if cycle is None else (float(cycle[0]), float(cycle[1])),
    )
    files = write_stim(
        out, res, {"params": str(params), "config": cfg.source, "command_wall_s": time.perf_counter() - t0}
    )
    print(stim_table(res))
    print("\nwrote " + ", ".join(str(f) for f in files))
    return 0
