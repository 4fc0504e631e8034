"""One generation of the smoke-terrain optimisation on 1 and on N host devices, same state and key.

Prints per-individual distances, energies and fall flags of both as JSON. Launched by
tests/test_sharding.py with XLA_FLAGS=--xla_force_host_platform_device_count=N.
"""

import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np

import reflexjax  # noqa: F401
from reflexjax.config import load_config, override
from reflexjax.optimize import Optimizer

n = int(sys.argv[1])
root = Path(__file__).resolve().parents[2]
cfg = load_config(root / "experiments" / "smoke" / "smoke_terrain.toml")
cfg = override(cfg, "optimizer", population=6)  # 6 worlds on 4 devices: exercises the padding
# 20 steps: long enough for contacts and reflexes, short enough that float rounding has not been amplified
# by the chaotic gait (after 0.5 s energies differ by ~1 %, after 0.2 s by 2e-4; docs/scaling.md)
cfg = override(cfg, "evaluation", duration=float(sys.argv[2]) if len(sys.argv) > 2 else 0.05)
out = {}
with tempfile.TemporaryDirectory() as tmp:
    for devices in (1, n):
        c = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, devices=devices))
        opt = Optimizer(c, Path(tmp) / f"d{devices}")
        host, state = opt.start(False)
        _, _, gen = opt.gen_fn(host.population)
        state, pop, fit, summ = gen(state, opt.key(0, 0))
        out[devices] = {
            "pop": np.asarray(pop).tolist(),
            "distance": np.asarray(summ.distance).tolist(),
            "energy": np.asarray(summ.energy).tolist(),
            "fell": np.asarray(summ.fell).tolist(),
            "steps": np.asarray(summ.steps).tolist(),
            "mean": np.asarray(state.mean).tolist(),
            "fit": np.asarray(fit).tolist(),
        }
print("RESULT " + json.dumps({"n_devices": len(jax.devices()), "runs": out}))
