"""Scale-out (issue 8): the world axis sharded over 4 host devices gives the single-device results."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
from conftest import ROOT


def test_four_host_devices_match_one():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["JAX_PLATFORMS"] = "cpu"
    r = subprocess.run(
        [sys.executable, str(ROOT / "tests" / "scripts" / "shard_compare.py"), "4"],
        capture_output=True,
        text=True,
        timeout=1200,
        env=env,
        cwd=str(ROOT),
    )
    assert r.returncode == 0, r.stderr[-3000:]
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    res = json.loads(line[len("RESULT ") :])
    assert res["n_devices"] == 4
    one, four = res["runs"]["1"], res["runs"]["4"]
    # the same CMA-ES state and key give bit-identical populations (ask runs replicated)
    np.testing.assert_array_equal(one["pop"], four["pop"])
    assert one["fell"] == four["fell"] and one["steps"] == four["steps"]
    # per-world results agree up to float rounding: the SPMD-partitioned program fuses differently, and
    # the walking dynamics amplify last-bit differences over time (docs/scaling.md); after 20 steps:
    np.testing.assert_allclose(one["distance"], four["distance"], rtol=1e-5, atol=1e-6)
    # energy is the most sensitive sum: with jax 0.10.2 (session 5) two of the six worlds reach 1.2e-3 and
    # 1.7e-3 after 20 steps (1e-7 after 5 steps: rounding, amplified); the worlds' energies differ from each
    # other by >= 1.2 %, so 3e-3 still catches any mix-up of worlds across devices
    np.testing.assert_allclose(one["energy"], four["energy"], rtol=3e-3)
    np.testing.assert_allclose(one["fit"], four["fit"], rtol=1e-5)
    # and the CMA-ES update from them
    np.testing.assert_allclose(one["mean"], four["mean"], rtol=1e-5, atol=1e-6)
