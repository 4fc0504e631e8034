"""``reflexjax energy``: the Umberger (2003) breakdown adds up to the rollout's own E_M (spec §7.2)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ROOT, call_cli

from reflexjax import muscle as mus
from reflexjax import params as prm
from reflexjax.evaluate import evaluate_raw
from reflexjax.studies import energy


def test_rest_power_by_hand():
    """22 muscles at u = A = 0.01: h_AM = (1.28 %FT + 25) · 0.01^0.6 · 1.5 W/kg (above the 1 W/kg floor)."""
    by_hand = 0.0
    for m, type1 in zip(mus.MASS, mus.TYPE1, strict=True):
        pct_ft = 100.0 * (1.0 - type1)
        by_hand += 2 * m * max((1.28 * pct_ft + 25.0) * 0.01**0.6 * 1.5, 1.0)
    assert energy.rest_power() == pytest.approx(by_hand, rel=1e-12)
    assert energy.rest_power() == pytest.approx(262.7, abs=0.1)  # 32.3 kg of muscle at ≈ 8.1 W/kg


def test_breakdown_adds_up_to_the_rollouts_energy(smoke_cfg, smoke_rollout):
    """Over the whole run the terms sum to the total per muscle, and the total to the rollout's E_M; the floor
    term is never negative and W− never positive."""
    ro = smoke_rollout[0]
    raw = prm.default_raw()
    dur = float(ro.cfg.duration)
    b = energy.breakdown(ro, raw, dur, 0.0)
    parts = sum(b.terms[k] for k in energy.TERMS)
    np.testing.assert_allclose(parts, b.total, rtol=1e-4)  # float32 sums of 400 steps
    assert (b.terms["floor"] >= 0).all() and (b.terms["W-"] <= 0).all() and (b.terms["W+"] >= 0).all()
    s = evaluate_raw(ro, raw)
    assert not b.fell and not bool(s.fell)
    assert float(np.sum(b.total)) == pytest.approx(float(s.energy), rel=1e-4)
    d = energy.as_dict(b)
    assert d["cot"] == pytest.approx(sum(m["cot"] for m in d["muscles"].values()), abs=1e-3)
    assert set(d["muscles"]) == set(mus.NAMES)


@pytest.mark.parametrize(
    "args, needle",
    [(("--from", "30"), "--from must be in [0, duration = 20) s"), (("--duration", "-1"), "--duration must be")],
)
def test_bad_window_exits_2_with_one_line(args, needle):
    r = call_cli("energy", str(ROOT / "reflexjax" / "data" / "walk_1p2.json"), *args)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and needle in lines[0], r.stderr
