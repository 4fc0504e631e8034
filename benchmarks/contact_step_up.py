"""A foot sphere on the ground whose ground jumps up 4 cm (a point-contact patch edge): MuJoCo's soft
contact at several damping ratios against the paper's rate-limited spring (spec §1.3; docs/body.md).

Run: PYTHONPATH=. python benchmarks/contact_step_up.py [--step 0.04] [--dt 0.0025]
"""

from __future__ import annotations

import argparse

import mujoco
import numpy as np

from reflexjax.body import SolverSettings, load_mj_model

XML = """<mujoco><option integrator="Euler" cone="pyramidal"><flag eulerdamp="disable"/></option>
<worldbody><body name="ground" mocap="true"><geom type="box" size="1 1 0.5" pos="0 0 -0.5" contype="0"
conaffinity="1"/></body><body pos="0 0 0.01"><joint type="slide" axis="0 0 1"/>
<geom type="sphere" size="0.01" mass="{m}" contype="1" conaffinity="0"/></body></worldbody></mujoco>"""
G = 9.81
K_PAPER, V_MAX = 39240.0, 0.03  # N/m and m/s per contact point (spec §1.3)


def mujoco_step_up(m: float, dampratio: float, step: float, dt: float) -> dict[str, float]:
    model = load_mj_model(settings=SolverSettings(timestep=dt, contact_dampratio=dampratio), xml=XML.format(m=m))
    d = mujoco.MjData(model)
    for _ in range(int(round(2.0 / dt))):
        mujoco.mj_step(model, d)
    rest = float(d.qpos[0])  # sphere bottom height (the ground top is at 0)
    d.mocap_pos[0, 2] = step
    f, z, v, fr = [], [], [], np.zeros(6)
    for _ in range(int(round(0.1 / dt))):
        mujoco.mj_step(model, d)
        fr[:] = 0.0
        if d.ncon:
            mujoco.mj_contactForce(model, d, 0, fr)
        f.append(fr[0])
        z.append(float(d.qpos[0]))
        v.append(float(d.qvel[0]))
    return {"static_pen_mm": -1e3 * rest, "peak_N": max(f), "rise_mps": max(v),
            "above_mm": 1e3 * (max(z) - step), "end_mm": 1e3 * (z[-1] - step)}


def paper_step_up(m: float, step: float, h: float = 1e-5) -> dict[str, float]:
    z = -m * G / K_PAPER
    rest, v, fmax, zmax = z, 0.0, 0.0, z
    for _ in range(int(round(0.1 / h))):
        pen = step - z
        f = max(0.0, K_PAPER * pen * (1.0 - v / V_MAX)) if pen > 0 else 0.0
        v += h * (f / m - G)
        z += h * v
        fmax, zmax = max(fmax, f), max(zmax, z)
    return {"static_pen_mm": -1e3 * rest, "peak_N": fmax, "rise_mps": V_MAX, "above_mm": 1e3 * (zmax - step),
            "end_mm": 1e3 * (z - step)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=float, default=0.04, help="step-up height (m)")
    ap.add_argument("--dt", type=float, default=0.0025, help="MuJoCo time step (s)")
    ap.add_argument("--mass", type=float, default=10.0, help="mass carried by the sphere (kg)")
    a = ap.parse_args()
    print(f"step-up {a.step * 100:g} cm, {a.mass:g} kg, dt {a.dt * 1e3:g} ms; heights relative to the new surface")
    print(f"{'ground':<22} {'static pen mm':>13} {'peak N':>8} {'rise m/s':>9} {'max mm':>8} {'at 0.1 s mm':>12}")
    rows = [(f"MuJoCo dampratio {z:g}", mujoco_step_up(a.mass, z, a.step, a.dt)) for z in (1.0, 2.0, 3.0, 5.0)]
    rows.append(("paper spring", paper_step_up(a.mass, a.step)))
    for name, r in rows:
        print(f"{name:<22} {r['static_pen_mm']:>13.2f} {r['peak_N']:>8.0f} {r['rise_mps']:>9.2f} "
              f"{r['above_mm']:>8.1f} {r['end_mm']:>12.1f}")
    print("(paper spring: the rise speed is at most v_max by construction)")


if __name__ == "__main__":
    main()
