"""Procedural indoor scene description (room, solids, posters, lights, materials) from a seed.

World frame: z up, the floor at z = 0, metres. The room is the inside of an axis-aligned box;
an L-shaped room is that box with a floor-to-ceiling block (wall material) in one corner.
Posters and rugs are decals on the room's faces. Room faces are numbered
0: -x wall, 1: +x wall, 2: -y wall, 3: +y wall, 4: floor, 5: ceiling.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from relformer_ros.data.synthetic import textures as tx

FLOOR, CEILING = 4, 5


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Ranges the scene generator samples from (``(lo, hi)`` pairs are inclusive counts)."""

    room_size_min: tuple[float, float, float] = (3.0, 3.0, 2.4)  # x, y, height in metres
    room_size_max: tuple[float, float, float] = (10.0, 8.0, 3.2)
    l_shape_probability: float = 0.35
    furniture: tuple[int, int] = (6, 14)  # boxes: tables, cabinets, shelves, crates
    columns: tuple[int, int] = (0, 2)  # vertical cylinders
    spheres: tuple[int, int] = (0, 3)
    posters: tuple[int, int] = (6, 14)
    rugs: tuple[int, int] = (0, 2)
    lights: tuple[int, int] = (1, 3)  # point lights, plus one directional light
    texture_size: int = 256  # pixels per side of every texture (power of two)
    photo_surface_probability: float = 0.3  # chance a surface uses a tinted photo texture


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A renderable scene; all arrays are float64 unless noted, one row per item.

    Attributes:
        room_lo, room_hi: (3,) inner corners of the room box.
        room_material: (6,) int material of each room face (see module docstring).
        box_center, box_half: (B, 3); box_yaw: (B,) radians about z; box_material: (B, 2) int
            (side, top) materials.
        cyl_center: (C, 2) xy; cyl_radius, cyl_z0, cyl_z1: (C,); cyl_material: (C,) int.
        sph_center: (S, 3); sph_radius: (S,); sph_material: (S,) int.
        decal_face: (D,) int room face; decal_rect: (D, 4) (u0, v0, u1, v1) in face coordinates
            (see ``face_coordinates``); decal_texture: (D,) int.
        mat_texture: (M,) int atlas index; mat_scale: (M,) metres per texture repeat;
            mat_tint: (M, 3) colour multiplier.
        light_pos: (L, 3); light_colour: (L, 3); sun_dir: (3,) unit direction *towards* the
            directional light; sun_colour: (3,); ambient: (3,).
        atlas: the textures.
        landmarks: (K, 3) points worth looking at (poster centres, furniture, solids).
    """

    room_lo: np.ndarray
    room_hi: np.ndarray
    room_material: np.ndarray
    box_center: np.ndarray
    box_half: np.ndarray
    box_yaw: np.ndarray
    box_material: np.ndarray
    cyl_center: np.ndarray
    cyl_radius: np.ndarray
    cyl_z0: np.ndarray
    cyl_z1: np.ndarray
    cyl_material: np.ndarray
    sph_center: np.ndarray
    sph_radius: np.ndarray
    sph_material: np.ndarray
    decal_face: np.ndarray
    decal_rect: np.ndarray
    decal_texture: np.ndarray
    mat_texture: np.ndarray
    mat_scale: np.ndarray
    mat_tint: np.ndarray
    light_pos: np.ndarray
    light_colour: np.ndarray
    sun_dir: np.ndarray
    sun_colour: np.ndarray
    ambient: np.ndarray
    atlas: tx.TextureAtlas
    landmarks: np.ndarray

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """(P,) distance from each of (P, 3) points to the nearest surface.

        It is <= 0 inside a solid or outside the room.
        """
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        d = np.min(np.concatenate([p - self.room_lo, self.room_hi - p], axis=1), axis=1)
        for c, h, yaw in zip(self.box_center, self.box_half, self.box_yaw, strict=True):
            q = _to_box_frame(p - c, yaw)
            outside = np.abs(q) - h
            dist = np.linalg.norm(np.maximum(outside, 0.0), axis=1) + np.minimum(
                outside.max(axis=1), 0.0
            )
            d = np.minimum(d, dist)
        for c, r, z0, z1 in zip(
            self.cyl_center, self.cyl_radius, self.cyl_z0, self.cyl_z1, strict=True
        ):
            radial = np.linalg.norm(p[:, :2] - c, axis=1) - r
            vertical = np.maximum(z0 - p[:, 2], p[:, 2] - z1)
            out = np.stack([radial, vertical], axis=1)
            dist = np.linalg.norm(np.maximum(out, 0.0), axis=1) + np.minimum(out.max(axis=1), 0)
            d = np.minimum(d, dist)
        for c, r in zip(self.sph_center, self.sph_radius, strict=True):
            d = np.minimum(d, np.linalg.norm(p - c, axis=1) - r)
        return d


def _to_box_frame(v: np.ndarray, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]], axis=1)


def face_coordinates(face: int, points: np.ndarray, room_hi_z: float) -> tuple:
    """(u, v) face coordinates in metres of (N, 3) points on room face ``face``.

    On walls u runs to the right as seen from inside the room and v runs down from the ceiling;
    on the floor and ceiling (u, v) = (x, y).
    """
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    if face == 0:
        return y, room_hi_z - z
    if face == 1:
        return -y, room_hi_z - z
    if face == 2:
        return -x, room_hi_z - z
    if face == 3:
        return x, room_hi_z - z
    return x, y


class _Builder:
    """Accumulates textures and materials while a scene is generated."""

    def __init__(self, rng: np.random.Generator, cfg: SceneConfig) -> None:
        self.rng, self.cfg = rng, cfg
        self.textures: list[np.ndarray] = []
        self.mat_texture: list[int] = []
        self.mat_scale: list[float] = []
        self.mat_tint: list[np.ndarray] = []

    def texture(self, image: np.ndarray) -> int:
        self.textures.append(image)
        return len(self.textures) - 1

    def surface_material(self, scale: tuple[float, float], photo_names=tx.SURFACE_PHOTOS) -> int:
        rng, size = self.rng, self.cfg.texture_size
        if rng.random() < self.cfg.photo_surface_probability:
            image = tx.photo_texture(str(rng.choice(photo_names)), rng, size, tint=True)
        else:
            image = tx.procedural_texture(str(rng.choice(tx.PROCEDURAL)), rng, size)
        self.mat_texture.append(self.texture(image))
        self.mat_scale.append(float(rng.uniform(*scale)))
        self.mat_tint.append(rng.uniform(0.85, 1.15, 3))
        return len(self.mat_texture) - 1


_Box = tuple[np.ndarray, np.ndarray, float, tuple[int, int]]  # centre, half size, yaw, materials
_FURNITURE_SIZES = {  # full (x, y, z) size ranges in metres
    "table": ((0.8, 1.8), (0.6, 1.0), (0.7, 0.8)),
    "cabinet": ((0.4, 1.2), (0.4, 0.7), (0.8, 2.0)),
    "shelf": ((0.8, 2.0), (0.25, 0.45), (1.2, 2.2)),
    "crate": ((0.3, 0.8), (0.3, 0.8), (0.3, 0.8)),
    "bench": ((1.0, 2.2), (0.35, 0.6), (0.4, 0.55)),
}


def generate_scene(seed: int, cfg: SceneConfig | None = None) -> Scene:
    """A random furnished room; the same ``seed`` and ``cfg`` always give the same scene."""
    cfg = cfg or SceneConfig()
    rng = np.random.default_rng([seed, 0x5CE])
    b = _Builder(rng, cfg)
    size = rng.uniform(cfg.room_size_min, cfg.room_size_max)
    wall_mat = b.surface_material((0.8, 2.5))
    room_material = np.array(
        [wall_mat if rng.random() < 0.6 else b.surface_material((0.8, 2.5)) for _ in range(4)]
        + [b.surface_material((0.6, 2.0)), b.surface_material((1.0, 3.0))]
    )
    boxes: list[_Box] = []

    # L shape: a block of wall material filling one corner, floor to ceiling.
    if rng.random() < cfg.l_shape_probability and min(size[:2]) > 4.0:
        bx, by = size[0] * rng.uniform(0.25, 0.45), size[1] * rng.uniform(0.25, 0.45)
        cx = bx / 2 if rng.random() < 0.5 else size[0] - bx / 2
        cy = by / 2 if rng.random() < 0.5 else size[1] - by / 2
        boxes.append(
            (
                np.array([cx, cy, size[2] / 2]),
                np.array([bx / 2, by / 2, size[2] / 2]),
                0.0,
                (wall_mat, wall_mat),
            )
        )

    boxes += _furniture(rng, b, cfg, size, boxes)
    cyls, sphs = _round_solids(rng, b, cfg, size, boxes)
    decals = _posters(rng, b, cfg, size, boxes) + _rugs(rng, b, cfg, size)
    return _assemble(rng, b, cfg, size, room_material, boxes, cyls, sphs, decals)


def _furniture(rng, b: _Builder, cfg: SceneConfig, size: np.ndarray, boxes: list) -> list[_Box]:
    """Non-overlapping boxes on the floor, some against walls, some with objects on top."""
    lo, hi = np.zeros(3), size
    out: list[_Box] = []
    n_furniture = int(rng.integers(cfg.furniture[0], cfg.furniture[1] + 1))
    placed = 0
    for _ in range(n_furniture * 4):
        if placed >= n_furniture:
            break
        kind = str(rng.choice(list(_FURNITURE_SIZES)))
        half = np.array([rng.uniform(*d) for d in _FURNITURE_SIZES[kind]]) / 2
        against_wall = kind in ("cabinet", "shelf") or rng.random() < 0.4
        if against_wall:
            wall = int(rng.integers(4))
            # Mostly long side along the wall (x walls need a quarter turn).
            along = (np.pi / 2, np.pi / 2, 0.0, 0.0)[wall]
            yaw = along if rng.random() < 0.8 else np.pi / 2 - along
            ext = _yawed_extent(half, yaw)
            c = rng.uniform(lo[:2] + ext[:2], hi[:2] - ext[:2])
            axis, side = (0, wall % 2) if wall < 2 else (1, wall % 2)
            c[axis] = lo[axis] + ext[axis] + 0.01 if side == 0 else hi[axis] - ext[axis] - 0.01
        else:
            yaw = float(rng.uniform(0, np.pi)) if rng.random() < 0.5 else 0.0
            ext = _yawed_extent(half, yaw)
            c = rng.uniform(lo[:2] + ext[:2] + 0.3, hi[:2] - ext[:2] - 0.3)
        center = np.array([c[0], c[1], half[2]])
        if any(
            _boxes_overlap(center, ext, bc, _yawed_extent(bh, by_), 0.15)
            for bc, bh, by_, _ in boxes + out
        ):
            continue
        side_mat = b.surface_material((0.3, 1.2))
        top_mat = side_mat if rng.random() < 0.5 else b.surface_material((0.3, 1.0))
        out.append((center, half, yaw, (side_mat, top_mat)))
        placed += 1
        if kind == "table" and rng.random() < 0.6:  # something on the table
            small = np.array([rng.uniform(0.1, 0.3) for _ in range(3)]) / 2
            top = np.array([c[0], c[1], 2 * half[2] + small[2]])
            top[:2] += rng.uniform(-1, 1, 2) * np.maximum(half[:2] - small[:2], 0) * 0.7
            m = b.surface_material((0.2, 0.5))
            out.append((top, small, float(rng.uniform(0, np.pi)), (m, m)))
    return out


def _round_solids(rng, b: _Builder, cfg: SceneConfig, size: np.ndarray, boxes: list):
    """Columns (vertical cylinders) and spheres on free floor space or floating."""
    lo, hi = np.zeros(3), size

    def free_xy(radius: float, tries: int = 50) -> np.ndarray | None:
        for _ in range(tries):
            p = rng.uniform(lo[:2] + radius + 0.2, hi[:2] - radius - 0.2)
            if all(_box_xy_distance(p, bc, bh, by_) > radius + 0.2 for bc, bh, by_, _ in boxes):
                return p
        return None

    cyls = []
    for _ in range(int(rng.integers(cfg.columns[0], cfg.columns[1] + 1))):
        r = float(rng.uniform(0.1, 0.35))
        p = free_xy(r)
        if p is not None:
            full = rng.random() < 0.5
            z1 = size[2] if full else float(rng.uniform(0.5, 1.2))
            cyls.append((p, r, 0.0, z1, b.surface_material((0.3, 1.0))))
    sphs = []
    for _ in range(int(rng.integers(cfg.spheres[0], cfg.spheres[1] + 1))):
        r = float(rng.uniform(0.15, 0.45))
        p = free_xy(r)
        if p is not None:
            z = r if rng.random() < 0.6 else float(rng.uniform(r + 0.3, size[2] - r - 0.3))
            sphs.append((np.array([p[0], p[1], z]), r, b.surface_material((0.3, 1.0))))
    return cyls, sphs


def _posters(rng, b: _Builder, cfg: SceneConfig, size: np.ndarray, boxes: list) -> list:
    """Non-overlapping framed posters on the walls, never hidden behind furniture."""
    lo, hi = np.zeros(3), size
    decals: list[tuple[int, np.ndarray, int]] = []
    wall_len = np.array([size[1], size[1], size[0], size[0]])
    n_posters = int(rng.integers(cfg.posters[0], cfg.posters[1] + 1))
    for _ in range(n_posters * 5):
        if len(decals) >= n_posters:
            break
        face = int(rng.choice(4, p=wall_len / wall_len.sum()))
        w = float(rng.uniform(0.4, 1.6))
        h = float(np.clip(w * rng.uniform(0.6, 1.5), 0.3, size[2] - 0.6))
        u_range = (-size[1], 0.0) if face == 1 else (-size[0], 0.0) if face == 2 else None
        if u_range is None:
            u_range = (0.0, size[1]) if face == 0 else (0.0, size[0])
        if u_range[1] - u_range[0] < w + 0.2:
            continue
        u0 = float(rng.uniform(u_range[0] + 0.1, u_range[1] - w - 0.1))
        v0 = float(rng.uniform(0.3, max(0.31, size[2] - h - 0.5)))
        rect = np.array([u0, v0, u0 + w, v0 + h])
        if any(f == face and _rects_overlap(rect, r, 0.1) for f, r, _ in decals):
            continue
        corners = _wall_points(face, rect, lo, hi)
        probe = corners + _wall_normal(face) * 0.05
        blocked = any(
            np.any(np.all(np.abs(_to_box_frame(probe - bc, by_)) < bh + 0.02, axis=1))
            for bc, bh, by_, _ in boxes
        )
        if blocked or not np.all((probe > lo) & (probe < hi)):
            continue
        decals.append((face, rect, b.texture(tx.poster_texture(rng, cfg.texture_size))))
    return decals


def _rugs(rng, b: _Builder, cfg: SceneConfig, size: np.ndarray) -> list:
    """Patterned rectangles on the floor."""
    decals = []
    for _ in range(int(rng.integers(cfg.rugs[0], cfg.rugs[1] + 1))):
        w, h = rng.uniform(1.0, min(3.0, size[0] - 0.5)), rng.uniform(0.8, min(2.5, size[1] - 0.5))
        u0, v0 = rng.uniform(0.2, size[0] - w - 0.2), rng.uniform(0.2, size[1] - h - 0.2)
        image = tx.procedural_texture(
            str(rng.choice(["stripes", "checker", "dots", "marble"])), rng, cfg.texture_size
        )
        decals.append((FLOOR, np.array([u0, v0, u0 + w, v0 + h]), b.texture(image)))
    return decals


def _assemble(rng, b: _Builder, cfg: SceneConfig, size, room_material, boxes, cyls, sphs, decals):
    """Lights, landmarks and the atlas, and everything packed into a ``Scene``."""
    lo, hi = np.zeros(3), size
    n_lights = int(rng.integers(cfg.lights[0], cfg.lights[1] + 1))
    warm = rng.uniform(0.0, 1.0, n_lights)[:, None]
    light_colour = (warm * [1.0, 0.85, 0.65] + (1 - warm) * [0.8, 0.9, 1.0]) * rng.uniform(
        0.6, 1.2, (n_lights, 1)
    )
    light_pos = np.column_stack(
        [
            rng.uniform(lo[0] + 0.5, hi[0] - 0.5, n_lights),
            rng.uniform(lo[1] + 0.5, hi[1] - 0.5, n_lights),
            np.full(n_lights, size[2] - 0.3),
        ]
    )
    sun = rng.normal(size=3)
    sun[2] = abs(sun[2]) + 0.5
    landmarks = [_wall_points(f, r, lo, hi)[4] for f, r, _ in decals if f != FLOOR]
    landmarks += [
        c + np.array([0.0, 0.0, h[2]]) for c, h, _, _ in boxes if h[2] * 2 < size[2] - 0.1
    ]
    landmarks += [c for c, _, _ in sphs] + [
        np.array([p[0], p[1], z1 * 0.6]) for p, _, _, z1, _ in cyls
    ]
    atlas = tx.TextureAtlas.from_images(b.textures)

    def arr(items, dims, dtype=np.float64):
        return np.array(items, dtype=dtype).reshape(-1, *dims) if dims else np.array(items, dtype)

    return Scene(
        room_lo=lo,
        room_hi=hi,
        room_material=room_material.astype(np.int64),
        box_center=arr([x[0] for x in boxes], (3,)),
        box_half=arr([x[1] for x in boxes], (3,)),
        box_yaw=arr([x[2] for x in boxes], ()),
        box_material=arr([x[3] for x in boxes], (2,), np.int64),
        cyl_center=arr([x[0] for x in cyls], (2,)),
        cyl_radius=arr([x[1] for x in cyls], ()),
        cyl_z0=arr([x[2] for x in cyls], ()),
        cyl_z1=arr([x[3] for x in cyls], ()),
        cyl_material=arr([x[4] for x in cyls], (), np.int64),
        sph_center=arr([x[0] for x in sphs], (3,)),
        sph_radius=arr([x[1] for x in sphs], ()),
        sph_material=arr([x[2] for x in sphs], (), np.int64),
        decal_face=arr([x[0] for x in decals], (), np.int64),
        decal_rect=arr([x[1] for x in decals], (4,)),
        decal_texture=arr([x[2] for x in decals], (), np.int64),
        mat_texture=np.array(b.mat_texture, dtype=np.int64),
        mat_scale=np.array(b.mat_scale),
        mat_tint=np.array(b.mat_tint).reshape(-1, 3),
        light_pos=light_pos,
        light_colour=light_colour * rng.uniform(1.5, 3.0),
        sun_dir=sun / np.linalg.norm(sun),
        sun_colour=rng.uniform(0.15, 0.4) * rng.uniform(0.8, 1.0, 3),
        ambient=rng.uniform(0.15, 0.35) * rng.uniform(0.85, 1.0, 3),
        atlas=atlas,
        landmarks=np.array(landmarks).reshape(-1, 3),
    )


def _yawed_extent(half: np.ndarray, yaw: float) -> np.ndarray:
    c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
    return np.array([c * half[0] + s * half[1], s * half[0] + c * half[1], half[2]])


def _boxes_overlap(c1, e1, c2, e2, margin: float) -> bool:
    return bool(np.all(np.abs(c1[:2] - c2[:2]) < e1[:2] + e2[:2] + margin))


def _box_xy_distance(p: np.ndarray, c: np.ndarray, half: np.ndarray, yaw: float) -> float:
    q = _to_box_frame(np.array([[p[0] - c[0], p[1] - c[1], 0.0]]), yaw)[0, :2]
    return float(np.linalg.norm(np.maximum(np.abs(q) - half[:2], 0.0)))


def _rects_overlap(a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    return bool(
        a[0] < b[2] + margin
        and b[0] < a[2] + margin
        and a[1] < b[3] + margin
        and b[1] < a[3] + margin
    )


def _wall_normal(face: int) -> np.ndarray:
    """Inward unit normal of a room face."""
    return np.array(
        [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]][face],
        dtype=np.float64,
    )


def _wall_points(face: int, rect: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(5, 3) corners and centre of a wall rectangle given in face coordinates."""
    us = np.array([rect[0], rect[2], rect[0], rect[2], (rect[0] + rect[2]) / 2])
    vs = np.array([rect[1], rect[1], rect[3], rect[3], (rect[1] + rect[3]) / 2])
    z = hi[2] - vs
    if face == 0:
        return np.column_stack([np.full(5, lo[0]), us, z])
    if face == 1:
        return np.column_stack([np.full(5, hi[0]), -us, z])
    if face == 2:
        return np.column_stack([-us, np.full(5, lo[1]), z])
    return np.column_stack([us, np.full(5, hi[1]), z])
