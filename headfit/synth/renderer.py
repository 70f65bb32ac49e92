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
        # the torso is skin above the shoulders, clothing below
        self.shoulder_y = float(world.shoulder_y)
        self.table = MaterialTable(world.materials)

    def shade(self, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, dict]:
        """Colour (N, 3) float in [0, 1] of rays from `origin` (world mm) along `dirs`."""
        rays = np.empty((len(dirs), 6), np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = dirs
        hit = self.world.scene.cast(rays)
        ok = hit["hit"]
        t = np.where(ok, hit["t_hit"], np.float32(0))
        p = dirs * t[:, None]
        p += origin.astype(np.float32)
        n = hit["primitive_normals"]
        n[np.einsum("ij,ij->i", n, dirs) > 0] *= -1  # face the viewer
        gid = np.where(ok, hit["geometry_ids"].astype(np.int64), -1)
        col = np.zeros((len(dirs), 3), np.float32)
        head = np.nonzero(gid == self.world.head_id)[0]
        if len(head):
            f = self.head_faces[hit["primitive_ids"][head].astype(np.int64)]
            uv = hit["primitive_uvs"][head]
            bary = np.c_[1 - uv.sum(1), uv].astype(np.float32)
            vn = np.einsum("ik,ikc->ic", bary, self.head_vn[f])
            vn /= np.linalg.norm(vn, axis=1, keepdims=True) + 1e-9
            vn[np.einsum("ij,ij->i", vn, dirs[head]) > 0] *= -1
            n[head] = vn
            # world = model space for the subject, so p is already model space
            hw = np.einsum("ik,ik->i", bary, self.hair_w[f])
            sw = None
            if self.scalp_w is not None:
                sw = np.einsum("ik,ik->i", bary, self.scalp_w[f])
                sheen = self._sheen(vn, dirs[head]) * sw
            col[head] = skin_colour(self.subject, p[head], vn, hw, sw)
        other = np.nonzero(ok & (gid != self.world.head_id))[0]
        if len(other):
            col[other] = self.table.colour(gid[other], p[other], n[other])
        neck = np.nonzero((gid == self.world.torso_id) & (p[:, 1] > self.shoulder_y))[0]
        if len(neck):
            col[neck] = self.subject.skin.colour(p[neck], n[neck])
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

    def _shade_chunked(self, origin: np.ndarray, d: np.ndarray, chunk: int = 1 << 17):
        """`shade` over blocks of rays: smaller temporaries stay in cache (faster when
        several render processes share the memory bus)."""
        cols, gids, ts = [], [], []
        for a in range(0, len(d), chunk):
            c, inf = self.shade(origin, d[a : a + chunk])
            cols.append(c)
            gids.append(inf["gid"])
            ts.append(inf["t"])
        return np.concatenate(cols), {"gid": np.concatenate(gids), "t": np.concatenate(ts)}

    def render(self, cam: Camera, exposure: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """RGB uint8 (H, W, 3) and the head mask (H, W) bool of one frame."""
        d = self.d_cam @ cam.R.astype(np.float32)  # unit vectors stay unit
        origin = cam.centre
        col, info = self._shade_chunked(origin, d)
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
        head = (gid == self.world.head_id).astype(np.float32).ravel()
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
                c, inf = self.shade(origin, ds)
                acc += c
                hacc += inf["gid"] == self.world.head_id
            col_flat[idx] = acc / 5
            head[idx] = hacc / 5
        img = np.clip(col_flat.reshape(self.h, self.w, 3) * exposure * 255.0 + 0.5, 0, 255)
        return img.astype(np.uint8), head.reshape(self.h, self.w) >= 0.5
