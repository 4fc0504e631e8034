"""The 82 control parameters of Song & Geyer (2015) (spec §6).

The optimiser works on dimensionless multipliers ``p`` (raw values); the value of each parameter is
``p * scale`` in the unit printed in spec §6.2 (degrees, metres, l_opt, ...). :func:`to_control` converts
raw vectors to :class:`Control`, the physical values in SI units and radians that the controller reads
(spec §11.3), each with a leading leg axis of size 2 (L, R) so that separate left/right parameter sets
(turning) need no other code path.

Conventions (spec §6.2, §11):

* ``PARAMS`` lists the parameters in [SG82] code order (index 1…82); scales use the exact formulas of
  §4.4/§6.2, not the rounded printed scales (§11.1).
* Rows 3–4 (c_d^s, c_v^s): the code stores −c; the physical gain of §5.1 is ``c = −(p·s)`` (§11.2).
* Row 65 (φ_r0) has scale −1°; α0^f = π/2 − φ_r0 (§5.1).
* Row 5 (l_clr) also yields the derived Sw1 knee angle ``phi_clr`` (§4.5) with the arccos argument clipped
  to [−1, 1], so l_clr ≥ l_t + l_s = 0.92 m gives π, never NaN (§11.8).

Bounds on raw values (``LOWER``/``UPPER``, enforced by :func:`validate`/:func:`load_json`, applied by
:func:`clip_raw` for the optimiser): ``|p| ≤ 50`` for every parameter (the public vector has ``|p| ≤ 15.6``;
negative gains are allowed because the original optimiser was unbounded, §6.2), except

* α0^s: ``p ∈ [0, 2.5]`` (0°…175°, the leg must point between straight forward and straight backward);
* l_clr: ``p ∈ [0.6, 1.1]`` (0.51…0.935 m; from a strongly flexed knee, φ_clr ≈ 68°, to just past full
  extension l_t + l_s = 0.92 m, where φ_clr saturates at π);
* Δα: ``p ∈ [−7.5, 7.5]`` (±90°, beyond which the leg-angle margin has no geometric meaning).
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import io
import json
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from reflexjax import muscle as mus
from reflexjax.errors import UserError

__all__ = [
    "C_HAB",
    "C_HAD",
    "C_HAM",
    "C_RF",
    "FORMAT",
    "GROUPS",
    "GROUP_SIZES",
    "INDEX",
    "L_SHANK",
    "L_THIGH",
    "LOWER",
    "MUSCLES",
    "NAMES",
    "N_PARAMS",
    "PARAMS",
    "SCALE",
    "SI_SCALE",
    "UPPER",
    "Control",
    "ParamSpec",
    "clip_raw",
    "default_raw",
    "format_table",
    "free_indices",
    "load_json",
    "phi_clr_from_lclr",
    "physical_values",
    "save_json",
    "scaled_values",
    "to_control",
    "validate",
]

N_PARAMS = 82
FORMAT = "reflexjax-params-1"
#: Muscle order of the (11,) prestimulation vectors (docs/ARCHITECTURE.md).
MUSCLES = mus.NAMES  # spec §2 order (muscle.NAMES)
GROUPS = ("foot_placement", "stance", "swing", "transition")
#: Group sizes of spec §6.1.
GROUP_SIZES = {"foot_placement": 7, "stance": 40, "swing": 31, "transition": 4}

# --- constants of the exact scale formulas (spec §2.2, §2.3, §4.4, §11.1) ------------------------------
_LOPT_RF, _LOPT_HAM, _LOPT_HAB, _LOPT_HAD, _LOPT_BFSH = 0.08, 0.10, 0.09, 0.10, 0.12  # l_opt (m), §2.2
_RRHO_RF_HIP = 0.08 * 0.3  # r_0 ρ of RF at the hip (m), §2.3
_RRHO_HAM_HIP = 0.08 * 0.5  # r_0 ρ of HAM at the hip (m)
_RRHO_HAB = 0.06 * 0.7  # r_0 ρ of HAB (m)
_RRHO_HAD = 0.03 * 1.0  # r_0 ρ of HAD (m)
_RRHO_BFSH = 0.04 * 0.7  # r_0 ρ of BFSH (m)
_W = 0.56  # width of the CE force-length curve, §2.1

C_RF = 0.7999 * _RRHO_RF_HIP / _LOPT_RF  # 0.23997, §4.4
C_HAM = 0.8178 * _RRHO_HAM_HIP / _LOPT_HAM  # 0.32712
C_HAB = 0.5442 * _RRHO_HAB / _LOPT_HAB  # 0.25396
C_HAD = 0.6798 * _RRHO_HAD / _LOPT_HAD  # 0.20394

L_THIGH = 0.46  # l_t (m), §1.1 / §4.5
L_SHANK = 0.46  # l_s (m)

_DEG = math.pi / 180.0
_GENERAL_BOUND = 50.0


@struct.dataclass
class Control:
    """Physical control parameters (SI, rad). Scalars have shape (2,) (leg L, R); prestims (2, 11).

    Muscle order of the 11-vectors: HAB, HAD, HFL, GLU, HAM, RF, VAS, BFSH, GAS, SOL, TA.
    """

    # --- foot placement (7) §5.1
    alpha0_s: jax.Array  # α0^s (rad)
    cd_s: jax.Array  # c_d^s (rad/m), physical sign of §5.1 (α = α0 − c_d d − c_v v)
    cv_s: jax.Array  # c_v^s (rad s/m)
    l_clr: jax.Array  # desired minimum swing-leg length (m)
    phi_r0: jax.Array  # φ_r0 (rad); α0^f = π/2 − φ_r0
    cd_f: jax.Array  # c_d^f (rad/m)
    cv_f: jax.Array  # c_v^f (rad s/m)
    # --- stance (40)
    theta_tgt: jax.Array  # M3 trunk-pitch target (rad)
    S0st: jax.Array  # (2, 11) stance prestimulations
    G_GLU1: jax.Array
    G_VAS1: jax.Array
    G_SOL1: jax.Array
    G_HAB1: jax.Array
    G_HAM2: jax.Array
    loff_VAS2: jax.Array  # l̃ offset of the BFSH length → VAS inhibition
    G_VAS2: jax.Array
    loff_BFSH2: jax.Array
    G_BFSH2: jax.Array
    G_GAS2: jax.Array
    KP_HFL3: jax.Array
    KD_HFL3: jax.Array
    KP_GLU3: jax.Array
    KD_GLU3: jax.Array
    G_HAM3: jax.Array  # HAM co-stimulation from GLU (M3, reused in M4)
    KP_HAB3: jax.Array
    KD_HAB3: jax.Array
    KP_HAD3: jax.Array
    KD_HAD3: jax.Array
    G_HFL4_GLUc: jax.Array  # row 29
    G_HFL4_HAMc: jax.Array  # row 30 (sg_code wiring: acts on contra RF)
    G_GLU4_HFLc: jax.Array  # row 31
    G_GLU4_RFc: jax.Array  # row 32 (sg_code wiring: acts on contra HAM)
    G_HAB4: jax.Array
    G_HAD4: jax.Array
    loff_TA5st: jax.Array
    G_TA5st: jax.Array
    G_TA5_SOL: jax.Array
    # --- swing (31)
    S0sw: jax.Array  # (2, 11) swing prestimulations
    dalpha: jax.Array  # Δα (rad)
    GL_HFL6: jax.Array
    GV_HFL6: jax.Array
    GL_GLU6: jax.Array
    GV_GLU6: jax.Array
    G_HAB6: jax.Array
    G_HAD6: jax.Array
    G_TA5sw: jax.Array
    loff_TA5sw: jax.Array
    G_BFSH7: jax.Array
    G_RF8: jax.Array
    G_BFSH8: jax.Array
    G_HAM9: jax.Array
    G_BFSH9: jax.Array
    G_GAS9: jax.Array
    S_thr: jax.Array
    G_HFL10: jax.Array
    G_GLU10: jax.Array
    loff_VAS10: jax.Array
    G_VAS10: jax.Array
    # --- transition (4)
    K_st: jax.Array
    K_sw: jax.Array
    K_st_f: jax.Array
    K_sw_f: jax.Array
    # --- derived (not optimised)
    phi_clr: jax.Array  # Sw1 knee-angle threshold from l_clr (rad), §4.5, argument clipped to [-1, 1]


@dataclass(frozen=True)
class ParamSpec:
    """One row of spec §6.2.

    ``scale`` is in ``unit`` per raw unit, so ``raw * scale`` is the §6.2 value column (code convention).
    ``negate`` marks rows 3–4, whose physical value (§5.1 form) is ``−raw * scale`` (§11.2).
    """

    index: int  # 1-based [SG82] code index
    name: str  # stable ASCII name (Control field, or S0st_<M> / S0sw_<M>)
    group: str  # one of GROUPS
    symbol: str  # paper symbol
    meaning: str
    scale: float
    unit: str  # printed unit of raw * scale ("" = dimensionless)
    raw_default: float  # param_02cm raw value
    lower: float  # raw bounds
    upper: float
    negate: bool = False

    @property
    def si_factor(self) -> float:
        """Factor from the printed unit to SI/rad (degrees → rad, else 1)."""
        return _DEG if self.unit.startswith("°") else 1.0

    @property
    def si_unit(self) -> str:
        """The unit of the corresponding :class:`Control` value."""
        return "rad" + self.unit[1:] if self.unit.startswith("°") else self.unit

    @property
    def sign(self) -> float:
        """+1, or −1 where the code stores the negated physical gain (rows 3–4)."""
        return -1.0 if self.negate else 1.0


_GRP = {"FP": "foot_placement", "St": "stance", "Sw": "swing", "Tr": "transition"}
_BOUNDS = {"alpha0_s": (0.0, 2.5), "l_clr": (0.6, 1.1), "dalpha": (-7.5, 7.5)}
_NEGATED = {"cd_s", "cv_s"}

# (name, group, symbol, meaning, scale, unit, raw param_02cm), [SG82] code order, spec §6.2.
_ROWS: tuple[tuple[str, str, str, str, float, str, float], ...] = (
    ("theta_tgt", "St", "θ_tgt", "M3 sagittal trunk-pitch target", 1.0, "°", 4.21577),
    ("alpha0_s", "FP", "α0^s", "sagittal target-angle offset", 70.0, "°", 0.888476),
    ("cd_s", "FP", "c_d^s", "sagittal position gain (code stores −c_d)", -5.0, "°/m", 0.00505633),
    ("cv_s", "FP", "c_v^s", "sagittal velocity gain (code stores −c_v)", -5.0, "°·s/m", 0.00220778),
    ("l_clr", "FP", "l_clr", "desired minimum swing-leg length (hip–ankle)", 0.85, "m", 0.979785),
    ("S0st_HFL", "St", "S0st_HFL", "stance prestim HFL", 0.05, "", 0.0114108),
    ("S0st_GLU", "St", "S0st_GLU", "stance prestim GLU", 0.05, "", 0.970603),
    ("S0st_HAM", "St", "S0st_HAM", "stance prestim HAM", 0.05, "", 0.730418),
    ("S0st_RF", "St", "S0st_RF", "stance prestim RF", 0.01, "", 0.0188693),
    ("S0st_VAS", "St", "S0st_VAS", "stance prestim VAS", 0.08, "", 0.557869),
    ("S0st_BFSH", "St", "S0st_BFSH", "stance prestim BFSH", 0.02, "", 0.0870316),
    ("S0st_GAS", "St", "S0st_GAS", "stance prestim GAS", 0.01, "", 0.597198),
    ("S0st_SOL", "St", "S0st_SOL", "stance prestim SOL", 0.01, "", 2.90027),
    ("S0st_TA", "St", "S0st_TA", "stance prestim TA", 0.01, "", 0.00479247),
    ("G_GLU1", "St", "G^{GLU,1}", "M1 GLU F+ (per F/Fmax)", 1.0, "", 0.582908),
    ("G_VAS1", "St", "G^{VAS,1}", "M1 VAS F+ (per F/Fmax)", 1.2, "", 2.36717),
    ("G_SOL1", "St", "G^{SOL,1}", "M1 SOL F+ (per F/Fmax)", 1.2, "", 0.948103),
    ("G_HAM2", "St", "G^{HAM,2}", "M2 HAM F+ (per F/Fmax)", 1.0, "", 0.117167),
    ("loff_VAS2", "St", "l_off^{VAS,2}", "M2 BFSH-length offset for VAS inhibition", 2.0, "l_opt", 1.19753),
    ("G_VAS2", "St", "G^{VAS,2}_BFSH", "M2 BFSH L → VAS (inhibitory)", 2.0, "", 0.0339853),
    ("loff_BFSH2", "St", "l_off^{BFSH,2}", "M2 BFSH L+ offset", 1.1, "l_opt", 1.11188),
    ("G_BFSH2", "St", "G^{BFSH,2}", "M2 BFSH L+", 2.0, "", 0.378654),
    ("G_GAS2", "St", "G^{GAS,2}", "M2 GAS F+ (per F/Fmax)", 1.22, "", 1.14407),
    ("KP_HFL3", "St", "K_P^{HFL,3}", "M3 HFL pitch P-gain", 1.0, "1/rad", 0.150391),
    ("KD_HFL3", "St", "K_D^{HFL,3}", "M3 HFL pitch D-gain", 0.3, "s/rad", 0.569777),
    ("KP_GLU3", "St", "K_P^{GLU,3}", "M3 GLU pitch P-gain", 0.5, "1/rad", 0.945767),
    ("KD_GLU3", "St", "K_D^{GLU,3}", "M3 GLU pitch D-gain", 0.1, "s/rad", 1.46473),
    ("G_HAM3", "St", "G^{HAM,3}_GLU", "M3 (and M4) HAM co-stim from GLU", 1.0, "", 1.27075),
    ("G_HFL4_GLUc", "St", "G^{HFL,4}_GLUc", "M4 HFL ← contra GLU", 0.1, "", 0.540811),
    ("G_HFL4_HAMc", "St", "G^{HFL,4}_HAMc", "M4 HFL ← contra HAM", 0.1, "", 0.120748),
    ("G_GLU4_HFLc", "St", "G^{GLU,4}_HFLc", "M4 GLU ← contra HFL", 0.1, "", 0.225307),
    ("G_GLU4_RFc", "St", "G^{GLU,4}_RFc", "M4 GLU ← contra RF", 0.1, "", 0.545861),
    ("loff_TA5st", "St", "l_off,st^{TA,5}", "M5 TA L+ offset (stance)", 1.0 - 0.65 * _W, "l_opt", 0.185006),
    ("G_TA5st", "St", "G_st^{TA,5}", "M5 TA L+ gain (stance)", 1.1, "", -0.11947),
    ("G_TA5_SOL", "St", "G^{TA,5}_SOL", "M5 SOL F− → TA (stance)", 0.4, "", 1.70951),
    ("S0sw_HFL", "Sw", "S0sw_HFL", "swing prestim HFL", 0.01, "", 0.0692323),
    ("S0sw_GLU", "Sw", "S0sw_GLU", "swing prestim GLU", 0.01, "", 3.22916),
    ("S0sw_HAM", "Sw", "S0sw_HAM", "swing prestim HAM", 0.01, "", -0.395567),
    ("S0sw_RF", "Sw", "S0sw_RF", "swing prestim RF", 0.01, "", -0.00989445),
    ("S0sw_VAS", "Sw", "S0sw_VAS", "swing prestim VAS", 0.01, "", 0.114743),
    ("S0sw_BFSH", "Sw", "S0sw_BFSH", "swing prestim BFSH", 0.02, "", 1.85731),
    ("S0sw_GAS", "Sw", "S0sw_GAS", "swing prestim GAS", 0.01, "", -0.0638828),
    ("S0sw_SOL", "Sw", "S0sw_SOL", "swing prestim SOL", 0.01, "", 0.851617),
    ("S0sw_TA", "Sw", "S0sw_TA", "swing prestim TA", 0.01, "", -0.0648571),
    ("dalpha", "Sw", "Δα", "angle margin for GLU,6 / HAM,9 / Sw2", 12.0, "°", 0.0072532),
    ("GL_HFL6", "Sw", "G_L^{HFL,6}", "M6 RF-length → HFL", 1.0 / C_RF, "", 0.204718),
    ("GV_HFL6", "Sw", "G_V^{HFL,6}", "M6 RF-velocity → HFL (subtractive)", 0.5, "s/l_opt", 0.420413),
    ("GL_GLU6", "Sw", "G_L^{GLU,6}", "M6 HAM-length → GLU", 0.5 / C_HAM, "", -0.564561),
    ("GV_GLU6", "Sw", "G_V^{GLU,6}", "M6 HAM-velocity → GLU (subtractive)", 0.5, "s/l_opt", 0.96974),
    ("G_TA5sw", "Sw", "G_sw^{TA,5}", "M5 TA L+ gain (swing)", 1.1, "", 0.502829),
    ("loff_TA5sw", "Sw", "l_off,sw^{TA,5}", "M5 TA L+ offset (swing)", 1.0 - 0.65 * _W, "l_opt", 0.317006),
    ("G_BFSH7", "Sw", "G^{BFSH,7}_RF", "M7 RF −V → BFSH", 0.4 * _LOPT_RF / _RRHO_RF_HIP, "s/l_opt", 0.939155),
    ("G_RF8", "Sw", "G^{RF,8}_VAS", "M8 VAS V+ → RF", 0.08 * _LOPT_BFSH / _RRHO_BFSH, "s/l_opt", 0.18873),
    ("G_BFSH8", "Sw", "G^{BFSH,8}", "M8 BFSH V+ (×M^L×M^V)", 2.5 / C_RF, "", 0.699237),
    ("G_HAM9", "Sw", "G^{HAM,9}", "M9 HAM L+", 2.0 / C_HAM, "", 1.84806),
    ("G_BFSH9", "Sw", "G^{BFSH,9}_HAM", "M9 BFSH ← [S_HAM9 − S_thr]+", 6.0, "", -0.186211),
    ("G_GAS9", "Sw", "G^{GAS,9}_HAM", "M9 GAS ← [S_HAM9 − S_thr]+", 2.0, "", 0.340203),
    ("S_thr", "Sw", "S_thr", "M9 co-stim threshold (shared)", 0.65, "", -0.000799015),
    ("G_HFL10", "Sw", "G^{HFL,10}", "M10 HFL L+ (α-modulated)", 0.4, "", -3.8214),
    ("G_GLU10", "Sw", "G^{GLU,10}", "M10 GLU L+ (α-modulated)", 0.4, "", 0.231765),
    ("loff_VAS10", "Sw", "l_off^{VAS,10}", "M10 VAS L+ offset", 0.1, "l_opt", 0.0481714),
    ("G_VAS10", "Sw", "G^{VAS,10}", "M10 VAS L+", 0.3, "", 0.855234),
    ("K_st", "Tr", "K_st", "sagittal M1/M2 (hip, knee) inhibition by contra load", 1.0, "", 15.5414),
    ("K_sw", "Tr", "K_sw", "sagittal M6/M7 excitation by contra load", 1.0, "", 1.32444),
    ("phi_r0", "FP", "φ_r0", "frontal offset; α0^f = 90° − φ_r0", -1.0, "°", 0.54952),
    ("cd_f", "FP", "c_d^f", "frontal position gain", 10.0, "°/m", 1.61743),
    ("cv_f", "FP", "c_v^f", "frontal velocity gain", 10.0, "°·s/m", 1.92275),
    ("S0st_HAB", "St", "S0st_HAB", "stance prestim HAB", 0.01, "", 0.425789),
    ("S0st_HAD", "St", "S0st_HAD", "stance prestim HAD", 0.01, "", 0.145051),
    ("G_HAB1", "St", "G^{HAB,1}", "M1 HAB F+ (per F/Fmax)", 0.45, "", 0.838631),
    ("KP_HAB3", "St", "K_P^{HAB,3}", "M3 HAB roll P-gain", 2.4, "1/rad", 1.48497),
    ("KD_HAB3", "St", "K_D^{HAB,3}", "M3 HAB roll D-gain", 0.4, "s/rad", 1.75282),
    ("KP_HAD3", "St", "K_P^{HAD,3}", "M3 HAD roll P-gain", 0.5, "1/rad", 0.700529),
    ("KD_HAD3", "St", "K_D^{HAD,3}", "M3 HAD roll D-gain", 0.55, "s/rad", 0.161547),
    ("G_HAB4", "St", "G^{HAB,4}_HABc", "M4 HAB ← contra HAB", 1.5, "", 1.33826),
    ("G_HAD4", "St", "G^{HAD,4}_HADc", "M4 HAD ← contra HAD", 0.4, "", 0.0131488),
    ("S0sw_HAB", "Sw", "S0sw_HAB", "swing prestim HAB", 0.01, "", -0.0546724),
    ("S0sw_HAD", "Sw", "S0sw_HAD", "swing prestim HAD", 0.01, "", 0.00722567),
    ("G_HAB6", "Sw", "G^{HAB,6}", "M6 HAB L+ (α^f-modulated)", 1.0 / C_HAB, "", 0.287575),
    ("G_HAD6", "Sw", "G^{HAD,6}", "M6 HAD L+ (α^f-modulated)", 1.0 / C_HAD, "", 0.744585),
    ("K_st_f", "Tr", "K_st^f", "HAB M1 inhibition by contra load", 1.0, "", 1.78999),
    ("K_sw_f", "Tr", "K_sw^f", "HAB/HAD M6 excitation by contra load", 1.0, "", 0.735661),
)

#: The 82 parameters in [SG82] code order (``PARAMS[i].index == i + 1``), spec §6.2.
PARAMS: tuple[ParamSpec, ...] = tuple(
    ParamSpec(
        index=i + 1,
        name=name,
        group=_GRP[grp],
        symbol=symbol,
        meaning=meaning,
        scale=scale,
        unit=unit,
        raw_default=raw,
        lower=_BOUNDS.get(name, (-_GENERAL_BOUND, _GENERAL_BOUND))[0],
        upper=_BOUNDS.get(name, (-_GENERAL_BOUND, _GENERAL_BOUND))[1],
        negate=name in _NEGATED,
    )
    for i, (name, grp, symbol, meaning, scale, unit, raw) in enumerate(_ROWS)
)
NAMES: tuple[str, ...] = tuple(p.name for p in PARAMS)
#: name → 0-based position in the raw vector.
INDEX: dict[str, int] = {n: i for i, n in enumerate(NAMES)}
SCALE = np.array([p.scale for p in PARAMS])  # raw → printed unit (§6.2 value column)
#: raw → Control value (SI/rad, physical sign of §5.1).
SI_SCALE = np.array([p.scale * p.si_factor * p.sign for p in PARAMS])
LOWER = np.array([p.lower for p in PARAMS])
UPPER = np.array([p.upper for p in PARAMS])


def free_indices(entries: Sequence[str]) -> tuple[int, ...]:
    """The 0-based positions (code order) of the parameters that ``entries`` name: parameter names and group
    names (:data:`GROUPS`, which no parameter name equals); every position once. Raises ``ValueError`` with a
    short reason (an unknown name, with the closest one; an entry listed twice; a parameter whose group is
    listed too). ``()`` names nothing: the caller reads it as "all 82"."""
    picked: dict[int, str] = {}
    seen: set[str] = set()
    for e in entries:
        if e in seen:
            raise ValueError(f"lists {e!r} twice")
        seen.add(e)
        if e in GROUPS:
            idx = [i for i, p in enumerate(PARAMS) if p.group == e]
        elif e in INDEX:
            idx = [INDEX[e]]
        else:
            close = difflib.get_close_matches(str(e), (*NAMES, *GROUPS), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ValueError(f"has {e!r}, which is neither a parameter nor a group {GROUPS}{hint}")
        for i in idx:
            if i in picked:
                raise ValueError(f"lists {NAMES[i]!r} twice (by {picked[i]!r} and {e!r})")
            picked[i] = e
    return tuple(sorted(picked))


_S0ST_IDX = np.array([INDEX[f"S0st_{m}"] for m in MUSCLES])
_S0SW_IDX = np.array([INDEX[f"S0sw_{m}"] for m in MUSCLES])
_SCALAR_FIELDS = tuple(n for n in NAMES if not n.startswith(("S0st_", "S0sw_")))


def _check_table() -> None:
    """Consistency of the table with spec §6.1 and with :class:`Control` (runs at import)."""
    assert len(PARAMS) == N_PARAMS and len(set(NAMES)) == N_PARAMS
    assert all(n.isascii() and n.isidentifier() for n in NAMES)
    for g, size in GROUP_SIZES.items():
        assert sum(p.group == g for p in PARAMS) == size, g
    fields = {f.name for f in dataclasses.fields(Control)}
    assert fields == set(_SCALAR_FIELDS) | {"S0st", "S0sw", "phi_clr"}
    assert all(p.lower <= p.raw_default <= p.upper for p in PARAMS)


_check_table()


# --- conversion ---------------------------------------------------------------------------------------


def phi_clr_from_lclr(l_clr: jax.Array) -> jax.Array:
    """Sw1 knee-angle threshold φ_clr (rad) from the hip–ankle length l_clr (m), spec §4.5, §11.8.

    Law of cosines with l_t = l_s = 0.46 m; the argument is clipped to [−1, 1], so l_clr ≥ 0.92 m gives π.
    """
    c = (L_THIGH**2 + L_SHANK**2 - l_clr**2) / (2.0 * L_THIGH * L_SHANK)
    return jnp.arccos(jnp.clip(c, -1.0, 1.0))


def to_control(raw: jax.Array | np.ndarray) -> Control:
    """Raw multipliers → :class:`Control` (SI, rad; spec §6.2, §11.2–3). Pure jnp; jit/vmap-able.

    ``raw`` has shape (82,) (the same set for both legs) or (2, 82) (left, right sets).
    """
    p = jnp.asarray(raw)
    if not jnp.issubdtype(p.dtype, jnp.floating):
        p = p.astype(jnp.result_type(float))
    if p.shape == (N_PARAMS,):
        p = jnp.broadcast_to(p, (2, N_PARAMS))
    elif p.shape != (2, N_PARAMS):
        raise ValueError(f"raw parameters must have shape (82,) or (2, 82), got {p.shape}")
    v = p * jnp.asarray(SI_SCALE, dtype=p.dtype)
    fields: dict[str, jax.Array] = {n: v[:, INDEX[n]] for n in _SCALAR_FIELDS}
    fields["S0st"] = v[:, _S0ST_IDX]
    fields["S0sw"] = v[:, _S0SW_IDX]
    fields["phi_clr"] = phi_clr_from_lclr(fields["l_clr"])
    return Control(**fields)


def clip_raw(raw: jax.Array | np.ndarray) -> jax.Array:
    """Clip raw values (shape (..., 82)) into ``[LOWER, UPPER]`` (jnp; for the optimiser)."""
    p = jnp.asarray(raw)
    return jnp.clip(p, jnp.asarray(LOWER, dtype=p.dtype), jnp.asarray(UPPER, dtype=p.dtype))


def scaled_values(raw: np.ndarray | Sequence[float]) -> np.ndarray:
    """``raw * scale`` in the printed units: the value column of spec §6.2 (code sign convention)."""
    return np.asarray(raw, dtype=float) * SCALE


def physical_values(raw: np.ndarray | Sequence[float]) -> dict[str, float]:
    """One (82,) raw set → {name: physical value in the printed unit} (degrees, m, l_opt, ...).

    Physical means the sign convention of §5.1: rows 3–4 are ``−raw * scale`` (§11.2); all others
    equal the §6.2 value column.
    """
    p = np.asarray(raw, dtype=float)
    if p.shape != (N_PARAMS,):
        raise ValueError(f"physical_values needs one (82,) parameter set, got shape {p.shape}")
    return {s.name: float(p[i] * s.scale * s.sign) for i, s in enumerate(PARAMS)}


# --- validation and JSON IO -----------------------------------------------------------------------------


def validate(raw: np.ndarray | Sequence[Any], source: str = "parameters") -> np.ndarray:
    """Check shape (82,) or (2, 82), finiteness and bounds; return a float64 copy.

    Raises :class:`UserError` with one line naming ``source`` and the first problem found.
    """
    try:
        p = np.array(raw, dtype=float)
    except (TypeError, ValueError, OverflowError) as err:
        raise UserError(f"{source}: parameters are not numeric ({err})") from None
    if p.shape not in ((N_PARAMS,), (2, N_PARAMS)):
        raise UserError(f"{source}: parameter array has shape {p.shape}, expected (82,) or (2, 82)")
    for leg, row in enumerate(np.atleast_2d(p)):
        side = " (right leg)" if leg == 1 else ""
        for i, s in enumerate(PARAMS):
            x = row[i]
            if not math.isfinite(x):
                raise UserError(f"{source}: parameter {s.name}{side} is not finite ({x})")
            if not s.lower <= x <= s.upper:
                raise UserError(
                    f"{source}: parameter {s.name}{side} = {x:g} is outside its bounds [{s.lower:g}, {s.upper:g}]"
                )
    return p


def snap_to_bounds(raw: np.ndarray | jax.Array) -> np.ndarray:
    """A float64 copy of optimiser output clipped into ``[LOWER, UPPER]`` (shape (..., 82)), for saving.

    :func:`clip_raw` clips in float32, and float32(1.1) = 1.10000002 lies above the float64 bound 1.1, which
    :func:`validate` rightly rejects. Clipping again in float64 changes nothing the model sees: the float32
    rounding of the snapped value is the value that was evaluated.
    """
    return np.clip(np.asarray(raw, dtype=np.float64), LOWER, UPPER)


def _short(value: Any) -> str:
    """A short one-line rendering of a JSON value for error messages."""
    try:
        text = json.dumps(value, ensure_ascii=True)
    except (ValueError, RecursionError):
        text = repr(type(value).__name__)
    if len(text) > 40:
        return text[:37] + "..."
    return text


def _number(value: Any, label: str, where: str) -> float:
    """A JSON number (not bool) → float, else :class:`UserError`."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise UserError(f"{where}: {label} is not a number (got {_short(value)})")
    try:
        x = float(value)
    except OverflowError:
        raise UserError(f"{where}: {label} is too large for a number (got {_short(value)})") from None
    if not math.isfinite(x):
        raise UserError(f"{where}: {label} is not finite ({x})")
    return x


def _parse_list(values: list[Any], where: str) -> np.ndarray:
    """A bare list of 82 numbers in code order."""
    if len(values) != N_PARAMS:
        raise UserError(f"{where}: {len(values)} values, expected {N_PARAMS}")
    return np.array([_number(v, f"value #{i + 1} ({NAMES[i]})", where) for i, v in enumerate(values)])


def _parse_mapping(values: Any, where: str) -> np.ndarray:
    """A {name: raw value} object with exactly the 82 names."""
    if not isinstance(values, Mapping):
        raise UserError(f"{where}: expected an object {{name: value}}, got {_short(values)}")
    for key in values:
        if key not in INDEX:
            close = difflib.get_close_matches(str(key), NAMES, n=1, cutoff=0.5)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise UserError(f"{where}: unknown parameter name '{key}'{hint}")
    missing = [n for n in NAMES if n not in values]
    if missing:
        listed = ", ".join(missing[:5]) + (", ..." if len(missing) > 5 else "")
        raise UserError(f"{where}: {len(values)} values, expected {N_PARAMS} (missing: {listed})")
    return np.array([_number(values[n], f"parameter {n}", where) for n in NAMES])


def _parse_document(data: Any, where: str) -> np.ndarray:
    """A decoded parameter document (file format or bare list) → (82,) or (2, 82), validated."""
    if isinstance(data, list):
        if data and all(isinstance(v, list) for v in data):
            if len(data) != 2:
                raise UserError(f"{where}: {len(data)} parameter lists, expected 1 or 2 (left, right)")
            raw = np.stack([_parse_list(v, f"{where} [{side}]") for v, side in zip(data, "LR", strict=True)])
        else:
            raw = _parse_list(data, where)
    elif isinstance(data, dict):
        fmt = data.get("format", FORMAT)
        if fmt != FORMAT:
            raise UserError(f"{where}: unsupported format {_short(fmt)}, expected '{FORMAT}'")
        if "params" not in data:
            raise UserError(f"{where}: no 'params' object")
        raw = _parse_mapping(data["params"], where)
        if "params_right" in data:
            right = _parse_mapping(data["params_right"], f"{where} [params_right]")
            raw = np.stack([raw, right])
    else:
        raise UserError(
            f"{where}: expected an object with 'params' or a list of {N_PARAMS} numbers, got {_short(data)}"
        )
    return validate(raw, where)


def load_json(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a parameter file → raw (82,) or (2, 82) (with ``params_right``), validated (spec §6.2 names).

    Accepts the ``reflexjax-params-1`` format of :func:`save_json` or a bare JSON list of 82 numbers in
    code order (or two such lists, left and right). Every problem raises a one-line :class:`UserError`.
    """
    p = Path(path)
    return _parse_document(_read_document(p), str(p))


def _read_document(p: Path) -> Any:
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserError(f"{p}: parameter file not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise UserError(f"{p}: cannot read parameter file ({err})") from None
    try:
        return json.loads(text, object_pairs_hook=_unique_keys, parse_int=_parse_int)
    except json.JSONDecodeError as err:
        raise UserError(f"{p}: invalid JSON ({err.msg} at line {err.lineno}, column {err.colno})") from None
    except RecursionError:
        raise UserError(f"{p}: invalid parameter file (arrays or objects nested too deeply)") from None
    except _DuplicateKey as err:
        raise UserError(f"{p}: duplicate key {err.args[0]!r} (each name may appear once)") from None
    except ValueError as err:  # an integer literal too long to convert
        raise UserError(f"{p}: invalid JSON ({err})") from None


class _DuplicateKey(ValueError):
    pass


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """``json`` object hook: a dict, or :class:`_DuplicateKey` for a key given twice."""
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out


def _parse_int(text: str) -> int | float:
    """``json`` integer hook: integers beyond the float range stay ints (rejected as numbers later)."""
    if len(text) > 400:
        raise ValueError(f"integer literal of {len(text)} digits")
    return int(text)


def read_document(path: str | os.PathLike[str]) -> Any:
    """The decoded JSON of a parameter file; unreadable, invalid, too deeply nested or duplicate-key files
    raise a one-line :class:`UserError`."""
    return _read_document(Path(path))


def _named(row: np.ndarray) -> dict[str, float]:
    return {n: float(x) for n, x in zip(NAMES, row, strict=True)}


def _document(
    raw: np.ndarray | Sequence[Any], meta: Mapping[str, Any] | None, sequence: bool = False
) -> dict[str, Any]:
    """The ``reflexjax-params-1`` document for a validated raw array (a (K, 82) ``sequence``: a schedule)."""
    if sequence:
        seq = validate_sequence(raw, "parameter sequence to save")
        doc: dict[str, Any] = {"format": FORMAT, "params": _named(seq[0]), "sequence": [_named(r) for r in seq]}
        doc["meta"] = dict(meta or {})
        return doc
    p = validate(raw, "parameters to save")
    legs = np.atleast_2d(p)
    named = [_named(leg) for leg in legs]
    doc = {"format": FORMAT, "params": named[0]}
    if len(named) == 2:
        doc["params_right"] = named[1]
    doc["meta"] = dict(meta or {})
    return doc


def validate_sequence(raw: np.ndarray | Sequence[Any], source: str = "parameter sequence") -> np.ndarray:
    """Check a (K, 82) schedule of parameter sets (K >= 1; spec §8 unsteady behaviours) row by row."""
    p = np.array(raw, dtype=float)
    if p.ndim != 2 or p.shape[1] != N_PARAMS or len(p) < 1:
        raise UserError(f"{source}: parameter sequence has shape {p.shape}, expected (K, 82)")
    return np.stack([validate(row, f"{source} [set {k}]") for k, row in enumerate(p)])


def load_for(path: str | os.PathLike[str], schedule: bool) -> np.ndarray:
    """:func:`load_sequence` for a [schedule] config, else :func:`load_json`."""
    return load_sequence(path) if schedule else load_json(path)


def load_sequence(path: str | os.PathLike[str]) -> np.ndarray:
    """Read the ``sequence`` (K, 82) of a schedule parameter file (written by a [schedule] optimisation)."""
    p = Path(path)
    data = _read_document(p)
    if not isinstance(data, dict) or "sequence" not in data:
        raise UserError(f"{p}: no 'sequence' of parameter sets (not the result of a [schedule] run)")
    seq = data["sequence"]
    if not isinstance(seq, list) or not seq:
        raise UserError(f"{p}: 'sequence' must be a non-empty list of parameter objects")
    return validate_sequence(np.stack([_parse_mapping(r, f"{p} [sequence {k}]") for k, r in enumerate(seq)]), str(p))


def save_json(
    path: str | os.PathLike[str],
    raw: np.ndarray | Sequence[Any],
    meta: Mapping[str, Any] | None = None,
    sequence: bool = False,
) -> None:
    """Write raw (82,) or (2, 82) as ``{"format", "params", ["params_right"], "meta"}`` (atomic replace).

    With ``sequence`` raw is a (K, 82) schedule: ``params`` is its first set and ``sequence`` all K
    (:func:`load_sequence`). Values are written with full float precision, so loading round-trips exactly.
    """
    p = Path(path)
    try:
        text = json.dumps(_document(raw, meta, sequence), indent=2, ensure_ascii=False, allow_nan=False) + "\n"
    except ValueError as err:
        raise UserError(f"{p}: cannot write parameter file: its metadata is not JSON ({err})") from None
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=p.name + ".", suffix=".tmp", dir=p.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp creates 0600; a result is as readable as any other file
        os.replace(tmp, p)
    except OSError as err:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        from reflexjax.runfolder import reason

        raise UserError(f"{p}: cannot write parameter file ({reason(err)})") from None


@functools.cache
def _default_raw() -> np.ndarray:
    res = resources.files("reflexjax") / "data" / "param_02cm.json"
    return _parse_document(json.loads(res.read_text(encoding="utf-8")), "reflexjax/data/param_02cm.json")


def default_raw() -> np.ndarray:
    """The public ``param_02cm`` raw vector (82,) shipped in ``reflexjax/data`` (spec §6.2)."""
    return _default_raw().copy()


# --- table ----------------------------------------------------------------------------------------------


def format_table(raw: np.ndarray | Sequence[Any], as_json: bool = False) -> str:
    """Grouped parameter table (index, name, group, scale, raw, physical value + unit) as text.

    ``raw`` is (82,) or (2, 82) (two raw/value columns when the legs differ). With ``as_json`` the
    :func:`save_json` document is returned instead.
    """
    if as_json:
        return json.dumps(_document(raw, None), indent=2, ensure_ascii=False)
    from rich import box
    from rich.console import Console
    from rich.table import Table

    p = np.atleast_2d(np.asarray(raw, dtype=float))
    if p.shape[1:] != (N_PARAMS,) or len(p) not in (1, 2):
        raise ValueError(f"raw parameters must have shape (82,) or (2, 82), got {np.shape(raw)}")
    if len(p) == 2 and np.array_equal(p[0], p[1]):
        p = p[:1]
    phys = [physical_values(row) for row in p]
    sides = [""] if len(p) == 1 else [" L", " R"]

    table = Table(
        title="Control parameters (spec §6.2)",
        caption="physical = raw × scale in the printed unit; rows 3–4 physical c = −(raw × scale) (§11.2)",
        box=box.SIMPLE_HEAD,
    )
    for col, justify in (("#", "right"), ("name", "left"), ("group", "left"), ("symbol", "left")):
        table.add_column(col, justify=justify)
    table.add_column("scale", justify="right")
    for side in sides:
        table.add_column("raw" + side, justify="right")
    for side in sides:
        table.add_column("physical" + side, justify="right")
    table.add_column("unit", justify="left")
    for g in GROUPS:
        for s in (s for s in PARAMS if s.group == g):
            i = s.index - 1
            table.add_row(
                str(s.index),
                s.name,
                s.group,
                s.symbol,
                f"{s.scale:.4g}",
                *(f"{row[i]:.6g}" for row in p),
                *(f"{ph[s.name]:.4g}" for ph in phys),
                s.unit,
            )
        table.add_section()
    buf = io.StringIO()
    Console(file=buf, width=160, color_system=None, force_terminal=False, highlight=False).print(table)
    return "\n".join(line.rstrip() for line in buf.getvalue().rstrip().splitlines()) + "\n"
