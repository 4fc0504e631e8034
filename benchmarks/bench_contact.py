"""The full reflexjax step with the paper ground against MuJoCo contact, at several batch sizes, one run.

For each ground (``[body] contact`` = "mujoco", "paper"; "paper+jax" is the paper ground with ``[body] mass_factor
= "jax"``) and batch size B: B worlds of the MuJoCo-contact gait start from the initial condition and advance
``--steps`` control steps in one jitted ``lax.scan`` of the vmapped ``Rollout.step`` (sensors → delays →
supraspinal → spinal → muscles → physics → metrics). Timed after a warm-up call, with ``block_until_ready``;
the median of ``--repeats`` calls, per step.

    python benchmarks/bench_contact.py --batches 16,256,4096 --steps 400 --out benchmarks/contact_cpu.json

Writes one JSON object (rows + device) and prints a Markdown table; the numbers go to benchmarks/RESULTS.md.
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

MUJOCO_GAIT = Path(__file__).resolve().parent.parent / "experiments" / "results" / "walk_1p2" / "best_params.json"


def bench(contact: str, batch: int, steps: int, repeats: int, timestep: float, substeps: int) -> dict:
    import jax
    import jax.numpy as jnp

    from reflexjax import params as prm
    from reflexjax.body import SolverSettings, load_body
    from reflexjax.rollout import Rollout, RolloutConfig

    kind, _, factor = contact.partition("+")  # "paper+jax": the paper ground, [body] mass_factor = "jax"
    body = load_body("3d", SolverSettings(timestep=timestep, contact=kind, mass_factor=factor or "mjx"))
    ro = Rollout(body, RolloutConfig(duration=steps * timestep, muscle_substeps=substeps))
    raw = jnp.broadcast_to(jnp.asarray(prm.load_json(MUJOCO_GAIT), jnp.float32), (batch, prm.N_PARAMS))
    scn = jax.tree.map(lambda a: jnp.broadcast_to(a, (batch, *jnp.shape(a))), ro.scenario())
    # jitted: op by op, ro.init (an mjx.forward among it) compiles every primitive anew per batch size on a GPU
    ctrl, st0 = jax.jit(lambda r: (jax.vmap(prm.to_control)(r), jax.vmap(ro.init)(r)))(raw)
    vstep = jax.vmap(lambda s, c, e: ro.step(s, c, e)[0])

    @jax.jit
    def run(st):
        st = jax.lax.scan(lambda s, _: (vstep(s, ctrl, scn), None), st, None, length=steps)[0]
        return st.metrics.alive, st.data.qpos

    t0 = time.perf_counter()
    jax.block_until_ready(run(st0))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        alive, _ = jax.block_until_ready(run(st0))
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    return {
        "contact": contact,
        "batch": batch,
        "steps": steps,
        "timestep_s": timestep,
        "muscle_substeps": substeps,
        "ms_per_step": 1e3 * med / steps,
        "world_steps_per_s": batch * steps / med,
        "compile_and_first_s": compile_s,
        "alive_at_end": int(alive.sum()),
        "repeats": repeats,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="16,256,4096")
    ap.add_argument("--steps", default="400", help="steps per call: one number, or one per batch size")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--timestep", type=float, default=0.0025)
    ap.add_argument("--substeps", type=int, default=5)
    ap.add_argument("--contacts", default="mujoco,paper", help='"mujoco", "paper", "paper+jax" (mass_factor)')
    ap.add_argument("--out", default="")
    a = ap.parse_args()
    import jax

    dev = jax.devices()[0]
    info = {
        "device": getattr(dev, "device_kind", str(dev)),
        "platform": dev.platform,
        "jax": jax.__version__,
        "host": platform.node(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
    }
    rows = []
    batches = [int(x) for x in a.batches.split(",")]
    steps = [int(x) for x in a.steps.split(",")]
    steps = steps * len(batches) if len(steps) == 1 else steps
    for B, n in zip(batches, steps, strict=True):
        for contact in a.contacts.split(","):
            row = bench(contact, B, n, a.repeats, a.timestep, a.substeps)
            print(json.dumps(row), file=sys.stderr, flush=True)
            rows.append(row)
            if a.out:
                Path(a.out).write_text(json.dumps({"info": info, "rows": rows}, indent=1))
    print(
        f"\n{info['device']} ({info['platform']}), jax {info['jax']}, {info['date']}: "
        f"{a.timestep * 1e3:g} ms step, {a.substeps} muscle sub-steps, {a.steps} steps, median of {a.repeats}\n"
    )
    papers = [c for c in a.contacts.split(",") if c != "mujoco"]
    print("| batch | ground | MuJoCo contact (ms/step) | paper ground (ms/step) | speed-up |")
    print("|---:|---|---:|---:|---:|")
    by = {(r["contact"], r["batch"]): r for r in rows}
    for B in sorted({r["batch"] for r in rows}):
        mj = by.get(("mujoco", B))
        for c in papers:
            pa = by.get((c, B))
            if mj and pa:
                print(
                    f"| {B} | {c} | {mj['ms_per_step']:.3f} | {pa['ms_per_step']:.3f} | "
                    f"{mj['ms_per_step'] / pa['ms_per_step']:.2f}× |"
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
