"""Neural transmission delays as ring buffers carried in the rollout state (spec §3).

A :class:`DelayLine` is one ring buffer of ``C`` channels, each with its own whole-step delay ``d_c``
(static Python ints, kept out of the pytree):

    y_t[c] = x_{t - d_c}[c]   for t >= d_c,        y_t[c] = init[c]   for t < d_c,

where ``t`` counts the calls of :func:`delay_step` and ``d_c = 0`` returns ``x_t[c]`` itself. The buffer
holds the last ``max(d)`` inputs; one step reads all channels with a single vectorised gather *before*
writing the new input, so ``d_c = max(d)`` reads the slot that is about to be overwritten.

Delays in seconds are converted to steps by :func:`steps_for`, which refuses a control step that does
not divide the delay exactly (spec §2.1 MJX note, §4.8 item 5).
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from reflexjax.errors import UserError

# --- spec §3 one-way delays (s)
T_S = 2.5e-3  #: spinal cord <-> hip level (HAB, HAD, HFL, GLU, HAM, RF; thigh load sensor)
T_M = 5e-3  #: spinal cord <-> knee level (VAS, BFSH; ground-contact flag)
T_L = 10e-3  #: spinal cord <-> ankle level (GAS, SOL, TA)
T_SS = 15e-3  #: spinal cord <-> supraspinal (LongLoopDelay / 2 in [SG])

# --- afferent delays of the body-level signals entering the spinal cord (spec §3)
T_LOAD = T_S  #: leg load F̂_ℓ
T_CONTACT = T_M  #: stance (contact) flag
T_TRUNK = T_SS + T_S  #: trunk θ, θ̇, θ_f, θ̇_f (17.5 ms)
T_TARGET = T_SS + T_S  #: body-frame target leg angles α^s_tgt, α^f_tgt (17.5 ms)

#: per-muscle afferent = efferent delay (s), muscle order HAB, HAD, HFL, GLU, HAM, RF, VAS, BFSH, GAS, SOL, TA
MUSCLE_DELAY_S: np.ndarray = np.array([T_S] * 6 + [T_M] * 2 + [T_L] * 3, dtype=np.float64)
MUSCLE_DELAY_S.setflags(write=False)

#: symbolic names of the delay levels, used in error messages
DELAY_NAMES: dict[float, str] = {T_S: "t_s", T_M: "t_m", T_L: "t_l", T_SS: "t_ss", T_SS + T_S: "t_ss + t_s"}

_REL_TOL = 1e-6


def _delay_name(delay_s: float) -> str:
    for value, label in DELAY_NAMES.items():
        if abs(value - delay_s) <= _REL_TOL * value:
            return label
    return ""


def steps_for(delay_s: float, dt: float, name: str | None = None) -> int:
    """Number of control steps that realise ``delay_s`` exactly at step ``dt`` (both in s).

    Raises :class:`UserError` when ``dt <= 0``, ``delay_s < 0`` or ``delay_s / dt`` is not a whole number
    (relative tolerance 1e-6, so 17.5 ms / 0.5 ms = 35 despite rounding). ``name`` labels the delay in the
    message (default: the spec symbol of §3 if ``delay_s`` is one, else empty).
    """
    delay_s = float(delay_s)
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0.0:
        raise UserError(f"control step must be positive, got {dt * 1e3:g} ms")
    if not np.isfinite(delay_s) or delay_s < 0.0:
        raise UserError(f"delay must be non-negative, got {delay_s * 1e3:g} ms")
    n = round(delay_s / dt)
    if abs(n * dt - delay_s) > _REL_TOL * max(delay_s, dt):
        label = name if name is not None else _delay_name(delay_s)
        label = f" {label}" if label else ""
        raise UserError(
            f"control step {dt * 1e3:g} ms cannot realise the {delay_s * 1e3:g} ms delay{label} "
            "(needs a whole number of steps)"
        )
    return int(n)


def muscle_delay_steps(dt: float) -> tuple[int, ...]:
    """Per-muscle delay in steps (11,) for control step ``dt`` (spec §3); raises :class:`UserError`."""
    names = ("t_s",) * 6 + ("t_m",) * 2 + ("t_l",) * 3
    return tuple(steps_for(d, dt, n) for d, n in zip(MUSCLE_DELAY_S, names, strict=True))


@struct.dataclass
class DelayLine:
    """Ring buffer of ``C`` channels with static per-channel delays (spec §3).

    ``buf`` has shape ``(L, C, ...)`` with ``L = max(1, max(delays))``; ``idx`` is the slot the next
    input is written to; ``delays`` (static, not a pytree leaf) holds ``d_c`` in steps.
    """

    buf: jax.Array
    idx: jax.Array
    delays: tuple[int, ...] = struct.field(pytree_node=False, default=())


def _check_delays(delays: Sequence[int]) -> tuple[int, ...]:
    out = tuple(int(d) for d in delays)
    if any(d < 0 for d in out) or any(int(d) != d for d in delays):
        raise ValueError(f"delays must be non-negative whole numbers of steps, got {tuple(delays)}")
    return out


def delay_init(delays: Sequence[int], init: jax.typing.ArrayLike) -> DelayLine:
    """A :class:`DelayLine` whose outputs are ``init`` (shape ``(C, ...)``) until each delay has elapsed.

    ``delays`` are whole steps per channel (length ``C``), e.g. from :func:`steps_for`. The spec's buffer
    initial values (§3, §6.2) are the caller's choice: lengths 1, velocities/forces 0, stimulations S0.
    """
    d = _check_delays(delays)
    init = jnp.asarray(init)
    if init.ndim == 0 or init.shape[0] != len(d):
        raise ValueError(f"init must have a leading channel axis of size {len(d)}, got shape {init.shape}")
    length = max(1, max(d, default=0))
    buf = jnp.broadcast_to(init, (length, *init.shape))
    return DelayLine(buf=jnp.array(buf), idx=jnp.zeros((), jnp.int32), delays=d)


def delay_step(
    line: DelayLine, x: jax.typing.ArrayLike, delays: Sequence[int] | None = None
) -> tuple[DelayLine, jax.Array]:
    """Push ``x`` (shape ``(C, ...)``) and return ``(line, y)`` with ``y[c] = x_{t - d_c}[c]`` (spec §3).

    ``delays`` may be passed for clarity; it must equal the static ``line.delays``.
    """
    if delays is not None and _check_delays(delays) != line.delays:
        raise ValueError(f"delays {tuple(delays)} do not match the line's delays {line.delays}")
    d = np.asarray(line.delays, dtype=np.int32)
    length, n_ch = line.buf.shape[0], line.buf.shape[1]
    x = jnp.asarray(x, line.buf.dtype)
    if x.shape != line.buf.shape[1:]:
        raise ValueError(f"input shape {x.shape} does not match the line's channels {line.buf.shape[1:]}")
    rows = jnp.mod(line.idx - jnp.asarray(d), length)
    y = line.buf[rows, jnp.arange(n_ch)]  # read before write: d_c = L reads the oldest slot
    if np.any(d == 0):
        zero = jnp.asarray((d == 0).reshape((n_ch,) + (1,) * (x.ndim - 1)))
        y = jnp.where(zero, x, y)
    buf = line.buf.at[line.idx].set(x)
    return line.replace(buf=buf, idx=jnp.mod(line.idx + 1, length)), y
