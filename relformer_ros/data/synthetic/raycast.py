"""CPU ray-casting renderer returning colour and z-depth.

One primary ray per pixel against the room, boxes, cylinders and spheres (vectorised numpy),
textured and Lambert-shaded.
"""

from __future__ import annotations

import numpy as np

from relformer_ros.data.intrinsics import Intrinsics
from relformer_ros.data.synthetic.scene import Scene, face_coordinates

_EPS = 1e-4
_NEAR = 0.05  # objects whose bounds come closer than this to the camera skip screen culling


class Renderer:
    """Renders a ``Scene`` through a pinhole camera.

    Args:
        scene: what to render.
        intrinsics: the camera; the output images are ``intrinsics.height x intrinsics.width``.
        noise_std: standard deviation of additive Gaussian sensor noise, in 8-bit levels.
        exposure: gain of the tone curve ``1 - exp(-exposure * radiance)``.
    """

    def __init__(
        self, scene: Scene, intrinsics: Intrinsics, noise_std: float = 2.0, exposure: float = 2.0
    ) -> None:
        self.scene = scene
        self.exposure = np.float32(exposure)
        self.intrinsics = intrinsics
        self.noise_std = float(noise_std)
        h, w = intrinsics.height, intrinsics.width
        u = (np.arange(w, dtype=np.float64) + 0.5 - intrinsics.cx) / intrinsics.fx
        v = (np.arange(h, dtype=np.float64) + 0.5 - intrinsics.cy) / intrinsics.fy
        # Camera-frame ray directions with z = 1, so a ray parameter t is the z-depth.
        self._dirs_cam = np.stack(
            [np.broadcast_to(u, (h, w)), np.broadcast_to(v[:, None], (h, w)), np.ones((h, w))],
            axis=-1,
        ).astype(np.float32)
        self._dir_norm = np.linalg.norm(self._dirs_cam, axis=-1).reshape(-1).astype(np.float32)
        self._pixel_angle = 1.0 / float(np.sqrt(intrinsics.fx * intrinsics.fy))
        self._bounds = _object_bounds(scene)
        # Shading runs in float32 (2x faster than float64; plenty for colours and uv).
        f32 = np.float32
        self._mat_scale = scene.mat_scale.astype(f32)
        self._mat_tint = scene.mat_tint.astype(f32)
        self._decal_width = np.append(scene.decal_rect[:, 2] - scene.decal_rect[:, 0], 1.0)
        self._decal_width = self._decal_width.astype(f32)
        self._decal_texture = np.append(scene.decal_texture, 0)
        self._lights = [
            (p.astype(f32), c.astype(f32))
            for p, c in zip(scene.light_pos, scene.light_colour, strict=True)
        ]
        self._ambient = scene.ambient.astype(f32)
        self._sun = (scene.sun_dir.astype(f32), scene.sun_colour.astype(f32))

    def render(
        self, world_from_cam: np.ndarray, rng: np.random.Generator | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Render one view.

        Args:
            world_from_cam: (4, 4) camera-to-world pose (REP 103 optical camera frame); the
                camera must be inside the room.
            rng: source of sensor noise (none if None).
        Returns:
            rgb: (H, W, 3) uint8; depth: (H, W) float32 z-depth in metres, 0 where invalid.
        """
        T = np.asarray(world_from_cam, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"world_from_cam must be (4, 4), got {T.shape}")
        R, o = T[:3, :3], T[:3, 3]
        d = self._dirs_cam @ R.T.astype(np.float32)  # (H, W, 3) world directions
        dx, dy, dz = (np.ascontiguousarray(d[..., i]) for i in range(3))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            inv = [1.0 / dx, 1.0 / dy, 1.0 / dz]
            t, ids = self._room(o, inv)
            self._objects(o, R, (dx, dy, dz), inv, t, ids)
            flat = (dx.reshape(-1), dy.reshape(-1), dz.reshape(-1))
            rgb = self._shade(o, flat, t.reshape(-1), ids.reshape(-1))
        rgb = rgb.reshape((*t.shape, 3))
        if rng is not None and self.noise_std > 0:
            rgb = rgb + rng.normal(0.0, self.noise_std / 255.0, rgb.shape).astype(np.float32)
        rgb8 = (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        depth = np.where(np.isfinite(t) & (t > 0), t, 0.0).astype(np.float32)
        return rgb8, depth

    # -- pass 1: nearest hit -------------------------------------------------------------------

    def _room(self, o: np.ndarray, inv: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Exit distance through the room box and the face it leaves by (ids 0-5)."""
        lo, hi = self.scene.room_lo, self.scene.room_hi
        t = ids = None
        for axis in range(3):
            pos = inv[axis] > 0
            near, far = np.float32(lo[axis] - o[axis]), np.float32(hi[axis] - o[axis])
            ta = np.where(pos, far * inv[axis], near * inv[axis])
            face = np.where(pos, 2 * axis + 1, 2 * axis).astype(np.int16)
            if t is None:
                t, ids = ta, face
            else:
                closer = ta < t
                t = np.where(closer, ta, t)
                ids = np.where(closer, face, ids)
        return t.astype(np.float32), ids

    def _objects(self, o, R, d, inv, t, ids) -> None:
        """Update ``t`` and ``ids`` in place with the nearest solid hit (ids 6 and up)."""
        s = self.scene
        for k, (kind, index, lo, hi) in enumerate(self._bounds):
            rect = _screen_rect(lo, hi, o, R, self.intrinsics)
            if rect is None:
                continue
            v0, v1, u0, u1 = rect
            win = (slice(v0, v1), slice(u0, u1))
            dx, dy, dz = (a[win] for a in d)
            if kind == 0:
                tk = _hit_box(
                    o,
                    s.box_center[index],
                    s.box_half[index],
                    s.box_yaw[index],
                    dx,
                    dy,
                    dz,
                    [a[win] for a in inv],
                )
            elif kind == 1:
                tk = _hit_cylinder(
                    o,
                    s.cyl_center[index],
                    s.cyl_radius[index],
                    s.cyl_z0[index],
                    s.cyl_z1[index],
                    dx,
                    dy,
                    dz,
                )
            else:
                tk = _hit_sphere(o, s.sph_center[index], s.sph_radius[index], dx, dy, dz)
            tw, iw = t[win], ids[win]
            closer = tk < tw
            np.copyto(tw, tk, where=closer, casting="unsafe")
            np.copyto(iw, 6 + k, where=closer, casting="unsafe")

    # -- pass 2: surface attributes and shading ------------------------------------------------

    def _shade(self, o: np.ndarray, d: tuple, t: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """(N, 3) colours of the hits; ``d`` holds the (N,) x, y, z ray direction components.

        Per-pixel vectors are kept as separate (N,) components: numpy is several times faster
        on those than on (N, 3) arrays with a 3-wide inner axis.
        """
        s = self.scene
        n_px = t.shape[0]
        f32 = np.float32
        p = [f32(o[i]) + t * d[i] for i in range(3)]  # hit points
        normal = np.zeros((3, n_px), f32)
        mat = np.zeros(n_px, np.int64)
        uv = np.zeros((n_px, 2), f32)  # in metres; decals: in texture repeats
        decal = np.full(n_px, -1, np.int64)  # decal index per pixel, -1 for none
        order = np.argsort(ids, kind="stable")
        counts = np.bincount(ids, minlength=6 + len(self._bounds))
        starts = np.concatenate([[0], np.cumsum(counts)])
        for obj in np.nonzero(counts)[0]:
            sel = order[starts[obj] : starts[obj + 1]]
            ps = np.stack([p[0][sel], p[1][sel], p[2][sel]], axis=1)
            if obj < 6:
                self._room_surface(int(obj), sel, ps, normal, mat, uv, decal)
                continue
            kind, index, _, _ = self._bounds[obj - 6]
            if kind == 0:
                n, u, v, top = _box_surface(
                    ps, s.box_center[index], s.box_half[index], s.box_yaw[index]
                )
                mat[sel] = np.where(top, s.box_material[index, 1], s.box_material[index, 0])
            elif kind == 1:
                n, u, v = _cylinder_surface(
                    ps, s.cyl_center[index], s.cyl_radius[index], s.cyl_z1[index]
                )
                mat[sel] = s.cyl_material[index]
            else:
                n, u, v = _sphere_surface(ps, s.sph_center[index], s.sph_radius[index])
                mat[sel] = s.sph_material[index]
            normal[:, sel], uv[sel, 0], uv[sel, 1] = n.T, u, v
        nx, ny, nz = normal

        # Texture lookup at the mip level matching the pixel footprint on the surface.
        is_decal = decal >= 0
        # Metres per texture repeat (a decal spans its texture once).
        scale = np.where(is_decal, self._decal_width[decal], self._mat_scale[mat])
        tex = np.where(is_decal, self._decal_texture[decal], s.mat_texture[mat])
        repeats = np.where(is_decal[:, None], uv, uv / scale[:, None])
        cos_inc = np.abs(nx * d[0] + ny * d[1] + nz * d[2]) / self._dir_norm
        footprint = t * f32(self._pixel_angle) * self._dir_norm / np.maximum(cos_inc, f32(0.15))
        lod = np.log2(np.maximum(footprint * f32(s.atlas.size) / scale, f32(1e-6)))
        albedo = s.atlas.sample(tex, repeats[:, 0], repeats[:, 1], lod)
        albedo *= np.where(is_decal[:, None], f32(1.0), self._mat_tint[mat])

        # Lambert: hemispherical ambient, a directional light and point lights with falloff.
        sun_dir, sun_colour = self._sun
        hemi = f32(0.8) + f32(0.2) * nz
        sun = np.maximum(nx * sun_dir[0] + ny * sun_dir[1] + nz * sun_dir[2], f32(0.0))
        light = [self._ambient[c] * hemi + sun_colour[c] * sun for c in range(3)]
        for lp, lc in self._lights:
            lx, ly, lz = lp[0] - p[0], lp[1] - p[1], lp[2] - p[2]
            dist2 = lx * lx + ly * ly + lz * lz
            ndotl = np.maximum(nx * lx + ny * ly + nz * lz, f32(0.0))
            w = ndotl / (np.sqrt(dist2) * (f32(1.0) + f32(0.15) * dist2))
            for c in range(3):
                light[c] += lc[c] * w
        radiance = albedo * np.stack(light, axis=1)
        # Exponential tone curve: bright spots near lamps roll off instead of clipping to white.
        return (f32(1.0) - np.exp(-self.exposure * radiance)).astype(f32)

    def _room_surface(self, face, sel, ps, normal, mat, uv, decal) -> None:
        s = self.scene
        axis, sign = face // 2, 1.0 if face % 2 == 0 else -1.0  # inward normal
        normal[:, sel] = 0.0
        normal[axis, sel] = sign
        mat[sel] = s.room_material[face]
        u, v = face_coordinates(face, ps, s.room_hi[2])
        uv[sel, 0], uv[sel, 1] = u, v
        for k in np.nonzero(s.decal_face == face)[0]:
            rect = s.decal_rect[k]
            inside = (u >= rect[0]) & (u < rect[2]) & (v >= rect[1]) & (v < rect[3])
            if not inside.any():
                continue
            idx = sel[inside]
            # Decals show their whole texture once; keep off the wrap seam.
            uv[idx, 0] = np.clip((u[inside] - rect[0]) / (rect[2] - rect[0]), 0.0, 0.999)
            uv[idx, 1] = np.clip((v[inside] - rect[1]) / (rect[3] - rect[1]), 0.0, 0.999)
            decal[idx] = k


def _object_bounds(scene: Scene) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
    """(kind, index, lo, hi) world AABB of every solid; kind 0 box, 1 cylinder, 2 sphere."""
    out = []
    for i, (c, h, yaw) in enumerate(
        zip(scene.box_center, scene.box_half, scene.box_yaw, strict=True)
    ):
        cy, sy = abs(np.cos(yaw)), abs(np.sin(yaw))
        ext = np.array([cy * h[0] + sy * h[1], sy * h[0] + cy * h[1], h[2]])
        out.append((0, i, c - ext, c + ext))
    for i, (c, r, z0, z1) in enumerate(
        zip(scene.cyl_center, scene.cyl_radius, scene.cyl_z0, scene.cyl_z1, strict=True)
    ):
        out.append((1, i, np.array([c[0] - r, c[1] - r, z0]), np.array([c[0] + r, c[1] + r, z1])))
    for i, (c, r) in enumerate(zip(scene.sph_center, scene.sph_radius, strict=True)):
        out.append((2, i, c - r, c + r))
    return out


def _screen_rect(lo, hi, o, R, K: Intrinsics) -> tuple[int, int, int, int] | None:
    """Pixel rectangle (v0, v1, u0, u1) that contains the projection of an AABB, or None."""
    corners = np.array(np.meshgrid([lo[0], hi[0]], [lo[1], hi[1]], [lo[2], hi[2]])).reshape(3, -1)
    pc = R.T @ (corners - o[:, None])  # camera frame
    z = pc[2]
    if np.all(z <= _NEAR):
        return None
    if np.any(z <= _NEAR):
        # Straddles the camera plane: clip conservatively in the lateral directions only.
        return 0, K.height, 0, K.width
    u = K.fx * pc[0] / z + K.cx
    v = K.fy * pc[1] / z + K.cy
    u0, u1 = int(np.floor(u.min())) - 1, int(np.ceil(u.max())) + 1
    v0, v1 = int(np.floor(v.min())) - 1, int(np.ceil(v.max())) + 1
    u0, v0 = max(u0, 0), max(v0, 0)
    u1, v1 = min(u1, K.width), min(v1, K.height)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


def _hit_box(o, c, half, yaw, dx, dy, dz, inv):
    """Entry distance of rays into an z-yawed box (inf for a miss), camera outside the box."""
    if yaw != 0.0:
        cs, sn = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
        rx, ry = o[0] - c[0], o[1] - c[1]
        ol = (
            np.cos(yaw) * rx + np.sin(yaw) * ry,
            -np.sin(yaw) * rx + np.cos(yaw) * ry,
            o[2] - c[2],
        )
        invs = [1.0 / (cs * dx + sn * dy), 1.0 / (cs * dy - sn * dx), inv[2]]
    else:
        ol = (o[0] - c[0], o[1] - c[1], o[2] - c[2])
        invs = inv
    tnear = tfar = None
    for a in range(3):
        ta = np.float32(-half[a] - ol[a]) * invs[a]
        tb = np.float32(half[a] - ol[a]) * invs[a]
        lo_, hi_ = np.minimum(ta, tb), np.maximum(ta, tb)
        tnear = lo_ if tnear is None else np.maximum(tnear, lo_)
        tfar = hi_ if tfar is None else np.minimum(tfar, hi_)
    return np.where((tnear <= tfar) & (tnear > _EPS), tnear, np.float32(np.inf))


def _hit_cylinder(o, c, r, z0, z1, dx, dy, dz):
    """Entry distance into a vertical capped cylinder (camera outside)."""
    ox, oy = np.float32(o[0] - c[0]), np.float32(o[1] - c[1])
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    cc = np.float32(ox * ox + oy * oy - r * r)
    disc = b * b - a * cc
    ts = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    z = np.float32(o[2]) + ts * dz
    t = np.where((disc >= 0) & (ts > _EPS) & (z >= z0) & (z <= z1), ts, np.float32(np.inf))
    for zc, above in ((z1, o[2] > z1), (z0, o[2] < z0)):
        if above:
            tc = np.float32(zc - o[2]) / dz
            px, py = ox + tc * dx, oy + tc * dy
            ok = (tc > _EPS) & (px * px + py * py <= r * r)
            t = np.where(ok & (tc < t), tc, t)
    return t


def _hit_sphere(o, c, r, dx, dy, dz):
    """Entry distance into a sphere (camera outside)."""
    ox, oy, oz = (np.float32(o[i] - c[i]) for i in range(3))
    a = dx * dx + dy * dy + dz * dz
    b = ox * dx + oy * dy + oz * dz
    cc = np.float32(ox * ox + oy * oy + oz * oz - r * r)
    disc = b * b - a * cc
    ts = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    return np.where((disc >= 0) & (ts > _EPS), ts, np.float32(np.inf))


def _box_surface(ps, c, half, yaw):
    """Normals, face (u, v) in metres and a top-face flag for points on a box surface."""
    cs, sn = np.cos(yaw), np.sin(yaw)
    q = ps - c
    ql = np.stack([cs * q[:, 0] + sn * q[:, 1], -sn * q[:, 0] + cs * q[:, 1], q[:, 2]], axis=1)
    axis = np.argmax(np.abs(ql) / half, axis=1)
    sign = np.sign(ql[np.arange(len(ql)), axis])
    nl = np.zeros_like(ql)
    nl[np.arange(len(ql)), axis] = sign
    n = np.stack([cs * nl[:, 0] - sn * nl[:, 1], sn * nl[:, 0] + cs * nl[:, 1], nl[:, 2]], axis=1)
    top_down = half[2] - ql[:, 2]
    u = np.select([axis == 0, axis == 1], [ql[:, 1] * sign, -ql[:, 0] * sign], ql[:, 0])
    v = np.where(axis == 2, ql[:, 1], top_down)
    return n, u, v, axis == 2


def _cylinder_surface(ps, c, r, z1):
    rel = ps[:, :2] - c
    radial = np.linalg.norm(rel, axis=1)
    cap = radial < r * 0.999
    n = np.zeros((len(ps), 3))
    n[:, :2] = np.where(cap[:, None], 0.0, rel / np.maximum(radial, 1e-9)[:, None])
    n[:, 2] = np.where(cap, np.sign(ps[:, 2] - (z1 / 2)), 0.0)
    ang = np.arctan2(rel[:, 1], rel[:, 0])
    u = np.where(cap, rel[:, 0], ang * r)
    v = np.where(cap, rel[:, 1], z1 - ps[:, 2])
    return n, u, v


def _sphere_surface(ps, c, r):
    n = (ps - c) / r
    u = np.arctan2(n[:, 1], n[:, 0]) * r
    v = np.arccos(np.clip(n[:, 2], -1.0, 1.0)) * r
    return n, u, v
