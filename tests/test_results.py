"""``reflexjax results``: the behaviour table from result folders (docs/results_table.md). One-line spec errors
(exit 2), rows that say "no result yet", the numbers of a row equal to ``reflexjax evaluate --json``'s, and a
generated section that leaves the document around it byte for byte."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, call_cli

from reflexjax import params as prm
from reflexjax import runfolder as rf
from reflexjax.config import load_config
from reflexjax.studies import results as res_mod

SMOKE = ROOT / "experiments" / "smoke" / "smoke.toml"

ROW = 'name = "a"\nbehaviour = "walking"\npaper = "steady"\nresult = "a"\n'


def _spec(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "spec.toml"
    p.write_text(body, encoding="utf-8")
    return p


def _one_line_error(r, *words: str) -> None:
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], lines[0]


@pytest.mark.parametrize(
    "body, words",
    [
        ("[[behaviour]\n", ("invalid TOML",)),
        ("title = 'x'\n", ("unknown top-level key 'title'",)),
        ("", ("[[behaviour]] tables",)),
        ("[[behaviour]]\n" + ROW + "paer = 'x'\n", ("unknown key 'paer'", "did you mean 'paper'")),
        ("[[behaviour]]\n" + ROW.replace('"a"', '"a b"', 1), ("name must be",)),
        ("[[behaviour]]\n" + ROW + "[[behaviour]]\n" + ROW, ("behaviour 2 (a)", "duplicate name")),
        ("[[behaviour]]\n" + ROW.replace('paper = "steady"\n', ""), ("paper must be",)),
        ("[[behaviour]]\n" + ROW + "target = { sped = 1.2 }\n", ("unknown target key 'sped'", "'speed'")),
        ("[[behaviour]]\n" + ROW + "target = { speed = -1 }\n", ("target.speed must be",)),
        ("[[behaviour]]\n" + ROW + "target = { speed = 'fast' }\n", ("target.speed must be",)),
        ("[[behaviour]]\n" + ROW + "target = { steady = 1 }\n", ("target.steady must be true or false",)),
        ("[[behaviour]]\n" + ROW + "target = { flight_phases = 2.5 }\n", ("target.flight_phases",)),
        ("[[behaviour]]\n" + ROW + "target = { speed_tol = 0.1 }\n", ("speed_tol needs target.speed",)),
        ("[[behaviour]]\n" + ROW + "logs = []\n", ("logs must be",)),
    ],
    ids=[
        "toml",
        "top-level key",
        "no rows",
        "row key",
        "name",
        "duplicate",
        "no paper",
        "target key",
        "speed range",
        "speed text",
        "steady type",
        "flight type",
        "speed_tol alone",
        "logs",
    ],
)
def test_spec_errors_are_one_line(tmp_path, body, words):
    _one_line_error(call_cli("results", str(_spec(tmp_path, body)), "--out", str(tmp_path / "out")), *words)


def test_option_errors_are_one_line(tmp_path):
    spec = _spec(tmp_path, "[[behaviour]]\n" + ROW)
    out = ("--out", str(tmp_path / "out"))
    _one_line_error(call_cli("results", str(tmp_path / "none.toml"), *out), "no such results spec")
    _one_line_error(call_cli("results", str(spec), "--only", "a,b", *out), "unknown behaviour b")
    doc = tmp_path / "doc.md"
    _one_line_error(call_cli("results", str(spec), "--write-doc", str(doc), *out), "no such document")
    doc.write_text("# no markers\n")
    _one_line_error(call_cli("results", str(spec), "--write-doc", str(doc), *out), "needs exactly one")
    doc.write_text(f"{res_mod.END}\n{res_mod.BEGIN}\n")
    _one_line_error(call_cli("results", str(spec), "--write-doc", str(doc), *out), "comes before")
    assert not (tmp_path / "out").exists()  # nothing evaluated or written before the checks


def test_missing_folder_is_a_row(tmp_path):
    spec = _spec(tmp_path, "[[behaviour]]\n" + ROW + "target = { steady = true }\n")
    r = call_cli("results", str(spec), "--out", str(tmp_path / "out"), "--json")
    assert r.returncode == 0, r.stderr
    (row,) = json.loads(r.stdout)["rows"]
    assert row["status"] == "no result yet" and row["target_met"] is None
    md = (tmp_path / "out" / "results.md").read_text()
    assert "| walking | – | steady | steady | no result yet | — |" in md


def test_replace_section_keeps_the_text_around_it():
    before = "# Title\r\n\r\nhand-written prose, 1.23 m/s \u2014 kept\n" + res_mod.BEGIN
    after = res_mod.END + "\n\nmore prose\n\n\n"
    text = before + "\nold table\n| a |\n" + after
    out = res_mod.replace_section(text, "| new |\n")
    assert out == before + "\n| new |\n" + after
    assert res_mod.replace_section(out, "| new |\n") == out  # idempotent


def _res(**kw):
    base = {
        "fell": False,
        "diverged": False,
        "fall_time_s": None,
        "distance_m": 24.1,
        "duration_s": 20.0,
        "steady": True,
        "speed_mps": 1.2425698041915894,
        "cost_of_transport": 10.307676315307617,
        "cost": 18.56313705444336,
        "v_tgt": 1.2,
        "turn_radius_m": 319.2,
        "walking_direction_deg": 3.3,
    }
    return base | kw


def test_targets_and_texts():
    T = res_mod.Target
    ok = res_mod.check_target(T(steady=True, speed=1.2, speed_tol=0.05), _res())
    assert [c["met"] for c in ok] == [True, True]
    assert res_mod.outcome_text(_res(), T()) == "steady 20.0 s, 1.243 m/s, CoT 10.31 J/(kg m); cost 18.56"
    slow = res_mod.check_target(T(steady=True, speed=0.8), _res(speed_mps=1.046))
    assert not slow[1]["met"] and slow[1]["why"] == "speed 1.046 m/s"
    fell = _res(fell=True, steady=False, fall_time_s=12.34, distance_m=8.44, duration_s=12.34)
    assert res_mod.outcome_text(fell, T()).startswith("falls after 8.4 m at 12.3 s")
    (d,) = res_mod.check_target(T(duration=20.0), fell)
    assert not d["met"] and d["why"] == "falls at 12.3 s"
    assert [c["met"] for c in res_mod.check_target(T(duration=20.0), _res(steady=False))] == [True]
    assert not res_mod.check_target(T(max_turn_radius=10.0), _res())[0]["met"]
    assert res_mod.check_target(T(max_turn_radius=10.0), _res(turn_radius_m=6.5))[0]["met"]
    assert res_mod.check_target(T(min_direction_change=30.0), _res(walking_direction_deg=-31.0))[0]["met"]
    assert not res_mod.check_target(T(max_cot=6.0), _res())[0]["met"]
    right = T(max_turn_radius=10.0, side="right")
    assert [c["met"] for c in res_mod.check_target(right, _res(turn_radius_m=6.5, yaw_rate_rad_s=-0.18))] == [1, 1]
    wrong = res_mod.check_target(right, _res(turn_radius_m=6.5, yaw_rate_rad_s=0.18))[1]
    assert not wrong["met"] and wrong["why"] == "yaw rate +0.18 rad/s" and wrong["condition"] == "to the right"
    left50 = T(min_direction_change=30.0, side="left")
    assert not res_mod.check_target(left50, _res(walking_direction_deg=-31.0))[1]["met"]
    assert res_mod.target_text(right, None) == "turn radius ≤ 10.0 m, to the right"
    assert res_mod.check_target(T(speed="v_tgt"), _res(v_tgt=1.25))[0]["met"]
    assert res_mod.target_text(T(steady=True, speed="v_tgt"), None) == "steady, the run's v_tgt ± 0.050 m/s"
    obst = res_mod.check_target(T(past_obstacles=True), _res(distance_m=18.6), obstacles_end=7.75)
    assert obst[0]["met"] and obst[0]["condition"] == "past the obstacles (x ≥ 7.75 m)"
    assert not res_mod.check_target(T(past_obstacles=True), _res(), obstacles_end=None)[0]["met"]
    assert not res_mod.check_target(T(flight_phases=4), _res())[0]["met"]  # not traced
    assert res_mod.check_target(T(flight_phases=4), _res(), flight=5)[0]["met"]
    t = np.arange(0, 3, 0.005)
    contact = np.ones((len(t), 2))
    for start in (0.2, 1.5, 2.0, 2.5):  # the first is in the start-up
        contact[(t >= start) & (t < start + 0.05)] = 0
    contact[(t >= 2.8) & (t < 2.805)] = 0  # one sample: shorter than FLIGHT_MIN_S
    assert res_mod.count_flight_phases(t, contact) == 3
    assert res_mod.wall_text({"unrecorded": 275.6, "cpu:cpu": 8889.8, "gpu:NVIDIA H200": 311.1}) == (
        "276 s device not logged + 8890 s CPU + 311 s NVIDIA H200"
    )


def _log(folder: Path, devices: list[str], name: str = "log.jsonl", population: int = 4) -> None:
    """Generation lines as the optimiser writes them (the first without a device field, as older logs)."""
    for g, dev in enumerate(devices, 1):
        rec = {"generation": g, "best": 1e5, "median": 2e5, "sigma": 0.05, "fallen": 1, "steady": 0}
        rec |= {"best_speed": 1.2, "best_cot": 9.0, "wall_s": 10.0 * g + 0.25, "steps_per_s": 1e3, "restart": 0}
        rec |= {"population": population} | ({"device": dev} if dev else {})
        rf.append_line(folder / name, json.dumps(rec))


def test_rows_equal_reflexjax_evaluate(tmp_path):
    """A final result, a checkpoint-only run, a log-only run and a missing folder; the two evaluated rows equal
    what ``reflexjax evaluate FILE --json`` prints for their parameter files (the smoke config, 1 s)."""
    cfg = load_config(SMOKE)
    raw = prm.default_raw()
    fin, ckpt, started = tmp_path / "final", tmp_path / "ckpt", tmp_path / "started"  # spec: result = NAME
    for d in (fin, ckpt / "checkpoints" / "gen_000003", started):
        d.mkdir(parents=True)
    prm.save_json(fin / "best_params.json", raw, meta={"source": "reflexjax optimize", "config": cfg.to_dict()})
    _log(fin, ["", "cpu:cpu", "gpu:NVIDIA H200"])
    _log(fin, ["gpu:NVIDIA H200"], name="stage_b.jsonl", population=8)
    (ckpt / "config.json").write_text(json.dumps(cfg.to_dict()))
    host = {"generation": 3, "restart": 0, "population": 4, "gen_in_restart": 3, "best_cost": 1e5, "wall_s": 3.0}
    best = np.asarray(raw, dtype=float) * 1.001
    (ckpt / "checkpoints" / "gen_000003" / "host.json").write_text(json.dumps(host | {"best_params": best.tolist()}))
    (ckpt / "checkpoints" / "gen_000004.tmp").mkdir()  # a checkpoint being written: not read
    _log(ckpt, ["cpu:cpu"] * 3)
    _log(started, ["cpu:cpu"] * 2)
    spec = _spec(
        tmp_path,
        "[[behaviour]]\n" + ROW.replace('"a"', '"final"') + 'logs = ["log.jsonl", "stage_b.jsonl"]\n'
        "target = { steady = true, speed = 1.2 }\n"
        "[[behaviour]]\n" + ROW.replace('"a"', '"ckpt"') + "target = { duration = 1.0 }\n"
        "[[behaviour]]\n" + ROW.replace('"a"', '"started"') + "[[behaviour]]\n" + ROW.replace('"a"', '"missing"'),
    )
    out = tmp_path / "out"
    doc = tmp_path / "doc.md"
    prose_a, prose_b = "# Behaviours\n\nprose before\n" + res_mod.BEGIN, res_mod.END + "\nprose after\n"
    doc.write_text(prose_a + "\nstale\n" + prose_b)
    r = call_cli("results", str(spec), "--out", str(out), "--json", "--write-doc", str(doc))
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data == json.loads((out / "results.json").read_text())
    rows = {row["name"]: row for row in data["rows"]}
    assert [row["status"] for row in data["rows"]] == ["final", "in progress", "no result yet", "no result yet"]

    ev = call_cli("evaluate", rows["final"]["params"], "--json")
    assert ev.returncode == 0, ev.stderr
    assert rows["final"]["evaluation"] == json.loads(ev.stdout)
    assert rows["final"]["params"] == str(fin / "best_params.json")
    assert rows["final"]["ground"] == "paper"  # the smoke config's (default) ground, from the recorded config
    run = rows["final"]["run"]
    assert run["generations"] == 3 + 1 and run["population"] == [4, 8]
    assert run["wall_s_by_device"] == {"unrecorded": 10.25, "cpu:cpu": 20.25, "gpu:NVIDIA H200": 30.25 + 10.25}
    checks = rows["final"]["target_checks"]
    assert [c["key"] for c in checks] == ["steady", "speed"]
    assert rows["final"]["target_met"] is all(c["met"] for c in checks)

    in_progress = Path(rows["ckpt"]["params"])
    assert in_progress == out / "in_progress" / "ckpt" / "best_params.json"
    assert rows["ckpt"]["checkpoint"]["generation"] == 3
    np.testing.assert_array_equal(prm.load_json(in_progress), prm.snap_to_bounds(best))
    ev = call_cli("evaluate", str(in_progress), "--json")
    assert rows["ckpt"]["evaluation"] == json.loads(ev.stdout)
    assert rows["ckpt"]["evaluation"] != rows["final"]["evaluation"]
    assert rows["started"]["run"]["generations"] == 2 and "evaluation" not in rows["started"]

    md = (out / "results.md").read_text()
    e = rows["final"]["evaluation"]
    cells = dict(zip([r_["name"] for r_ in data["rows"]], md.splitlines()[4:], strict=True))
    speed = f"{e['speed_mps']:.3f} m/s"
    assert speed in cells["final"] and f"cost {e['cost']:.2f}" in cells["final"]
    assert "| 4 | 4 / 8 × 2 scenarios | 10 s device not logged + 20 s CPU + 40 s NVIDIA H200 |" in cells["final"]
    assert "in progress, the best so far of checkpoint generation 3:" in cells["ckpt"]
    assert "no result yet (its log holds 2 generations)" in cells["started"]
    assert "| no result yet | — | – |" in cells["missing"]
    text = doc.read_text()
    assert text.startswith(prose_a + "\n") and text.endswith(prose_b)
    assert text[len(prose_a) + 1 : -len(prose_b)] == md


def test_effort_table_reads_the_logs_alone(tmp_path):
    """``--effort``: state, generations, population and wall time per device of each row, nothing evaluated."""
    fin, ckpt, started = tmp_path / "final", tmp_path / "ckpt", tmp_path / "started"
    for d in (fin, ckpt / "checkpoints" / "gen_000002", started):
        d.mkdir(parents=True)
    (fin / "best_params.json").write_text("{}")  # never read
    _log(fin, ["cpu:cpu", "gpu:NVIDIA H200"])
    host = {"generation": 2, "best_cost": 1e5, "best_params": [1.0]}
    (ckpt / "checkpoints" / "gen_000002" / "host.json").write_text(json.dumps(host))
    _log(ckpt, ["cpu:cpu"] * 2, population=16)
    _log(started, ["cpu:cpu"])
    (tmp_path / "sweep_summary.json").write_text(
        json.dumps({"runs": {"final": {}}})
    )  # ckpt: a run of its own beside it
    body = "".join("[[behaviour]]\n" + ROW.replace('"a"', f'"{n}"') for n in ("final", "ckpt", "started", "missing"))
    spec = _spec(tmp_path, body)
    r = call_cli("results", str(spec), "--out", str(tmp_path / "out"), "--effort")
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("| walking")]
    assert lines == [
        f"| walking | final | 2 | 4 | 10 s CPU + 20 s NVIDIA H200 (sweep) | `{fin}` |",
        f"| walking | checkpoint 2 | 2 | 16 | 30 s CPU | `{ckpt}` |",
        f"| walking | log only | 1 | 4 | 10 s CPU | `{started}` |",
        f"| walking | no result yet | – | – | – | `{tmp_path / 'missing'}` |",
    ]
