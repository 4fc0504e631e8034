"""Checkpoint I/O (reflexjax.checkpoint): every committed run's checkpoint stays readable; a round trip."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from reflexjax import checkpoint as ckpt

ROOT = Path(__file__).resolve().parent.parent
# committed runs with gen_G checkpoints (sweep_rough/rough_c01 keeps its state outside gen_G: not resumable)
COMMITTED = sorted(p for p in (ROOT / "experiments" / "results").rglob(ckpt.CKPT_DIR) if ckpt.folders(p.parent))


@pytest.mark.parametrize("run", [p.parent for p in COMMITTED], ids=[str(p.parent.name) for p in COMMITTED])
def test_committed_checkpoints_are_readable(run: Path, tmp_path: Path) -> None:
    last = ckpt.latest(run)
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    host = ckpt.read_host(ckpt.latest(copy))
    assert host.generation == int(last.name[4:]) and host.population >= 2
    assert host.to_json() == (ckpt.latest(copy) / "host.json").read_text()  # written back unchanged


def test_round_trip_keeps_the_last_two(tmp_path: Path) -> None:
    state = {"mean": np.arange(3.0), "sigma": np.float32(0.5)}
    for g in range(4):
        host = ckpt.RunState(g, 0, 4, 0, 0.0, (1.0,), 0.0)
        ckpt.save(tmp_path, host, state)
    assert [p.name for p in ckpt.folders(tmp_path)] == ["gen_000003", "gen_000002"]
    ckpt.save(tmp_path, host, state)  # the same generation again (a stop right after a periodic checkpoint)
    assert sorted(p.name for p in (tmp_path / ckpt.CKPT_DIR).iterdir()) == ["gen_000002", "gen_000003"]
    assert ckpt.read_host(ckpt.latest(tmp_path)) == ckpt.RunState(3, 0, 4, 0, 0.0, (1.0,), 0.0)
    back = ckpt.restore_state(ckpt.latest(tmp_path), state)
    assert np.array_equal(back["mean"], state["mean"]) and float(back["sigma"]) == 0.5


def test_damaged_host_record(tmp_path: Path) -> None:
    (tmp_path / ckpt.CKPT_DIR / "gen_000001").mkdir(parents=True)
    (tmp_path / ckpt.CKPT_DIR / "gen_000001" / "host.json").write_text("{")
    with pytest.raises(ckpt.DamagedCheckpoint, match="host.json"):
        ckpt.read_host(ckpt.latest(tmp_path))
