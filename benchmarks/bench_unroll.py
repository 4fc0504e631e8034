"""Muscle sub-step loop: rolled (a ``lax.scan`` of 25 iterations inside every control step) vs unrolled.

    python benchmarks/bench_unroll.py experiments/behaviours/walk_1p2_gpu.toml --batch 64 --duration 2 --unroll 1,25

``--substeps 5,1`` adds coarser muscle sub-steps as a timing reference (how much of a control step the
muscle loop costs). Per setting: compile time, then the median of 3 calls of one batched rollout
(block_until_ready), ms per control step and world-steps/s, and the distance of world 0 (rounding differs
between the two loops).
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
from reflexjax.config import init_params_path, load_config, override  # noqa: E402
from reflexjax.evaluate import build_rollout, device_name  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--unroll", default="1,25")
    ap.add_argument(
        "--substeps",
        help="comma-separated muscle_substeps to time as well (timing reference only: the "
        "shipped gaits use the config's value)",
    )
    ap.add_argument("--out")
    a = ap.parse_args()
    cfg = override(load_config(a.config), "evaluation", duration=a.duration)
    start = init_params_path(cfg)
    raw = prm.default_raw() if start is None else prm.load_json(start)
    pop = jnp.asarray(np.broadcast_to(raw, (a.batch, prm.N_PARAMS)), jnp.float32)
    rows = []
    subs = [cfg.body.muscle_substeps] + [int(x) for x in (a.substeps or "").split(",") if x]
    settings = [(n, u) for n in dict.fromkeys(subs) for u in (int(x) for x in a.unroll.split(",")) if u <= n]
    for n, u in settings:
        ro = build_rollout(override(cfg, "body", muscle_substeps=n, muscle_unroll=u))
        fn = ro.make_batch_fn()
        t0 = time.perf_counter()
        s = jax.block_until_ready(fn(pop))
        first = time.perf_counter() - t0
        walls = []
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(pop))
            walls.append(time.perf_counter() - t0)
        w = float(np.median(walls))
        steps = int(np.asarray(s.steps_executed)[0])
        rows.append(
            {
                "muscle_substeps": n,
                "unroll": u,
                "compile_and_first_s": first,
                "median_s": w,
                "ms_per_step": 1e3 * w / steps,
                "world_steps_per_s": a.batch * steps / w,
                "distance_world0": float(np.asarray(s.distance)[0]),
                "fell_world0": bool(np.asarray(s.fell)[0]),
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    res = {
        "device": device_name(),
        "config": a.config,
        "batch": a.batch,
        "duration_s": a.duration,
        "muscle_substeps": cfg.body.muscle_substeps,
        "date": time.strftime("%Y-%m-%d"),
        "rows": rows,
    }
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
