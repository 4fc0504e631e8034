"""How many thunks each phase of a control step compiles to: the CPU's cost at small batches.

XLA:CPU runs a compiled program as a sequence of thunks (one per fusion, dot, copy, custom call, ...), each with
a fixed cost of about a microsecond. At batch 16 a step's time is close to its thunk count times that cost
(docs/performance.md). This jits every phase of ``benchmarks/profile_step.py`` alone, vmapped over ``--batch``
worlds, and counts the instructions of the optimised HLO that lie outside fused computations (parameters,
constants, tuples and bitcasts left out; a reduction's scalar ``add`` is counted too, so the counts are upper
bounds; a ``while`` body is counted once).

    python benchmarks/thunk_census.py [--batch 16] [--only "paper ground,mjx.forward"]

Prints one Markdown row per phase: the count and its fusions / dots / copies.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import reflexjax  # noqa: E402,F401  (silences MJX's import message)

SKIP = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast"}
OP = re.compile(r"=\s*\S+(?:\{[^}]*\})?\s+([a-z][\w-]*)\(")


def census(hlo: str) -> Counter:
    """Instruction kinds outside fused computations of an optimised HLO module's text."""
    counts: Counter = Counter()
    for comp in hlo.split("\n\n"):
        head = comp.strip().split("\n")[0]
        fused = "fused_computation" in head or ("wrapped_" in head and "_computation" in head)
        if fused or head.startswith("HloModule"):
            continue
        for line in comp.split("\n")[1:]:
            m = OP.search(line)
            if m and m.group(1) not in SKIP:
                counts[m.group(1)] += 1
    return counts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--warm", type=int, default=200, help="control steps from the initial condition")
    ap.add_argument("--only", default="", help="only the phases whose names start with one of these (comma-separated)")
    a = ap.parse_args()
    import jax
    import jax.numpy as jnp
    import profile_step as ps

    from reflexjax import params as prm
    from reflexjax.config import load_config
    from reflexjax.evaluate import build_rollout

    ro = build_rollout(load_config(ps.CONFIG), duration=1.0)
    raw = jnp.asarray(prm.load_json(ps.PARAMS), jnp.float32)
    ctrl = jax.jit(prm.to_control)(raw)
    scn = ro.scenario()
    st = jax.jit(lambda r: jax.lax.fori_loop(0, a.warm, lambda _, s: ro.step(s, ctrl, scn)[0], ro.init(r)))(raw)
    print(f"{jax.devices()[0].device_kind}, jax {jax.__version__}, batch {a.batch}\n")
    print("| phase | thunks | of which fusions / dots / copies |\n|---|---:|---|")
    for name, fn, args in ps.phases(ro, ctrl, scn, st):
        if name.startswith("loop") or (a.only and not name.startswith(tuple(a.only.split(",")))):
            continue
        bargs = jax.tree.map(lambda x: jnp.broadcast_to(x, (a.batch, *jnp.shape(x))), args)
        c = census(jax.jit(jax.vmap(fn)).lower(*bargs).compile().as_text())
        print(f"| {name} | {sum(c.values())} | {c['fusion']} / {c['dot']} / {c['copy']} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
