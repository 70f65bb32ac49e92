"""Shading and ray casting of the synthetic scene (Lambert plus ambient under a key
light and a fill from the camera side, edge pixels supersampled)."""

from __future__ import annotations

import cv2
import numpy as np

from headfit.core.cameras import Camera
from headfit.core.geometry import vertex_normals
from headfit.synth.config import FILL, SHEEN
from headfit.synth.subject import (
    MaterialTable,
    Subject,
    skin_colour,
)
from headfit.synth.world import World


class Renderer:
    def __init__(
        self,
        world: World,
        subject: Subject,
        width: int,
        height: int,
        K: np.ndarray,
        light_dir: np.ndarray,
        ambient: float,
    ):
        self.world, self.subject = world, subject
        self.w, self.h, self.K = width, height, K
        u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
        pix = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3)
        d = pix @ np.linalg.inv(K).T
        self.d_cam = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
        self.light = light_dir / np.linalg.norm(light_dir)
        self.ambient = ambient
        faces = subject.model.faces
        self.head_faces = faces
        self.hair_w = subject.hair_mask
        self.scalp_w = subject.scalp_mask
        # smooth shading on the head: interpolated vertex normals
        self.head_vn = vertex_normals(subject.vertices, faces).astype(np.float32)
        hair = subject.hair_layer
        self.hair_vn = (
            vertex_normals(hair.outer, faces).astype(np.float32) if hair is not None else None
        )
        # the torso is skin above the shoulders, clothing below
        self.shoulder_y = float(world.shoulder_y)
        self.table = MaterialTable(world.materials)

    def shade(
        self, origin: np.ndarray, dirs: np.ndarray, scene=None, pose=None
    ) -> tuple[np.ndarray, dict]:
        """Colour (N, 3) float in [0, 1] of rays from `origin` (world mm) along `dirs`,
        in the world's scene, or in `scene` where the sitter stands at `pose` (R, t:
        rest frame -> room), whose materials and shading normals stay the sitter's."""
        rays = np.empty((len(dirs), 6), np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = dirs
        hit = (self.world.scene if scene is None else scene).cast(rays)
        ok = hit["hit"]
        t = np.where(ok, hit["t_hit"], np.float32(0))
        p = dirs * t[:, None]
        p += origin.astype(np.float32)
        n = hit["primitive_normals"]
        n[np.einsum("ij,ij->i", n, dirs) > 0] *= -1  # face the viewer
        gid = np.where(ok, hit["geometry_ids"].astype(np.int64), -1)
        # where materials are looked up: the sitter's own frame for the sitter
        p_rest, n_rest, d_rest = p, n, dirs
        if pose is not None:
            R, tr = (np.asarray(x, np.float32) for x in pose)
            on = np.nonzero(np.isin(gid, self.world.sitter_ids))[0]
            p_rest, n_rest, d_rest = p.copy(), n.copy(), dirs.copy()
            p_rest[on] = (p[on] - tr) @ R  # R^T applied to rows
            n_rest[on] = n[on] @ R
            d_rest[on] = dirs[on] @ R
        col = np.zeros((len(dirs), 3), np.float32)
        head = np.nonzero(gid == self.world.head_id)[0]
        if len(head):
            f, bary, vn = _smooth_normals(hit, head, self.head_faces, self.head_vn, d_rest)
            n[head] = vn if pose is None else vn @ R.T
            # the rest frame is model space for the subject
            hw = np.einsum("ik,ik->i", bary, self.hair_w[f])
            sw = None
            if self.scalp_w is not None:
                sw = np.einsum("ik,ik->i", bary, self.scalp_w[f])
                sheen = self._sheen(n[head], dirs[head]) * sw
            col[head] = skin_colour(self.subject, p_rest[head], vn, hw, sw)
        hair = self.subject.hair_layer
        layer = np.nonzero(gid == self.world.hair_id)[0] if hair is not None else []
        if len(layer):
            _, _, vn = _smooth_normals(hit, layer, hair.faces, self.hair_vn, d_rest)
            n[layer] = vn if pose is None else vn @ R.T
        hairs = np.nonzero(np.isin(gid, self.world.sitter_ids[2:]))[0]
        if len(hairs):
            col[hairs] = hair.colour_at(p_rest[hairs])
        other = np.nonzero(ok & ~np.isin(gid, (self.world.head_id, *self.world.sitter_ids[2:])))[0]
        if len(other):
            col[other] = self.table.colour(gid[other], p_rest[other], n_rest[other])
        neck = np.nonzero((gid == self.world.torso_id) & (p_rest[:, 1] > self.shoulder_y))[0]
        if len(neck):
            col[neck] = self.subject.skin.colour(p_rest[neck], n_rest[neck])
        light = n @ (-self.light).astype(np.float32)
        np.clip(light, 0, None, out=light)
        light *= (1 - self.ambient) * (1 - FILL)
        # a fill light at the camera (phones are used indoors, lit from everywhere)
        fill = -np.einsum("ij,ij->i", n, dirs)
        np.clip(fill, 0, None, out=fill)
        light += (1 - self.ambient) * FILL * fill + self.ambient
        light[~ok] = 0
        col *= light[:, None]
        if len(head) and self.scalp_w is not None:
            col[head] += sheen[:, None]  # the highlight is the light's colour, not the skin's
        return col, {"gid": gid, "t": t}

    def _sheen(self, n: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Blinn-Phong highlight (N,) of the key light on unit normals `n` seen along
        unit `dirs`: a view-dependent shine, as on oily bald skin."""
        k, exponent = SHEEN
        half = -self.light.astype(np.float32)[None, :] - dirs
        half /= np.linalg.norm(half, axis=1, keepdims=True) + 1e-9
        c = np.clip(np.einsum("ij,ij->i", n, half), 0, None)
        lit = (n @ (-self.light).astype(np.float32)) > 0
        return np.where(lit, k * (1 - self.ambient) * c**exponent, 0).astype(np.float32)

    def _shade_chunked(self, origin, d, scene=None, pose=None, chunk: int = 1 << 17):
        """`shade` over blocks of rays: smaller temporaries stay in cache (faster when
        several render processes share the memory bus)."""
        cols, gids, ts = [], [], []
        for a in range(0, len(d), chunk):
            c, inf = self.shade(origin, d[a : a + chunk], scene, pose)
            cols.append(c)
            gids.append(inf["gid"])
            ts.append(inf["t"])
        return np.concatenate(cols), {"gid": np.concatenate(gids), "t": np.concatenate(ts)}

    def render(
        self, cam: Camera, exposure: float = 1.0, pose=None
    ) -> tuple[np.ndarray, np.ndarray]:
        """RGB uint8 (H, W, 3) and the head mask (H, W) bool (skin and hair) of one
        frame (`cam` in the room), the sitter at `pose` (R, t: rest frame -> room;
        None: at rest)."""
        scene = None if pose is None else self.world.posed(*pose)
        d = self.d_cam @ cam.R.astype(np.float32)  # unit vectors stay unit
        origin = cam.centre
        col, info = self._shade_chunked(origin, d, scene, pose)
        gid = info["gid"].reshape(self.h, self.w)
        depth = info["t"].reshape(self.h, self.w)
        # Anti-aliasing where the first hit changes object or depth jumps: average
        # four more rays inside those pixels.
        edge = np.zeros_like(gid, dtype=bool)
        edge[:, :-1] |= gid[:, :-1] != gid[:, 1:]
        edge[:-1, :] |= gid[:-1, :] != gid[1:, :]
        rel = np.abs(np.diff(depth, axis=1)) > 0.03 * depth[:, 1:]
        edge[:, 1:] |= rel
        edge = cv2.dilate(edge.astype(np.uint8), np.ones((2, 2), np.uint8)).astype(bool)
        idx = np.nonzero(edge.ravel())[0]
        # the head as the camera sees it: the skin and the hair over it
        seen = (self.world.head_id, *self.world.sitter_ids[2:])
        head = np.isin(gid, seen).astype(np.float32).ravel()
        col_flat = col
        if len(idx):
            acc = col_flat[idx].copy()
            hacc = head[idx].copy()
            Kinv = np.linalg.inv(self.K)
            py, px = np.divmod(idx, self.w)
            for du, dv in ((0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)):
                pix = np.c_[px + du, py + dv, np.ones(len(idx))]
                ds = ((pix @ Kinv.T) @ cam.R).astype(np.float32)
                ds /= np.linalg.norm(ds, axis=1, keepdims=True)
                c, inf = self.shade(origin, ds, scene, pose)
                acc += c
                hacc += np.isin(inf["gid"], seen)
            col_flat[idx] = acc / 5
            head[idx] = hacc / 5
        img = np.clip(col_flat.reshape(self.h, self.w, 3) * exposure * 255.0 + 0.5, 0, 255)
        return img.astype(np.uint8), head.reshape(self.h, self.w) >= 0.5


def _smooth_normals(hit, idx, faces, vertex_normals_, d_rest):
    """For the hits `idx` of a mesh of `faces`: the faces hit, their barycentric
    weights and the interpolated unit vertex normals facing the viewer (the mesh's
    rest frame)."""
    f = faces[hit["primitive_ids"][idx].astype(np.int64)]
    uv = hit["primitive_uvs"][idx]
    bary = np.c_[1 - uv.sum(1), uv].astype(np.float32)
    vn = np.einsum("ik,ikc->ic", bary, vertex_normals_[f])
    vn /= np.linalg.norm(vn, axis=1, keepdims=True) + 1e-9
    vn[np.einsum("ij,ij->i", vn, d_rest[idx]) > 0] *= -1
    return f, bary, vn
