"""Terrains and scenarios (issue 6): profiles, validation, per-world heightfields, slopes and pushes."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import call_cli

from reflexjax import params as prm
from reflexjax import scenario as sc
from reflexjax import terrain as tr
from reflexjax.config import from_dict
from reflexjax.errors import UserError

GRID = tr.TerrainCfg(kind="stairs", start=0.6, riser=0.05, tread=0.3, steps=5, length=20.0)


def test_stairs_profile_exact():
    h = tr.profile(GRID)
    x = tr.grid_x(GRID)
    assert h.shape == (GRID.ncol(),) and GRID.ncol() == 1001
    assert np.all(h[x < 0.6 - 1e-6] == 0.0)
    for k in range(5):  # step k spans [0.6 + k·0.3, 0.6 + (k+1)·0.3) at height (k+1)·5 cm
        inside = (x > 0.6 + k * 0.3 + 1e-4) & (x < 0.6 + (k + 1) * 0.3 - 1e-4)
        np.testing.assert_allclose(h[inside], 0.05 * (k + 1), atol=1e-6)
    assert np.allclose(h[x > 0.6 + 5 * 0.3 + 1e-4], 0.25)
    down = tr.profile(dataclasses.replace(GRID, descend=True))
    np.testing.assert_allclose(down, -h, atol=1e-7)


def test_rough_profile_bounded_seeded_and_local():
    t = tr.TerrainCfg(kind="rough", start=5.0, rough_length=10.0, rough_height=0.04, tile=0.5, length=30.0)
    x = tr.grid_x(t)
    a, b, c = tr.profile(t, seed=1), tr.profile(t, seed=1), tr.profile(t, seed=2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all(np.abs(a) <= 0.04 + 1e-7) and np.abs(a).max() > 0.02
    assert np.all(a[(x < 5.0) | (x >= 15.0)] == 0.0)
    # constant over each 0.5 m patch
    patch = ((x - 5.0) // 0.5).astype(int)
    inside = (x >= 5.0) & (x < 15.0)
    for p in range(20):
        vals = a[inside & (patch == p)]
        assert np.ptp(vals) == 0.0
    assert np.all(tr.profile(t, seed=1, rough_height=0.0) == 0.0)


def test_rough_ramp_scales_the_same_draws():
    t = tr.TerrainCfg(kind="rough", start=5.0, rough_length=10.0, rough_height=0.04, tile=0.5, length=30.0)
    (e, flat), (er, ramp) = tr.tiles(t, seed=3), tr.tiles(dataclasses.replace(t, rough_ramp=True), seed=3)
    np.testing.assert_array_equal(e, er)  # same patches (random draws are never exactly 0)
    k = np.arange(1, 21)
    np.testing.assert_allclose(ramp[1:-1], flat[1:-1] * k / 20, rtol=1e-6, atol=1e-9)
    assert ramp[0] == ramp[-1] == 0.0 and np.all(np.abs(ramp[1:-1]) <= 0.04 * k / 20 + 1e-7)
    with pytest.raises(UserError, match="rough_ramp"):
        tr.TerrainCfg(kind="stairs", rough_ramp=True).validate("x.toml")


def test_obstacles_profile():
    t = tr.TerrainCfg(
        kind="obstacles", obstacle_x=(2.0, 4.0), obstacle_height=(0.1, 0.05), obstacle_length=(0.1, 0.75), length=20.0
    )
    pos, size = tr.obstacle_boxes(t, 3)
    np.testing.assert_allclose(pos[:2], [[2.05, 0.0, 0.05], [4.375, 0.0, 0.025]], atol=1e-6)
    np.testing.assert_allclose(size[:2, [0, 2]], [[0.05, 0.05], [0.375, 0.025]], atol=1e-6)
    assert pos[2, 0] > 100  # the unused box waits far away


def test_tiles_ground_height_and_boxes():
    e, h = tr.tiles(GRID)
    np.testing.assert_allclose(e, [-tr.FAR_EDGE, 0.6, 0.9, 1.2, 1.5, 1.8], atol=1e-5)
    np.testing.assert_allclose(h, [0.0, 0.05, 0.10, 0.15, 0.20, 0.25], atol=1e-6)
    ep, hp = tr.padded_tiles(GRID, 9)
    assert ep.shape == (9,) and np.all(ep[6:] == tr.FAR_EDGE) and np.all(hp[6:] == h[-1])
    g = tr.ground_height(jnp.asarray(ep), jnp.asarray(hp), jnp.asarray([0.0, 0.75, 2.5, -50.0]))
    np.testing.assert_allclose(np.asarray(g), [0.0, 0.05, 0.25, 0.0], atol=1e-6)
    # boxes of the tile under a foot at x = 1.0 (tile [0.9, 1.2)) and its neighbours abut, tops at the treads
    pos, size = map(np.asarray, tr.tile_boxes(jnp.asarray(ep), jnp.asarray(hp), jnp.asarray(1.0)))
    left, right = pos[:, 0] - size[:, 0], pos[:, 0] + size[:, 0]
    np.testing.assert_allclose(left[1:], right[:-1], atol=1e-5)
    np.testing.assert_allclose(left[1:], [0.9, 1.2], atol=1e-5)
    np.testing.assert_allclose(pos[:, 2] + size[:, 2], [0.05, 0.10, 0.15], atol=1e-6)
    # on the first tile there is no left neighbour: that box is parked far away, never doubled
    pos0, _ = map(np.asarray, tr.tile_boxes(jnp.asarray(ep), jnp.asarray(hp), jnp.asarray(0.0)))
    assert pos0[0, 2] < -10 and abs(pos0[1, 2] + 0.5 * tr.TILE_DEPTH) < 1e-6
    # flat ground is one tile; equal neighbours merge
    assert len(tr.tiles(tr.TerrainCfg())[0]) == 1
    assert len(tr.tiles(tr.TerrainCfg(kind="rough", rough_height=0.0))[0]) == 1


def test_point_contact_boxes_and_pairing():
    """contact = "point": one box per foot sphere, its top at the ground under that sphere's centre (spec §1.3),
    centred under the sphere so that a patch edge is never a wall; each sphere collides with its own box only."""
    from reflexjax.body import SolverSettings, load_body

    ep, hp = map(jnp.asarray, tr.padded_tiles(GRID, 9))
    xy = jnp.asarray(
        [[[0.85, 0.1], [0.95, -0.1], [0.6, 0.1], [0.55, -0.1]], [[2.5, 0.3], [1.19, 0.3], [1.21, 0.3], [-3.0, 0.3]]]
    )
    pos = np.asarray(tr.point_boxes(ep, hp, xy))
    assert pos.shape == (2, 4, 3)
    np.testing.assert_allclose(pos[..., :2], np.asarray(xy), atol=1e-6)  # under the sphere
    tops = pos[..., 2] + 0.5 * tr.TILE_DEPTH
    np.testing.assert_allclose(tops, [[0.05, 0.10, 0.05, 0.0], [0.25, 0.10, 0.15, 0.0]], atol=1e-6)
    body = load_body("3d", SolverSettings(contact="mujoco"), tiles=True, tile_contact="point")
    m = body.mj_model
    assert body.tile_ids.shape == (2, 4)
    for leg in range(2):
        for k in range(4):
            g = body.contact_geoms[leg, k]
            for leg2 in range(2):
                for k2 in range(4):
                    b = body.tile_ids[leg2, k2]
                    touch = bool(m.geom_contype[g] & m.geom_conaffinity[b]) or bool(
                        m.geom_contype[b] & m.geom_conaffinity[g]
                    )
                    assert touch == (leg == leg2 and k == k2), (leg, k, leg2, k2)
    assert np.all(body.contact_leg >= 0) and len(body.contact_leg) == 8  # 8 contact slots, as on the plane


def test_slope_gravity():
    g = tr.gravity(tr.TerrainCfg(kind="slope", grade=8.0))
    assert abs(np.linalg.norm(g) - 9.81) < 1e-5
    np.testing.assert_allclose(g[0] / g[2], 0.08, rtol=1e-5)  # uphill pulls backward (−x)
    assert g[0] < 0
    assert np.allclose(tr.gravity(tr.TerrainCfg()), [0, 0, -9.81])


@pytest.mark.parametrize(
    "terrain, msg",
    [
        ({"kind": "slope", "grade": 80.0}, "grade"),
        ({"kind": "stairs", "riser": -0.1}, "riser"),
        ({"kind": "stairs", "tread": 0.0}, "tread"),
        ({"kind": "hill"}, "kind"),
        ({"kind": "flat", "grade": 3.0}, "grade"),
        ({"kind": "stairs", "stairs": 3}, "unknown key 'stairs'"),
        (
            {"kind": "obstacles", "obstacle_x": [1.0], "obstacle_height": [0.1, 0.2], "obstacle_length": [0.1]},
            "obstacle_x",
        ),
        ({"kind": "obstacles", "obstacle_x": "far"}, "list of numbers"),
        ({"kind": "rough", "rough_height": 0.5}, "rough_height"),
        ({"kind": "rough", "tile": 0.1}, "tile"),
        ({"kind": "rough", "contact": "wall"}, "contact"),
        (
            {"kind": "obstacles", "obstacle_x": [1.0], "obstacle_height": [-0.1], "obstacle_length": [0.1]},
            "obstacle_height",
        ),
    ],
)
def test_bad_terrain_configs(terrain, msg):
    with pytest.raises(UserError, match=msg) as e:
        from_dict({"terrain": terrain}, source="t.toml")
    assert "\n" not in str(e.value) and "[terrain]" in str(e.value)


@pytest.mark.parametrize(
    "data, msg",
    [
        ({"schedule": {"switch_time": -1.0}}, r"\[schedule\] switch_time"),
        ({"schedule": {"switch_time": 30.0}}, r"\[schedule\] switch_time"),
        ({"schedule": {"switch_time": 2.0, "steps": -1}}, r"\[schedule\] steps"),
        ({"schedule": {"switch_time": 2.0, "before": "missing.json"}}, r"\[schedule\] before file not found"),
        ({"schedule": {"switch_time": 2.0, "step": 2}}, "unknown key 'step'"),
        ({"schedule": {"switch_time": 2.0}, "controller": {"asymmetric": True}}, "asymmetric"),
        ({"evaluation": {"cost": "yaw"}}, r"\[evaluation\] cost"),
        ({"evaluation": {"cost": "heading", "heading_tgt": 270.0}}, "heading_tgt"),
        ({"body": {"muscle_substeps": 5, "muscle_unroll": 6}}, "muscle_unroll"),
        ({"body": {"muscle_unroll": -1}}, "muscle_unroll"),
    ],
)
def test_bad_schedule_configs(data, msg, tmp_path):
    """Unsteady-behaviour configs ([schedule], spec §8) are validated like every other section."""
    with pytest.raises(UserError, match=msg) as e:
        from_dict(data, source="t.toml", base_dir=tmp_path)
    assert "\n" not in str(e.value)


def test_bad_terrain_cli_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[terrain]\nkind = "stairs"\nriser = -0.1\n')
    r = call_cli("optimize", str(bad), "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "riser" in err[0] and "Traceback" not in r.stderr


@pytest.fixture(scope="session")
def terrain_rollout():
    """A 0.5 s rollout with terrain tiles and one obstacle box at 2.5 ms, its world function compiled once."""
    from reflexjax.config import Config
    from reflexjax.config import override as ov
    from reflexjax.evaluate import build_rollout

    cfg = ov(Config(), "body", timestep=0.0025)
    cfg = ov(cfg, "evaluation", duration=0.5)
    cfg = dataclasses.replace(cfg, terrain=GRID)
    ro = build_rollout(cfg, n_obstacles=1)
    return ro, ro.make_world_fn()


def test_worlds_with_different_terrains_one_call(terrain_rollout):
    """Flat, stairs, a wall (obstacle box), a slope and a push as five worlds of one compiled call."""
    ro, world = terrain_rollout
    raw = jnp.asarray(prm.default_raw(), jnp.float32)
    flat = ro.scenario(tr.TerrainCfg())
    stairs = ro.scenario()
    wall_t = tr.TerrainCfg(kind="obstacles", obstacle_x=(0.3,), obstacle_height=(0.4,), obstacle_length=(0.2,))
    wall = ro.scenario(wall_t)  # a 40 cm box in the swing foot's path
    uphill = flat.replace(gravity=jnp.asarray(tr.gravity(tr.TerrainCfg(kind="slope", grade=30.0))))
    push_fwd = flat.replace(
        push_force=jnp.asarray([300.0, 0.0, 0.0]), push_t0=jnp.asarray(0.0), push_t1=jnp.asarray(0.2)
    )
    scns = sc.stack([flat, stairs, wall, uphill, push_fwd])
    s = jax.tree.map(np.asarray, world(jnp.stack([raw] * 5), scns))
    assert np.all(np.isfinite(s.distance))
    d_flat, d_stairs, d_wall, d_up, d_push = s.distance
    assert d_flat > 0.4  # the first 0.5 s of the public vector walks forward
    assert abs(d_stairs - d_flat) > 1e-4  # the first riser (0.6 m) changes the motion
    assert d_wall < d_flat - 0.01  # the box stops the swing foot at its front face (x = 0.3 m) at 0.3 s
    assert d_up < d_flat - 0.02  # a 30 % grade slows the body
    assert d_push > d_flat + 0.05  # 60 N·s forward (0.75 m/s for 80 kg) over 0.2 s


def _stairs_and_wild(ro):
    """Two worlds of the public vector on the stairs, the second pushed 2.5 kN sideways for 0.5 s; and the
    scenarios of the first twice."""
    raw = jnp.asarray(prm.default_raw(), jnp.float32)
    stairs = ro.scenario()
    wild = stairs.replace(
        push_force=jnp.asarray([0.0, 5000.0, 0.0]), push_t0=jnp.asarray(0.0), push_t1=jnp.asarray(0.5)
    )
    return jnp.stack([raw, raw]), sc.stack([stairs, wild]), sc.stack([stairs, stairs])


def test_world_fn_equals_solo_run(terrain_rollout):
    """A world's result does not depend on what the other worlds of the call do."""
    ro, world = terrain_rollout
    raws, scns, calm = _stairs_and_wild(ro)
    pair = jax.tree.map(np.asarray, world(raws, scns))
    pair2 = jax.tree.map(np.asarray, world(raws, calm))
    assert pair.fell[1]  # 2.5 kN sideways for 0.5 s
    for name in ("distance", "energy", "steps", "fell"):
        np.testing.assert_array_equal(getattr(pair, name)[0], getattr(pair2, name)[0], err_msg=name)


def test_world_fn_live_mask(terrain_rollout):
    """A world whose ``live`` is false starts fallen and never moves; the others are as without the mask."""
    ro, world = terrain_rollout
    raws, scns, _ = _stairs_and_wild(ro)
    free = jax.tree.map(np.asarray, world(raws, scns))
    masked = jax.tree.map(np.asarray, world(raws, scns, jnp.asarray([True, False])))
    assert not free.fell[0] and free.fell[1]
    assert masked.fell[1] and abs(masked.distance[1]) < 1e-6 and masked.steps[1] == 0 and masked.energy[1] == 0.0
    for name in ("distance", "energy", "steps", "fell"):
        np.testing.assert_array_equal(getattr(masked, name)[0], getattr(free, name)[0], err_msg=name)
