"""Where a gait's metabolic energy goes: Umberger et al. (2003) per muscle and per term (spec §7.2).

``reflexjax energy SOURCE`` runs one world of a parameter file, records the terms of
:func:`reflexjax.metabolic.umberger2003_terms` at every control step and integrates them over a window
(from ``t_from`` to the end, or to the fall) into J per muscle and leg:

* ``h_AM`` activation–maintenance heat, ``h_SL`` shortening/lengthening heat (each × the muscle mass),
* ``floor``: what the 1 W/kg floor on the total heat adds (heat − h_AM − h_SL, ≥ 0),
* ``W+`` / ``W−`` the positive and the (kept) negative mechanical work of the contractile element;

the total is the model's E_M. Each is also given as its share of the cost of transport, E / (m · d) with d
the horizontal CoM distance of the window. Beside it: the same window under Bhargava et al. (2004), and the
"rest" power of every muscle held at the stimulation floor S = A = 0.01 (spec §4.7), which Umberger's
Ã^0.6 makes a fixed cost of walking at any speed.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from reflexjax import metabolic as met
from reflexjax import muscle as mus
from reflexjax.errors import UserError
from reflexjax.evaluate import cached_rollout, check_duration, load_run
from reflexjax.studies.recording import record_fn

TERMS = ("h_AM", "h_SL", "floor", "W+", "W-")
S_REST = 0.01  # the stimulation floor (spec §4.7, reflexjax.spinal.S_MIN)


@dataclasses.dataclass(frozen=True)
class EnergyBreakdown:
    """Energy of one window, J per (term, leg, muscle); distance in m."""

    terms: dict[str, np.ndarray]  # TERMS → (2, 11) J
    total: np.ndarray  # (2, 11) J, E_M per muscle (= h_AM + h_SL + floor + W+ + W−)
    bhargava: float  # J, the same window under Bhargava et al. (2004)
    window_s: float
    distance_m: float
    mass_kg: float
    fell: bool
    mean_A: np.ndarray  # (2, 11) mean activation over the window

    def cot(self, joules: float | np.ndarray) -> float:
        """Energy as a cost of transport, J/(kg m)."""
        return float(np.sum(joules)) / (self.mass_kg * max(self.distance_m, 1e-9))


def rest_power(a: float = S_REST) -> float:
    """Umberger (2003) power of all 22 muscles held at u = A = ``a`` at their optimal length, at rest (W)."""
    ft = 1.0 - mus.TYPE1
    h = (128.0 * ft + 25.0) * a**0.6 * met.S_AEROBIC
    return float(2.0 * np.sum(mus.MASS * np.maximum(h, met.HEAT_FLOOR)))


def breakdown(rollout: Any, raw: np.ndarray, duration: float, t_from: float) -> EnergyBreakdown:
    """The energy of ``raw`` (one 82-vector or a (2, 82) left/right pair) from ``t_from`` s to ``duration`` s or
    the fall, whichever comes first."""
    dt = float(rollout.dt)
    n = int(round(duration / dt))
    scn = jax.tree.map(lambda a: jnp.asarray(a)[None], rollout.scenario())
    rows = record_fn(rollout, n, "energy")(jnp.asarray(raw, jnp.float32)[None], scn)
    rows = jax.tree.map(lambda a: np.asarray(a)[0], rows)
    rows["W+"], rows["W-"] = rows.pop("w_pos"), rows.pop("w_neg")
    alive = rows["alive"].astype(bool)
    end = int(np.argmin(alive)) if not alive.all() else n
    start = int(round(t_from / dt))
    if end - start < 2:
        raise UserError(f"the energy window is empty: the model falls at {end * dt:.2f} s, before --from {t_from:g} s")
    w = slice(start, end)
    xy = rows["xy"]
    return EnergyBreakdown(
        terms={k: rows[k][w].sum(0) * dt for k in TERMS},
        total=rows["total"][w].sum(0) * dt,
        bhargava=float(rows["bhargava"][w].sum() * dt),
        window_s=(end - start) * dt,
        distance_m=float(np.linalg.norm(xy[end - 1] - xy[start])),
        mass_kg=float(rollout.body.mass),
        fell=bool(end < n),
        mean_A=rows["A"][w].mean(0),
    )


def as_dict(b: EnergyBreakdown) -> dict[str, Any]:
    """The JSON record of a breakdown: totals, per-term and per-muscle CoT shares (J/(kg m))."""
    per_muscle = {
        name: {
            "cot": round(b.cot(b.total[:, j]), 4),
            **{k: round(b.cot(b.terms[k][:, j]), 4) for k in TERMS},
            "mass_kg_per_leg": float(mus.MASS[j]),
            "mean_A": [round(float(a), 4) for a in b.mean_A[:, j]],
        }
        for j, name in enumerate(mus.NAMES)
    }
    speed = b.distance_m / b.window_s
    return {
        "model": "umberger2003",
        "window_s": round(b.window_s, 4),
        "fell": b.fell,
        "distance_m": round(b.distance_m, 4),
        "speed_mps": round(speed, 4),
        "energy_J": round(float(np.sum(b.total)), 2),
        "mean_power_W": round(float(np.sum(b.total)) / b.window_s, 2),
        "cot": round(b.cot(b.total), 4),
        "terms_cot": {k: round(b.cot(b.terms[k]), 4) for k in TERMS},
        "rest_power_W": round(rest_power(), 2),
        "rest_cot_at_this_speed": round(rest_power() / (b.mass_kg * speed), 4) if speed > 0 else None,
        "bhargava2004_cot": round(b.cot(b.bhargava), 4),
        "muscles": per_muscle,
    }


def _print(d: dict[str, Any], source: str) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    con.print(
        f"[bold]{source}[/]: {d['window_s']:.1f} s window{' (to the fall)' if d['fell'] else ''}, "
        f"{d['distance_m']:.2f} m at {d['speed_mps']:.3f} m/s, E_M {d['energy_J']:.0f} J "
        f"({d['mean_power_W']:.0f} W), CoT [bold]{d['cot']:.2f}[/] J/(kg m), Umberger et al. (2003)"
    )
    t = Table(title="cost of transport by muscle (both legs) and term, J/(kg m)")
    for c in ("muscle", "kg/leg", "mean A", "total", *TERMS):
        t.add_column(c, justify="right")
    for name, m in d["muscles"].items():
        t.add_row(
            name,
            f"{m['mass_kg_per_leg']:.2f}",
            f"{np.mean(m['mean_A']):.3f}",
            f"{m['cot']:.2f}",
            *(f"{m[k]:.2f}" for k in TERMS),
        )
    t.add_row("all", "", "", f"{d['cot']:.2f}", *(f"{d['terms_cot'][k]:.2f}" for k in TERMS), style="bold")
    con.print(t)
    rest = d["rest_cot_at_this_speed"]
    con.print(
        f"all 22 muscles at the stimulation floor (u = A = {S_REST}): {d['rest_power_W']:.0f} W"
        + (f", {rest:.2f} J/(kg m) at this speed" if rest is not None else "")
    )
    con.print(f"the same window under Bhargava et al. (2004): CoT {d['bhargava2004_cot']:.2f} J/(kg m)")


def energy_command(
    source: str, config: str | None, duration: float | None, t_from: float, as_json: bool, out: str | None
) -> int:
    """``reflexjax energy SOURCE``: the Umberger (2003) energy of a gait by muscle and term."""
    run = load_run(source, config)
    if run.cfg.schedule.active:
        raise UserError("energy: a [schedule] result has several sets; give one set's parameter file")
    dur = check_duration(duration, run.cfg.evaluation.duration)
    if not 0 <= t_from < dur:
        raise UserError(f"--from must be in [0, duration = {dur:g}) s, got {t_from:g}")
    if run.cfg.evaluation.metabolic != "umberger2003":
        raise UserError(f"energy: the run uses the {run.cfg.evaluation.metabolic} model; this breaks down umberger2003")
    d = as_dict(breakdown(cached_rollout(run.cfg, dur), run.raw, dur, t_from))
    text = json.dumps(d, indent=2)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text + "\n")
    if as_json:
        print(text)
    else:
        _print(d, source)
    return 0
