"""Census of an XLA dump: per optimised module, its ``while`` loops, conditionals and custom calls, with the
JAX op name and source line each came from (the ops that make a GPU copy a predicate to the host).

    XLA_FLAGS="--xla_dump_to=/tmp/dump --xla_dump_hlo_as_text" python benchmarks/profile_step.py ...
    python benchmarks/hlo_census.py /tmp/dump

Prints the largest modules first (``--modules`` of them).
"""

from __future__ import annotations

import argparse
import re
from collections import Counter
from pathlib import Path

OPS = re.compile(r"=\s*\S.*?\s(while|conditional|custom-call)\(")
TARGET = re.compile(r'custom_call_target="([^"]+)"')
META = re.compile(r'op_name="([^"]*)"(?:.*?source_file="([^"]*)")?(?:.*?source_line=(\d+))?')


def census(text: str) -> Counter:
    """(kind, detail) → count over every instruction of one module's text."""
    out: Counter = Counter()
    for line in text.splitlines():
        m = OPS.search(line)
        if not m:
            continue
        kind = m.group(1)
        detail = ""
        if kind == "custom-call":
            t = TARGET.search(line)
            detail = t.group(1) if t else "?"
        md = META.search(line)
        if md:
            src = f"{Path(md.group(2)).name}:{md.group(3)}" if md.group(2) else ""
            detail = f"{detail} {md.group(1)[-90:]} {src}".strip()
        out[kind, detail] += 1
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dump")
    ap.add_argument("--modules", type=int, default=4)
    a = ap.parse_args()
    files = sorted(Path(a.dump).glob("*after_optimizations.txt"), key=lambda p: -p.stat().st_size)
    for f in files[: a.modules]:
        text = f.read_text()
        c = census(text)
        fusions = len(re.findall(r"^\s*(?:ROOT )?%\S+ = \S+ fusion\(", text, flags=re.M))
        totals = Counter()
        for (kind, _), n in c.items():
            totals[kind] += n
        print(f"## {f.name} ({f.stat().st_size // 1024} KiB): {dict(totals)}, {fusions} fusions")
        for (kind, detail), n in sorted(c.items(), key=lambda kv: (kv[0][0], -kv[1])):
            print(f"{n:5d} {kind:12s} {detail}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
