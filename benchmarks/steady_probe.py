"""How robust is a gait's steadiness? One parameter set from N initial speeds spread over ±SPAN m/s.

Steady walking (spec §7.1) is a threshold on the landmark error d_steady over six steps; a gait near it can be
steady from one initial speed and not from one 0.003 m/s away, as the walking dynamics amplify any difference
(docs/performance.md). This evaluates the set in one batched call of its own config's rollout (the config in the
parameter file's meta), with initial-speed offsets evenly spaced in [−SPAN, +SPAN], and prints how many are
steady, how many fell, the speeds and the steady worlds' walking directions.

    python benchmarks/steady_probe.py experiments/results/walk_1p2_robust/best_params.json --n 16 --span 0.02
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import reflexjax  # noqa: E402,F401  (silences MJX's import message)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("params", nargs="+")
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--span", type=float, default=0.02, help="m/s either side of the config's initial speed")
    a = ap.parse_args()
    import jax
    import jax.numpy as jnp

    from reflexjax import params as prm
    from reflexjax.config import config_from_params_meta
    from reflexjax.evaluate import build_rollout

    offsets = tuple(float(x) for x in np.linspace(-a.span, a.span, a.n))
    for p in a.params:
        cfg = config_from_params_meta(p)
        s = jax.tree.map(
            np.asarray,
            build_rollout(cfg).make_batch_fn(speed_offsets=offsets)(jnp.asarray(prm.load_json(p), jnp.float32)[None]),
        )
        row = {
            "params": p,
            "n": a.n,
            "span_mps": a.span,
            "steady": int(s.steady.sum()),
            "fell": int(s.fell.sum()),
            "speed_mps": [round(float(v), 4) for v in s.speed.reshape(-1)],
            # the steady worlds' walking directions (of v_avg; 0 = straight ahead)
            "walking_direction_deg": [round(float(d), 2) for d in np.degrees(s.walk_direction[s.steady])],
        }
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
