"""Time to a walking gait: from a config's starting vector to the first steady gait that ``evaluate`` confirms.

Runs ``--seeds`` copies of CONFIG (each with its own CMA-ES seed, at ``--population``) side by side in one
``reflexjax sweep`` with ``stop_at_target`` on: each run ends at the first generation whose best world walks
steadily within ``target_speed_tol`` of v_tgt, and the sweep's final selection then picks, one world at a time,
the set that ``reflexjax evaluate`` reproduces. Every seed's ``best_params.json`` is then checked by
``reflexjax evaluate --json`` in a fresh process: steady for the config's duration, speed within
``final_speed_tol`` of v_tgt. Reported per seed: generations to the target, population, the sweep's
generation wall time up to then (an upper bound for the run alone: the other seeds share every call), and
whether ``evaluate`` confirmed it; then the median wall time, once every seed is confirmed.

With ``--stage-b CONFIG_B`` the search is two stages (as the MuJoCo-contact gait's split: a coarse search model,
then the results model): every seed that reached stage A's target continues in a second sweep of CONFIG_B started from
its stage-A gait, and only stage B's gait is confirmed; generations and wall times are the two stages' sums.

    python benchmarks/time_to_walk.py experiments/studies/time_to_walk_a.toml \
        --stage-b experiments/studies/time_to_walk_b.toml --out runs/time_to_walk --time-limit 540
        # again with the same --out to resume

Writes OUT/time_to_walk.json and prints a Markdown table (benchmarks/RESULTS.md).
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def sweep_file(configs: dict[int, Path], population: int, out: Path) -> Path:
    """OUT/sweep.toml: one run per seed (``configs``: seed → config), every one stopping at its target."""
    lines = [f'[sweep]\nout = "{out}"\n', "[overrides.optimizer]\nstop_at_target = true\n"]
    for s, config in configs.items():
        lines.append(f'[[runs]]\nname = "seed{s}"\nconfig = "{config}"\nseed = {s}\npopulation = {population}\n')
    p = out / "sweep.toml"
    p.write_text("\n".join(lines))
    return p


def stage_b_config(config_b: Path, start: Path, out: Path, seed: int) -> Path:
    """OUT/seedK_b.toml: ``config_b`` started from stage A's gait ``start``."""
    p = out / f"seed{seed}_b.toml"
    p.write_text(f'extends = "{config_b}"\n\n[controller]\ninit_params = "{start}"\n')
    return p


def run_sweep(configs: dict[int, Path], population: int, out: Path, time_limit: float | None) -> tuple[int, float]:
    """The sweep of ``configs`` in ``out`` (resumed if it has checkpoints): (exit status, wall s)."""
    out.mkdir(parents=True, exist_ok=True)
    sw = sweep_file(configs, population, out)
    resume = any((out / f"seed{s}" / "checkpoints").exists() for s in configs)
    cmd = [sys.executable, "-m", "reflexjax.cli", "sweep", str(sw), "--out", str(out)]
    cmd += ["--resume"] * resume + (["--time-limit", str(time_limit)] if time_limit else [])
    t0 = time.perf_counter()
    child = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL)
    # SIGTERM / SIGINT reach the sweep, which checkpoints and defers its pending final selections to --resume
    forward = {sig: signal.signal(sig, lambda n, _f: child.send_signal(n)) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        rc = child.wait()
    finally:
        for sig, old in forward.items():
            signal.signal(sig, old)
    return rc, time.perf_counter() - t0


def stage(run: Path) -> dict:
    """Generations run, target generation and wall time, device, of one run folder."""
    summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").exists() else {}
    log_file = run / "log.jsonl"
    log = [json.loads(ln) for ln in log_file.read_text().splitlines()] if log_file.exists() else []
    done = summary.get("target_generation") is not None and (run / "best_params.json").exists()
    return {
        "generations": len(log),
        "target_generation": summary.get("target_generation"),
        "target_wall_s": summary.get("target_wall_s"),
        "device": log[-1].get("device") if log else None,
        "final_selection_s": summary.get("final_selection_s"),
        "final_selection_device": summary.get("final_selection_device"),
        "done": done,
    }


def confirm(params: Path, v_tgt: float, tol: float) -> dict:
    """``reflexjax evaluate PARAMS --json`` in a fresh process; steady and within ``tol`` of ``v_tgt``."""
    r = subprocess.run(
        [sys.executable, "-m", "reflexjax.cli", "evaluate", str(params), "--json"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    if r.returncode != 0 or not lines:
        return {"confirmed": False, "error": (r.stderr.strip().splitlines() or ["no output"])[-1]}
    ev = json.loads(lines[-1])
    ok = bool(ev["steady"]) and not ev["fell"] and abs(float(ev["speed_mps"]) - v_tgt) <= tol
    return {
        "confirmed": ok,
        "steady": ev["steady"],
        "speed_mps": ev["speed_mps"],
        "cost_of_transport": ev["cost_of_transport"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--population", type=int, default=64)
    ap.add_argument("--stage-b", help="a second config, started from every seed's stage-A gait")
    ap.add_argument("--time-limit", type=float, help="stop (checkpointed) after this many seconds in all")
    ap.add_argument(
        "--report",
        action="store_true",
        help="run no sweep: confirm and tabulate the runs already in OUT (e.g. made on a GPU, finished elsewhere)",
    )
    a = ap.parse_args()

    from reflexjax.config import load_config

    config = Path(a.config).resolve()
    cfg = load_config(config)
    out = Path(a.out).resolve()
    seeds = [int(s) for s in a.seeds.split(",")]
    t_end = time.perf_counter() + a.time_limit if a.time_limit else None
    rc, sweep_s = (0, 0.0) if a.report else run_sweep({s: config for s in seeds}, a.population, out / "a", a.time_limit)
    stopped = rc == 130  # SIGTERM / SIGINT: checkpointed; report what is there, resume with the same --out
    if rc not in (0, 130):
        print(f"time_to_walk: the stage-A sweep exited with {rc}", file=sys.stderr)
        return rc
    stages = {s: [stage(out / "a" / f"seed{s}")] for s in seeds}
    final = {s: out / "a" / f"seed{s}" for s in seeds}
    if a.stage_b:
        cfg = load_config(Path(a.stage_b).resolve())
        ready = {
            s: stage_b_config(Path(a.stage_b).resolve(), final[s] / "best_params.json", out, s)
            for s in seeds
            if stages[s][0]["done"]
        }
        left = None if t_end is None else t_end - time.perf_counter()
        if a.report:
            ready = {s: c for s, c in ready.items() if (out / "b" / f"seed{s}" / "log.jsonl").exists()}
        elif ready and not stopped and (left is None or left > 60):
            rc, tb = run_sweep(ready, a.population, out / "b", left)
            sweep_s += tb
            stopped = rc == 130
            if rc not in (0, 130):
                print(f"time_to_walk: the stage-B sweep exited with {rc}", file=sys.stderr)
                return rc
        for s in seeds:
            final[s] = out / "b" / f"seed{s}"
            stages[s].append(stage(final[s]) if s in ready else {"done": False, "generations": 0})
    tol = cfg.optimizer.final_speed_tol or 0.05
    rows = []
    for s in seeds:
        st = stages[s]
        done = all(x["done"] for x in st)
        row = {
            "seed": s,
            "population": a.population,
            "stages": st,
            "generations": sum(x["generations"] for x in st),
            "target_generation": sum(x["target_generation"] for x in st) if done else None,
            "target_wall_s": sum(x["target_wall_s"] for x in st) if done else None,
            "device": st[-1].get("device") or st[0].get("device"),
        }
        check = done and not stopped
        row.update(confirm(final[s] / "best_params.json", cfg.evaluation.v_tgt, tol) if check else {"confirmed": False})
        rows.append(row)
    done = [r["target_wall_s"] for r in rows if r["confirmed"]]
    doc = {
        "config": str(config.relative_to(ROOT)) if config.is_relative_to(ROOT) else str(config),
        "sweep_call_s": sweep_s,
        "rows": rows,
        "median_wall_s": statistics.median(done) if len(done) == len(rows) else None,
        "confirmed": len(done),
    }
    (out / "time_to_walk.json").write_text(json.dumps(doc, indent=1) + "\n")
    import jax

    where = jax.devices()[0].device_kind if jax.default_backend() == "gpu" else jax.default_backend()
    print(f"{doc['config']}, population {a.population}, seeds {a.seeds}; sweep call {sweep_s:.0f} s\n")
    print(
        "| seed | generations to target (per stage) | population | generation wall to target (s) "
        f"| final selections (s, device) | `evaluate` on {where}: steady, m/s, CoT | optimised on |"
    )
    print("|---:|---:|---:|---:|---|---|---|")
    for r in rows:
        st = r["stages"]
        per = " + ".join(str(x.get("target_generation") or f"— ({x['generations']} run)") for x in st)
        tg = f"{r['target_generation']} ({per})" if r["target_generation"] is not None else f"not yet: {per}"
        wall = f"{r['target_wall_s']:.0f}" if r["target_wall_s"] is not None else "—"
        sel = " + ".join(f"{x['final_selection_s']:.0f}" if x.get("final_selection_s") is not None else "—" for x in st)
        sel_dev = sorted({x["final_selection_device"] for x in st if x.get("final_selection_device")})
        ev = (
            f"{'confirmed' if r['confirmed'] else 'NOT confirmed'}: {r['steady']}, {r['speed_mps']:.3f}, "
            f"{r['cost_of_transport']:.2f}"
            if "speed_mps" in r
            else r.get("error", "—")
        )
        sel = f"{sel} ({', '.join(sel_dev) or '—'})"
        print(f"| {r['seed']} | {tg} | {r['population']} | {wall} | {sel} | {ev} | {r['device']} |")
    med = doc["median_wall_s"]
    print(
        f"\nmedian wall time to a confirmed gait: {f'{med:.0f} s' if med is not None else 'not every seed there yet'}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
