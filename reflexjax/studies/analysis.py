"""``reflexjax analyse modules`` and ``reflexjax stim``: the command line of the gait analyses
:mod:`reflexjax.studies.modules` (spec §8, Fig. 6) and :mod:`reflexjax.studies.stim` (§8 Fig. 8, §9.22).
"""

from __future__ import annotations

import argparse
from typing import Any

from reflexjax.studies.modules import modules_command
from reflexjax.studies.stim import stim_command

# --- command line ----------------------------------------------------------------------------------------------


def _cmd_analyse(a: argparse.Namespace) -> int:
    return modules_command(a.params, a.out, a.config, a.duration, a.rough_height, a.rough_start)


def _cmd_stim(a: argparse.Namespace) -> int:
    return stim_command(a.params, a.out, a.config, a.amplitude, a.phases, a.pulse, a.window, a.duration, a.cycle)


def register(sub: Any) -> None:
    """Add ``analyse modules`` and ``stim`` to an argparse subparsers object (``p.add_subparsers()``).

    Each command sets both ``func`` and ``fn`` (what ``reflexjax.cli.main`` calls) to ``f(args) -> exit code``.
    """
    q = sub.add_parser("analyse", help="gait analyses (module contributions, spec §8 Fig. 6)")
    qs = q.add_subparsers(dest="analyse_cmd", required=True)
    s = qs.add_parser("modules", help="peak activation each reflex module contributes (steady and rough terrain)")
    s.add_argument("params")
    s.add_argument("--config")
    s.add_argument("--out", default="out/modules")
    s.add_argument("--duration", type=float, default=20.0, help="simulated s per world (default 20)")
    s.add_argument(
        "--rough-height",
        type=float,
        default=0.04,
        help="rough patches uniform in ±H m (default 0.04; the paper trained on 0.10)",
    )
    s.add_argument("--rough-start", type=float, default=10.0, help="x where the 20 m rough stretch starts (m)")
    s.set_defaults(func=_cmd_analyse, fn=_cmd_analyse)
    q = sub.add_parser("stim", help="epidural stimulation test: pulse responses over the gait cycle (Fig. 8)")
    q.add_argument("params")
    q.add_argument("--config")
    q.add_argument("--out", default="out/stim")
    q.add_argument("--amplitude", type=float, default=0.1, help="pulse = A × each signal's typical range")
    q.add_argument("--phases", type=int, default=16)
    q.add_argument("--pulse", type=float, default=0.02, help="pulse length (s)")
    q.add_argument("--window", type=float, default=0.1, help="response window from pulse onset (s)")
    q.add_argument("--duration", type=float, default=12.0, help="baseline s to find a steady cycle (default 12)")
    q.add_argument(
        "--cycle", type=float, nargs=2, metavar=("T_HS", "PERIOD"), help="use this cycle (s) instead of detecting one"
    )
    q.set_defaults(func=_cmd_stim, fn=_cmd_stim)
