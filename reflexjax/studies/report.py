"""Gait-cycle report (spec §8, the paper's Figs 4–5) and the ``reflexjax demo`` main job.

One traced rollout (``Rollout.make_trace_fn``, one row per ~5 ms) is cut into gait cycles at the heel
strikes of one leg (left by default), every signal is resampled onto 0–100 % of the cycle (101 points)
and averaged over the complete cycles after the start-up transient (first 2 s). The report writes
``kinematics.png``, ``torques.png``, ``grf.png``, ``activations.png``, ``summary.md`` and ``cycle.csv``. The
human reference (grey mean ± SD bands, Pearson R) is published normative data loaded at run time
(:mod:`reflexjax.studies.reference`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from reflexjax import muscle as mus
from reflexjax.errors import UserError
from reflexjax.evaluate import TraceRun, device_name, evaluate_raw, evaluation_summary, load_run, run_trace
from reflexjax.gait import MIN_SWING, Cycle, gait_cycles, heel_strikes
from reflexjax.progress import Status
from reflexjax.studies import reference as hr
from reflexjax.studies.output import output_dir, pyplot, save_figure

if TYPE_CHECKING:
    from reflexjax.config import EvalCfg

N_POINTS = 101  # 0, 1, …, 100 % of the cycle
PCT = np.linspace(0.0, 100.0, N_POINTS)
T_FROM = 2.0  # s of start-up transient left out of the averages
MUSCLES = mus.NAMES  # spec §2 order (muscle.NAMES)
LEG_NAMES = ("left", "right")

# --- the plotted signals: key, panel title, unit ------------------------------------------------------------
KINEMATICS = (
    ("trunk_pitch_deg", "trunk pitch (forward lean +)", "deg"),
    ("trunk_roll_deg", "trunk roll (lean right +)", "deg"),
    ("trunk_yaw_deg", "trunk yaw (left +, cycle mean removed)", "deg"),
    ("hip_abduction_deg", "hip abduction (φ_r)", "deg"),
    ("hip_flexion_deg", "hip flexion (180° − φ_h)", "deg"),
    ("knee_flexion_deg", "knee flexion (180° − φ_k)", "deg"),
    ("ankle_dorsiflexion_deg", "ankle dorsiflexion (90° − φ_a)", "deg"),
)
TORQUES = (
    ("hip_abd_moment_Nm_kg", "hip abduction torque", "N m/kg"),
    ("hip_moment_Nm_kg", "hip extension torque", "N m/kg"),
    ("knee_moment_Nm_kg", "knee extension torque", "N m/kg"),
    ("ankle_moment_Nm_kg", "ankle plantarflexion torque", "N m/kg"),
)
GRF = (
    ("grf_fore_aft_bw", "fore-aft GRF (forward +)", "body weights"),
    ("grf_medial_bw", "medio-lateral GRF (medial +)", "body weights"),
    ("grf_vertical_bw", "vertical GRF", "body weights"),
)
MECHANICS = KINEMATICS + TORQUES + GRF
# Signs of the report (and of the reference, after reflexjax.studies.reference.CURVES): flexion / dorsiflexion /
# abduction positive for angles; extensor / plantarflexor / abductor moments positive (the model's torque
# convention); fore-aft GRF positive forward (propulsive), vertical upward.
DEMEAN = ("trunk_yaw_deg",)  # heading drifts over a run: compare its within-cycle oscillation only


def _membership() -> dict[str, tuple[int, ...]]:
    from reflexjax.spinal import MEMBERSHIP

    return MEMBERSHIP


# --- gait cycles --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class CycleAverage:
    """Signals on 0–100 % of the gait cycle: mean and SD over the cycles used."""

    pct: np.ndarray  # (101,)
    mean: dict[str, np.ndarray]
    sd: dict[str, np.ndarray]
    used: list[Cycle]  # the cycles averaged (one pseudo-cycle = the whole record when ``partial``)
    n_complete: int  # complete cycles in the whole record
    partial: bool  # True when no complete cycle existed
    note: str  # how the cycles were chosen (printed in summary.md)

    @property
    def n_used(self) -> int:
        return len(self.used)

    @property
    def stance_pct(self) -> float:
        """Share of the cycle with the foot on the ground (%), from the mean contact curve."""
        c = self.mean.get("contact")
        return float("nan") if c is None else float(100.0 * np.mean(c[:-1]))

    @property
    def toe_off_pct(self) -> float:
        """First point of the cycle where the mean contact drops below one half (%)."""
        c = self.mean.get("contact")
        if c is None:
            return float("nan")
        below = np.nonzero(c < 0.5)[0]
        return float(self.pct[below[0]]) if below.size else float("nan")


def normalise_cycle(
    t: np.ndarray,
    signals: Mapping[str, np.ndarray],
    cycles: Sequence[Cycle],
    t_from: float = T_FROM,
    last: int | None = None,
    demean: Sequence[str] = DEMEAN,
) -> CycleAverage:
    """Resample every signal (rows at times ``t``) onto 0–100 % of each cycle and average.

    Uses the last ``last`` (default: all) complete cycles that start at or after ``t_from``. With no such
    cycle, all complete cycles are used; with none at all, the whole record is stretched onto 0–100 % as
    one pseudo-cycle (``partial``). ``note`` says which case applied. Keys in ``demean`` have each
    cycle's mean removed before averaging.
    """
    t = np.asarray(t, float)
    cycles = list(cycles)
    late = [c for c in cycles if c.t0 >= t_from - 1e-9]
    partial = False
    if late:
        used = late if last is None else late[-last:]
        note = f"mean of the last {len(used)} of {len(late)} complete cycles after {t_from:g} s"
    elif cycles:
        used = cycles if last is None else cycles[-last:]
        note = (
            f"fewer than one complete cycle after {t_from:g} s: mean of {len(used)} complete cycle(s) "
            f"from {used[0].t0:.2f} s (start-up transient included)"
        )
    else:
        partial = True
        if len(t) < 2:
            raise UserError("report: the trace has fewer than two rows; simulate longer")
        used = [Cycle(0, len(t) - 1, float(t[0]), float(t[-1]))]
        note = (
            f"no complete gait cycle in the {t[-1] - t[0]:.2f} s record: the whole record is stretched "
            "onto 0–100 % (not a gait cycle)"
        )
    mean: dict[str, np.ndarray] = {}
    sd: dict[str, np.ndarray] = {}
    for key, x in signals.items():
        x = np.asarray(x, float)
        rows = []
        for c in used:
            seg_t, seg = t[c.i0 : c.i1 + 1], x[c.i0 : c.i1 + 1]
            y = np.interp(c.t0 + PCT / 100.0 * (c.t1 - c.t0), seg_t, seg)
            rows.append(y - np.mean(y) if key in demean else y)
        arr = np.stack(rows)
        mean[key] = arr.mean(axis=0)
        sd[key] = arr.std(axis=0)
    return CycleAverage(pct=PCT.copy(), mean=mean, sd=sd, used=used, n_complete=len(cycles), partial=partial, note=note)


def cycle_signals(trace: Any, mass: float, leg: int = 0) -> dict[str, np.ndarray]:
    """Per-row signals of one leg in report units (deg, N m/kg, body weights) plus the activation data."""
    from reflexjax.body import G

    deg = 180.0 / math.pi
    phi = np.asarray(trace.phi, float)[:, leg]
    tau = np.asarray(trace.torque, float)[:, leg] / mass
    trunk = np.asarray(trace.trunk, float)
    yaw = np.unwrap(trunk[:, 2])
    grf = np.asarray(trace.grf, float)[:, leg] / (mass * G)
    fore = grf[:, 0] * np.cos(yaw) + grf[:, 1] * np.sin(yaw)
    left = -grf[:, 0] * np.sin(yaw) + grf[:, 1] * np.cos(yaw)
    s: dict[str, np.ndarray] = {
        "trunk_pitch_deg": trunk[:, 0] * deg,
        "trunk_roll_deg": trunk[:, 1] * deg,
        "trunk_yaw_deg": yaw * deg,
        "hip_abduction_deg": phi[:, 0] * deg,
        "hip_flexion_deg": 180.0 - phi[:, 1] * deg,
        "knee_flexion_deg": 180.0 - phi[:, 2] * deg,
        "ankle_dorsiflexion_deg": 90.0 - phi[:, 3] * deg,
        "hip_abd_moment_Nm_kg": tau[:, 0],
        "hip_moment_Nm_kg": tau[:, 1],
        "knee_moment_Nm_kg": tau[:, 2],
        "ankle_moment_Nm_kg": tau[:, 3],
        "grf_fore_aft_bw": fore,
        "grf_medial_bw": -left if leg == 0 else left,  # the medial side of the left leg is the body's right
        "grf_vertical_bw": grf[:, 2],
        "contact": np.asarray(trace.contact, float)[:, leg],
    }
    A = np.asarray(trace.A, float)[:, leg]
    stim = np.asarray(trace.stim, float)[:, leg]
    pre = np.asarray(trace.prestim, float)[:, leg]
    contrib = np.asarray(trace.contrib, float)[:, leg]
    members = _membership()
    for j, m in enumerate(MUSCLES):
        s[f"A_{m}"] = A[:, j]
        s[f"stim_{m}"] = stim[:, j]
        s[f"prestim_{m}"] = pre[:, j]
        for k in members[m]:
            s[f"contrib_{m}_M{k}"] = contrib[:, j, k - 1]
    return s


def pearson(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of two equally long curves (nan if either is constant or not finite)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))) or np.std(a) < 1e-12 or np.std(b) < 1e-12:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def reference_r(avg: CycleAverage, ref: hr.Reference | None) -> dict[str, float]:
    """Pearson R of each model mean curve against the reference's mean, on the reference's own % grid."""
    if ref is None:
        return {}
    pairs = ((k, m) for k, m in ref.mean.items() if k in avg.mean)
    return {k: pearson(np.interp(ref.pct, avg.pct, avg.mean[k]), m) for k, m in pairs}


def leg_length(body: Any) -> float:
    """The model's leg length (m): hip joint to sole with the leg straight (thigh + shank + foot sphere)."""
    import mujoco

    m = body.mj_model
    z = sum(float(m.body_pos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)][2]) for n in ("shank_L", "foot_L"))
    g = int(np.asarray(body.contact_geoms)[0, 0])
    return -z - float(m.geom_pos[g][2]) + float(m.geom_size[g][0])


def select_reference(refs: hr.ReferenceSet | hr.Reference | None, speed_mps: float, body: Any) -> hr.Reference | None:
    """The reference speed class for the model's mean speed (Schwartz's dimensionless speed v/sqrt(g l_leg))."""
    if refs is None or isinstance(refs, hr.Reference):
        return refs
    ok = speed_mps is not None and math.isfinite(speed_mps) and speed_mps > 0
    return refs.select(hr.dimensionless_speed(speed_mps, leg_length(body)) if ok else None)


# --- tracing ------------------------------------------------------------------------------------------------


def transition_steps(
    trace: Any, switch_time: float, n_sets: int, min_swing: float = MIN_SWING
) -> list[dict[str, float]]:
    """Step-by-step record of a [schedule] run (docs/unsteady.md): one row per step between heel strikes of
    either foot, with the parameter set in use, the step's mean CoM speed and the path direction (deg,
    left > 0) of the CoM over the stride (two steps) ending with this step — per step, the lateral sway and
    the trunk yaw (±15°) alternate from foot to foot.

    The set index counts the heel strikes at or after ``switch_time`` (set 0 before), as the rollout does;
    heel strikes are read from the trace (one row per ~5 ms), so a strike can be placed a row late.
    """
    t = np.asarray(trace.t, float)
    contact = np.asarray(trace.contact)
    hs = sorted({int(i) for leg in range(contact.shape[1]) for i in heel_strikes(t, contact[:, leg], min_swing)})
    com = np.asarray(trace.com)[:, :2]
    rows, k = [], 0
    for i, (a, b) in enumerate(zip(hs[:-1], hs[1:], strict=True)):
        if t[a] >= switch_time - 1e-9:
            k = min(k + 1, n_sets - 1)
        dt = t[b] - t[a]
        d = com[b] - com[hs[i - 1] if i > 0 else a]
        rows.append(
            {
                "t_start_s": float(t[a]),
                "duration_s": float(dt),
                "set": k,
                "speed_mps": float(np.linalg.norm(com[b] - com[a]) / max(dt, 1e-9)),
                "direction_deg": float(np.degrees(np.arctan2(d[1], d[0]))),
            }
        )
    return rows


# --- figures ------------------------------------------------------------------------------------------------


def _panel(
    ax, avg: CycleAverage, key: str, title: str, unit: str, r: Mapping[str, float], ref: hr.Reference | None
) -> None:
    m, s = avg.mean[key], avg.sd[key]
    toe = avg.toe_off_pct
    if math.isfinite(toe) and not avg.partial:
        ax.axvspan(0, toe, color="0.93", lw=0)
    if ref is not None and key in ref.mean:
        rm, rs = ref.mean[key], ref.sd[key]
        ax.fill_between(ref.pct, rm - rs, rm + rs, color="0.55", alpha=0.35, lw=0, label="human mean ± SD")
        ax.plot(ref.pct, rm, color="0.4", lw=1.6, label=f"human ({ref.label})")
    if avg.n_used > 1:
        ax.fill_between(avg.pct, m - s, m + s, color="C0", alpha=0.25, lw=0)
    ax.plot(avg.pct, m, color="C0", lw=1.6, label="model")
    ax.axhline(0, color="0.7", lw=0.6)
    ttl = title if key not in r else f"{title}\nR = {r[key]:.2f}"
    ax.set_title(ttl, fontsize=9)
    ax.set_ylabel(unit, fontsize=8)
    ax.set_xlim(0, 100)
    ax.tick_params(labelsize=7)


def _caption(
    avg: CycleAverage, leg: int, ref: hr.Reference | None = None, reference: bool = True, keys: Sequence[str] = ()
) -> str:
    if avg.partial:
        parts = [f"{LEG_NAMES[leg]} leg: NO complete gait cycle, whole record stretched onto 0–100 %"]
    else:
        parts = [
            f"{LEG_NAMES[leg]} leg, mean{' ± SD' if reference else ''} of {avg.n_used} cycle(s)",
            f"shaded: stance (0–{avg.toe_off_pct:.0f} %)",
        ]
    if reference:
        if ref is None:
            parts.append("no human reference")
        elif not any(k in ref.mean for k in keys):
            parts.append(f"no human reference for these signals in {ref.dataset}")
        else:
            parts.append(f"grey: human {ref.label} (mean ± SD)")
    return "; ".join(parts)


def _mech_figure(
    path: Path,
    avg: CycleAverage,
    panels: Sequence[tuple[str, str, str]],
    ncols: int,
    r: Mapping[str, float],
    leg: int,
    title: str,
    ref: hr.Reference | None = None,
) -> None:
    plt = pyplot()
    nrows = math.ceil(len(panels) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.2 * ncols, 2.6 * nrows + 0.6), squeeze=False)
    flat = axes.ravel()
    for ax, (key, ttl, unit) in zip(flat, panels, strict=False):
        _panel(ax, avg, key, ttl, unit, r, ref)
    for ax in flat[len(panels) :]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("gait cycle (%)", fontsize=8)
    handles, labels = flat[0].get_legend_handles_labels()
    for ax in flat[: len(panels)]:
        h, lab = ax.get_legend_handles_labels()
        if len(h) > len(handles):
            handles, labels = h, lab
    fig.suptitle(f"{title}\n{_caption(avg, leg, ref, keys=[k for k, _, _ in panels])}", fontsize=9)
    spare = flat[len(panels) :]
    if len(spare):  # an unused panel holds the legend
        spare[0].legend(handles, labels, loc="center", fontsize=9, frameon=False)
        fig.tight_layout()
    else:
        fig.legend(handles, labels, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
        fig.tight_layout(rect=(0, 0.07, 1, 1))
    save_figure(fig, path)


def _transition_figure(path: Path, trace: Any, steps: Sequence[Mapping[str, float]], switch_time: float) -> None:
    """CoM speed (per step) and trunk heading against time, the steps of each parameter set shaded."""
    plt = pyplot()
    t = np.asarray(trace.t, float)
    yaw = np.degrees(np.unwrap(np.asarray(trace.trunk)[:, 2]))
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    n_sets = max((int(r["set"]) for r in steps), default=0) + 1
    colors = plt.get_cmap("viridis")(np.linspace(0.0, 0.9, max(n_sets, 2)))
    for r in steps:
        for ax in (a1, a2):
            ax.axvspan(r["t_start_s"], r["t_start_s"] + r["duration_s"], color=colors[int(r["set"])], alpha=0.15, lw=0)
    ts = [r["t_start_s"] + 0.5 * r["duration_s"] for r in steps]
    a1.plot(ts, [r["speed_mps"] for r in steps], "o-", color="k", ms=3)
    a1.set_ylabel("step speed (m/s)")
    a2.plot(t, yaw - yaw[0], color="0.6", lw=1, label="trunk yaw")
    a2.plot(ts, [r["direction_deg"] for r in steps], "o-", color="k", ms=3, label="path direction (stride)")
    a2.set_ylabel("deg (left > 0)")
    a2.legend(fontsize=8, loc="upper left")
    a2.set_xlabel("time (s)")
    for ax in (a1, a2):
        ax.axvline(switch_time, color="r", ls="--", lw=1)
        ax.grid(alpha=0.3)
    a1.set_title(
        f"parameter schedule: set 0 until {switch_time:g} s (red), then one set per step "
        "(shading: set index, dark = early)",
        fontsize=9,
    )
    fig.tight_layout()
    save_figure(fig, path)


def _activation_figure(path: Path, avg: CycleAverage, leg: int, ref: hr.Reference | None = None) -> None:
    plt = pyplot()
    members = _membership()
    colors = plt.get_cmap("tab10")
    fig, axes = plt.subplots(3, 4, figsize=(13, 8.2), squeeze=False)
    flat = axes.ravel()
    toe = avg.toe_off_pct
    for ax, m in zip(flat, MUSCLES, strict=False):
        pct = avg.pct
        if math.isfinite(toe) and not avg.partial:
            ax.axvspan(0, toe, color="0.95", lw=0)
        base = avg.mean[f"prestim_{m}"]
        ax.fill_between(pct, 0, base, color="0.8", lw=0)
        neg = np.zeros_like(pct)
        for k in members[m]:
            c = avg.mean[f"contrib_{m}_M{k}"]
            up, down = np.maximum(c, 0.0), np.minimum(c, 0.0)
            ax.fill_between(pct, base, base + up, color=colors(k - 1), lw=0)
            ax.fill_between(pct, neg + down, neg, color=colors(k - 1), lw=0)
            base, neg = base + up, neg + down
        ax.plot(pct, avg.mean[f"A_{m}"], color="k", lw=1.4)
        ax.axhline(0, color="0.5", lw=0.5)
        for on, off in ref.emg.get(m, ()) if ref is not None else ():  # normal EMG on-windows: a bar on top
            ax.axvspan(on, off, ymin=0.95, ymax=1.0, color="C3", alpha=0.8, lw=0)
        lo, hi = min(-0.1, float(neg.min()) * 1.05), max(1.0, float(base.max()) * 1.05)
        clipped = lo < -Y_CLIP or hi > Y_CLIP
        ax.set_ylim(max(lo, -Y_CLIP), min(hi, Y_CLIP))
        ax.set_title(f"{m} (axis clipped)" if clipped else m, fontsize=10)
        ax.set_xlim(0, 100)
        ax.tick_params(labelsize=7)
    legend_ax = flat[len(MUSCLES)]
    legend_ax.axis("off")
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Line2D([], [], color="k", lw=1.4, label="activation A"), Patch(color="0.8", label="prestim S0")]
    handles += [Patch(color=colors(k), label=f"M{k + 1}") for k in range(10)]
    if ref is not None and ref.emg:
        handles.append(Patch(color="C3", alpha=0.8, label="top bar: human EMG on"))
    legend_ax.legend(
        handles=handles,
        loc="center",
        fontsize=8,
        ncol=2,
        frameon=False,
        title="stacked: contribution to the stimulation",
    )
    for ax in axes[-1]:
        ax.set_xlabel("gait cycle (%)", fontsize=8)
    fig.suptitle(
        f"muscle activation and reflex-module contributions (cf. paper Figs 4–5)\n"
        f"{_caption(avg, leg, reference=False)}"
        + ("; red bars: normal EMG on-timing (summary.md)" if ref is not None and ref.emg else ""),
        fontsize=10,
    )
    fig.tight_layout()
    save_figure(fig, path)


# --- the report ---------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Report:
    """What :func:`write_report` produced."""

    out: Path
    files: list[Path]
    average: CycleAverage
    r: dict[str, float]
    evaluation: dict[str, Any]  # of the recorded run (the figures)
    reference: hr.Reference | None = None
    evaluate: dict[str, Any] | None = None  # of the same call as `reflexjax evaluate`, where one was made


Y_CLIP = 1.5  # activation panels: transient contributions beyond this are cut off

FIGURES = ("kinematics.png", "torques.png", "grf.png", "activations.png")


def write_report(
    out: str | Path,
    run: TraceRun,
    evaluation: EvalCfg,
    leg: int = 0,
    meta: Mapping[str, Any] | None = None,
    t_from: float = T_FROM,
    last: int | None = None,
    reference: hr.ReferenceSet | hr.Reference | None = None,
    evaluated: Any = None,
) -> Report:
    """Write the four figures, ``summary.md`` and ``cycle.csv`` of a traced rollout into ``out``.

    ``evaluation`` is the config's ``[evaluation]`` table: the summary's cost is scored with its cost kind,
    target speed and ``min_distance``, as ``reflexjax evaluate`` scores it. ``reference`` (from
    :func:`reflexjax.studies.reference.load_dataset`; None: no human curves) gives the grey bands and the R
    values; of a dataset with speed classes, the class closest to the run's mean speed is used.
    ``evaluated`` (the Summary of :func:`~reflexjax.evaluate.evaluate_raw`, the call of ``reflexjax evaluate``)
    puts its numbers beside the recording's in summary.md: the recording is another compiled program, and a
    walking gait amplifies its rounding differences (docs/performance.md).
    """
    out = output_dir(out)
    tr = run.trace
    mass = float(run.rollout.mass)
    min_swing = float(run.rollout.cfg.min_swing)
    cycles = gait_cycles(tr, leg, min_swing)
    avg = normalise_cycle(tr.t, cycle_signals(tr, mass, leg), cycles, t_from=t_from, last=last)
    ev = evaluation_summary(run.summary, evaluation)
    ev_eval = None if evaluated is None else evaluation_summary(evaluated, evaluation)
    ref = select_reference(reference, ev.get("speed_mps"), run.rollout.body)
    r = reference_r(avg, ref)
    who = LEG_NAMES[leg]
    _mech_figure(out / "kinematics.png", avg, KINEMATICS, 4, r, leg, f"kinematics ({who} leg)", ref)
    _mech_figure(out / "torques.png", avg, TORQUES, 4, r, leg, f"muscle joint torques ({who} leg)", ref)
    _mech_figure(out / "grf.png", avg, GRF, 3, r, leg, f"ground reaction force ({who} foot, heading frame)", ref)
    _activation_figure(out / "activations.png", avg, leg, ref)
    _write_csv(out / "cycle.csv", avg)
    names = [*FIGURES, "summary.md", "cycle.csv"]
    sw = float(run.rollout.cfg.switch_time)
    steps = None
    if sw > 0:  # a [schedule] run: the step-by-step transition
        steps = transition_steps(tr, sw, run.n_sets, min_swing)
        _transition_figure(out / "transition.png", tr, steps, sw)
        names.append("transition.png")
    _write_markdown(out / "summary.md", run, avg, r, ev, leg, dict(meta or {}), steps, ref, ev_eval)
    files = [out / f for f in names]
    return Report(out=out, files=files, average=avg, r=r, evaluation=ev, reference=ref, evaluate=ev_eval)


def _write_csv(path: Path, avg: CycleAverage) -> None:
    keys = list(avg.mean)
    cols = [avg.pct] + [avg.mean[k] for k in keys] + [avg.sd[k] for k, _, _ in MECHANICS]
    header = ["pct", *keys, *(f"{k}_sd" for k, _, _ in MECHANICS)]
    np.savetxt(path, np.column_stack(cols), delimiter=",", header=",".join(header), comments="", fmt="%.6g")


def reference_lines(ref: hr.Reference | None, r: Mapping[str, float]) -> list[str]:
    """summary.md's reference section: source, licence, speed class, the R table and the EMG windows."""
    if ref is None:
        return ["No human reference (`--reference none`, or the default could not be fetched): no R values."]
    grid = f"{ref.pct[0]:g}, {ref.pct[1]:g}, …, {ref.pct[-1]:g} %"
    lines = [
        f"* **reference**: {ref.name} ({ref.label})",
        f"* **source**: {ref.source}",
        f"* **licence**: {ref.licence}",
        f"* **speed class**: {ref.speed_note}",
        "",
        f"Pearson R of the model's mean curve (interpolated onto the reference's grid, {grid} of the cycle) "
        "against the reference mean; the figures' grey bands are mean ± SD. Key and sign mapping: docs/report.md.",
        "",
        "| curve | R |",
        "|---|---|",
    ]
    lines += [f"| {short_name(k)} | {_fmt(v)} |" for k, v in r.items()]
    if ref.emg:
        mapped = ", ".join(f"{m} ← {hr.EMG_MAP.get(m, '?')}" for m in ref.emg)
        lines += ["", f"Normal EMG on-windows (red bars on `activations.png`): {ref.emg_source}; {mapped}."]
    return lines


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "–" if not math.isfinite(v) else f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return "–" if v is None else str(v)


def _write_markdown(
    path: Path,
    run: TraceRun,
    avg: CycleAverage,
    r: Mapping[str, float],
    ev: Mapping[str, Any],
    leg: int,
    meta: Mapping[str, Any],
    steps: Sequence[Mapping[str, float]] | None = None,
    ref: hr.Reference | None = None,
    ev_eval: Mapping[str, Any] | None = None,
) -> None:
    tr = run.trace
    t = np.asarray(tr.t)
    hs = heel_strikes(t, np.asarray(tr.contact)[:, leg], float(run.rollout.cfg.min_swing))
    lines = ["# reflexjax gait report", ""]
    for k, v in meta.items():
        lines.append(f"* **{k}**: {v}")
    lines += [
        f"* **recorded**: {t[0]:.3f}–{t[-1]:.3f} s, one row every {run.every} control steps "
        f"({run.every * run.rollout.dt * 1e3:g} ms)",
        f"* **wall time**: compile {run.compile_s:.1f} s, simulate {run.run_s:.2f} s",
        "",
        "## Evaluation",
        "",
    ]
    if ev_eval is None:
        lines += ["| quantity | value |", "|---|---|"]
        lines += [f"| {k} | {_fmt(v)} |" for k, v in ev.items()]
    else:
        lines += [
            "`reflexjax evaluate` is the same call as that command; *recorded* is the run the figures show. They",
            "are two compiled programs, and a walking gait amplifies their rounding differences",
            "(docs/performance.md), so near a threshold (d_steady < 0.1 m) the two can disagree.",
            "",
            "| quantity | `reflexjax evaluate` | recorded |",
            "|---|---|---|",
        ]
        lines += [f"| {k} | {_fmt(ev_eval.get(k))} | {_fmt(v)} |" for k, v in ev.items()]
    dur = [c.duration for c in avg.used]
    lines += [
        "",
        f"## Gait cycle ({LEG_NAMES[leg]} leg)",
        "",
        f"* heel strikes: {len(hs)}; complete cycles: {avg.n_complete}; averaged: {0 if avg.partial else avg.n_used}",
        f"* {avg.note}",
    ]
    if not avg.partial:
        lines += [
            f"* cycle duration: {np.mean(dur):.3f} ± {np.std(dur):.3f} s (cadence {120.0 / np.mean(dur):.0f} steps/min)"
        ]
    lines += [
        f"* stance: {avg.stance_pct:.1f} % of the cycle (toe-off at {avg.toe_off_pct:.0f} %; paper and human ≈ 60 %)",
        "",
        "## Correlation with the human reference",
        "",
    ]
    lines += reference_lines(ref, r)
    if avg.partial:
        lines += ["", "*No complete gait cycle: these R values compare a stretched record, not a cycle.*"]
    lines += ["", "## Figures", ""]
    lines += [f"![{f}]({f})" for f in FIGURES]
    lines += ["", "`cycle.csv` holds every normalised curve (mean over the cycles used, `_sd` = SD).", ""]
    if steps is not None:
        lines += [
            "## Parameter schedule, step by step",
            "",
            "![transition.png](transition.png)",
            "",
            "| step start (s) | duration (s) | set | speed (m/s) | path direction over the stride (deg) |",
            "|---|---|---|---|---|",
        ]
        lines += [
            f"| {q['t_start_s']:.2f} | {q['duration_s']:.3f} | {q['set']} | {q['speed_mps']:.3f} | "
            f"{q['direction_deg']:.1f} |"
            for q in steps
        ]
        lines.append("")
    path.write_text("\n".join(lines))


# --- loading a source ---------------------------------------------------------------------------------------


def open_reference(name: str | None, who: str) -> hr.ReferenceSet | None:
    """The human reference of ``--reference`` (read before the rollout, so a bad one fails at once).

    A reference the user named (``name`` given) that cannot be loaded is a :class:`UserError` (exit 2). The
    default (``name`` None: :data:`reflexjax.studies.reference.DEFAULT`) that cannot be fetched (offline) is
    reported in one line on stderr and the report goes on without reference curves.
    """
    if name is not None:
        return hr.load_dataset(name)
    try:
        return hr.load_dataset(hr.DEFAULT)
    except UserError as err:
        print(f"{who}: no human reference available ({err}); continuing without one", file=sys.stderr)
        return None


def report_command(
    source: str, out: str, config: str | None, duration: float | None, reference: str | None = None
) -> int:
    """``reflexjax report SOURCE --out DIR``: one traced rollout → figures, summary.md, cycle.csv."""
    refs = open_reference(reference, "report")
    raw, cfg, params = load_run(source, config)
    run = run_trace(cfg, raw, duration)
    with Status().stage("evaluating (the same call as `reflexjax evaluate`)"):
        evaluated = evaluate_raw(run.rollout, raw)
    rep = write_report(
        out,
        run,
        cfg.evaluation,
        meta={"params": params, "config": cfg.source, "duration_s": run.rollout.cfg.duration},
        reference=refs,
        evaluated=evaluated,
    )
    _print_report(rep)
    return 0


def _print_report(rep: Report) -> None:
    avg = rep.average
    print(f"report in {rep.out}: {', '.join(f.name for f in rep.files)}")
    print(f"  {avg.note}; stance {avg.stance_pct:.1f} %")
    if rep.evaluate is not None and any(rep.evaluate.get(k) != rep.evaluation.get(k) for k in ("fell", "steady")):
        e, t = rep.evaluate, rep.evaluation
        print(
            f"  note: `reflexjax evaluate` gives fell {e.get('fell')}, steady {e.get('steady')}; the recorded run "
            f"fell {t.get('fell')}, steady {t.get('steady')} (two programs, rounding amplified: summary.md)"
        )
    if rep.reference is None:
        print("  R vs human: no reference")
    else:
        who = rep.reference.label
        print(f"  R vs human ({who}): " + ", ".join(f"{short_name(k)} {_fmt(v)}" for k, v in rep.r.items()))


def reference_summary(ref: hr.Reference | None) -> dict[str, Any] | None:
    """The reference's identity for summary.json (None: no reference)."""
    if ref is None:
        return None
    return {
        "name": ref.name,
        "dataset": ref.dataset,
        "speed_class": ref.speed_class,
        "speed_note": ref.speed_note,
        "source": ref.source,
        "licence": ref.licence,
    }


def short_name(key: str) -> str:
    """A signal key without its unit suffix (``knee_flexion_deg`` → ``knee_flexion``)."""
    for suffix in ("_deg", "_Nm_kg", "_bw"):
        if key.endswith(suffix):
            return key[: -len(suffix)]
    return key


# --- progress -----------------------------------------------------------------------------------------------


# --- demo ---------------------------------------------------------------------------------------------------


def repo_root() -> Path:
    """The checkout root (the parent of the ``reflexjax`` package folder)."""
    return Path(__file__).resolve().parent.parent


SHIPPED_GAIT = "reflexjax/data/walk_1p2.json"  # package data: experiments/results/walk_1p2_robust/best_params.json
SHIPPED_CONFIG = Path("experiments") / "shipped" / "walk_1p2_paper_robust.toml"
PUBLIC_LABEL = "public starting vector param_02cm (reflexjax/data/param_02cm.json)"


def shipped_gait() -> Path:
    """The shipped gait's parameter file, installed with the package (``reflexjax/data/walk_1p2.json``)."""
    from importlib import resources

    return Path(str(resources.files("reflexjax") / "data" / "walk_1p2.json"))


def demo_params() -> tuple[np.ndarray, Any, str, bool]:
    """(raw, config, label, shipped): the shipped gait with the config its run recorded (``meta.config``; else
    ``experiments/shipped/walk_1p2_paper_robust.toml`` of a checkout) if present, else the public starting vector
    with the default config."""
    from reflexjax import params as prm
    from reflexjax.config import Config, load_config

    gait = shipped_gait()
    if gait.is_file():
        raw, cfg, _ = load_run(gait)
        if cfg.source == Config().source and (repo_root() / SHIPPED_CONFIG).is_file():  # the run recorded none
            cfg = load_config(repo_root() / SHIPPED_CONFIG)
        return raw, cfg, str(gait), True
    return prm.default_raw(), Config(), PUBLIC_LABEL, False


def demo_command(out: str, duration: float, reference: str | None = None) -> int:
    """``reflexjax demo``: evaluate the shipped gait, write summary.json, the report and a video."""
    from reflexjax.studies.render import RenderUnavailable, render_trace

    out_dir = output_dir(out)
    refs = open_reference(reference, "demo")
    raw, cfg, label, shipped = demo_params()
    if shipped:
        print(f"demo: shipped gait {label}", file=sys.stderr)
    else:
        print(f"demo: {SHIPPED_GAIT} not found; using the {label}", file=sys.stderr)
    t0 = time.perf_counter()
    run = run_trace(cfg, raw, duration)
    # the headline numbers come from the same single-world batched evaluation as `reflexjax evaluate`
    # (the traced run records the figures; a chaotic gait can differ in the last digits between the two)
    with Status().stage("evaluating (the same call as `reflexjax evaluate`)"):
        evaluated = evaluate_raw(run.rollout, raw)
    summary: dict[str, Any] = {
        **evaluation_summary(evaluated, cfg.evaluation),
        "traced_run": {
            k: v
            for k, v in evaluation_summary(run.summary, cfg.evaluation).items()
            if k in ("fell", "steady", "speed_mps", "cost_of_transport", "distance_m")
        },
        "metabolic_model": cfg.evaluation.metabolic,
        "params": label,
        "shipped_gait": shipped,
        "config": cfg.source,
        "simulated_s": run.rollout.cfg.duration,
        "device": device_name(),
        "wall_time_s": {"compile": run.compile_s, "simulate": run.run_s},
    }
    summary_path = out_dir / "summary.json"
    summary_path.write_text(json_text(summary))
    status = Status()
    with status.stage("writing the gait-cycle report"):
        meta = {
            "params": label,
            "config": cfg.source,
            "duration_s": run.rollout.cfg.duration,
            "device": summary["device"],
        }
        rep = write_report(out_dir, run, cfg.evaluation, meta=meta, reference=refs, evaluated=evaluated)
    summary["report"] = {
        "dir": str(out_dir),
        "cycles": rep.average.n_used if not rep.average.partial else 0,
        "note": rep.average.note,
        "stance_pct": rep.average.stance_pct,
        "r_vs_human": rep.r,
        "reference": reference_summary(rep.reference),
    }
    video = out_dir / "walk.mp4"
    try:
        with status.stage("rendering walk.mp4"):
            info = render_trace(run.rollout.body, run.trace, video)
        summary["render"] = {"ok": True, **info.to_dict()}
    except RenderUnavailable as err:
        summary["render"] = {"ok": False, "reason": str(err)}
        print(f"demo: no video: {err}", file=sys.stderr)
    except (UserError, OSError, RuntimeError, ValueError) as err:  # never let the video sink the demo
        summary["render"] = {"ok": False, "reason": f"{type(err).__name__}: {err}"}
        print(f"demo: no video: {type(err).__name__}: {err}", file=sys.stderr)
    summary["wall_time_s"]["total"] = time.perf_counter() - t0
    summary_path.write_text(json_text(summary))
    _print_demo(summary, rep, summary_path, video)
    return 0


def json_text(obj: Any) -> str:
    """Strict JSON (non-finite numbers become null, paths and other objects strings)."""

    def clean(x: Any) -> Any:
        if isinstance(x, Mapping):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        if isinstance(x, bool | np.bool_):
            return bool(x)
        if isinstance(x, int | np.integer):
            return int(x)
        if isinstance(x, float | np.floating):
            return float(x) if math.isfinite(float(x)) else None
        return x if x is None or isinstance(x, str) else str(x)

    return json.dumps(clean(obj), indent=2, allow_nan=False) + "\n"


def _print_demo(summary: Mapping[str, Any], rep: Report, summary_path: Path, video: Path) -> None:
    s = summary
    fell = f"fell at {s['fall_time_s']:.2f} s" if s["fell"] else "did not fall"
    print(
        f"demo: {s['simulated_s']:g} s simulated on {s['device']}: {fell}, {s['distance_m']:.2f} m, "
        f"speed {s['speed_mps']:.2f} m/s, CoT {s['cost_of_transport']:.2f} J/(kg m), steady {s['steady']}, "
        f"cost {s['cost']:.4g}"
    )
    print(f"  summary   {summary_path}")
    print(f"  report    {rep.out / 'summary.md'} (+ {', '.join(FIGURES)}, cycle.csv)")
    r = s["render"]
    print(f"  video     {video}" if r["ok"] else f"  video     not written: {r['reason']}")
