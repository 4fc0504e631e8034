"""Sweeps (issue 6): several runs optimised together, one batched call per generation, per-run state."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import ROOT, call_cli

from reflexjax.errors import UserError
from reflexjax.sweep import Sweep, batch_size, load_sweep

EXP = ROOT / "experiments" / "smoke"


def _sweep_file(tmp_path, extra_run: str = "", head: str = "") -> str:
    p = tmp_path / "sweep.toml"
    p.write_text(f'''[sweep]
out = "{tmp_path / "out"}"
generations = 2
{head}
[[runs]]
name = "stairs"
config = "{EXP / "smoke_terrain.toml"}"

[[runs]]
name = "slope"
config = "{EXP / "smoke_slope.toml"}"
seed = 3
{extra_run}''')
    return str(p)


BLOWUP = """
[[runs]]
name = "blowup"
config = "{cfg}"
"""


@pytest.fixture(scope="module")
def blowup_cfg(tmp_path_factory):
    """A run whose every world diverges: launched at 9.5 m/s (beyond the 8 m/s divergence bound)."""
    d = tmp_path_factory.mktemp("blowup")
    text = (EXP / "smoke_slope.toml").read_text().replace("[terrain]", "[initial]\nspeed = 9.5\n\n[terrain]")
    (d / "blowup.toml").write_text(text)
    return d / "blowup.toml"


@pytest.fixture(scope="module")
def sweep_result(tmp_path_factory, blowup_cfg):
    tmp = tmp_path_factory.mktemp("sweep")
    runs, out = load_sweep(_sweep_file(tmp, BLOWUP.format(cfg=blowup_cfg)))
    sw = Sweep(runs, out)
    summary = sw.run(finish=False, stop_after=1)  # interrupted after one generation
    summary2 = Sweep(runs, out).run(resume=True, finish=False)
    return tmp, out, summary, summary2


def test_sweep_one_call_per_generation_and_per_run_state(sweep_result):
    tmp, out, s1, s2 = sweep_result
    assert s1["generation_calls"] == 1 and s2["generation_calls"] == 1  # all three runs in one call each time
    assert s2["worlds_per_generation"] == 4 + 4 + 4 and s2["worlds_range"] == [12, 12] and s2["batch_sizes"] == [16]
    for name in ("stairs", "slope", "blowup"):
        log = [json.loads(ln) for ln in (out / name / "log.jsonl").read_text().splitlines()]
        assert [r["generation"] for r in log] == [1, 2], name
        assert (out / name / "checkpoints").is_dir() and (out / name / "config.json").is_file()
        assert s2["runs"][name]["generation"] == 2
    # the diverging run only gets worst costs; the others go on unharmed
    blow = [json.loads(ln) for ln in (out / "blowup" / "log.jsonl").read_text().splitlines()]
    assert all(r["fallen"] == r["population"] for r in blow) and all(r["best"] >= 2e5 for r in blow)
    ok = [json.loads(ln) for ln in (out / "stairs" / "log.jsonl").read_text().splitlines()]
    assert all(r["best"] < 2e5 and np.isfinite(r["best"]) for r in ok)


def test_batch_size_pads_to_coarse_multiples():
    """n rounded up to a multiple of max(16, 2^⌈log₂ n⌉ / 8): 400 → 448 (steps of 64), 461 → 512."""
    assert [batch_size(n) for n in (12, 16, 17, 100, 129, 400, 448, 449, 461, 1000)] == [
        16,
        16,
        32,
        112,
        160,
        448,
        448,
        512,
        512,
        1024,
    ]
    assert all(0 <= batch_size(n) - n < max(16, n / 4) and batch_size(n) % 16 == 0 for n in range(1, 3000))


def test_sweep_run_matches_its_single_run(sweep_result, tmp_path):
    """A run of a sweep samples exactly what the same config optimised alone samples (same keys)."""
    from reflexjax.config import load_config
    from reflexjax.optimize import Optimizer

    _, out, _, _ = sweep_result
    cfg = load_config(EXP / "smoke_terrain.toml")
    Optimizer(cfg, tmp_path / "alone").run(generations=2, finish=False, progress=False)
    alone = [json.loads(ln) for ln in (tmp_path / "alone" / "log.jsonl").read_text().splitlines()]
    swept = [json.loads(ln) for ln in (out / "stairs" / "log.jsonl").read_text().splitlines()]
    for a, b in zip(alone, swept, strict=True):
        # the batch composition changes XLA's vectorisation, so costs agree to float rounding, not bits
        assert abs(a["best"] - b["best"]) <= 1e-3 * abs(a["best"]) and a["fallen"] == b["fallen"]


def test_sweep_run_stops_at_target_others_go_on(sweep_result, tmp_path, monkeypatch):
    """optimizer.stop_at_target in a sweep: the run that reaches its target leaves the batch (and is
    finished), the others run to their generation count."""
    import shutil

    from reflexjax.optimize import Optimizer

    _, out, _, _ = sweep_result
    shutil.copytree(out, tmp_path / "out")
    slope = tmp_path / "slope_stop.toml"
    text = (EXP / "smoke_slope.toml").read_text()
    slope.write_text(text.replace("[optimizer]", "[optimizer]\nstop_at_target = true"))
    (tmp_path / "sweep.toml").write_text(f'''[sweep]
out = "{tmp_path / "out"}"
generations = 4
[[runs]]
name = "stairs"
config = "{EXP / "smoke_terrain.toml"}"
[[runs]]
name = "slope"
config = "{slope}"
seed = 3
''')
    monkeypatch.setattr(Optimizer, "at_target", lambda self, stats: stats.generation >= 3)
    runs, sweep_out = load_sweep(tmp_path / "sweep.toml")
    summary = Sweep(runs, sweep_out).run(resume=True, finish=False)
    gens = {
        n: [json.loads(ln)["generation"] for ln in (sweep_out / n / "log.jsonl").read_text().splitlines()]
        for n in ("stairs", "slope")
    }
    assert gens == {"stairs": [1, 2, 3, 4], "slope": [1, 2, 3]}
    last = sorted((sweep_out / "slope" / "checkpoints").glob("gen_*"))[-1]
    host = json.loads((last / "host.json").read_text())
    assert host["target_generation"] == 3 and summary["generation_calls"] == 2


@pytest.mark.parametrize(
    "extra, head, msg",
    [
        ('\n[[runs]]\nname = "x"\nconfig = "nope.toml"\n', "", "config file not found"),
        ('\n[[runs]]\nname = "slope"\nconfig = "' + str(EXP / "smoke_slope.toml") + '"\n', "", "duplicate run name"),
        ('\n[[runs]]\nname = "fine"\nconfig = "' + str(EXP / "smoke.toml") + '"\n', "", "differs from"),
        ("", "colour = 3", "unknown key 'colour'"),
        ('\n[[runs]]\nname = "y"\nconfig = "' + str(EXP / "smoke_slope.toml") + '"\nseeds = 2\n', "", "unknown key"),
    ],
)
def test_bad_sweeps(tmp_path, extra, head, msg):
    with pytest.raises(UserError, match=msg):
        load_sweep(_sweep_file(tmp_path, extra, head))


def test_sweep_tile_contacts_must_agree(tmp_path):
    cfg = tmp_path / "point.toml"
    cfg.write_text((EXP / "smoke_terrain.toml").read_text().replace("[terrain]", '[terrain]\ncontact = "point"'))
    with pytest.raises(UserError, match="contact"):
        load_sweep(_sweep_file(tmp_path, f'\n[[runs]]\nname = "point"\nconfig = "{cfg}"\n'))


def test_bad_sweep_cli_one_line_exit_2(tmp_path):
    r = call_cli("sweep", _sweep_file(tmp_path, "", "colour = 3"))
    assert r.returncode == 2
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "colour" in err[0]
