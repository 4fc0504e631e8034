"""Throughput benchmark: simulated steps per second against batch size, bare MJX vs the full step.

Measures (with warm-up, ``block_until_ready`` and the median of repeats):
* bare MJX body (``mjx.step`` only, zero torques) and the full reflexjax step (sensors → delays →
  supraspinal → spinal → muscles → physics) for each batch size;
* C MuJoCo single-thread on the same body (CPU baseline);
* the wall time of one CMA-ES generation (ask → batched 20 s evaluations → tell) for given populations.

Writes a JSON file and prints a Markdown table; add the numbers to ``benchmarks/RESULTS.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import reflexjax  # noqa: E402,F401  (silences MJX's import message)


def _median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def bench_steps(
    timestep: float,
    substeps: int,
    batches: list[int],
    n_steps: int,
    repeats: int,
    mass_factor: str = "mjx",
    with_bare: bool = True,
) -> list[dict]:
    import jax.numpy as jnp

    from reflexjax import params as prm
    from reflexjax.body import SolverSettings, load_body
    from reflexjax.rollout import Rollout, RolloutConfig

    body = load_body("3d", _replace(SolverSettings(), timestep=timestep, mass_factor=mass_factor))
    ro = Rollout(body, RolloutConfig(duration=n_steps * timestep, muscle_substeps=substeps))
    raw0 = jnp.asarray(prm.default_raw(), jnp.float32)
    rows = []
    for B in batches:
        row = _bench_batch(ro, body, raw0, B, n_steps, repeats, with_bare)
        row.update(timestep=timestep, muscle_substeps=substeps, mass_factor=getattr(body.settings, "mass_factor", None))
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


def _bench_batch(ro, body, raw0, B: int, n_steps: int, repeats: int, with_bare: bool = True) -> dict:
    """The full step's (and with ``with_bare`` the bare ``mjx.step``'s) time per step at batch ``B``."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from reflexjax import params as prm

    raw = jnp.broadcast_to(raw0, (B, 82))
    st0 = jax.jit(jax.vmap(ro.init))(raw)
    ctrl = jax.jit(jax.vmap(prm.to_control))(raw)
    vstep = jax.vmap(lambda s, c: ro.step(s, c)[0])
    full = jax.jit(lambda s: jax.lax.scan(lambda s, _: (vstep(s, ctrl), None), s, None, length=n_steps)[0])
    mx = body.mjx_model
    vbare = jax.vmap(lambda d: mjx.step(mx, d))
    bare = jax.jit(lambda d: jax.lax.scan(lambda d, _: (vbare(d), None), d, None, length=n_steps)[0])
    d0 = st0.data
    t0 = time.perf_counter()
    jax.block_until_ready(full(st0))
    c_full = time.perf_counter() - t0
    tf = _median_time(lambda: jax.block_until_ready(full(st0)), repeats)
    row = {
        "batch": B,
        "n_steps": n_steps,
        "full_ms_per_step": 1e3 * tf / n_steps,
        "full_world_steps_per_s": B * n_steps / tf,
        "compile_full_s": c_full,
    }
    if not with_bare:
        return row
    t0 = time.perf_counter()
    jax.block_until_ready(bare(d0))
    c_bare = time.perf_counter() - t0
    tb = _median_time(lambda: jax.block_until_ready(bare(d0)), repeats)
    row.update(
        bare_ms_per_step=1e3 * tb / n_steps,
        bare_world_steps_per_s=B * n_steps / tb,
        full_over_bare=tf / tb,
        compile_bare_s=c_bare,
    )
    return row


def bench_c_mujoco(timestep: float, n_steps: int = 20000) -> dict:
    import mujoco

    from reflexjax.body import InitialCondition, SolverSettings, initial_qpos_qvel, load_body

    body = load_body("3d", SolverSettings(timestep=timestep))
    m = body.mj_model
    d = mujoco.MjData(m)
    q, v = initial_qpos_qvel(body, InitialCondition())
    d.qpos[:], d.qvel[:] = q, v
    t0 = time.perf_counter()
    for _ in range(n_steps):
        mujoco.mj_step(m, d)
    dt = time.perf_counter() - t0
    row = {"c_mujoco_steps_per_s": n_steps / dt, "c_mujoco_us_per_step": 1e6 * dt / n_steps, "timestep": timestep}
    print(json.dumps(row), flush=True)
    return row


def _replace(obj, **changes):
    """``dataclasses.replace`` with those of ``changes`` that ``obj`` has as fields: copied into an older tree
    (a before/after table), the script leaves out the settings that tree does not know."""
    import dataclasses

    names = {f.name for f in dataclasses.fields(obj)}
    return dataclasses.replace(obj, **{k: v for k, v in changes.items() if k in names})


def bench_generation(
    timestep: float,
    substeps: int,
    pops: list[int],
    duration: float,
    repeats: int,
    config: str = "",
    devices: int = 1,
    unrolls: tuple[int, ...] = (0,),
    step_unrolls: tuple[int, ...] = (1,),
    mass_factor: str = "",
    jacobian: str = "",
) -> list[dict]:
    """One generation's wall time per population: the default config at ``timestep``/``substeps``, or ``config``
    (its body, scenarios and starting vector as they are) with only the population and duration replaced, and
    the muscle sub-steps unrolled per loop iteration (``[body] muscle_unroll``) for each of ``unrolls`` (0: the
    config's) and the control steps per time-loop iteration (``[body] step_unroll``) for each of
    ``step_unrolls``; ``mass_factor`` and ``jacobian`` replace ``[body] mass_factor`` and ``[body] jacobian``
    ("": the config's)."""
    import dataclasses

    import jax

    from reflexjax.config import Config, OptCfg, load_config
    from reflexjax.optimize import Optimizer

    rows = []
    for pop, unroll, su in ((p, u, k) for p in pops for u in unrolls for k in step_unrolls):
        if config:
            cfg = load_config(config)
            cfg = dataclasses.replace(
                cfg,
                run=dataclasses.replace(cfg.run, devices=devices),
                body=_replace(
                    cfg.body,
                    muscle_unroll=unroll or getattr(cfg.body, "muscle_unroll", 0),
                    step_unroll=su,
                    mass_factor=mass_factor or getattr(cfg.body, "mass_factor", "mjx"),
                    jacobian=jacobian or getattr(cfg.body, "jacobian", "dense"),
                ),
                evaluation=dataclasses.replace(cfg.evaluation, duration=duration, chunk=duration),
                optimizer=dataclasses.replace(cfg.optimizer, population=pop, generations=1),
            )
        else:
            cfg = Config()
            cfg = dataclasses.replace(
                cfg,
                body=_replace(
                    cfg.body,
                    timestep=timestep,
                    muscle_substeps=substeps,
                    step_unroll=su,
                    mass_factor=mass_factor or getattr(cfg.body, "mass_factor", "mjx"),
                ),
                evaluation=dataclasses.replace(cfg.evaluation, duration=duration, chunk=duration),
                optimizer=OptCfg(population=pop, generations=1),
            )
        opt = Optimizer(cfg, Path("/tmp/reflexjax_bench"))
        _, _, gen = opt.gen_fn(pop)
        state = opt.init_state(pop, 0, opt.x0)
        t0 = time.perf_counter()
        out = gen(state, opt.key(0, 0))
        jax.block_until_ready(out[2])
        comp = time.perf_counter() - t0
        times = []
        for g in range(repeats):
            t0 = time.perf_counter()
            out = gen(state, opt.key(0, g + 1))
            jax.block_until_ready(out[2])
            times.append(time.perf_counter() - t0)
        steps = int(round(duration / cfg.body.timestep)) * cfg.evaluation.scenarios
        med = statistics.median(times)
        row = {
            "population": pop,
            "scenarios": cfg.evaluation.scenarios,
            "config": config or "default",
            "contact": getattr(cfg.body, "contact", "mujoco"),  # configs that predate the key: MuJoCo contact
            "devices": cfg.run.devices,
            "muscle_substeps": cfg.body.muscle_substeps,
            "muscle_unroll": getattr(opt.rollout.cfg, "muscle_unroll", 1),  # as the rollout runs it
            "step_unroll": getattr(opt.rollout.cfg, "step_unroll", 1),
            "mass_factor": getattr(opt.rollout.body.settings, "mass_factor", "mjx"),  # as the rollout runs it
            "jacobian": getattr(opt.rollout.body.settings, "jacobian", "dense"),
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "duration_s": duration,
            "timestep": cfg.body.timestep,
            "generation_wall_s": med,
            "first_call_s": comp,
            "world_steps_per_s": pop * steps / med,
        }
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--out", default="benchmarks/results.json")
    ap.add_argument("--timestep", type=float, default=0.0025)
    ap.add_argument("--substeps", type=int, default=5)
    ap.add_argument("--batches", default="16,256")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--pops", default="")
    ap.add_argument("--gen-duration", type=float, default=20.0)
    ap.add_argument("--gen-config", default="", help="time generations of this config (population from --pops)")
    ap.add_argument("--gen-devices", type=int, default=1, help="with --gen-config: shard the worlds over N devices")
    ap.add_argument("--gen-unroll", default="0", help="with --gen-config: muscle_unroll values (0: the config's)")
    ap.add_argument("--gen-step-unroll", default="1", help="with --gen-config: step_unroll values")
    ap.add_argument(
        "--mass-factor", default="", help='[body] mass_factor: "mjx" or "jax" (default: "mjx" / the config\'s)'
    )
    ap.add_argument("--jacobian", default="", help='with --gen-config: [body] jacobian, "dense" or "sparse"')
    ap.add_argument("--no-steps", action="store_true", help="skip the step table")
    ap.add_argument("--no-c", action="store_true")
    ap.add_argument("--no-bare", action="store_true", help="time the full step only (no bare mjx.step rows)")
    a = ap.parse_args()
    import jax

    if a.device == "cpu":
        jax.config.update("jax_platforms", "cpu")
    dev = jax.devices()[0]
    res = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "device": f"{dev.platform}:{dev.device_kind}",
        "jax": jax.__version__,
        "python": platform.python_version(),
        "args": vars(a),
    }
    if not a.no_steps:
        batches = [int(b) for b in a.batches.split(",") if b]
        res["steps"] = bench_steps(
            a.timestep, a.substeps, batches, a.steps, a.repeats, a.mass_factor or "mjx", not a.no_bare
        )
    if not a.no_c:
        res["c_mujoco"] = bench_c_mujoco(a.timestep)
    if a.pops:
        res["generation"] = bench_generation(
            a.timestep,
            a.substeps,
            [int(p) for p in a.pops.split(",")],
            a.gen_duration,
            a.repeats,
            a.gen_config,
            a.gen_devices,
            tuple(int(u) for u in a.gen_unroll.split(",")),
            tuple(int(u) for u in a.gen_step_unroll.split(",")),
            a.mass_factor,
            a.jacobian,
        )
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=2))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
