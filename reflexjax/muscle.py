"""Geyer–Herr muscle–tendon units, all 22 of them at once (spec §2).

Every function here is pure JAX, jit- and vmap-able, and broadcasts over leading batch axes.
Shapes follow docs/ARCHITECTURE.md: joint angles ``phi`` are ``(..., 2, 4)`` (leg L/R; joints roll,
hip, knee, ankle as paper angles φ in rad, standing = 0, π, π, π/2), muscle arrays ``(..., 2, 11)``
(muscle order :data:`NAMES`), moment arms ``(..., 2, 11, 4)``.

Model (spec §2.1): CE ∥ PE ∥ BE in series with SE, no pennation in the force balance, activation
τ dA/dt = S − A, CE velocity from the inverse force–velocity law applied to the force balance
f_se = (A f_l + f_pe) f_v − f_be. Geometry (spec §2.3, Table 4): constant or cosine moment arms per
(muscle, joint) pair, length changes scaled by ρ, joint torque τ_j = −Σ_m σ_mj r_mj F_m.

Choices the spec leaves open (also listed in docs/muscle.md):

* Activation is integrated exactly for a stimulation held constant over a sub-step,
  A ← A + (S − A)(1 − e^{−h/τ}); the CE length by explicit Euler, l_ce ← l_ce + h v_ce, with the
  increments of one step Kahan-summed (float32 would otherwise drop increments below one ulp).
* The force-balance denominator is guarded as max(A f_l + f_pe, ε) with ε = 1e-8 (spec §11 item 9).
* l_ce is clipped to [0.1, 3]·l_opt after every sub-step (physiological l̃ stays within ≈ 0.3–1.5
  inside the soft joint limits), so a drifting or overshooting state can never leave the domain where
  all force laws are finite; :func:`init_state` clips to [1 − w, 3]·l_opt. Stimulation is clipped to [0, 1].
* :func:`step` evaluates forces at the start of each sub-step (left Riemann sum for the mean torque)
  and reports :class:`MuscleOut` for the state and joint angles at the *end* of the step.
* Explicit Euler needs small sub-steps (≈ 0.1 ms for walking, ≤ 0.025 ms for 20 rad/s eccentric
  stretch): see the stiffness analysis and the measured table in docs/muscle.md.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

Array = jax.Array
ArrayLike = Any

__all__ = [
    "A0",
    "ATTACHMENTS",
    "BFSH",
    "C_FL",
    "EPS",
    "EPS_REF",
    "F_MAX",
    "GAS",
    "GLU",
    "HAB",
    "HAD",
    "HAM",
    "HFL",
    "JOINTS",
    "K_FV",
    "LCE_MAX_NORM",
    "LCE_MIN_NORM",
    "L_OPT",
    "L_SLACK",
    "MASS",
    "NAMES",
    "N_ECC",
    "PHI_STANDING",
    "RF",
    "SOL",
    "SPANS",
    "TA",
    "TAU_ACT",
    "TYPE1",
    "VAS",
    "V_MAX",
    "W_FL",
    "Attachment",
    "MuscleOut",
    "MuscleState",
    "activation_update",
    "f_be",
    "f_l",
    "f_pe",
    "f_se",
    "fv_forward",
    "fv_inverse",
    "init_state",
    "joint_torques",
    "moment_arms",
    "mtu_length",
    "standing_card",
    "step",
    "step_lmtu",
]

# --- names and indices -------------------------------------------------------------------------------

#: Muscle order of every (…, 11) axis (docs/ARCHITECTURE.md).
NAMES: tuple[str, ...] = ("HAB", "HAD", "HFL", "GLU", "HAM", "RF", "VAS", "BFSH", "GAS", "SOL", "TA")
HAB, HAD, HFL, GLU, HAM, RF, VAS, BFSH, GAS, SOL, TA = range(11)
#: Joint order of every (…, 4) axis: paper angles φ_r, φ_h, φ_k, φ_a.
JOINTS: tuple[str, ...] = ("roll", "hip", "knee", "ankle")
ROLL, HIP, KNEE, ANKLE = range(4)
#: Standing pose φ = (0, π, π, π/2) (spec §1.2).
PHI_STANDING = np.array([0.0, math.pi, math.pi, 0.5 * math.pi])

# --- per-muscle parameters, spec §2.2 (Table 3 and [SG] masses / type-I fractions) -------------------

F_MAX = np.array([3000.0, 4500.0, 2000.0, 1500.0, 3000.0, 1200.0, 6000.0, 350.0, 1500.0, 4000.0, 800.0])
"""Maximum isometric force F_max (N)."""
V_MAX = np.array([12.0, 12.0, 12.0, 12.0, 12.0, 12.0, 12.0, 12.0, 12.0, 6.0, 12.0])
"""Maximum shortening velocity v_max (l_opt/s)."""
L_OPT = np.array([0.09, 0.10, 0.11, 0.11, 0.10, 0.08, 0.08, 0.12, 0.05, 0.04, 0.06])
"""Optimal CE length l_opt (m)."""
L_SLACK = np.array([0.07, 0.18, 0.10, 0.13, 0.31, 0.35, 0.23, 0.10, 0.40, 0.26, 0.24])
"""Tendon (SE) slack length l_slack (m)."""
MASS = np.array([1.145, 1.91, 1.87, 1.4, 1.82, 1.0, 2.91, 2.0, 0.45, 1.36, 0.29])
"""Muscle mass (kg) for the metabolic models (RF and BFSH marked "unknown" in [SG])."""
TYPE1 = np.array([0.5, 0.5, 0.5, 0.5, 0.44, 0.5, 0.5, 0.5, 0.54, 0.81, 0.7])
"""Type-I (slow-twitch) fibre fraction."""

# --- shared constants, spec §2.1 ---------------------------------------------------------------------

W_FL = 0.56  # width w of the force–length curve
C_FL = 0.05  # residual force factor c of f_l at l̃ = 1 ± w
LN_C = math.log(C_FL)
N_ECC = 1.5  # eccentric force enhancement N
K_FV = 5.0  # curvature K of the force–velocity law
EPS_REF = 0.04  # SE reference strain
TAU_ACT = 0.01  # activation time constant τ (s)
A0 = 0.01  # pre-activation A(0)
EPS = 1e-8  # force-balance denominator guard (spec §11 item 9)
LCE_MIN_NORM = 0.1  # safe range of l̃ enforced after every sub-step
LCE_MAX_NORM = 3.0
_ECC_A = 7.56 * K_FV  # 7.56 K of the eccentric branch
_STEEP = 0.01  # slope dṽ*/df_v of the continuation beyond f_v = N

# --- attachment table, spec §2.3 (Table 4) -----------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Attachment:
    """One (muscle, joint) column of spec Table 4 (angles in deg, arms in cm as printed).

    A constant arm has ``r0_cm``; a cosine arm r(φ) = r_max cos(k(φ − φ_max)) has ``r_max_cm``,
    ``r_min_cm``, ``phi_max_deg``, ``phi_min_deg``. ``sigma`` = +1 if the MTU lengthens when φ grows.
    """

    muscle: int
    joint: int
    phi0_deg: float
    rho: float
    sigma: int
    r0_cm: float | None = None
    r_max_cm: float | None = None
    r_min_cm: float | None = None
    phi_max_deg: float | None = None
    phi_min_deg: float | None = None

    @property
    def variable(self) -> bool:
        """True for a cosine (angle-dependent) moment arm."""
        return self.r0_cm is None

    @property
    def k(self) -> float:
        """k = arccos(r_min/r_max)/(φ_min − φ_max) in rad/rad (cosine arms only, else 1)."""
        if not self.variable:
            return 1.0
        return math.acos(self.r_min_cm / self.r_max_cm) / math.radians(self.phi_min_deg - self.phi_max_deg)


def _const(m: int, j: int, r0: float, phi0: float, rho: float, sigma: int) -> Attachment:
    return Attachment(m, j, phi0, rho, sigma, r0_cm=r0)


def _cos(
    m: int, j: int, rmax: float, rmin: float, pmax: float, pmin: float, phi0: float, rho: float, sigma: int
) -> Attachment:
    return Attachment(m, j, phi0, rho, sigma, r_max_cm=rmax, r_min_cm=rmin, phi_max_deg=pmax, phi_min_deg=pmin)


#: The 14 columns of spec Table 4, in the printed order.
ATTACHMENTS: tuple[Attachment, ...] = (
    _const(HAB, ROLL, 6.0, 10.0, 0.7, -1),
    _const(HAD, ROLL, 3.0, 15.0, 1.0, +1),
    _const(HFL, HIP, 8.0, 160.0, 0.5, +1),
    _const(GLU, HIP, 8.0, 120.0, 0.5, -1),
    _const(HAM, HIP, 8.0, 150.0, 0.5, -1),
    _const(RF, HIP, 8.0, 170.0, 0.3, +1),
    _const(HAM, KNEE, 5.0, 180.0, 0.5, +1),
    _cos(RF, KNEE, 6.0, 4.0, 165.0, 45.0, 125.0, 0.5, -1),
    _cos(VAS, KNEE, 6.0, 4.0, 165.0, 45.0, 120.0, 0.6, -1),
    _const(BFSH, KNEE, 4.0, 160.0, 0.7, +1),
    _cos(GAS, KNEE, 5.0, 2.0, 140.0, 45.0, 165.0, 0.7, +1),
    _cos(GAS, ANKLE, 6.0, 2.0, 100.0, 180.0, 80.0, 0.7, -1),
    _cos(SOL, ANKLE, 6.0, 2.0, 100.0, 180.0, 90.0, 0.5, -1),
    _cos(TA, ANKLE, 4.0, 1.0, 80.0, 180.0, 110.0, 0.7, +1),
)


#: (11, 4) mask: muscle m spans joint j.
SPANS: np.ndarray = np.array(
    [[any(a.muscle == m and a.joint == j for a in ATTACHMENTS) for j in range(4)] for m in range(11)]
)


def _slot_tables(slot: int) -> dict[str, np.ndarray]:
    """(11,) tables of each muscle's first (slot 0) or second (slot 1, biarticulars) attachment.

    Every muscle spans one or two joints, so two slots evaluate Table 4 with 2×11 trig calls per leg
    instead of one per (muscle, joint) pair; absent slots have ``has`` = False and neutral values.
    """
    rows = [[a for a in ATTACHMENTS if a.muscle == m] for m in range(11)]
    t = {k: np.zeros(11) for k in ("coef_var", "coef_const", "phi0", "rmax", "r0", "k", "phimax", "sin0", "sigma")}
    t["joint"] = np.zeros(11, dtype=np.int32)
    t["has"] = np.zeros(11, dtype=bool)
    t["var"] = np.zeros(11, dtype=bool)
    t["k"][:] = 1.0
    for m, att in enumerate(rows):
        if len(att) <= slot:
            continue
        a = att[slot]
        t["has"][m], t["joint"][m], t["var"][m], t["sigma"][m] = True, a.joint, a.variable, a.sigma
        t["phi0"][m] = math.radians(a.phi0_deg)
        if a.variable:
            t["rmax"][m], t["k"][m], t["phimax"][m] = a.r_max_cm / 100.0, a.k, math.radians(a.phi_max_deg)
            t["coef_var"][m] = a.sigma * a.rho * t["rmax"][m] / a.k
            t["sin0"][m] = math.sin(a.k * (t["phi0"][m] - t["phimax"][m]))
        else:
            t["r0"][m] = a.r0_cm / 100.0
            t["coef_const"][m] = a.sigma * a.rho * t["r0"][m]
    t["onehot"] = (np.arange(4)[None, :] == t["joint"][:, None]) & t["has"][:, None]  # (11, 4)
    return t


_SLOTS = (_slot_tables(0), _slot_tables(1))

# --- states and outputs ------------------------------------------------------------------------------


@struct.dataclass
class MuscleState:
    """Muscle state (spec §2.1): activation A and CE length l_ce (m), each (..., 2, 11)."""

    A: Array
    lce: Array


@struct.dataclass
class MuscleOut:
    """Muscle signals at the end of a :func:`step` (all (..., 2, 11) except ``torque`` (..., 2, 4))."""

    F: Array  # MTU (= SE) force F_max f_se (N)
    F_norm: Array  # F / F_max
    lce_norm: Array  # l̃ = l_ce / l_opt
    vce_norm: Array  # ṽ = v_ce / l_opt (l_opt/s), lengthening > 0
    v_ce: Array  # CE velocity (m/s), lengthening > 0
    F_ce: Array  # contractile force F_max A f_l f_v (N), spec §2.1 item 9
    f_l: Array  # f_l(l̃)
    A: Array  # activation at the end of the step
    stim: Array  # stimulation u that drove the step
    torque: Array  # mean joint torque over the step (N m), paper direction = MuJoCo generalised force


# --- force laws, spec §2.1 ---------------------------------------------------------------------------


def f_l(lce_norm: ArrayLike) -> Array:
    """CE force–length f_l(l̃) = exp(ln c · |(l̃ − 1)/w|³) (spec §2.1 item 2)."""
    x = (jnp.asarray(lce_norm) - 1.0) / W_FL
    return jnp.exp(LN_C * jnp.abs(x) ** 3)


def f_pe(lce_norm: ArrayLike) -> Array:
    """Parallel elasticity f_pe(l̃) = ((l̃ − 1)/w)² for l̃ > 1, else 0 (spec §2.1 item 3)."""
    x = jnp.maximum(jnp.asarray(lce_norm) - 1.0, 0.0) / W_FL
    return x * x


def f_be(lce_norm: ArrayLike) -> Array:
    """Buffer elasticity f_be(l̃) = ((l̃ − (1 − w))/(w/2))² for l̃ < 1 − w, else 0 (spec §2.1 item 4)."""
    x = jnp.maximum((1.0 - W_FL) - jnp.asarray(lce_norm), 0.0) / (0.5 * W_FL)
    return x * x


def f_se(lse_norm: ArrayLike) -> Array:
    """Series elasticity f_se = ((l_se/l_slack − 1)/ε_ref)² for l_se > l_slack, else 0 (spec §2.1 item 5).

    ``lse_norm`` is l_se/l_slack; the MTU force is F = F_max f_se.
    """
    x = jnp.maximum(jnp.asarray(lse_norm) - 1.0, 0.0) / EPS_REF
    return x * x


def fv_forward(v: ArrayLike) -> Array:
    """Force–velocity f_v(ṽ*), ṽ* = v_ce/(v_max l_opt), lengthening > 0 (spec §2.1 item 7).

    f_v = (1 + ṽ*)/(1 − K ṽ*) for −1 ≤ ṽ* ≤ 0 (0 below −1), N + (N − 1)(ṽ* − 1)/(7.56 K ṽ* + 1) for
    0 < ṽ* ≤ 1, and N + (ṽ* − 1)/0.01 beyond (inverse of the steep continuation, spec §11 item 9).
    Continuous at ṽ* = −1, 0 and 1; every branch sees only its own clipped argument (finite, NaN-free).
    """
    v = jnp.asarray(v)
    v1 = jnp.clip(v, -1.0, 0.0)
    v2 = jnp.clip(v, 0.0, 1.0)
    v3 = jnp.maximum(v, 1.0)
    conc = (1.0 + v1) / (1.0 - K_FV * v1)
    ecc = N_ECC + (N_ECC - 1.0) * (v2 - 1.0) / (_ECC_A * v2 + 1.0)
    steep = N_ECC + (v3 - 1.0) / _STEEP
    return jnp.where(v <= 0.0, conc, jnp.where(v <= 1.0, ecc, steep))


def fv_inverse(fv: ArrayLike) -> Array:
    """Inverse force–velocity ṽ*(f_v) = v_ce/(v_max l_opt), lengthening > 0 (spec §2.1 item 7).

    ṽ* = (f_v − 1)/(1 + K f_v) for f_v ≤ 1; with y = (f_v − N)/(N − 1), ṽ* = (1 + y)/(1 − 7.56 K y) for
    1 < f_v ≤ N; ṽ* = 1 + 0.01 (f_v − N) for f_v > N. Negative f_v is treated as 0 (ṽ* = −1).
    """
    fv = jnp.asarray(fv)
    f1 = jnp.clip(fv, 0.0, 1.0)
    y = (jnp.clip(fv, 1.0, N_ECC) - N_ECC) / (N_ECC - 1.0)
    f3 = jnp.maximum(fv, N_ECC)
    conc = (f1 - 1.0) / (1.0 + K_FV * f1)
    ecc = (1.0 + y) / (1.0 - _ECC_A * y)
    steep = 1.0 + _STEEP * (f3 - N_ECC)
    return jnp.where(fv <= 1.0, conc, jnp.where(fv <= N_ECC, ecc, steep))


def activation_update(A: ArrayLike, stim: ArrayLike, h: ArrayLike) -> Array:
    """Exact solution of τ dA/dt = S − A over a time h with S held constant (spec §2.1 item 1)."""
    A = jnp.asarray(A)
    return A + (jnp.asarray(stim) - A) * (-jnp.expm1(-jnp.asarray(h) / TAU_ACT))


# --- geometry, spec §2.3 -----------------------------------------------------------------------------


def _float(x: ArrayLike) -> Array:
    """``x`` as a JAX float array (integers become the default float type)."""
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(jnp.result_type(float))


def _c(table: np.ndarray, like: Array) -> Array:
    """A float64 numpy table cast to the dtype of ``like`` (keeps float32 runs float32 under x64)."""
    return jnp.asarray(table, dtype=like.dtype)


def _geometry(phi: ArrayLike) -> tuple[Array, Array]:
    """MTU lengths (..., 2, 11) and signed moment arms σ r (..., 2, 11, 4) from φ (..., 2, 4)."""
    phi = _float(phi)
    lmtu = _c(L_OPT + L_SLACK, phi[..., :1])
    arms = jnp.zeros(phi.shape[:-1] + (11, 4), phi.dtype)
    for t in _SLOTS:
        p = phi[..., t["joint"]]  # (..., 2, 11): the angle of this slot's joint for every muscle
        arg = _c(t["k"], p) * (p - _c(t["phimax"], p))
        dl_var = _c(t["coef_var"], p) * (jnp.sin(arg) - _c(t["sin0"], p))
        dl_const = _c(t["coef_const"], p) * (p - _c(t["phi0"], p))
        lmtu = lmtu + jnp.where(t["has"], jnp.where(t["var"], dl_var, dl_const), 0.0)
        r = jnp.where(t["var"], _c(t["rmax"], p) * jnp.cos(arg), _c(t["r0"], p))
        arms = arms + (_c(t["sigma"], p) * r)[..., None] * _c(t["onehot"], p)
    return lmtu, arms


def mtu_length(phi: ArrayLike) -> Array:
    """MTU lengths l_mtu = l_opt + l_slack + Σ_j Δl_j (m), (..., 2, 4) → (..., 2, 11) (spec §2.3).

    Constant arm: Δl = σ ρ r_0 (φ − φ_0); cosine arm:
    Δl = σ (ρ r_max/k)[sin(k(φ − φ_max)) − sin(k(φ_0 − φ_max))], which vanishes at φ_0.
    """
    return _geometry(phi)[0]


def moment_arms(phi: ArrayLike) -> Array:
    """Signed moment arms R = σ r(φ) (m), (..., 2, 4) → (..., 2, 11, 4) (spec §2.3).

    Sign: R_mj = σ_mj r_mj, so R > 0 for a muscle that lengthens when φ_j grows (flexors of the pitch
    joints, the roll adductor) and the joint torque is τ_j = −Σ_m R_mj F_m (positive τ = extension,
    plantarflexion, abduction). Zero where muscle m does not span joint j (:data:`SPANS`).
    Note ρ scales only the length change, not the arm (spec §2.3).
    """
    return _geometry(phi)[1]


def _torque_from_arms(F: Array, arms: Array) -> Array:
    return -jnp.einsum("...mj,...m->...j", arms, F)


def joint_torques(F: ArrayLike, phi: ArrayLike) -> Array:
    """Joint torques τ_j = −Σ_m σ_mj r_mj(φ_j) F_m (N m), F (..., 2, 11), φ (..., 2, 4) → (..., 2, 4)."""
    return _torque_from_arms(jnp.asarray(F), moment_arms(phi))


# --- MTU dynamics ------------------------------------------------------------------------------------


class _Eval(NamedTuple):
    F: Array
    fse: Array
    fl: Array
    fv: Array
    lce_norm: Array
    vstar: Array
    v_ce: Array


def _clip_lce(lce: Array) -> Array:
    return jnp.clip(lce, _c(LCE_MIN_NORM * L_OPT, lce), _c(LCE_MAX_NORM * L_OPT, lce))


def _evaluate(A: Array, lce: Array, lmtu: Array) -> _Eval:
    """Force balance and CE velocity at one instant (spec §2.1 items 2–8)."""
    lce_norm = lce / _c(L_OPT, lce)
    fse = f_se((lmtu - lce) / _c(L_SLACK, lce))
    fl = f_l(lce_norm)
    fv = (fse + f_be(lce_norm)) / jnp.maximum(A * fl + f_pe(lce_norm), EPS)
    vstar = fv_inverse(fv)
    return _Eval(_c(F_MAX, lce) * fse, fse, fl, fv, lce_norm, vstar, vstar * _c(V_MAX * L_OPT, lce))


def init_state(phi: ArrayLike, activation: float = A0) -> MuscleState:
    """Initial state at joint angles φ (..., 2, 4): A = 0.01, l_ce = l_mtu(φ) − l_slack (spec §2.1 item 8).

    l_ce is clipped to [1 − w, 3]·l_opt: in extreme poses where l_mtu − l_slack < (1 − w) l_opt the tendon
    then starts slack with the buffer elasticity unloaded (instead of a deeply compressed BE, which at
    A = 0.01 would demand ṽ* ~ 1e5 in the first sub-step). Never active inside the walking range
    (at standing the smallest l̃ is VAS 0.535).
    """
    lmtu = mtu_length(phi)
    lo = _c((1.0 - W_FL) * L_OPT, lmtu)
    lce = jnp.clip(lmtu - _c(L_SLACK, lmtu), lo, _c(LCE_MAX_NORM * L_OPT, lmtu))
    return MuscleState(A=jnp.full(lce.shape, activation, dtype=lce.dtype), lce=lce)


def _integrate(
    state: MuscleState,
    stim: ArrayLike,
    dt: ArrayLike,
    n_sub: int,
    geom: Callable[[Array], tuple[Array, Array | None]],
    unroll: int | bool,
) -> tuple[MuscleState, _Eval, Array, Array, Array]:
    """n_sub explicit sub-steps; geom(t) gives (l_mtu, signed arms or None) at time t into the step.

    Returns the new state, the force balance at its end, the clipped stimulation, the mean torque and
    F̃ at the start of every sub-step (n_sub, ..., 2, 11) (dropped by jit when unused). The l_ce sum
    over the sub-steps is Kahan-compensated: in float32 an increment h·v_ce below one ulp of l_ce
    would otherwise be lost, which stalls slow drifts when h is small.
    """
    if not isinstance(n_sub, int) or n_sub < 1:
        raise ValueError(f"n_sub must be a positive Python int, got {n_sub!r}")
    u = jnp.clip(jnp.asarray(stim, dtype=state.lce.dtype), 0.0, 1.0)
    h = jnp.asarray(dt, dtype=state.lce.dtype) / n_sub

    def sub(carry: tuple[Array, Array, Array, Any], i: Array) -> tuple[tuple[Array, Array, Array, Any], Array]:
        A, lce, comp, tsum = carry
        lmtu, arms = geom(i * h)
        ev = _evaluate(A, lce, lmtu)
        if arms is not None:
            tsum = tsum + _torque_from_arms(ev.F, arms)
        y = h * ev.v_ce - comp
        raw = lce + y
        new = _clip_lce(raw)
        comp = jnp.where(new == raw, (raw - lce) - y, 0.0)
        return (activation_update(A, u, h), new, comp, tsum), ev.fse

    _, arms0 = geom(jnp.zeros((), h.dtype))
    tsum0 = None if arms0 is None else jnp.zeros(arms0.shape[:-2] + arms0.shape[-1:], h.dtype)
    steps = jnp.arange(n_sub, dtype=h.dtype)
    carry0 = (state.A, state.lce, jnp.zeros_like(state.lce), tsum0)
    (A, lce, comp, tsum), trace = jax.lax.scan(sub, carry0, steps, unroll=unroll)  # the explicit muscle sub-steps
    lce = _clip_lce(lce - comp)  # fold the residual back in (sub-ulp, so usually a no-op)
    lmtu_end, _ = geom(h * n_sub)
    torque = jnp.zeros(A.shape[:-1] + (4,), h.dtype) if tsum is None else tsum / n_sub
    return MuscleState(A=A, lce=lce), _evaluate(A, lce, lmtu_end), u, torque, trace


def _out(state: MuscleState, ev: _Eval, u: Array, torque: Array) -> MuscleOut:
    return MuscleOut(
        F=ev.F,
        F_norm=ev.fse,
        lce_norm=ev.lce_norm,
        vce_norm=ev.vstar * _c(V_MAX, ev.vstar),
        v_ce=ev.v_ce,
        F_ce=_c(F_MAX, ev.fl) * state.A * ev.fl * ev.fv,
        f_l=ev.fl,
        A=state.A,
        stim=u,
        torque=torque,
    )


def step(
    state: MuscleState,
    stim: ArrayLike,
    phi: ArrayLike,
    dphi: ArrayLike,
    dt: ArrayLike,
    n_sub: int,
    unroll: int | bool = 1,
) -> tuple[MuscleState, MuscleOut]:
    """Advance all MTUs by ``dt`` (s) with ``n_sub`` (static int) explicit sub-steps (spec §2.1).

    ``stim`` (..., 2, 11) is held constant over the step (clipped to [0, 1]); the joint angles follow
    φ(t) = phi + dphi·t inside the step (``phi``, ``dphi`` (..., 2, 4), rad and rad/s). Sub-step i
    evaluates the force balance at t_i = i·h (h = dt/n_sub), then updates l_ce by explicit Euler and A
    exactly (:func:`activation_update`). ``out.torque`` is the mean of the n_sub sub-step torques
    τ(t_i) (the impulse the muscles deliver, divided by dt); every other field of :class:`MuscleOut`
    describes the returned state at φ(dt). Recommended sub-step: docs/muscle.md.
    """
    phi = jnp.asarray(phi, dtype=state.lce.dtype)
    dphi = jnp.asarray(dphi, dtype=state.lce.dtype)
    new, ev, u, torque, _ = _integrate(state, stim, dt, n_sub, lambda t: _geometry(phi + dphi * t), unroll)
    return new, _out(new, ev, u, torque)


def _step_trace(
    state: MuscleState, stim: ArrayLike, phi: ArrayLike, dphi: ArrayLike, dt: ArrayLike, n_sub: int
) -> tuple[MuscleState, MuscleOut, Array]:
    """:func:`step` that also returns F̃ at the start of every sub-step (n_sub, ..., 2, 11) (benchmarks)."""
    phi = jnp.asarray(phi, dtype=state.lce.dtype)
    dphi = jnp.asarray(dphi, dtype=state.lce.dtype)
    new, ev, u, torque, trace = _integrate(state, stim, dt, n_sub, lambda t: _geometry(phi + dphi * t), 1)
    return new, _out(new, ev, u, torque), trace


def step_lmtu(
    state: MuscleState,
    stim: ArrayLike,
    lmtu: ArrayLike,
    dlmtu: ArrayLike,
    dt: ArrayLike,
    n_sub: int,
    unroll: int | bool = 1,
) -> tuple[MuscleState, MuscleOut]:
    """Like :func:`step` but driven by prescribed MTU lengths l_mtu(t) = lmtu + dlmtu·t (m, m/s).

    For tests and benchmarks of the MTU dynamics alone; ``out.torque`` is zero.
    """
    lmtu = jnp.asarray(lmtu, dtype=state.lce.dtype)
    dlmtu = jnp.asarray(dlmtu, dtype=state.lce.dtype)
    new, ev, u, torque, _ = _integrate(state, stim, dt, n_sub, lambda t: (lmtu + dlmtu * t, None), unroll)
    return new, _out(new, ev, u, torque)


# --- model card --------------------------------------------------------------------------------------


def standing_card() -> list[dict[str, Any]]:
    """Per-MTU card at the standing pose φ = (0, π, π, π/2): 22 dicts, L muscles then R muscles.

    Keys: name, side ("L"/"R"), F_max (N), v_max (l_opt/s), l_opt (m), l_slack (m),
    lce_norm_standing (l̃ with the tendon at slack), moment_arm_cm_standing ({joint: |r| in cm} for the
    joints the muscle spans).
    """
    phi = np.broadcast_to(PHI_STANDING, (2, 4))
    lmtu, arms = (np.asarray(x, dtype=np.float64) for x in _geometry(phi))
    lce_norm = (lmtu - L_SLACK) / L_OPT
    card: list[dict[str, Any]] = []
    for leg, side in enumerate(("L", "R")):
        for m, name in enumerate(NAMES):
            card.append(
                {
                    "name": name,
                    "side": side,
                    "F_max": float(F_MAX[m]),
                    "v_max": float(V_MAX[m]),
                    "l_opt": float(L_OPT[m]),
                    "l_slack": float(L_SLACK[m]),
                    "lce_norm_standing": float(lce_norm[leg, m]),
                    "moment_arm_cm_standing": {
                        JOINTS[j]: float(abs(arms[leg, m, j]) * 100.0) for j in range(4) if SPANS[m, j]
                    },
                }
            )
    return card
