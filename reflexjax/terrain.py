"""Terrains (spec §8): flat, slope, stairs, rough ground and obstacles, as per-world arrays.

Every terrain is a function of the forward coordinate x only. Three representations reach MJX:

* **flat** and **slope** keep the ground plane; a slope of grade g % tilts gravity by atan(g/100) about
  the lateral axis, which is the same physics as a tilted infinite plane seen in the plane's frame
  (x runs along the slope, z normal to it). No recompile between grades: gravity is a model array.
* **stairs** and **rough** ground are piecewise-constant profiles: *tiles* [x_k, x_{k+1}) of height h_k
  (treads, or random patches). The body carries six box geoms instead of the floor plane, three per
  foot, which the rollout moves every step onto the tile under that foot and its two neighbours
  (left-foot spheres collide only with the left boxes, right with right). A tile's front face is a
  real vertical riser, and on a flat tile a sphere makes exactly one contact, as on the plane. Tile
  arrays vary per world; their length (the most tiles of any world) is static.
  With ``contact = "point"`` (the paper's ground, spec §1.3) each of the eight foot spheres has a box
  of its own whose top is the tile height under that sphere's centre: a sphere that moves over a
  higher tile is pushed up, never back, so a step edge cannot stop a foot (no trips on risers).
* **obstacles** are extra boxes on the floor (``obstacle_k`` geoms): positions and sizes vary per world;
  their number is static.

A MuJoCo heightfield was tried first and dropped (docs/terrain.md): MJX returns up to four contacts
per sphere on a flat heightfield (one per prism under it), which stiffens the ground several-fold, and
a sphere pushed deep into a heightfield is pushed up, not back, so risers do not stop a foot.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from reflexjax.errors import UserError

KINDS = ("flat", "slope", "stairs", "rough", "obstacles")
CONTACTS = ("box", "point")  # tile contact: real risers (box) or the ground height under each sphere (point)
TILE_KINDS = ("stairs", "rough")
FAR_EDGE = 1.0e4  # m: the first tile starts at −FAR_EDGE, padding tiles at +FAR_EDGE
TILE_REACH = 5.0  # m: a tile box extends at most this far from its foot (keeps box sizes bounded)
TILE_DEPTH = 1.0  # m: tile boxes reach this far below their top
TILE_HALF_WIDTH = 1.5  # m
OBSTACLE_HALF_WIDTH = 1.5  # m, lateral half-extent of an obstacle box
OBSTACLE_TEMPLATE = (2.5, OBSTACLE_HALF_WIDTH, 0.25)  # compiled half-size: bounds every box (broad phase)
FAR = (1000.0, 0.0, -10.0)  # where unused obstacle boxes wait
X_START = -2.0  # m, start of the sampled profile (plots, CSV)


@dataclasses.dataclass(frozen=True)
class TerrainCfg:
    """``[terrain]`` of an experiment config (all lengths in m)."""

    kind: str = "flat"
    grade: float = 0.0  # slope: % (positive uphill, negative downhill)
    start: float = 3.0  # stairs / rough / obstacles: x where the feature begins
    riser: float = 0.10  # stairs: height per step (positive up; see `descend`)
    tread: float = 0.40  # stairs: depth per step
    steps: int = 10  # stairs: number of steps
    descend: bool = False  # stairs: go down instead of up
    rough_height: float = 0.10  # rough: patch heights uniform in ±rough_height (Table 1A "max step")
    rough_length: float = 20.0  # rough: length of the rough stretch
    tile: float = 0.5  # rough: length of one constant-height patch [R]
    rough_ramp: bool = False  # rough: patch k's bound grows linearly, ±rough_height·(k+1)/n (curriculum) [R]
    seed: int = 0  # rough: terrain seed of scenario 0 (scenario k uses seed + k)
    contact: str = "box"  # stairs / rough: "box" (risers are walls) or "point" (spec §1.3 ground) [R]
    obstacle_x: tuple[float, ...] = (4.0, 7.0)  # obstacles: leading edges
    obstacle_height: tuple[float, ...] = (0.10, 0.05)  # obstacles: box heights
    obstacle_length: tuple[float, ...] = (0.10, 0.75)  # obstacles: extent along the path
    length: float = 70.0  # sampled profile length (plots)
    dx: float = 0.02  # sampled profile spacing (plots)

    @property
    def uses_tiles(self) -> bool:
        return self.kind in TILE_KINDS

    def ncol(self) -> int:
        return int(round(self.length / self.dx)) + 1

    def n_tiles(self) -> int:
        """Tiles of this terrain before merging (an upper bound; static array length)."""
        if self.kind == "stairs":
            return self.steps + 1
        if self.kind == "rough":
            return int(math.ceil(self.rough_length / self.tile)) + 2
        return 1

    def validate(self, where: str) -> None:
        def bad(key: str, msg: str) -> None:
            raise UserError(f"{where}: [terrain] {key} {msg}")

        if self.kind not in KINDS:
            bad("kind", f"must be one of {KINDS}, got {self.kind!r}")
        if self.contact not in CONTACTS:
            bad("contact", f"must be one of {CONTACTS}, got {self.contact!r}")
        if not -50.0 <= self.grade <= 50.0:
            bad("grade", f"must be in [-50, 50] %, got {self.grade}")
        if self.kind != "slope" and self.grade != 0.0:
            bad("grade", f"only applies to kind = 'slope' (kind is {self.kind!r})")
        if not 0.0 <= self.riser <= 0.3:
            bad("riser", f"must be in [0, 0.3] m (use descend = true to go down), got {self.riser}")
        if not 0.1 <= self.tread <= 2.0:
            bad("tread", f"must be in [0.1, 2] m, got {self.tread}")
        if not 1 <= self.steps <= 200:
            bad("steps", f"must be in [1, 200], got {self.steps}")
        if not 0.0 <= self.rough_height <= 0.3:
            bad("rough_height", f"must be in [0, 0.3] m, got {self.rough_height}")
        if not 0.0 < self.rough_length:
            bad("rough_length", f"must be positive, got {self.rough_length}")
        if self.rough_ramp and self.kind != "rough":
            bad("rough_ramp", f"only applies to kind = 'rough' (kind is {self.kind!r})")
        if not 0.05 <= self.tile <= 5.0:
            bad("tile", f"must be in [0.05, 5] m, got {self.tile}")
        if not 0.0 <= self.start:
            bad("start", f"must be >= 0 m, got {self.start}")
        if not 0.005 <= self.dx <= 0.1:
            bad("dx", f"must be in [0.005, 0.1] m, got {self.dx}")
        if not 5.0 <= self.length <= 400.0:
            bad("length", f"must be in [5, 400] m, got {self.length}")
        if self.ncol() > 40001:
            bad("length", f"/ dx gives {self.ncol()} grid points (at most 40001)")
        if self.kind == "rough" and self.tile < 0.2:
            bad("tile", f"must be >= 0.2 m for rough ground (a foot must span at most two tiles), got {self.tile}")
        if self.kind == "stairs" and self.tread < 0.2:
            bad("tread", f"must be >= 0.2 m (a foot must span at most two tiles), got {self.tread}")
        if self.n_tiles() > 2000:
            bad("rough_length", f"gives {self.n_tiles()} tiles (at most 2000)")
        n = len(self.obstacle_x)
        if len(self.obstacle_height) != n or len(self.obstacle_length) != n:
            bad("obstacle_x", "obstacle_height and obstacle_length must have the same length")
        if any(not 0.0 < h <= 2 * OBSTACLE_TEMPLATE[2] for h in self.obstacle_height):
            bad(
                "obstacle_height",
                f"values must be in (0, {2 * OBSTACLE_TEMPLATE[2]}] m, got {list(self.obstacle_height)}",
            )
        if any(not 0.0 < w <= 2 * OBSTACLE_TEMPLATE[0] for w in self.obstacle_length):
            bad(
                "obstacle_length",
                f"values must be in (0, {2 * OBSTACLE_TEMPLATE[0]}] m, got {list(self.obstacle_length)}",
            )
        if self.kind == "obstacles" and not 1 <= n <= 8:
            bad("obstacle_x", f"needs 1 to 8 obstacles, got {n}")

    def feature_end(self) -> float:
        """x where the terrain feature ends (beyond it the ground is flat again)."""
        if self.kind == "stairs":
            return self.start + self.steps * self.tread
        if self.kind == "rough":
            return self.start + self.rough_length
        if self.kind == "obstacles":
            return max((x + w for x, w in zip(self.obstacle_x, self.obstacle_length, strict=True)), default=self.start)
        return 0.0


def grid_x(t: TerrainCfg) -> np.ndarray:
    return X_START + t.dx * np.arange(t.ncol())


def tiles(t: TerrainCfg, seed: int | None = None, rough_height: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Left edges and heights of the terrain's tiles (m), equal neighbours merged.

    Tile k spans [edges[k], edges[k+1]) (the last one to +∞); edges[0] = −FAR_EDGE. ``seed`` and
    ``rough_height`` override the config's (rough ground: patch heights uniform in ±rough_height).
    """
    if t.kind == "stairs":
        sign = -1.0 if t.descend else 1.0
        edges = np.concatenate([[-FAR_EDGE], t.start + t.tread * np.arange(t.steps)])
        heights = sign * t.riser * np.arange(t.steps + 1)
    elif t.kind == "rough":
        rh = t.rough_height if rough_height is None else rough_height
        rng = np.random.default_rng(t.seed if seed is None else seed)
        n = int(math.ceil(t.rough_length / t.tile))
        patches = rng.uniform(-rh, rh, n)
        if t.rough_ramp:  # the same draws scaled: ±rh·(k+1)/n, so the stretch ends at ±rh
            patches = patches * (np.arange(1, n + 1) / n)
        edges = np.concatenate([[-FAR_EDGE], t.start + t.tile * np.arange(n), [t.start + t.rough_length]])
        heights = np.concatenate([[0.0], patches, [0.0]])
    else:
        edges, heights = np.asarray([-FAR_EDGE]), np.asarray([0.0])
    keep = np.concatenate([[True], np.diff(heights) != 0.0])
    return edges[keep].astype(np.float32), heights[keep].astype(np.float32)


def padded_tiles(
    t: TerrainCfg, n: int, seed: int | None = None, rough_height: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`tiles` padded to ``n`` with empty tiles at +FAR_EDGE (static array length of a body)."""
    e, h = tiles(t, seed, rough_height)
    if len(e) > n:
        raise ValueError(f"terrain has {len(e)} tiles, the body holds {n}")
    pad = n - len(e)
    return (
        np.concatenate([e, np.full(pad, FAR_EDGE, np.float32)]),
        np.concatenate([h, np.full(pad, h[-1], np.float32)]),
    )


def profile(t: TerrainCfg, seed: int | None = None, rough_height: float | None = None) -> np.ndarray:
    """Height profile h(x) on :func:`grid_x` (m): the tiles sampled (obstacle boxes drawn in)."""
    x = grid_x(t)
    e, hh = tiles(t, seed, rough_height)
    h = hh[np.searchsorted(e, x, side="right") - 1]
    if t.kind == "obstacles":
        for x0, ho, w in zip(t.obstacle_x, t.obstacle_height, t.obstacle_length, strict=True):
            h = np.where((x >= x0) & (x < x0 + w), ho, h)
    return h.astype(np.float32)


def tile_index(edges: jax.Array, x: jax.Array) -> jax.Array:
    """Index of the tile holding x (edges sorted, edges[0] = −FAR_EDGE)."""
    return jnp.clip(jnp.searchsorted(edges, x, side="right", method="compare_all") - 1, 0, edges.shape[0] - 1)


def ground_height(edges: jax.Array, heights: jax.Array, x: jax.Array) -> jax.Array:
    """Ground height under forward positions ``x`` (tiles; obstacles are not ground)."""
    return heights[tile_index(edges, x)]


def tile_geoms(contact: str = "box") -> str:
    """MJCF of the tile boxes that replace the floor plane: six (``tile_L0..2``, ``tile_R0..2``) for
    ``contact = "box"``, eight (``tile_L0..3``, ``tile_R0..3``, one per foot sphere) for ``"point"``."""
    if contact == "point":
        return "".join(
            f'<geom name="tile_{leg}{k}" type="box" size="{TILE_REACH} {TILE_HALF_WIDTH} '
            f'{0.5 * TILE_DEPTH}" pos="0 0 {-0.5 * TILE_DEPTH}" material="grid" contype="0" '
            f'conaffinity="{point_bit(i, k)}" condim="3"/>'
            for i, leg in enumerate("LR")
            for k in range(4)
        )
    out = []
    for leg, aff in (("L", 2), ("R", 4)):
        for k in range(3):
            out.append(
                f'<geom name="tile_{leg}{k}" type="box" size="{TILE_REACH} {TILE_HALF_WIDTH} '
                f'{0.5 * TILE_DEPTH}" pos="0 0 {-0.5 * TILE_DEPTH}" material="grid" contype="0" '
                f'conaffinity="{aff}" condim="3"/>'
            )
    return "".join(out)


def tile_boxes(edges: jax.Array, heights: jax.Array, x_foot: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Centres and half-sizes (3, 3) of the boxes of the tile under ``x_foot`` and its two neighbours.

    Boxes span at most ±TILE_REACH around the foot; a neighbour that does not exist (before the first
    or after the last tile) is parked far below, so no tile is ever doubled.
    """
    n = edges.shape[0]
    j = tile_index(edges, x_foot)
    ks = j + jnp.arange(-1, 2)
    valid = (ks >= 0) & (ks < n) & (edges[jnp.clip(ks, 0, n - 1)] < FAR_EDGE)
    kc = jnp.clip(ks, 0, n - 1)
    a = jnp.maximum(edges[kc], x_foot - TILE_REACH)
    b_next = jnp.where(kc + 1 < n, edges[jnp.clip(kc + 1, 0, n - 1)], FAR_EDGE)
    b = jnp.minimum(b_next, x_foot + TILE_REACH)
    b = jnp.maximum(b, a + 1e-3)
    top = heights[kc]
    pos = jnp.stack([0.5 * (a + b), jnp.zeros(3), top - 0.5 * TILE_DEPTH], axis=-1)
    size = jnp.stack([0.5 * (b - a), jnp.full(3, TILE_HALF_WIDTH), jnp.full(3, 0.5 * TILE_DEPTH)], axis=-1)
    far = jnp.asarray([x_foot * 0 + FAR[0], 0.0, FAR[2] - 10.0])
    pos = jnp.where(valid[:, None], pos, far[None, :])
    return pos, size


def point_bit(leg: int, k: int) -> int:
    """Collision bit pairing foot sphere k of ``leg`` with its own point-contact box (bits 3–10)."""
    return 8 << (4 * leg + k)


def point_boxes(edges: jax.Array, heights: jax.Array, xy: jax.Array) -> jax.Array:
    """Centres (..., 3) of point-contact boxes under spheres at horizontal positions ``xy`` (..., 2).

    Each box is centred under its sphere (so it never ends near one: ±TILE_REACH along x,
    ±TILE_HALF_WIDTH across) with its top at the tile height under the sphere's centre — the paper's
    contact, where a point's penetration is measured against the ground height at its own x.
    """
    top = ground_height(edges, heights, xy[..., 0])
    return jnp.stack([xy[..., 0], xy[..., 1], top - 0.5 * TILE_DEPTH], axis=-1)


def obstacle_boxes(t: TerrainCfg, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions and half-sizes (n, 3) of the ``n`` obstacle boxes of a body for terrain ``t``
    (boxes ``t`` does not use wait far away)."""
    pos = np.tile(np.asarray(FAR, np.float32), (n, 1))
    size = np.tile(np.asarray([0.05, 0.05, 0.05], np.float32), (n, 1))
    if t.kind == "obstacles":
        if len(t.obstacle_x) > n:
            raise ValueError(f"terrain has {len(t.obstacle_x)} obstacles, the body {n}")
        for k, (x0, hh, w) in enumerate(zip(t.obstacle_x, t.obstacle_height, t.obstacle_length, strict=True)):
            pos[k] = (x0 + 0.5 * w, 0.0, 0.5 * hh)
            size[k] = (0.5 * w, OBSTACLE_HALF_WIDTH, 0.5 * hh)
    return pos, size


def obstacle_geoms(n: int) -> str:
    """MJCF of ``n`` obstacle boxes (sized to the template so that the broad phase never culls them)."""
    sx, sy, sz = OBSTACLE_TEMPLATE
    return "".join(
        f'<geom name="obstacle_{k}" type="box" size="{sx} {sy} {sz}" pos="{FAR[0]} 0 {FAR[2]}" '
        f'rgba="0.6 0.45 0.3 1" contype="0" conaffinity="1" condim="3"/>'
        for k in range(n)
    )


def gravity(t: TerrainCfg, g: float = 9.81) -> np.ndarray:
    """Gravity in the slope frame: uphill (grade > 0) pulls backward along +x."""
    a = math.atan(t.grade / 100.0) if t.kind == "slope" else 0.0
    return np.asarray([-g * math.sin(a), 0.0, -g * math.cos(a)], np.float32)
