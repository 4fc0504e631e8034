"""Pick the stage-A run of the split study that reached its target in the least wall time (issue 5).

    python benchmarks/split_pick.py runs/sweep_split runs/split_a

Copies that run's best_params.json into the second directory (stage B's start, split_b.toml) and prints one
line per run; exit status 1 if no run has reached its target (and has its final selection) yet.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path


def main(sweep_dir: str, dest: str) -> int:
    rows = []
    for summ in sorted(Path(sweep_dir).glob("*/summary.json")):
        s = json.loads(summ.read_text())
        if s.get("target_generation") is None:
            continue
        rows.append((s["target_wall_s"], s["target_generation"], s["population"], summ.parent))
        print(
            f"{summ.parent.name}: target at generation {s['target_generation']} (population {s['population']}),"
            f" {s['target_wall_s']:.1f} s of generation wall time; final selection: steady {s['steady']},"
            f" {s['speed_mps']:.3f} m/s"
        )
    if not rows:
        print("no stage-A run has reached its target yet")
        return 1
    wall, gen, pop, d = min(rows)
    Path(dest).mkdir(parents=True, exist_ok=True)
    shutil.copy(d / "best_params.json", Path(dest) / "best_params.json")
    (Path(dest) / "picked.json").write_text(
        json.dumps({"run": d.name, "population": pop, "target_generation": gen, "target_wall_s": wall}, indent=2)
    )
    print(f"stage B starts from {d.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
