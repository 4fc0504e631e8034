"""MJX solver-settings study (docs/body.md): accuracy against C MuJoCo and against a fine time step.

1. Passive 2 cm drop of the standing body: total vertical contact force of MJX (time step, Newton
   iterations) against C MuJoCo (same time step, 100 iterations): peak-force and impulse errors.
2. The controlled start of walking (public vector, first ``--horizon`` s, before chaotic divergence):
   trunk-CoM and joint-angle deviation of each time step against a 0.25 ms reference run, with the
   muscle sub-step held at 0.5 ms or finer.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import reflexjax  # noqa: E402,F401


def drop(dt: float, iterations: int, timeconst: float, t_end: float = 0.12) -> dict:
    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np
    from mujoco import mjx

    from reflexjax.body import SolverSettings, load_body
    from reflexjax.sensors import read_sensors

    body = load_body("3d", SolverSettings(timestep=dt, iterations=iterations, contact_timeconst=timeconst))
    n = int(round(t_end / dt))
    m = body.mj_model
    q0 = m.qpos0.copy()
    q0[2] += 0.02
    mc = mujoco.MjModel.from_xml_path(str(Path(__file__).resolve().parent.parent / "mjcf" / "human3d.xml"))
    mc.opt.timestep = dt
    mc.opt.iterations = 100
    for g in range(mc.ngeom):
        if mc.geom_contype[g] or mc.geom_conaffinity[g]:
            mc.geom_solref[g] = (timeconst, 1.0)
    d = mujoco.MjData(mc)
    d.qpos[:] = q0
    fc = []
    f = np.zeros(6)
    for _ in range(n):
        mujoco.mj_step(mc, d)
        tot = 0.0
        for i in range(d.ncon):
            mujoco.mj_contactForce(mc, d, i, f)
            tot += f[0]
        fc.append(tot)
    fc = np.asarray(fc)
    mx = body.mjx_model
    dx = mjx.make_data(mx).replace(qpos=jnp.asarray(q0, jnp.float32))
    step = lambda dx, _: (mjx.step(mx, dx), read_sensors(body, dx).grf[:, 2].sum())
    _, fx = jax.jit(lambda dx: jax.lax.scan(step, dx, None, length=n))(dx)
    fx = np.asarray(fx)
    return {
        "test": "drop",
        "dt_ms": dt * 1e3,
        "iterations": iterations,
        "timeconst": timeconst,
        "peak_c_N": float(fc.max()),
        "peak_mjx_N": float(fx.max()),
        "peak_err_pct": float(100 * (fx.max() - fc.max()) / fc.max()),
        "impulse_err_pct": float(100 * (fx.sum() - fc.sum()) / fc.sum()),
    }


def walk_start(dt: float, substeps: int, iterations: int, horizon: float) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from reflexjax import params as prm
    from reflexjax.body import SolverSettings, load_body
    from reflexjax.rollout import Rollout, RolloutConfig

    body = load_body("3d", SolverSettings(timestep=dt, iterations=iterations))
    every = max(1, int(round(0.01 / dt)))
    ro = Rollout(body, RolloutConfig(duration=horizon, muscle_substeps=substeps))
    t0 = time.perf_counter()
    s, tr = ro.make_trace_fn(every)(jnp.asarray(prm.default_raw(), jnp.float32))
    jax.block_until_ready(tr.com)
    return {
        "dt_ms": dt * 1e3,
        "substeps": substeps,
        "iterations": iterations,
        "wall_s": time.perf_counter() - t0,
        "t": np.asarray(tr.t).tolist(),
        "com": np.asarray(tr.com).tolist(),
        "phi": np.asarray(tr.phi).tolist(),
        "fell": bool(s.fell),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="benchmarks/solver_study.json")
    ap.add_argument("--horizon", type=float, default=1.0)
    a = ap.parse_args()
    import numpy as np

    rows = []
    for dt in (0.0005, 0.00125, 0.0025):
        for it in (1, 4):
            r = drop(dt, it, 0.015)
            print(json.dumps(r), flush=True)
            rows.append(r)
    ref = walk_start(0.00025, 1, 4, a.horizon)
    walk = []
    for dt, sub, it in ((0.0005, 1, 4), (0.00125, 3, 4), (0.0025, 5, 4), (0.0025, 5, 1)):
        r = walk_start(dt, sub, it, a.horizon)
        tr, tc = np.asarray(ref["t"]), np.asarray(r["t"])
        k = [int(np.argmin(np.abs(tr - x))) for x in tc]
        com_err = np.linalg.norm(np.asarray(r["com"]) - np.asarray(ref["com"])[k], axis=-1)
        phi_err = np.degrees(np.abs(np.asarray(r["phi"]) - np.asarray(ref["phi"])[k]))
        row = {
            "test": "walk_start",
            "dt_ms": dt * 1e3,
            "muscle_substeps": sub,
            "iterations": it,
            "horizon_s": a.horizon,
            "com_err_end_cm": float(100 * com_err[-1]),
            "com_err_max_cm": float(100 * com_err.max()),
            "joint_rms_deg": float(np.sqrt((phi_err**2).mean())),
            "joint_max_deg": float(phi_err.max()),
            "fell": r["fell"],
        }
        print(json.dumps(row), flush=True)
        walk.append(row)
    Path(a.out).write_text(json.dumps({"drop": rows, "walk_start": walk}, indent=2))


if __name__ == "__main__":
    main()
