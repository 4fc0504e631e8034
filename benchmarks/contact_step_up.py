"""A foot sphere on the ground whose ground jumps up 4 cm (a point-contact patch edge): MuJoCo's soft
contact at several damping ratios against the paper's rate-limited spring (spec §1.3; docs/body.md).

Run: PYTHONPATH=. python benchmarks/contact_step_up.py [--step 0.04] [--dt 0.0025]
(reflexjax.ground, the paper ground as the rollout integrates it, is the last row.)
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
    return {
        "static_pen_mm": -1e3 * rest,
        "peak_N": max(f),
        "rise_mps": max(v),
        "above_mm": 1e3 * (max(z) - step),
        "end_mm": 1e3 * (z[-1] - step),
    }


def paper_step_up(m: float, step: float, h: float = 1e-5) -> dict[str, float]:
    """The paper's spring on one point, integrated with a 0.01 ms explicit step (the reference)."""
    z = -m * G / K_PAPER
    rest, v, fmax, zmax, vmax = z, 0.0, 0.0, z, 0.0
    for _ in range(int(round(0.1 / h))):
        pen = step - z
        f = max(0.0, K_PAPER * pen * (1.0 - v / V_MAX)) if pen > 0 else 0.0
        v += h * (f / m - G)
        z += h * v
        fmax, zmax, vmax = max(fmax, f), max(zmax, z), max(vmax, v)
    return {
        "static_pen_mm": -1e3 * rest,
        "peak_N": fmax,
        "rise_mps": vmax,
        "above_mm": 1e3 * (zmax - step),
        "end_mm": 1e3 * (z - step),
    }


PAPER_XML = """<mujoco><option timestep="{dt}" integrator="Euler"><flag eulerdamp="disable" contact="disable"
constraint="disable"/></option><worldbody><body name="point" pos="0 0 0.01">{joints}
<geom type="sphere" size="0.01" mass="{m}" contype="0" conaffinity="0"/></body>
<body name="idle" pos="0 0 1"><geom type="sphere" size="0.01" contype="0" conaffinity="0"/></body>
</worldbody></mujoco>"""


def point_on_ground(m: float, dt: float, axes: str = "z", params=None):
    """A body of mass 4 m on slide joints along ``axes`` whose four contact points coincide at its bottom
    (each carries m), for the paper ground as the rollout runs it (``mjx.forward`` → ``ground.contact_step``
    → ``mjx.euler``). Returns ``run(heights (n,), push (n, 3)) -> (qpos, qvel, ΣF (n, 3), stick (n,))``;
    qpos[:, -1] is the points' height (the ground under them is heights[k] at step k)."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from reflexjax import ground as gr

    joints = "".join(f'<joint type="slide" axis="{" ".join("1" if a == c else "0" for c in "xyz")}"/>' for a in axes)
    model = mujoco.MjModel.from_xml_string(PAPER_XML.format(dt=dt, m=4 * m, joints=joints))
    mx = mjx.put_model(model)
    ps = gr.PointSet(
        local=np.zeros((2, 4, 3), np.float32) - np.asarray([0, 0, 0.01], np.float32),
        foot_ids=np.asarray([1, 2], np.int32),
        dof_mask=np.asarray([[True] * len(axes), [False] * len(axes)]),
        root_id=1,
    )
    p = params or gr.GroundParams()

    def step_fn(carry, hp):
        d, g = carry
        h, push = hp
        terrain = (jnp.asarray([-1e4]), h[None], jnp.zeros((0, 3)), jnp.zeros((0, 3)))
        d = mjx.forward(mx, d.replace(xfrc_applied=d.xfrc_applied.at[1, :3].set(push)))
        qacc, g, _ = gr.contact_step(p, ps, mx, d, g, terrain)
        d = mjx.euler(mx, d.replace(qacc=qacc))
        return (d, g), (d.qpos, d.qvel, jnp.sum(g.force, axis=(0, 1)), g.stick[0, 0])

    @jax.jit
    def run(heights, push):
        return jax.lax.scan(step_fn, (mjx.make_data(mx), gr.init_state()), (heights, push))[1]

    return run


def ground_step_up(m: float, step: float, dt: float) -> dict[str, float]:
    """The step-up with ``reflexjax.ground`` at ``dt`` (:func:`point_on_ground`, vertical slide only)."""
    import jax.numpy as jnp

    n_rest, n_up = int(round(2.0 / dt)), int(round(0.1 / dt))
    hs = jnp.concatenate([jnp.zeros(n_rest), jnp.full(n_up, step)])
    qpos, qvel, f, _ = point_on_ground(m, dt)(hs, jnp.zeros((n_rest + n_up, 3)))
    z, v, f = np.asarray(qpos[:, -1]), np.asarray(qvel[:, -1]), np.asarray(f[:, 2]) / 4
    rest = float(z[n_rest - 1])  # point height at rest on the old surface (its top at 0)
    z, v, f = z[n_rest:], v[n_rest:], f[n_rest:]
    return {
        "static_pen_mm": -1e3 * rest,
        "peak_N": float(f.max()),
        "rise_mps": float(v.max()),
        "above_mm": 1e3 * (float(z.max()) - step),
        "end_mm": 1e3 * (float(z[-1]) - step),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=float, default=0.04, help="step-up height (m)")
    ap.add_argument("--dt", type=float, default=0.0025, help="MuJoCo time step (s)")
    ap.add_argument("--mass", type=float, default=10.0, help="mass carried by the sphere (kg)")
    a = ap.parse_args()
    print(f"step-up {a.step * 100:g} cm, {a.mass:g} kg, dt {a.dt * 1e3:g} ms; heights relative to the new surface")
    print(f"{'ground':<22} {'static pen mm':>13} {'peak N':>8} {'rise m/s':>9} {'max mm':>8} {'at 0.1 s mm':>12}")
    rows = [(f"MuJoCo dampratio {z:g}", mujoco_step_up(a.mass, z, a.step, a.dt)) for z in (1.0, 2.0, 3.0, 5.0)]
    rows.append(("paper spring, 0.01 ms", paper_step_up(a.mass, a.step)))
    rows.append((f"reflexjax.ground, {a.dt * 1e3:g} ms", ground_step_up(a.mass, a.step, a.dt)))
    for name, r in rows:
        print(
            f"{name:<22} {r['static_pen_mm']:>13.2f} {r['peak_N']:>8.0f} {r['rise_mps']:>9.2f} "
            f"{r['above_mm']:>8.1f} {r['end_mm']:>12.1f}"
        )
    print("(the paper's spring rises at most at v_max = 0.03 m/s by construction)")


if __name__ == "__main__":
    main()
