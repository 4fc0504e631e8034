"""``analyse modules`` and ``stim`` (spec §8 Figs 6 and 8, §9.22) on tiny runs of the shipped gait.

Two compiles in all: the module run (both worlds in one call of the tile body) and the stimulation batch
(baseline + 1 phase, a given cycle so no detection pre-run); the second stimulation call reuses the first's.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from reflexjax import analysis as an
from reflexjax import spinal as sp
from reflexjax.errors import UserError
from reflexjax.evaluate import load_run
from reflexjax.gait import find_cycle

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
DURATION = 1.0  # s simulated (modules); the stimulation batch runs to the end of its response window (0.6 s)
CYCLE = (0.4, 0.4)  # given (t_hs, T): 1 s holds no steady gait cycle


@pytest.fixture(scope="module")
def gait(root: Path):
    params = root / "experiments" / "results" / "walk_1p2" / "best_params.json"
    raw, cfg, _ = load_run(params)
    assert cfg.body.timestep == pytest.approx(0.0025)  # the file's meta.config (cheapest step)
    return params, raw, cfg


@pytest.fixture(scope="module")
def modules(gait, tmp_path_factory):
    _, raw, cfg = gait
    res = an.module_contributions(cfg, raw, DURATION, rough_height=0.02, rough_start=0.3, steady_on_tiles=True)
    out = tmp_path_factory.mktemp("modules")
    return res, out, an.write_modules(out, res)


@pytest.fixture(scope="module")
def stims(gait):
    _, raw, cfg = gait
    zero = an.stim_test(cfg, raw, amplitude=0.0, phases=1, duration=DURATION, cycle=CYCLE)
    pos = an.stim_test(cfg, raw, amplitude=0.1, phases=1, duration=DURATION, cycle=CYCLE)
    return zero, pos


def _png(path: Path) -> None:
    assert path.is_file() and path.read_bytes()[:8] == PNG_MAGIC, path


def test_modules_outputs(modules):
    res, out, files = modules
    assert {f.name for f in files} == {"modules.csv", "modules.png", "modules.json"}
    _png(out / "modules.png")
    lines = (out / "modules.csv").read_text().splitlines()
    header = lines[0].split(",")
    rows = [r.split(",") for r in lines[1:]]
    assert len(rows) == 2 * 11 * 10 and all(len(r) == len(header) for r in rows)
    vals = np.asarray([[float(x) for x in r[4:]] for r in rows])
    assert np.all(np.isfinite(vals))
    assert {r[0] for r in rows} == set(an.CONDITIONS)
    assert not any(res.fell) and all(w["samples"] > 0 for w in res.windows)
    table = an.modules_table(res)
    assert "M7" in table and "< 2" in table and "36" in table


def test_modules_physics(modules):
    """Only pathways of spec §4.7 contribute; stance force feedback (M1 → SOL) drives SOL in both conditions."""
    res = modules[0]
    for j, mu in enumerate(an.MUSCLES):
        for k in range(sp.N_MODULES):
            if k + 1 not in sp.MEMBERSHIP[mu]:
                assert np.all(res.peak_stim[:, :, j, k] == 0) and np.all(res.min_stim[:, :, j, k] == 0), (mu, k + 1)
    sol_m1 = res.combined("peak_act")[:, an.MUSCLES.index("SOL"), 0]
    assert np.all(sol_m1 > 0.05), sol_m1


def test_stim_null_and_response(stims, tmp_path):
    zero, pos = stims
    for r in (zero, pos):
        assert r.ptp.shape == (1, 2, 11) and np.all(np.isfinite(r.ptp))
        assert r.pre_onset_max == 0.0  # pulsed world = its control until the pulse (same state, same batch)
        assert r.cycle_source == "given" and not any(r.fell)
    assert np.all(zero.ptp == 0.0)  # no pulse, no response
    assert pos.ptp[0, 0].max() > 1e-3  # a 10 % pulse on every afferent evokes a response in some left muscle
    files = an.write_stim(tmp_path, pos)
    assert {f.name for f in files} == {"stim.csv", "stim_right.csv", "ranges.csv", "stim.png", "stim.json"}
    _png(tmp_path / "stim.png")
    data = np.loadtxt(tmp_path / "stim.csv", delimiter=",", skiprows=1, ndmin=2)
    assert data.shape == (1, 3 + 11) and np.all(np.isfinite(data))
    assert data[0, 1] == 0.0 and data[0, 2] == pytest.approx(CYCLE[0])
    assert "Fig. 8" in an.stim_table(pos)


def test_pulse_offsets_only_sensory_pathways():
    off = an.pulse_afferent(0.1)
    for k in an.NOT_PULSED:
        assert np.all(np.asarray(getattr(off, k)) == 0), k
    for k, r in an.TYPICAL_RANGE.items():
        np.testing.assert_allclose(np.asarray(getattr(off, k)), 0.1 * r, rtol=1e-6)


def test_find_cycle_synthetic():
    t = np.arange(0, 10, 0.01)
    contact = (np.mod(t, 1.25) < 0.75).astype(float)  # heel strikes every 1.25 s, 60 % stance
    c = find_cycle(t, contact, after=5.5)
    assert c.t0 == pytest.approx(6.25, abs=0.011) and c.duration == pytest.approx(1.25, abs=0.011)
    assert find_cycle(t, np.ones_like(t), after=0.0) is None  # no lift-off: no cycle (fallback used)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="reflexjax")
    an.register(p.add_subparsers(dest="cmd", required=True))
    return p


def test_register_and_user_errors(root: Path, tmp_path: Path):
    params = str(root / "experiments" / "results" / "walk_1p2" / "best_params.json")
    a = _parser().parse_args(["analyse", "modules", params])
    assert a.func is a.fn and a.out == "out/modules" and a.duration == 20.0 and a.rough_height == 0.04
    a = _parser().parse_args(["stim", params, "--phases", "4"])
    assert a.phases == 4 and a.amplitude == 0.1 and a.pulse == 0.02 and a.out == "out/stim"
    bad = [
        ["stim", params, "--amplitude", "-0.1"],
        ["stim", params, "--amplitude", "nan"],
        ["stim", params, "--phases", "0"],
        ["stim", str(tmp_path / "missing.json")],
        ["analyse", "modules", params, "--rough-height", "-1"],
        ["analyse", "modules", params, "--duration", "0"],
    ]
    for argv in bad:
        a = _parser().parse_args(argv + ["--out", str(tmp_path / "o")])
        with pytest.raises(UserError) as err:
            a.func(a)
        assert "\n" not in str(err.value) and len(str(err.value)) < 200, argv
