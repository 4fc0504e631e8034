"""Sweep vs one-after-another: wall time per generation and compile time on one device (issue 6).

    python benchmarks/bench_sweep.py experiments/behaviours/sweep_flat.toml \
        --runs walk_0p8,walk_1p8,slope_up_8,slope_down_24 \
        --population 16 --duration 10 --generations 3 --out benchmarks/sweep_bench.json

(a) the runs as one sweep: one batched call per generation over all runs' worlds;
(b) each run alone (its own compiled generation), one after another.
Reports compile (first call) and the median of the following generation calls, block_until_ready each.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import reflexjax  # noqa: E402,F401
from reflexjax.config import override  # noqa: E402
from reflexjax.evaluate import device_name  # noqa: E402
from reflexjax.optimize import Optimizer  # noqa: E402
from reflexjax.sweep import Sweep, load_sweep  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sweep")
    ap.add_argument("--runs", required=True)
    ap.add_argument("--population", type=int, default=16)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--generations", type=int, default=3)
    ap.add_argument("--out", default="benchmarks/sweep_bench.json")
    a = ap.parse_args()
    runs, _ = load_sweep(a.sweep)
    keep = a.runs.split(",")
    runs = [r for r in runs if r.name in keep]
    runs = [
        dataclasses.replace(
            r,
            generations=a.generations + 1,
            cfg=override(
                override(r.cfg, "optimizer", population=a.population, checkpoint_every=1000),
                "evaluation",
                duration=a.duration,
            ),
        )
        for r in runs
    ]
    res = {
        "device": device_name(),
        "runs": [r.name for r in runs],
        "population": a.population,
        "duration_s": a.duration,
        "generations_timed": a.generations,
        "date": time.strftime("%Y-%m-%d"),
    }
    with tempfile.TemporaryDirectory() as tmp:
        sw = Sweep(runs, Path(tmp) / "sweep")
        walls = _time_sweep(sw)
        res["sweep"] = {
            "compile_and_first_s": walls[0],
            "median_generation_s": float(np.median(walls[1:])),
            "generation_walls_s": walls,
            "worlds": sum(r.cfg.optimizer.population * r.cfg.evaluation.scenarios for r in runs),
        }
        alone = {}
        for r in runs:
            opt = Optimizer(r.cfg, Path(tmp) / r.name)
            w = _time_single(opt, a.generations + 1)
            alone[r.name] = {
                "compile_and_first_s": w[0],
                "median_generation_s": float(np.median(w[1:])),
                "generation_walls_s": w,
            }
        res["one_after_another"] = alone
    seq = sum(v["median_generation_s"] for v in alone.values())
    res["sequential_generation_s"] = seq
    res["speedup_per_generation"] = seq / res["sweep"]["median_generation_s"]
    Path(a.out).write_text(json.dumps(res, indent=2))
    print(json.dumps(res, indent=2))


def _time_sweep(sw: Sweep) -> list[float]:
    hosts_states = [o.start(False) for o in sw.opts]
    active = tuple((i, h.population) for i, (h, _) in enumerate(hosts_states))
    fn = sw._gen(active)
    states = tuple(s for _, s in hosts_states)
    walls = []
    for g in range(sw.runs[0].generations):
        keys = tuple(sw.opts[i].key(0, g) for i, _ in active)
        t0 = time.perf_counter()
        states, _, fits, _ = fn(states, keys)
        jax.block_until_ready(fits)
        walls.append(time.perf_counter() - t0)
    return walls


def _time_single(opt: Optimizer, gens: int) -> list[float]:
    host, state = opt.start(False)
    _, _, gen = opt.gen_fn(host.population)
    walls = []
    for g in range(gens):
        t0 = time.perf_counter()
        state, _, fit, _ = gen(state, opt.key(0, g))
        jax.block_until_ready(fit)
        walls.append(time.perf_counter() - t0)
    return walls


if __name__ == "__main__":
    main()
