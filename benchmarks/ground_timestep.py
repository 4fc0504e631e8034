"""Time-step study of the paper ground (reflexjax.ground, implicit in velocity) against a 0.25 ms reference.

Three cases, each run at 2.5, 1.25 and 0.5 ms and at the 0.25 ms reference (muscles sub-stepped at 0.125 ms):

* **drop** — the PD-held standing body (tests/test_ground.py) dropped from 5 cm at 1 m/s: RMS and peak error of
  the trunk height over 0.5 s, peak vertical GRF;
* **stance** — the same body standing for 1 s: mean penetration and vertical GRF at the end;
* **walking** — the MuJoCo-contact gait (experiments/results/walk_1p2) on the paper ground for 1 s from the
  initial condition (the full rollout: sensors → reflexes → muscles → ground): RMS error of the whole-body
  CoM and of the vertical GRF, time of the first right touch-down.

    PYTHONPATH=. python benchmarks/ground_timestep.py --out benchmarks/ground_timestep.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import reflexjax  # noqa: E402,F401

DTS = (0.0025, 0.00125, 0.0005, 0.00025)
MUSCLE_DT = 0.000125
MUJOCO_GAIT = ROOT / "experiments" / "results" / "walk_1p2" / "best_params.json"


def _on(t_ref: np.ndarray, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``x`` sampled at times ``t`` interpolated onto ``t_ref`` (per column)."""
    x = x.reshape(len(t), -1)
    return np.stack([np.interp(t_ref, t, x[:, j]) for j in range(x.shape[1])], axis=-1)


def body_case(dt: float, drop: bool) -> dict[str, np.ndarray]:
    import jax
    import jax.numpy as jnp
    from mujoco import mjx
    from test_ground import _standing  # the PD-held standing pose of tests/test_ground.py

    from reflexjax import ground as gr
    from reflexjax.body import PHI_STANDING, SolverSettings, generalized_force, joint_angles, load_body

    body = load_body("3d", SolverSettings(timestep=dt, contact="paper"))
    q0, v0 = _standing(body)
    q0, v0 = q0.copy(), v0.copy()
    if drop:
        q0[2] += 0.05
        v0[2] = -1.0
    n = int(round((0.5 if drop else 1.0) / dt))
    m = body.mjx_model
    phi0 = jnp.asarray(PHI_STANDING, jnp.float32)
    flat = (jnp.asarray([-1e4]), jnp.zeros(1), jnp.zeros((0, 3)), jnp.zeros((0, 3)))

    def step(carry, _):
        d, g = carry
        phi, dphi = joint_angles(body, d.qpos, d.qvel)
        tau = -400.0 * (phi - phi0) - 4.0 * dphi
        d = mjx.forward(m, d.replace(qfrc_applied=generalized_force(body, tau)))
        qacc, g, _ = gr.contact_step(body.settings.ground, body.points, m, d, g, flat)
        d = mjx.euler(m, d.replace(qacc=qacc))
        return (d, g), (d.qpos[2], jnp.sum(g.force[..., 2]), jnp.sum(jnp.maximum(g.depth, 0.0)))

    d0 = mjx.make_data(m).replace(qpos=jnp.asarray(q0), qvel=jnp.asarray(v0))
    _, (z, fz, dep) = jax.jit(lambda d: jax.lax.scan(step, (d, gr.init_state()), None, length=n))(d0)
    return {"t": dt * np.arange(1, n + 1), "z": np.asarray(z), "fz": np.asarray(fz), "depth": np.asarray(dep)}


def walking_case(dt: float) -> dict[str, np.ndarray]:
    import jax.numpy as jnp

    from reflexjax import params as prm
    from reflexjax.body import SolverSettings, load_body
    from reflexjax.rollout import Rollout, RolloutConfig

    body = load_body("3d", SolverSettings(timestep=dt, contact="paper"))
    ro = Rollout(body, RolloutConfig(duration=1.0, muscle_substeps=int(round(dt / MUSCLE_DT))))
    _, trace = ro.make_trace_fn(1)(jnp.asarray(prm.load_json(MUJOCO_GAIT)))
    c = np.asarray(trace.contact)[:, 1]
    t = np.asarray(trace.t)
    first = t[np.argmax((c[1:] > 0) & (c[:-1] <= 0)) + 1]
    return {"t": t, "com": np.asarray(trace.com), "fz": np.asarray(trace.grf)[..., 2].sum(-1), "td_R": float(first)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="")
    a = ap.parse_args()
    t0 = time.time()
    rows = []
    drop = {dt: body_case(dt, True) for dt in DTS}
    stance = {dt: body_case(dt, False) for dt in DTS}
    walk = {dt: walking_case(dt) for dt in DTS}
    ref = DTS[-1]
    for dt in DTS:
        dz = _on(drop[ref]["t"], drop[dt]["t"], drop[dt]["z"])[:, 0] - drop[ref]["z"]
        wc = _on(walk[ref]["t"], walk[dt]["t"], walk[dt]["com"]) - walk[ref]["com"]
        wf = _on(walk[ref]["t"], walk[dt]["t"], walk[dt]["fz"])[:, 0] - walk[ref]["fz"]
        rows.append(
            {
                "dt_ms": dt * 1e3,
                "drop_rms_mm": 1e3 * float(np.sqrt(np.mean(dz**2))),
                "drop_max_mm": 1e3 * float(np.abs(dz).max()),
                "drop_peak_fz_N": float(drop[dt]["fz"].max()),
                "stance_mean_depth_mm": 1e3 * float(stance[dt]["depth"][-1]) / 8,
                "stance_fz_N": float(stance[dt]["fz"][-1]),
                "walk_com_rms_mm": 1e3 * float(np.sqrt(np.mean(np.sum(wc**2, -1)))),
                "walk_com_max_mm": 1e3 * float(np.linalg.norm(wc, axis=-1).max()),
                "walk_fz_rms_N": float(np.sqrt(np.mean(wf**2))),
                "walk_first_td_R_s": walk[dt]["td_R"],
            }
        )
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print(f"\nreflexjax.ground time-step study (reference {ref * 1e3:g} ms; CPU, {time.time() - t0:.0f} s)\n")
    print(
        "| dt (ms) | drop: z RMS / max err (mm) | drop: peak F_z (N) | stance: mean δ (mm), F_z (N) | "
        "walk 1 s: CoM RMS / max err (mm) | walk: F_z RMS err (N) | walk: 1st R touch-down (s) |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['dt_ms']:g} | {r['drop_rms_mm']:.2f} / {r['drop_max_mm']:.2f} | {r['drop_peak_fz_N']:.0f} | "
            f"{r['stance_mean_depth_mm']:.3f}, {r['stance_fz_N']:.1f} | {r['walk_com_rms_mm']:.2f} / "
            f"{r['walk_com_max_mm']:.2f} | {r['walk_fz_rms_N']:.1f} | {r['walk_first_td_R_s']:.4f} |"
        )
    if a.out:
        Path(a.out).write_text(
            json.dumps({"reference_dt_ms": ref * 1e3, "muscle_substep_ms": MUSCLE_DT * 1e3, "rows": rows}, indent=1)
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
