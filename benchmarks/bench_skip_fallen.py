"""A generation's wall time with fallen worlds skipped (``[evaluation] skip_fallen``) against running them all.

One batch like a campaign generation: ``--walkers`` worlds of the paper-ground 1.2 m/s gait on flat ground
(they walk the whole evaluation) and ``--fallers`` worlds of the same gait on an ``--grade`` % slope (they
fall within a few seconds), each with its own small parameter noise. For each block size (0 = every world
runs every step) the whole ``make_world_fn`` call is timed after a warm-up, with ``block_until_ready``;
the median of ``--repeats`` calls.

    python benchmarks/bench_skip_fallen.py --walkers 16 --fallers 64 --blocks 0,16,32 --out skip.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from reflexjax import config as cf  # noqa: E402
from reflexjax import params as prm  # noqa: E402
from reflexjax import terrain as tr  # noqa: E402
from reflexjax.evaluate import build_rollout  # noqa: E402
from reflexjax.rollout import Rollout  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "experiments" / "repertoire" / "walk_1p2.toml"
GAIT = ROOT / "experiments" / "results" / "walk_1p2_paper_cpu" / "best_params.json"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--walkers", type=int, default=16)
    ap.add_argument("--fallers", type=int, default=64)
    ap.add_argument("--grade", type=float, default=24.0, help="slope of the fallers' ground (%%)")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--sigma", type=float, default=0.01, help="parameter noise (normalised units)")
    ap.add_argument("--blocks", default="0,16,32")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="")
    a = ap.parse_args()
    cfg = cf.load_config(CONFIG)
    base = build_rollout(cfg, duration=a.duration)
    n = a.walkers + a.fallers
    x0 = np.asarray(prm.load_json(GAIT), np.float32)
    raw = x0[None] + a.sigma * np.random.default_rng(0).standard_normal((n, x0.size)).astype(np.float32)
    scn = jax.tree.map(lambda v: jnp.broadcast_to(v, (n, *jnp.shape(v))), base.scenario())
    slope = tr.gravity(tr.TerrainCfg(kind="slope", grade=a.grade))
    g = np.tile(np.asarray(scn.gravity[:1]), (n, 1))
    g[a.walkers :] = slope
    scn = scn.replace(gravity=jnp.asarray(g))
    raw = jnp.asarray(raw)
    rows = []
    for b in (int(x) for x in a.blocks.split(",")):
        ro = Rollout(base.body, dataclasses.replace(base.cfg, skip_block=b), cfg.initial, base.terrain, base.n_tiles)
        f = ro.make_world_fn()
        t0 = time.perf_counter()
        s = jax.block_until_ready(f(raw, scn))
        first = time.perf_counter() - t0
        times = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            s = jax.block_until_ready(f(raw, scn))
            times.append(time.perf_counter() - t0)
        fall_t = np.asarray(s.fall_time)[np.asarray(s.fell)]
        row = {
            "skip_block": b,
            "worlds": n,
            "wall_s": statistics.median(times),
            "compile_and_first_s": first,
            "fell": int(np.sum(np.asarray(s.fell))),
            "walkers_fell": int(np.sum(np.asarray(s.fell)[: a.walkers])),
            "median_fall_time_s": float(np.median(fall_t)) if fall_t.size else None,
        }
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    dev = jax.devices()[0]
    out = {
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
        "jax": jax.__version__,
        "python": platform.python_version(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        "args": vars(a),
        "rows": rows,
    }
    if a.out:
        Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    print(
        f"{out['device']}, jax {out['jax']}, {out['date']}: {a.walkers} walkers + {a.fallers} on a {a.grade:g} % "
        "slope, "
        f"{a.duration:g} s, median of {a.repeats}\n"
    )
    print("| worlds per block (0 = off) | generation wall (s) | vs off | fell | median fall time (s) |")
    print("|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['skip_block']} | {r['wall_s']:.2f} | {rows[0]['wall_s'] / r['wall_s']:.2f}× | {r['fell']} | "
            f"{r['median_fall_time_s'] if r['median_fall_time_s'] is None else round(r['median_fall_time_s'], 2)} |"
        )


if __name__ == "__main__":
    main()
