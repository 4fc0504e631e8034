"""What one parameter does to a gait: speed, steadiness and cost of transport against single-parameter offsets.

Each named parameter of the set is moved by each offset (in its physical unit, `reflexjax params show`), the
others kept; all sets run in one batched call of the gait's own config's rollout (the config in the parameter
file's meta). One JSON line per set. The table of docs/walking.md ("Step sizes per parameter") is its output:

    python benchmarks/param_scan.py experiments/results/walk_1p2_shipped/best_params.json \\
        --scan theta_tgt=-4,-3,-2,-1,0,1,2,3,4 --scan alpha0_s=-4,-3,-2,-1,1,2,3,4
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import reflexjax  # noqa: E402,F401  (silences MJX's import message)


def _scan(text: str) -> tuple[str, list[float]]:
    name, _, values = text.partition("=")
    return name, [float(v) for v in values.split(",")]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("params")
    ap.add_argument("--scan", type=_scan, action="append", required=True, help="NAME=OFFSET,OFFSET,… (unit)")
    a = ap.parse_args()
    import jax
    import jax.numpy as jnp

    from reflexjax import params as prm
    from reflexjax.config import config_from_params_meta
    from reflexjax.evaluate import build_rollout

    base = np.asarray(prm.load_json(a.params), np.float32)
    sets, labels = [], []
    for name, offsets in a.scan:
        if name not in prm.INDEX:
            print(f"param_scan: unknown parameter {name!r}", file=sys.stderr)
            return 2
        p = prm.PARAMS[prm.INDEX[name]]
        for d in offsets:
            x = base.copy()
            x[..., prm.INDEX[name]] += d / p.scale  # raw multiplier × scale = the physical value
            sets.append(x)
            labels.append((name, d, p.unit))
    s = build_rollout(config_from_params_meta(a.params)).make_batch_fn()(jnp.asarray(np.stack(sets)))
    s = jax.tree.map(np.asarray, s)
    for k, (name, d, unit) in enumerate(labels):
        row = {
            "param": name,
            "offset": d,
            "unit": unit,
            "fell": bool(s.fell[k]),
            "steady": bool(s.steady[k]),
            "speed_mps": round(float(s.speed[k]), 4),
            "d_steady_m": round(float(s.d_steady[k]), 4),
            "cot": round(float(s.cost_of_transport[k]), 3),
        }
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
