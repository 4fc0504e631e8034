"""``reflexjax robustness {terrain, push}`` (spec §8, paper Table 1): the command line of the two robustness
studies, :mod:`reflexjax.studies.terrain` and :mod:`reflexjax.studies.push`. See docs/robustness.md.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from reflexjax import terrain as tr
from reflexjax.errors import UserError
from reflexjax.studies.push import DIRECTIONS, push_command
from reflexjax.studies.terrain import terrain_command

# --- command line ------------------------------------------------------------------------------------------


def register(sub: Any) -> None:
    """Add ``robustness {terrain, push}`` to an argparse subparsers object (``func``/``fn``: args -> int)."""
    q = sub.add_parser("robustness", help="rough-terrain and push robustness of a gait (paper Table 1)")
    rs = q.add_subparsers(dest="robustness_cmd", required=True)
    t = rs.add_parser("terrain", help="share of random rough terrains crossed per max step height (Table 1A)")
    t.add_argument("params", help="parameter file (JSON)")
    t.add_argument("--config", help="TOML config (default: the parameter file's meta.config, else the default)")
    t.add_argument("--trials", type=int, default=20, help="random terrains per height (default 20)")
    t.add_argument("--heights", default="0,2,4,6,8,10", help="max step heights ±h in cm (default 0,2,4,6,8,10)")
    t.add_argument("--out", default="out/robustness_terrain")
    t.add_argument("--duration", type=float, help="simulated s per trial (default 40 m / v_tgt)")
    t.add_argument("--seed", type=int, default=0, help="terrain seed of trial 0 (trial k uses seed + k)")
    t.add_argument(
        "--contact",
        choices=tr.CONTACTS,
        help="tile contact: box (risers are walls) or point (ground "
        "height under each foot sphere, the paper's contact); default the config's [terrain] contact",
    )
    t.set_defaults(func=terrain_command, fn=terrain_command)
    p = rs.add_parser("push", help="largest pelvis impulse survived per onset and direction (Table 1B)")
    p.add_argument("params", help="parameter file (JSON)")
    p.add_argument("--config", help="TOML config (default: the parameter file's meta.config, else the default)")
    p.add_argument("--onsets", default="0,10,20,30,40", help="push onsets, %% of the gait cycle (default 0,...,40)")
    p.add_argument("--directions", default=",".join(DIRECTIONS), help="forward, backward, medial, lateral")
    p.add_argument("--iters", type=int, default=8, help="bisection rounds (default 8)")
    p.add_argument("--max-impulse", type=float, default=150.0, help="upper end of the bisection, N·s (default 150)")
    p.add_argument("--post", type=float, default=5.0, help="survived = no fall within this many s of onset")
    p.add_argument(
        "--settle",
        type=float,
        default=5.0,
        help="the cycle starts at the first left heel strike after this many s of unpushed walking (default 5)",
    )
    p.add_argument("--out", default="out/robustness_push")
    p.set_defaults(func=push_command, fn=push_command)


def main(argv: list[str] | None = None) -> int:
    """``python -m reflexjax.studies.robustness {terrain,push} ...`` (the same as ``reflexjax robustness ...``)."""
    import reflexjax  # noqa: F401  (silences MJX's import message)

    parser = argparse.ArgumentParser(prog="reflexjax")
    register(parser.add_subparsers(dest="cmd", required=True))
    a = parser.parse_args(["robustness", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(a.func(a) or 0)
    except UserError as e:
        print(f"reflexjax: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
