"""What the batched studies share: checks of their options, and one jitted batched call compiled once and timed."""

from __future__ import annotations

import math
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from reflexjax.errors import UserError
from reflexjax.evaluate import device_name


def parse_numbers(text: str, option: str, lo: float = 0.0, hi: float = math.inf) -> list[float]:
    """``"0,2,4"`` → ``[0.0, 2.0, 4.0]``; anything non-numeric, non-finite or outside [lo, hi] is a UserError."""
    items = [s.strip() for s in str(text).split(",")]
    if not items or any(s == "" for s in items):
        raise UserError(f"{option}: expected a comma-separated list of numbers, got {text!r}")
    out = []
    for s in items:
        try:
            v = float(s)
        except ValueError:
            raise UserError(f"{option}: {s!r} is not a number") from None
        if not math.isfinite(v) or not lo <= v <= hi:
            raise UserError(f"{option}: {s!r} must lie in [{lo:g}, {hi:g}]")
        out.append(v)
    if len(set(out)) != len(out):
        raise UserError(f"{option}: values must be distinct, got {text!r}")
    return out


def batch_raw(raw: np.ndarray, n: int) -> jax.Array:
    """``raw`` repeated for ``n`` worlds (leading axis n), float32."""
    r = jnp.asarray(raw, jnp.float32)
    return jnp.broadcast_to(r, (n, *r.shape))


class Timed:
    """A jitted batched function compiled once per argument shapes; every call is timed (compile and run apart).

    The batch size is the leading dimension of the first argument that is a parameter array (``raw``).
    """

    def __init__(self, fn: Any, label: str, sim_s: float):
        self.fn = fn
        self.label = label
        self.sim_s = sim_s
        self._compiled: dict[int, Any] = {}
        self.calls: list[dict[str, float]] = []

    def __call__(self, *args: Any, verbose: bool = True) -> Any:
        n = int(next(a for a in args if isinstance(a, jax.Array) and a.ndim >= 2).shape[0])
        t0 = time.perf_counter()
        if n not in self._compiled:
            self._compiled[n] = self.fn.lower(*args).compile()
        t1 = time.perf_counter()
        out = jax.tree.map(np.asarray, self._compiled[n](*args))
        t2 = time.perf_counter()
        rec = {"worlds": n, "compile_s": t1 - t0, "run_s": t2 - t1, "sim_s": self.sim_s}
        self.calls.append(rec)
        if verbose:
            print(
                f"[{self.label}] one batched call: {n} worlds × {self.sim_s:.2f} s simulated, "
                f"compile {rec['compile_s']:.1f} s, run {rec['run_s']:.1f} s ({device_name()})",
                flush=True,
            )
        return out


def check_number(name: str, value: float, lo: float, hi: float, lo_open: bool = False) -> float:
    """``value`` as a float if it is finite and in [lo, hi] (``(lo, hi]`` with ``lo_open``), else a UserError."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise UserError(f"{name} must be a number, got {value!r}") from None
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
    if not ok:
        raise UserError(f"{name} must be in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {value}")
    return v


def check_duration(duration: float | None, default: float) -> float:
    """``--duration`` (``default`` when None) as simulated s in (0, 3600]."""
    return check_number("--duration", default if duration is None else duration, 0.0, 3600.0, lo_open=True)


def json_number(x: Any) -> Any:
    """JSON-safe number (NaN/inf → None)."""
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(float(x)) else None
    return x
