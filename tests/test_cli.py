"""The command line: model card, parameter table and checks, evaluate --json; one-line errors, exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import call_cli, run_cli

from reflexjax import params as prm


def test_info_json():
    r = call_cli("info", "--json")
    assert r.returncode == 0, r.stderr
    card = json.loads(r.stdout)  # in-process; the pure-JSON stdout of a fresh process is checked by test_evaluate_json
    assert card["mass_kg"] == pytest.approx(80.0)
    assert card["dofs"][1:] == ["hip_roll_L", "hip_L", "knee_L", "ankle_L", "hip_roll_R", "hip_R", "knee_R", "ankle_R"]
    assert card["timestep_s"] > 0
    mus = card["muscles"]
    assert len(mus) == 22 and {m["side"] for m in mus} == {"L", "R"}
    for m in mus:
        for key in ("name", "side", "F_max", "l_opt", "l_slack", "lce_norm_standing", "moment_arm_cm_standing"):
            assert key in m
    vas = next(m for m in mus if m["name"] == "VAS" and m["side"] == "L")
    assert vas["lce_norm_standing"] == pytest.approx(0.535, abs=1e-3)
    assert vas["moment_arm_cm_standing"]["knee"] == pytest.approx(5.97, abs=1e-2)
    r2 = call_cli("info")
    assert r2.returncode == 0 and "GLU" in r2.stdout


def test_params_show_lists_82():
    r = call_cli("params", "show", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert len(doc["params"]) == 82
    r = call_cli("params", "show")
    assert r.returncode == 0
    assert all(name in r.stdout for name in ("alpha0_s", "K_sw_f", "S0st_SOL", "G_HAM9"))


@pytest.mark.parametrize("case", ["short", "misspelt", "nan"])
def test_params_check_rejects(tmp_path, case):
    names = list(prm.NAMES)
    vals = {n: float(v) for n, v in zip(names, prm.default_raw(), strict=True)}
    if case == "short":
        vals.pop(names[-1])
        doc = list(vals.values())
    elif case == "misspelt":
        vals["G_VAS1x"] = vals.pop("G_VAS1")
        doc = {"format": prm.FORMAT, "params": vals}
    else:
        doc = {"format": prm.FORMAT, "params": vals}
    path = tmp_path / f"{case}.json"
    text = json.dumps(doc)
    if case == "nan":
        text = text.replace(str(vals["G_VAS1"]), "NaN", 1)
    path.write_text(text)
    r = call_cli("params", "check", str(path))
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert {"short": "81", "misspelt": "G_VAS1x", "nan": "G_VAS1"}[case] in lines[0]


def test_params_check_accepts_shipped(tmp_path):
    path = tmp_path / "ok.json"
    prm.save_json(path, prm.default_raw())
    r = call_cli("params", "check", str(path))
    assert r.returncode == 0, r.stderr


def test_evaluate_json(tmp_path, root):
    path = tmp_path / "p.json"
    prm.save_json(path, prm.default_raw())
    r = run_cli("evaluate", str(path), "--config", str(root / "experiments" / "smoke" / "smoke.toml"), "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    for key in (
        "fell",
        "fall_time_s",
        "distance_m",
        "duration_s",
        "steady",
        "steps",
        "speed_mps",
        "cost_of_transport",
        "cost",
    ):
        assert key in res
    assert res["duration_s"] == pytest.approx(1.0) and not res["fell"]
    assert np.isfinite(res["cost"]) and np.isfinite(res["cost_of_transport"])
    bad = call_cli("evaluate", str(path), "--duration", "-1", "--json")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
