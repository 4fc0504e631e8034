"""Evaluate one parameter set on every behaviour of the sweeps in one batched call (issue 6 baseline).

    python benchmarks/behaviour_baseline.py experiments/results/walk_1p2/best_params.json \
        experiments/behaviours/sweep_flat.toml experiments/behaviours/sweep_terrain.toml \
        --out experiments/results/behaviour_baseline.json

Each run contributes its first scenario (its terrain, initial speed, target); the summary and the run's own
objective are recorded per behaviour. This is where every behaviour's optimisation starts from.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import reflexjax  # noqa: E402,F401
from reflexjax import params as prm  # noqa: E402
from reflexjax.evaluate import device_name, summary_dict  # noqa: E402
from reflexjax.sweep import Sweep, load_sweep  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("params")
    ap.add_argument("sweeps", nargs="+")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    runs = []
    for f in a.sweeps:
        runs += load_sweep(f)[0]
    sw = Sweep(runs, Path("/tmp/behaviour_baseline"))
    raw = np.asarray(prm.load_json(a.params), np.float32)
    raws, scns = [], []
    for o in sw.opts:
        r = np.broadcast_to(raw, (2, prm.N_PARAMS)) if sw.asym else raw
        raws.append(jnp.asarray(r)[None])
        scns.append(jax.tree.map(lambda x: x[:1], o.scns))
    t0 = time.perf_counter()
    summ = sw.world(jnp.concatenate(raws), jax.tree.map(lambda *x: jnp.concatenate(x), *scns))
    jax.block_until_ready(summ)
    wall = time.perf_counter() - t0
    out = {
        "params": a.params,
        "device": device_name(),
        "date": time.strftime("%Y-%m-%d"),
        "wall_s_incl_compile": wall,
        "worlds": len(runs),
        "behaviours": {},
    }
    for k, (r, o) in enumerate(zip(runs, sw.opts, strict=True)):
        s = jax.tree.map(lambda x, k=k: np.asarray(x)[k], summ)
        e = o.cfg.evaluation
        out["behaviours"][r.name] = {"terrain": r.cfg.terrain.kind, **summary_dict(s, e.v_tgt, e.cost, e.yaw_weight)}
    Path(a.out).write_text(json.dumps(out, indent=2))
    for name, b in out["behaviours"].items():
        print(
            f"{name:>20}: fell {b['fell']} at {b['fall_time_s']} s, {b['distance_m']:.1f} m, "
            f"steady {b['steady']}, {b['speed_mps']:.2f} m/s"
        )


if __name__ == "__main__":
    main()
