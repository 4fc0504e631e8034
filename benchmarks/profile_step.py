"""Where one control step's time goes: each phase of ``Rollout.step`` timed alone, at several batch sizes.

The shipped gait (``reflexjax/data/walk_1p2.json``, in ``experiments/walk_1p2_paper.toml``:
2.5 ms steps, 25 muscle sub-steps, the paper ground) is advanced ``--warm`` steps from its initial condition;
from that state every phase's inputs are computed once, and each phase (vmapped over the batch) then runs
``--steps`` times in one jitted ``lax.scan``. A runtime zero e in the loop carry is added to every float
input and set to e times the sum of every float output, so XLA can neither hoist a phase out of the loop
nor drop any of its outputs. Timed after a warm-up call, with ``block_until_ready``; the median of
``--repeats`` calls, per step. The ``loop`` row times that bookkeeping alone on the whole rollout state
(the largest input and output, so an upper bound of each phase's share of it); ``full step`` is
``Rollout.step`` itself, so the phases' sum against it shows what fusing across phases saves or costs.

    python benchmarks/profile_step.py --batches 16,256 --out benchmarks/profile_cpu.json

Writes one JSON object (rows + device) and prints a Markdown table (docs/performance.md).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import reflexjax  # noqa: E402,F401  (silences MJX's import message)

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "experiments" / "walk_1p2_paper.toml"
PARAMS = ROOT / "reflexjax" / "data" / "walk_1p2.json"  # the shipped gait


def phases(ro, ctrl, scn, st):
    """(name, function, inputs) of every phase of ``ro.step`` at state ``st`` (one world; vmapped later)."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from reflexjax import ground as gr
    from reflexjax import muscle as mus
    from reflexjax import spinal as sp
    from reflexjax.body import soft_limit_terms

    body, cfg = ro.body, ro.cfg
    time_now = st.t.astype(jnp.float32) * ro.dt
    model = ro._world_model(st.data, scn)
    terrain = (scn.tile_x, scn.tile_h, scn.obs_pos, scn.obs_size)

    def controller(st, s, load_f):
        targets = ro._supraspinal(ctrl, s)
        aff_line, delayed = ro._delay_afferents(st, s, load_f, targets)
        spinal, out = sp.spinal_step(ctrl, ro._afferent(delayed), st.spinal, m4_wiring=cfg.m4_wiring)
        eff_line, stim_d = ro._delay_efferents(st, out)
        return aff_line, spinal, eff_line, stim_d

    def muscles(m, stim, phi, dphi):
        return mus.step(m, stim, phi, dphi, ro.dt, cfg.muscle_substeps, cfg.muscle_unroll)

    def ground(d, g, phi, dphi):
        limits = soft_limit_terms(body, phi, dphi, ro.dt)
        return gr.contact_step(body.settings.ground, body.points, model, d, g, terrain, limits)

    @jax.jit  # each phase's inputs in one compiled call: op by op, mjx.forward and the step are slow on a GPU
    def inputs(st):
        s, load_f = ro._sense(st)
        stim_d = controller(st, s, load_f)[3]
        mout = muscles(st.muscle, stim_d, s.phi, s.dphi)[1]
        d_in = ro._apply_forces(st.data, scn, time_now, s, mout)
        d_fwd = mjx.forward(model, d_in)
        qacc, _, wrench = ground(d_fwd, st.ground, s.phi, s.dphi)
        xfrc = d_fwd.xfrc_applied.at[jnp.asarray(body.points.foot_ids)].add(wrench)
        d_eul = d_fwd.replace(qacc=qacc, xfrc_applied=xfrc)
        return s, load_f, stim_d, mout, d_in, d_fwd, d_eul, ro.step(st, ctrl, scn)[0]

    s, load_f, stim_d, mout, d_in, d_fwd, d_eul, new = inputs(st)

    def bookkeeping(m_out, stim, metrics, t):
        power = jnp.sum(ro.metabolic(m_out, stim))
        return ro._metrics(metrics, s, power, t)

    return [
        ("loop (the state in, the state out)", lambda st: st, (st,)),
        ("sensors (read_sensors, load filter)", lambda st: ro._sense(st), (st,)),
        ("controller (supraspinal, delays, spinal)", controller, (st, s, load_f)),
        (f"muscles ({cfg.muscle_substeps} sub-steps)", muscles, (st.muscle, stim_d, s.phi, s.dphi)),
        ("muscle torques → qfrc, push", lambda d, mo: ro._apply_forces(d, scn, time_now, s, mo), (st.data, mout)),
        ("mjx.forward", lambda d: mjx.forward(model, d), (d_in,)),
        ("paper ground (implicit contact + limits)", ground, (d_fwd, st.ground, s.phi, s.dphi)),
        ("mjx.euler", lambda d: mjx.euler(model, d), (d_eul,)),
        ("metabolic + metrics", bookkeeping, (mout, stim_d, st.metrics, st.t)),
        ("fall checks + freeze", lambda st, new: ro._freeze_fallen(st, new, scn, s), (st, new)),
        ("full step", lambda st: ro.step(st, ctrl, scn)[0], (st,)),
    ]


def time_phase(fn, args, batch: int, steps: int, repeats: int) -> tuple[float, float]:
    """(ms per step, compile + first call s) of ``fn`` vmapped over ``batch`` copies of ``args``."""
    import jax
    import jax.numpy as jnp

    vfn = jax.vmap(fn)
    bargs = jax.tree.map(lambda a: jnp.broadcast_to(a, (batch, *jnp.shape(a))), args)

    def floats(tree):
        return [x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]

    @jax.jit
    def run(bargs, e0):
        def body(e, _):
            a = jax.tree.map(lambda x: x + e.astype(x.dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, bargs)
            out = vfn(*a)
            return e * sum(jnp.sum(x).astype(jnp.float32) for x in floats(out)), None

        return jax.lax.scan(body, e0, None, length=steps)[0]

    e0 = jnp.zeros((), jnp.float32)  # a runtime zero: XLA cannot fold the perturbation away
    t0 = time.perf_counter()
    jax.block_until_ready(run(bargs, e0))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(run(bargs, e0))
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times) / steps, first


def trace_full_step(fn, args, batch: int, steps: int, out: str) -> dict:
    """One compiled call of ``steps`` full steps under ``jax.profiler.trace`` (compiled before the trace);
    returns the executed events per process and per name (count, total µs), largest first."""
    import gzip
    from collections import defaultdict

    import jax
    import jax.numpy as jnp

    vfn = jax.jit(lambda a: jax.lax.fori_loop(0, steps, lambda _, s: jax.vmap(fn)(s), a))
    bargs = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch, *jnp.shape(x))), args[0])
    jax.block_until_ready(vfn(bargs))
    with jax.profiler.trace(out, create_perfetto_trace=True):
        jax.block_until_ready(vfn(bargs))
    path = max(Path(out).rglob("perfetto_trace.json.gz"), key=lambda p: p.stat().st_mtime)
    doc = json.load(gzip.open(path))
    events = doc["traceEvents"] if isinstance(doc, dict) else doc
    procs = {e["pid"]: e["args"]["name"] for e in events if e.get("ph") == "M" and e.get("name") == "process_name"}
    agg: dict[tuple[str, str], list[float]] = defaultdict(lambda: [0, 0.0])
    for e in events:
        if e.get("ph") == "X":
            row = agg[procs.get(e["pid"], str(e["pid"])), e["name"]]
            row[0] += 1
            row[1] += float(e.get("dur", 0.0))
    per_proc: dict[str, list[float]] = defaultdict(lambda: [0, 0.0])
    for (proc, _), (n, us) in agg.items():
        per_proc[proc][0] += n
        per_proc[proc][1] += us
    top = sorted(agg.items(), key=lambda kv: -kv[1][1])[:80]
    return {
        "batch": batch,
        "steps": steps,
        "processes": {
            p: {"events": n, "events_per_step": n / steps, "total_us": us} for p, (n, us) in per_proc.items()
        },
        "top": [
            {"process": p, "name": nm[:160], "count": n, "per_step": n / steps, "total_us": us}
            for (p, nm), (n, us) in top
        ],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="16,256")
    ap.add_argument("--steps", type=int, default=200, help="iterations per timed call")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--warm", type=int, default=200, help="steps from the initial condition before timing")
    ap.add_argument("--substeps", type=int, default=0, help="muscle sub-steps (default: the config's)")
    ap.add_argument("--unroll", type=int, default=0, help="muscle sub-steps per loop iteration (default: the config's)")
    ap.add_argument("--jacobian", default="", help='"dense" or "sparse" mass matrix (default: the config\'s)')
    ap.add_argument("--mass-factor", default="", help='"mjx" or "jax" (default: the config\'s)')
    ap.add_argument("--config", default=str(CONFIG))
    ap.add_argument("--params", default=str(PARAMS))
    ap.add_argument("--only", default="", help="only the phases whose names start with one of these (comma-separated)")
    ap.add_argument("--out", default="")
    ap.add_argument("--trace", default="", help="also write a jax.profiler trace of --trace-steps full steps here")
    ap.add_argument("--trace-steps", type=int, default=20)
    a = ap.parse_args()

    import dataclasses

    import jax
    import jax.numpy as jnp

    from reflexjax import params as prm
    from reflexjax.config import load_config
    from reflexjax.evaluate import build_rollout

    cfg = load_config(a.config)
    if a.substeps:
        cfg = dataclasses.replace(cfg, body=dataclasses.replace(cfg.body, muscle_substeps=a.substeps))
    if a.unroll:
        cfg = dataclasses.replace(cfg, body=dataclasses.replace(cfg.body, muscle_unroll=a.unroll))
    if a.jacobian:
        cfg = dataclasses.replace(cfg, body=dataclasses.replace(cfg.body, jacobian=a.jacobian))
    if a.mass_factor:
        cfg = dataclasses.replace(cfg, body=dataclasses.replace(cfg.body, mass_factor=a.mass_factor))
    ro = build_rollout(cfg, duration=1.0)
    raw = jnp.asarray(prm.load_json(a.params), jnp.float32)
    ctrl = jax.jit(prm.to_control)(raw)
    scn = ro.scenario()
    st = jax.jit(lambda r: jax.lax.fori_loop(0, a.warm, lambda _, s: ro.step(s, ctrl, scn)[0], ro.init(r)))(raw)
    table = phases(ro, ctrl, scn, st)
    full = next(row for row in table if row[0] == "full step")
    if a.only:
        table = [row for row in table if row[0].startswith(tuple(a.only.split(",")))]
    info = {
        "device": str(jax.devices()[0].device_kind),
        "platform": jax.devices()[0].platform,
        "jax": jax.__version__,
        "host": platform.node(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        "config": str(Path(a.config).resolve()),
        "timestep_s": ro.dt,
        "muscle_substeps": ro.cfg.muscle_substeps,
        "contact": ro.body.settings.contact,
        "muscle_unroll": ro.cfg.muscle_unroll,
        "jacobian": ro.body.settings.jacobian,
        "mass_factor": ro.body.settings.mass_factor,
    }
    rows = []
    batches = [int(b) for b in a.batches.split(",")]
    if a.trace:  # first, so that a run cut short by a time limit still has it
        summary = trace_full_step(full[1], full[2], batches[0], a.trace_steps, a.trace)
        Path(a.trace, "summary.json").write_text(json.dumps({"info": info, **summary}, indent=1) + "\n")
    for batch in batches:
        for name, fn, args in table:
            ms, first = time_phase(fn, args, batch, a.steps, a.repeats)
            rows.append({"phase": name, "batch": batch, "ms_per_step": ms, "compile_and_first_s": first})
            print(f"# {name} B={batch}: {ms:.4f} ms/step (compile {first:.1f} s)", file=sys.stderr, flush=True)
            if a.out:  # after every row: a run cut short by a time limit keeps what it measured
                Path(a.out).write_text(json.dumps({"info": info, "rows": rows}, indent=1) + "\n")
    print(
        f"{info['device']} ({info['platform']}), jax {info['jax']}, {info['date']}: {ro.dt * 1e3:g} ms step, "
        f"{info['muscle_substeps']} muscle sub-steps, {info['contact']} ground, {a.steps} steps per call, "
        f"median of {a.repeats}\n"
    )
    print("| phase | " + " | ".join(f"B = {b} (ms/step)" for b in batches) + " |")
    print("|---|" + "---:|" * len(batches))
    names = [n for n, _, _ in table]
    by = {(r["phase"], r["batch"]): r["ms_per_step"] for r in rows}
    for n in names:
        print(f"| {n} | " + " | ".join(f"{by[n, b]:.4f}" for b in batches) + " |")
    parts = [n for n in names if not n.startswith(("loop", "full step"))]
    if len(parts) == len(names) - 2:
        print("| sum of the phases | " + " | ".join(f"{sum(by[n, b] for n in parts):.4f}" for b in batches) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
