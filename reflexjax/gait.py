"""Gait cycles of a recorded run: heel strikes, the cycles between them (spec §7.1, §8).

A heel strike is a rising edge of a leg's contact flag after the leg has been airborne for at least
``min_swing`` s (the rollout's touch-down rule, ``RolloutConfig.min_swing``); a gait cycle runs from one
heel strike of a leg to its next. Pure NumPy: no JAX.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

MIN_SWING = 0.1  # s airborne before a new contact counts as a heel strike (as the rollout's metrics)


@dataclasses.dataclass(frozen=True)
class Cycle:
    """One gait cycle: from the heel strike at row ``i0`` (time ``t0``) to the next one at ``i1``."""

    i0: int
    i1: int
    t0: float
    t1: float

    @property
    def duration(self) -> float:
        return self.t1 - self.t0


def heel_strikes(t: np.ndarray, contact: np.ndarray, min_swing: float = MIN_SWING) -> np.ndarray:
    """Row indices of heel strikes: rising edges of ``contact`` after at least ``min_swing`` s airborne.

    A leg must be seen lifting off first: a leg airborne in the first row gets its first heel strike
    only after its next lift-off (the initial touch-down from the initial condition is no cycle start).
    """
    t = np.asarray(t, float)
    c = np.asarray(contact) > 0.5
    out: list[int] = []
    lift: float | None = None  # time the foot left the ground
    for i in range(1, len(c)):
        if c[i - 1] and not c[i]:
            lift = t[i]
        elif c[i] and not c[i - 1] and lift is not None and t[i] - lift >= min_swing - 1e-9:
            out.append(i)
            lift = None
    return np.asarray(out, dtype=int)


def gait_cycles(trace: Any, leg: int = 0, min_swing: float = MIN_SWING) -> list[Cycle]:
    """Complete gait cycles of ``leg`` (0 = left) between consecutive heel strikes of a trace."""
    t = np.asarray(trace.t, float)
    hs = heel_strikes(t, np.asarray(trace.contact)[:, leg], min_swing)
    return [Cycle(int(a), int(b), float(t[a]), float(t[b])) for a, b in zip(hs[:-1], hs[1:], strict=True)]


def find_cycle(t: np.ndarray, contact: np.ndarray, after: float, min_swing: float = MIN_SWING) -> Cycle | None:
    """The first gait cycle of ``contact`` (one leg) that starts at or after ``after`` s, or None."""
    t = np.asarray(t, float)
    hs = heel_strikes(t, contact, min_swing)
    hs = hs[t[hs] >= after - 1e-9]
    if len(hs) < 2:
        return None
    return Cycle(int(hs[0]), int(hs[1]), float(t[hs[0]]), float(t[hs[1]]))
