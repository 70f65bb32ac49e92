"""Ray-cast rendering with Open3D's RaycastingScene (no OpenGL): the one helper that
builds a scene (`make_scene`, `Scene`, each with an explicit thread count), shaded
images, and the silhouettes of a mesh in a camera (`headfit.core.cameras.Camera`,
whose module states the conventions)."""

from __future__ import annotations

import cv2
import numpy as np
import open3d as o3d

from headfit.core.cameras import Camera


def intrinsics(width: int, height: int, fov_x_deg: float) -> np.ndarray:
    """K for a centred principal point and a horizontal field of view."""
    f = 0.5 * width / np.tan(np.radians(fov_x_deg) / 2)
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = (0.0, 1.0, 0.0)):
    """(R, t) of a camera at `eye` looking at `target`, image up along world `up`."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))  # image x right, y down
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


class Scene:
    """Triangle meshes to ray-cast (Open3D's RaycastingScene, no OpenGL); each added
    mesh gets a geometry id. Every query runs on `threads` threads: the stage that
    builds a scene says how many (Open3D's own default takes every core)."""

    def __init__(self, threads: int) -> None:
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=threads)
        self.meshes: list[tuple[np.ndarray, np.ndarray]] = []
        self.threads = threads

    def add(self, vertices: np.ndarray, faces: np.ndarray) -> int:
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32))
        mesh.triangle.indices = o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.int32))
        gid = int(self._scene.add_triangles(mesh))
        self.meshes.append((np.asarray(vertices), np.asarray(faces)))
        return gid

    def cast(self, rays: np.ndarray) -> dict[str, np.ndarray]:
        """Hits of rays (..., 6): t_hit (inf on miss), geometry_ids, primitive_ids, uvs, normals."""
        ans = self._scene.cast_rays(
            o3d.core.Tensor(np.ascontiguousarray(rays, dtype=np.float32)), nthreads=self.threads
        )
        out = {k: v.numpy() for k, v in ans.items()}
        out["hit"] = np.isfinite(out["t_hit"])
        return out

    def occluded(self, rays: np.ndarray) -> np.ndarray:
        """(N,) bool: whether each ray (N, 6) hits anything."""
        t = o3d.core.Tensor(np.ascontiguousarray(rays, dtype=np.float32))
        return self._scene.test_occlusions(t, nthreads=self.threads).numpy()

    def closest_points(self, points: np.ndarray) -> dict[str, np.ndarray]:
        """The nearest surface point of each query point (N, 3): points, geometry_ids,
        primitive_ids, primitive_normals, primitive_uvs."""
        t = o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32))
        ans = self._scene.compute_closest_points(t, nthreads=self.threads)
        return {k: v.numpy() for k, v in ans.items()}

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) float32 unsigned distance of each point (N, 3) to the surface."""
        t = o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32))
        return self._scene.compute_distance(t, nthreads=self.threads).numpy()

    def visible(self, points_world: np.ndarray, camera: Camera, tol: float) -> np.ndarray:
        """Whether each point is the first surface hit from the camera (within `tol`)."""
        c = camera.centre
        d = points_world - c
        dist = np.linalg.norm(d, axis=1)
        rays = np.concatenate([np.broadcast_to(c, d.shape), d / dist[:, None]], axis=1)
        t = self.cast(rays)["t_hit"]
        return t >= dist - tol


def lambert(
    normals: np.ndarray,
    ray_dirs: np.ndarray,
    light_dir: np.ndarray | None = None,
    ambient: float = 0.3,
) -> np.ndarray:
    """Shading in [0, 1]: ambient plus diffuse from a light (default: at the camera)."""
    n = normals / np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
    if light_dir is None:
        cos = np.abs(np.sum(n * ray_dirs, axis=-1))
    else:
        ld = np.asarray(light_dir, dtype=np.float64)
        ld = ld / np.linalg.norm(ld)
        # face the normal towards the viewer before lighting
        n = np.where(np.sum(n * ray_dirs, axis=-1, keepdims=True) > 0, -n, n)
        cos = np.clip(np.sum(n * -ld, axis=-1), 0, None)
    return ambient + (1 - ambient) * cos


def key_light(camera: Camera, elevation_deg: float = 35.0) -> np.ndarray:
    """Direction (world) of a light above the camera, tilted down onto the subject:
    shadows under brows, nose and lips, as in ordinary indoor lighting."""
    forward = camera.R[2]
    down = camera.R[1]  # image y points down
    e = np.radians(elevation_deg)
    d = np.cos(e) * forward + np.sin(e) * down
    return d / np.linalg.norm(d)


def render_shaded(
    scene: Scene,
    camera: Camera,
    albedo: float = 0.8,
    supersample: int = 2,
    light_dir: np.ndarray | None = None,
    background: int = 0,
) -> np.ndarray:
    """A grey Lambert image (H, W) uint8 of the scene, anti-aliased by supersampling.

    `light_dir`: the direction the light travels (world); None lights from the camera.
    """
    rays = camera.pixel_rays(supersample)
    hits = scene.cast(rays)
    shade = lambert(hits["primitive_normals"], rays[..., 3:], light_dir)
    img = np.where(hits["hit"], 255.0 * albedo * shade, float(background))
    s = supersample
    img = img.reshape(camera.height, s, camera.width, s).mean(axis=(1, 3))
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


# -- masks of a mesh in SfM cameras (silhouettes, masks, fit, overlays) ----------------
def _rays(camera: Camera, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return camera.rays(np.stack([u, v], axis=1).astype(np.float64))


def silhouette(scene, camera: Camera, coarse: int = 2) -> np.ndarray:
    """uint8 mask (H, W), 255 where a pixel's ray hits the scene's mesh."""
    W, H = camera.width, camera.height
    w, h = -(-W // coarse), -(-H // coarse)
    uu, vv = np.meshgrid((np.arange(w) + 0.5) * coarse, (np.arange(h) + 0.5) * coarse)
    hits = scene.occluded(_rays(camera, uu.ravel(), vv.ravel()))
    small = hits.reshape(h, w).astype(np.uint8) * 255
    mask = cv2.resize(small, (w * coarse, h * coarse), interpolation=cv2.INTER_NEAREST)[:H, :W]
    k = np.ones((2 * coarse + 1, 2 * coarse + 1), np.uint8)
    band = cv2.dilate(mask, k) != cv2.erode(mask, k)
    vb, ub = np.nonzero(band)
    if len(vb):
        hb = scene.occluded(_rays(camera, ub + 0.5, vb + 0.5))
        mask[vb, ub] = hb.astype(np.uint8) * 255
    return mask


RIM = 128  # silhouette value of an edge pixel that is the rim of a hole in the mesh


def open_boundary_vertices(faces: np.ndarray) -> np.ndarray:
    """Indices of the vertices on an open boundary of a triangle mesh: those of the
    edges that only one face uses (a hole's rim, the mesh's cut edges)."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(e, axis=0, return_counts=True)
    return np.unique(uniq[count == 1])


def mark_rims(mask: np.ndarray, scene, camera: Camera, rim_tree, radius: float) -> np.ndarray:
    """`mask` with its edge pixels set to RIM where the ray through the pixel hits
    the mesh within `radius` (world units) of an open-boundary vertex (`rim_tree`, a
    cKDTree of them): there the silhouette is the edge of a hole, not the outline
    of a surface turning away from the camera."""
    m = (mask > 0).astype(np.uint8)
    edge = m & ~cv2.erode(m, np.ones((3, 3), np.uint8))
    v, u = np.nonzero(edge)
    out = mask.copy()
    if not len(v) or rim_tree is None or rim_tree.n == 0:
        return out
    rays = _rays(camera, u + 0.5, v + 0.5)
    hit = scene.cast(rays)["t_hit"]
    ok = np.isfinite(hit)
    pts = rays[ok, :3] + rays[ok, 3:] * hit[ok, None]
    near = rim_tree.query(pts, distance_upper_bound=radius)[0] <= radius
    out[v[ok][near], u[ok][near]] = RIM
    return out


def make_scene(vertices: np.ndarray, faces: np.ndarray, threads: int):
    """A `Scene` of one triangle mesh, built and queried on `threads` threads."""
    scene = Scene(threads)
    scene.add(vertices, faces)
    return scene
