"""Sub-step study for the explicit MTU integrator of ``reflexjax.muscle`` (results: docs/muscle.md).

For each control step dt ∈ {0.5, 1, 1.25, 2.5} ms and each number of sub-steps n_sub, the 22 MTUs are
driven through four scenarios and compared with a float64 reference run with the same dt and
the same joint-angle path (φ_k + φ̇_k t inside each control step, as in the rollout, with φ̇_k the
secant slope so that the path is continuous) but a sub-step of
0.05 ms (``--ref``):

* ``static``: a 4×4×4×4 grid of joint angles spanning the soft limits (roll −15…50°, hip 90…230°,
  knee 30…175°, ankle 70…130°; the right leg walks the grid in reverse order), constant stimulation
  0.01 / 0.05 / 0.3 / 1, starting from :func:`reflexjax.muscle.init_state` (tendon at slack);
* ``random``: the same angle grid ×4, stimulation piecewise constant over 10 ms blocks, half of the
  worlds uniform in [0.01, 1], half bang-bang {0.01, 1};
* ``brisk`` / ``fast``: every joint follows φ(t) = c + a sin(ωt + ψ) over 90 % of its soft-limit range
  with peak speed a·ω = 8 rad/s (about the fastest joint of normal walking) / 20 rad/s, random phases,
  random stimulation as above.

Tested runs are float32 (the GPU precision) and use ``step(..., dt, n_sub)`` itself (through
``muscle._step_trace``, which also returns F̃ at every sub-step). Reported per (dt, n_sub):

* max |F − F_ref|/F_max over all worlds, muscles and control steps (%), per scenario;
* the max error of the step-mean joint torque (N m);
* the largest sub-step zig-zag of F̃, min(|ΔF̃_i|, |ΔF̃_i+1|) where the increment reverses sign (% F_max):
  the amplitude of sub-step oscillation, which sampling at the control steps alone would alias away
  (a smooth solution reverses only at turning points, where both increments are tiny);
* the share of muscle-runs that chatter (zig-zag > 0.1 % F_max) and that oscillate (> 1 % F_max), per
  scenario;
* smooth = no muscle-run chatters; stable = all finite, none oscillates and max force error ≤ 5 %.

Run: ``python benchmarks/muscle_substep.py`` (CPU: ≈ 5 min per control step with the default 0.05 ms
reference; ``--quick`` for a smaller grid, ``--dt 2.5`` for one control step, ``--ref 0.01`` for the
finer reference used in docs/muscle.md, ``--timing 4096`` to time one step of 4096 worlds instead).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from functools import partial
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a plain checkout

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from reflexjax import muscle as M  # noqa: E402

DEG = math.pi / 180.0
LIMITS = np.array([[-15.0, 50.0], [90.0, 230.0], [30.0, 175.0], [70.0, 130.0]]) * DEG  # (4, 2)
CONTROL_DT_MS = (0.5, 1.0, 1.25, 2.5)
N_SUB = (1, 2, 4, 5, 8, 10, 20, 25, 40, 50, 100)
REF_DT_SUB_MS = 0.05
BLOCK_S = 0.01  # stimulation block length of the random scenarios
CHATTER = 0.1  # a muscle-run chatters if F̃ zig-zags between sub-steps by more than this (% F_max)
OSCILLATION = 1.0  # ... and oscillates if by more than this (% F_max)
STABLE_ERR = 5.0  # allowed max force error (% F_max)
SCENARIOS = ("static", "random", "brisk", "fast")


def _pose_grid(n: int) -> np.ndarray:
    """(n⁴, 2, 4) joint angles; the left leg walks the grid forwards, the right leg backwards."""
    axes = [np.linspace(lo, hi, n) for lo, hi in LIMITS]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 4)
    return np.stack([g, g[::-1]], axis=1)


def _random_blocks(rng: np.random.Generator, n_blocks: int, batch: int) -> np.ndarray:
    """(n_blocks, batch, 2, 11) stimulations: first half uniform in [0.01, 1], second half bang-bang."""
    u = rng.uniform(0.01, 1.0, size=(n_blocks, batch, 2, 11))
    b = np.where(rng.uniform(size=u.shape) < 0.5, 0.01, 1.0)
    half = batch // 2
    return np.concatenate([u[:, :half], b[:, half:]], axis=1)


def scenarios(n_grid: int, n_fast: int, seed: int = 0) -> dict[str, dict[str, np.ndarray | float]]:
    """Per scenario: path centre c, amplitude a, angular frequency w, phase psi (B, 2, 4); stimulation
    blocks (n_blocks, B, 2, 11); duration T (s)."""
    rng = np.random.default_rng(seed)
    poses = _pose_grid(n_grid)
    levels = np.array([0.01, 0.05, 0.3, 1.0])
    out: dict[str, dict[str, np.ndarray | float]] = {}
    c = np.repeat(poses, len(levels), axis=0)
    stim = np.tile(levels, len(poses))[None, :, None, None] * np.ones((1, 1, 2, 11))
    z = np.zeros_like(c)
    out["static"] = {"c": c, "a": z, "w": z, "psi": z, "blocks": stim, "T": 0.2}
    c = np.repeat(poses, 4, axis=0)
    z = np.zeros_like(c)
    out["random"] = {"c": c, "a": z, "w": z, "psi": z, "blocks": _random_blocks(rng, 30, len(c)), "T": 0.3}
    amp = 0.45 * (LIMITS[:, 1] - LIMITS[:, 0])
    for name, speed in (("brisk", 8.0), ("fast", 20.0)):
        c = np.broadcast_to(LIMITS.mean(axis=1), (n_fast, 2, 4)).copy()
        a = np.broadcast_to(amp, (n_fast, 2, 4)).copy()
        psi = rng.uniform(0.0, 2.0 * math.pi, size=(n_fast, 2, 4))
        blocks = _random_blocks(rng, 30, n_fast)
        out[name] = {"c": c, "a": a, "w": speed / a, "psi": psi, "blocks": blocks, "T": 0.3}
    return out


@partial(jax.jit, static_argnames=("dt", "n_sub", "n_steps", "dtype"))
def simulate(
    c: jax.Array,
    a: jax.Array,
    w: jax.Array,
    psi: jax.Array,
    blocks: jax.Array,
    dt: float,
    n_sub: int,
    n_steps: int,
    dtype: str,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """F̃ at the end of every control step (n_steps, B, 2, 11), step-mean torque (n_steps, B, 2, 4), and
    the largest sub-step zig-zag of F̃ (B, 2, 11): min(|ΔF̃_i|, |ΔF̃_i+1|) where ΔF̃ reverses sign."""
    dtype = jnp.dtype(dtype)
    n_blocks = blocks.shape[0]

    def control(carry, k):
        state, zig, prev, dprev = carry
        t = k * dt
        phi = c + a * jnp.sin(w * t + psi)
        dphi = ((c + a * jnp.sin(w * (t + dt) + psi) - phi) / dt).astype(dtype)  # secant: continuous path
        phi = phi.astype(dtype)
        blk = jnp.minimum(jnp.floor(t / BLOCK_S + 1e-9).astype(jnp.int32), n_blocks - 1)
        state, out, trace = M._step_trace(state, blocks[blk].astype(dtype), phi, dphi, dt, n_sub)
        seq = jnp.concatenate([prev[None], trace], axis=0)  # F̃ at consecutive sub-step starts
        d = jnp.concatenate([dprev[None], jnp.diff(seq, axis=0)], axis=0)
        z = jnp.where(d[1:] * d[:-1] < 0.0, jnp.minimum(jnp.abs(d[1:]), jnp.abs(d[:-1])), 0.0)
        carry = (state, jnp.maximum(zig, z.max(axis=0)), trace[-1], d[-1])
        return carry, (out.F_norm.astype(jnp.float32), out.torque.astype(jnp.float32))

    s0 = M.init_state(c + a * jnp.sin(psi))
    s0 = M.MuscleState(A=s0.A.astype(dtype), lce=s0.lce.astype(dtype))
    zero = jnp.zeros_like(s0.A)
    carry0 = (s0, zero, zero, zero)
    (_, zig, _, _), (F, tau) = jax.lax.scan(control, carry0, jnp.arange(n_steps, dtype=jnp.float64))
    return F, tau, zig


def _clean(x: np.ndarray) -> np.ndarray:
    return np.nan_to_num(x, nan=1e6, posinf=1e6, neginf=-1e6)


def _metrics(run: tuple[np.ndarray, ...], ref: tuple[np.ndarray, ...]) -> dict[str, float | bool | str]:
    (F, tau, zig), (Fr, taur, _) = run, ref
    err = np.abs(_clean(F) - Fr) * 100.0
    worst = np.unravel_index(np.argmax(err.max(axis=0)), err.shape[1:])
    zig = _clean(zig) * 100.0
    return {
        "finite": bool(np.isfinite(F).all() and np.isfinite(tau).all() and np.isfinite(zig).all()),
        "max": float(err.max()),
        "tau": float(np.abs(_clean(tau) - taur).max()),
        "zig": float(zig.max()),
        "chatter": float(np.mean(zig > CHATTER) * 100.0),
        "osc": float(np.mean(zig > OSCILLATION) * 100.0),
        "worst": M.NAMES[worst[-1]],
    }


def timing(batch: int, dt_ms: float, reps: int = 200) -> None:
    """Wall time of one float32 ``step`` for ``batch`` worlds, per n_sub, scan rolled vs. fully unrolled."""
    rng = np.random.default_rng(1)
    phi = jnp.asarray(np.broadcast_to(M.PHI_STANDING, (batch, 2, 4)), jnp.float32)
    stim = jnp.asarray(rng.uniform(0.01, 1.0, size=(batch, 2, 11)), jnp.float32)
    dphi = jnp.zeros_like(phi)
    print(f"\n{jax.devices()[0].device_kind}: one step of {batch} worlds, dt = {dt_ms} ms\n")
    print("| n_sub | dt_sub (ms) | µs/step (scan) | µs/step (unrolled) |")
    print("|---|---|---|---|")
    for n_sub in (1, 5, 10, 20, 25, 50):
        row = []
        for unroll in (1, True):
            f = jax.jit(lambda s, n=n_sub, u=unroll: M.step(s, stim, phi, dphi, dt_ms * 1e-3, n, unroll=u)[0])
            s0 = M.init_state(phi)
            s1 = jax.block_until_ready(f(s0))
            t = time.perf_counter()
            for _ in range(reps):
                s1 = f(s1)
            jax.block_until_ready(s1)
            row.append((time.perf_counter() - t) / reps * 1e6)
        print(f"| {n_sub} | {dt_ms / n_sub:.4g} | {row[0]:.1f} | {row[1]:.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3-point angle grid, 128 worlds per moving scenario")
    ap.add_argument("--dt", type=float, nargs="*", default=list(CONTROL_DT_MS), help="control steps (ms)")
    ap.add_argument("--ref", type=float, default=REF_DT_SUB_MS, help="reference sub-step (ms)")
    ap.add_argument("--timing", type=int, default=0, metavar="B", help="only time one step of B worlds")
    args = ap.parse_args()
    if args.timing:
        timing(args.timing, max(args.dt))
        return
    sc = scenarios(3 if args.quick else 4, 128 if args.quick else 512)
    results: dict[tuple[float, int], dict[str, dict]] = {}
    t0 = time.time()
    for dt_ms in args.dt:
        dt = dt_ms * 1e-3
        n_ref = round(dt_ms / args.ref)
        for name in SCENARIOS:
            s = sc[name]
            arrays = [jnp.asarray(s[k]) for k in ("c", "a", "w", "psi", "blocks")]
            n_steps = round(s["T"] / dt)
            ref = simulate(*arrays, dt=dt, n_sub=n_ref, n_steps=n_steps, dtype="float64")
            ref = tuple(np.asarray(x) for x in ref)
            for n_sub in [n for n in N_SUB if n < n_ref] + [n_ref]:  # n_ref in float32: round-off floor
                run = simulate(*arrays, dt=dt, n_sub=n_sub, n_steps=n_steps, dtype="float32")
                results.setdefault((dt_ms, n_sub), {})[name] = _metrics(tuple(np.asarray(x) for x in run), ref)
        print(f"# dt = {dt_ms} ms done after {time.time() - t0:.0f} s", flush=True)
        print_table({k: v for k, v in results.items() if k[0] == dt_ms}, args.ref)


def print_table(results: dict[tuple[float, int], dict[str, dict]], ref_ms: float) -> None:
    """Markdown table of the study (one row per (dt, n_sub))."""
    print(
        f"\nreference: float64, dt_sub = {ref_ms} ms; tested: float32; per-scenario columns are "
        f"{' / '.join(SCENARIOS)}\n"
    )
    print(
        "| dt (ms) | n_sub | dt_sub (ms) | max force error (% F_max) | max torque error (N m) | "
        "max zig-zag (% F_max) | runs > 0.1 % zig-zag (%) | runs > 1 % zig-zag (%) | worst muscle | "
        "smooth | stable |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for (dt_ms, n_sub), ms in sorted(results.items()):
        errs = " / ".join(f"{ms[n]['max']:.3g}" for n in SCENARIOS)
        chat = " / ".join(f"{ms[n]['chatter']:.2g}" for n in SCENARIOS)
        osc = " / ".join(f"{ms[n]['osc']:.2g}" for n in SCENARIOS)
        tau = max(m["tau"] for m in ms.values())
        zig = max(m["zig"] for m in ms.values())
        worst = max(ms.values(), key=lambda m: m["max"])["worst"]
        stable = all(m["finite"] and m["osc"] == 0.0 and m["max"] <= STABLE_ERR for m in ms.values())
        smooth = stable and all(m["chatter"] == 0.0 for m in ms.values())
        print(
            f"| {dt_ms:g} | {n_sub} | {dt_ms / n_sub:.4g} | {errs} | {tau:.3g} | {zig:.3g} | {chat} | {osc} | "
            f"{worst} | {'yes' if smooth else 'no'} | {'yes' if stable else 'no'} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
