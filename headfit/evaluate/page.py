"""`headfit page`: one video's page of the report, a single HTML file that opens
offline: the QC verdict and its reasons first, the key figures, an interactive 3D
view of the head's outer surface S_outer (with its texture: hair where there is
hair), the skin head S_final under it (hidden at first: tick it to see it) and G, the
scalp (the scalp map with its zones, the hair map and the hair coverage per zone,
from the texture stage), the plots and the overlays.

The 3D view is three.js (npm package `three`, bundled with esbuild into
`headfit/data/viewer/viewer.js` by `make viewer`, see viewer/); the page inlines that
script and the meshes as GLB, so nothing is fetched when it opens. Both surfaces are
also written for any glTF viewer (model space, mm, y up): `S_outer.glb`, with the
texture when the texture stage made one, and `S_final.glb` in one skin colour.

G is shown in model space (mapped by the inverse of stage 2's T), cut to the
neighbourhood of the head and simplified to at most `g_max_faces` triangles.
"""

from __future__ import annotations

import base64
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from headfit.core import atomic
from headfit.core.errors import HeadfitError, InputError
from headfit.core.log import get_logger

log = get_logger()
VIEWER_JS = Path(__file__).parents[1] / "data" / "viewer" / "viewer.js"
PAGE_TEMPLATE = Path(__file__).parents[1] / "data" / "page.html.j2"
SKIN = (205, 170, 150, 255)
# shown at first; the others are a tick away (S_final lies under S_outer, and on the
# face they coincide)
SHOWN = ("S_outer", "G")
VERDICT_COLOURS = {"ok": "#1b7f3b", "check": "#b36b00", "failed": "#b00020"}
# The Snakemake report shows a page in an iframe from a base64 data URL, and Chromium
# refuses URLs over 2 MiB: the page must stay under about 1.5 MB.
MAX_PAGE_BYTES = 1_450_000
SCALP_SIDE = 380  # px: the scalp map and the hair map on the page


def viewer_script() -> str:
    if not VIEWER_JS.is_file():
        raise HeadfitError(
            f"{VIEWER_JS}: the report's 3D viewer is not built; run `make viewer` "
            "(it installs three.js from npm and bundles it)"
        )
    return VIEWER_JS.read_text()


def skin_mesh(fit_dir: Path, name: str):
    """A fitted surface (`fit/<name>.ply`, model space, mm) in one skin colour."""
    import trimesh

    from headfit.core.meshio import read_mesh

    v, f = read_mesh(fit_dir / f"{name}.ply")
    mesh = trimesh.Trimesh(v, f, process=False)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile(SKIN, (len(v), 1)))
    return mesh


def outer_mesh(fit_dir: Path, texture_dir: Path | None, texture_max_side: int = 512):
    """S_outer (model space, mm) as a trimesh, textured when `texture_dir` holds the
    texture stage's head.obj (which is S_outer with its UVs), else in one skin colour."""
    import trimesh
    from PIL import Image

    obj = texture_dir / "head.obj" if texture_dir else None
    if obj is None or not obj.is_file():
        return skin_mesh(fit_dir, "S_outer")
    mesh = trimesh.load(obj, process=False, force="mesh")
    img = mesh.visual.material.image
    if img is not None:
        if max(img.size) > texture_max_side:
            f = texture_max_side / max(img.size)
            img = img.resize((round(img.size[0] * f), round(img.size[1] * f)), Image.LANCZOS)
        # as JPEG inside the GLB (trimesh keeps a JPEG's encoding): a tenth of a PNG
        buf = io.BytesIO()
        img.convert("RGB").save(buf, format="JPEG", quality=88)
        img = Image.open(io.BytesIO(buf.getvalue()))
    mesh.visual = trimesh.visual.TextureVisuals(
        uv=mesh.visual.uv,
        material=trimesh.visual.material.PBRMaterial(
            baseColorTexture=img,
            metallicFactor=0.0,
            roughnessFactor=0.9,
        ),
    )
    return mesh


def g_in_model_space(g_path: Path, stage2: dict[str, Any], head, g_max_faces: int):
    """G mapped into model space (mm) by stage 2's T, cut to within 1.6 head radii
    of the head's centre and simplified (vertex clustering, then quadric decimation) to
    `g_max_faces`."""
    import open3d as o3d
    import trimesh

    from headfit.core.meshio import read_mesh
    from headfit.fit.records import sim_from_record

    gv, gf = read_mesh(g_path)
    v = sim_from_record(stage2["T"]).inverse().apply(gv)  # SfM -> model space (mm)
    centre = head.vertices.mean(axis=0)
    radius = np.linalg.norm(head.vertices - centre, axis=1).max()
    near = np.linalg.norm(v - centre, axis=1) < 1.6 * radius
    keep = near[gf].all(axis=1)
    if not keep.any():
        raise InputError(g_path, "no part of G lies near the fitted head")
    m = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(gf[keep])
    )
    m.remove_unreferenced_vertices()
    if len(m.triangles) > 4 * g_max_faces:
        # vertex clustering to about twice the target first (a cell of the side that
        # leaves ~2 faces per cell area), then quadric decimation: the same viewer
        # mesh in a fraction of the time quadric decimation takes on all of G
        m = m.simplify_vertex_clustering(float(np.sqrt(m.get_surface_area() / g_max_faces)))
    if len(m.triangles) > g_max_faces:
        m = m.simplify_quadric_decimation(g_max_faces)
    m.compute_vertex_normals()
    return trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.triangles), process=False)


def glb_bytes(mesh) -> bytes:
    return mesh.export(file_type="glb")


def _img_data(path: Path, max_side: int, quality: int = 85) -> str:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(path, "image unreadable")
    f = max_side / max(img.shape[:2])
    if f < 1:
        img = cv2.resize(img, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode()


def _png_data(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode()


def _num(x: Any, digits: int = 2) -> str:
    if x is None:
        return "-"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{float(x):.{digits}f}"


def key_figures(qc: dict[str, Any], metrics: dict[str, Any]) -> list[tuple[str, str]]:
    """(label, value) rows of the page's figure table."""
    f = qc.get("figures", {})
    meshes = metrics.get("meshes", {})
    rows = [
        ("registered frames", _num(f.get("registered_fraction"), 3)),
        ("SfM reprojection error (px)", _num(f.get("reprojection_error_px"))),
        ("azimuth covered by the views (deg)", _num(f.get("azimuth_coverage_deg"), 0)),
        ("stage 1 landmark RMS (% IOD)", _num(100 * f["stage1_rms_iod"], 1))
        if f.get("stage1_rms_iod") is not None
        else ("stage 1 landmark RMS (% IOD)", "-"),
        ("stage 2 landmark RMS (% IOD)", _num(100 * f["stage2_rms_iod"], 1))
        if f.get("stage2_rms_iod") is not None
        else ("stage 2 landmark RMS (% IOD)", "-"),
        ("G coverage of the head", _num(f.get("g_coverage"), 3)),
        ("S_final scale against G", _num(f.get("g_scale"), 3)),
        ("scalp features", _num(f.get("scalp_features"))),
    ]
    for name in ("S_mean", "S_front", "S_final"):
        if name in meshes:
            rows.append(
                (f"{name}: scalp Chamfer to G (mm)", _num(meshes[name].get("chamfer_G_mm")))
            )
    final = meshes.get("S_final", {})
    if final.get("mask_iou") is not None:
        rows.append(("S_final silhouette IoU against the masks", _num(final["mask_iou"], 3)))
    truth = final.get("truth") or {}
    if truth.get("scalp_surface_mm") is not None:
        rows.append(("S_final scalp to the true surface (mm)", _num(truth["scalp_surface_mm"])))
    return rows


def _pct(x: Any) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def _zone_order(name: str) -> int:
    from headfit.models.zones import ZONES

    return ZONES.index(name) if name in ZONES else len(ZONES)


def scalp_section(texture_dir: Path | None) -> dict[str, Any] | None:
    """The scalp map, the hair map and the hair coverage per zone of the texture
    stage's outputs, for the page (None without them)."""
    if texture_dir is None or not (texture_dir / "scalp_map.png").is_file():
        return None
    summary = atomic.read_json(texture_dir / "summary.json")
    zones = (summary.get("scalp_zones") or {}).get("zones") or {}
    hair = texture_dir / "scalp_hair.png"
    skin = (summary.get("scalp_zones") or {}).get("skin") or {}
    return {
        # as shown, 380 px: a few tens of kB each, the page stays within its bound
        "map": _img_data(texture_dir / "scalp_map.png", SCALP_SIDE, 90),
        "hair": _img_data(hair, SCALP_SIDE, 90) if hair.is_file() else None,
        "zones": [
            (
                name.replace("_", " "),
                {
                    "hair": "-" if z["hair_pct"] is None else f"{z['hair_pct']:.0f}%",
                    "seen": _pct(z["seen_share"]),
                    "undecided": _pct(z["undecided_share"]),
                },
            )
            for name, z in sorted(zones.items(), key=lambda kv: _zone_order(kv[0]))
        ],
        "note": skin.get("reason", ""),
    }


def render_html(
    video: str,
    qc: dict[str, Any],
    metrics: dict[str, Any],
    glbs: dict[str, bytes],
    plots: list[Path],
    overlays: list[Path],
    script: str,
    scalp: dict[str, Any] | None = None,
) -> str:
    """The page from its Jinja2 template (`headfit/data/page.html.j2`, autoescaped)."""
    import jinja2

    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(PAGE_TEMPLATE.parent),
        autoescape=True,
        keep_trailing_newline=True,
    )
    verdict = qc["verdict"]
    return env.get_template(PAGE_TEMPLATE.name).render(
        video=video,
        verdict=verdict,
        verdict_colour=VERDICT_COLOURS.get(verdict, "#555"),
        reasons=[r["reason"] for r in qc.get("reasons", [])],
        meshes_shown=[(n, n in SHOWN) for n in glbs],
        figures=key_figures(qc, metrics),
        meshes_json=json.dumps(
            [{"name": n, "glb": base64.b64encode(b).decode()} for n, b in glbs.items()]
        ),
        plots=[(_png_data(p), p.stem) for p in plots],
        overlays=[(_img_data(p, 320), p.stem, p.name) for p in overlays],
        script=script,
        scalp=scalp,
    )


def run(
    video_dir: Path | str,
    out_html: Path | str,
    out_glb: Path | str,
    out_outer_glb: Path | str | None = None,
    video: str = "",
    g_max_faces: int = 8000,
    max_overlays: int = 8,
) -> dict[str, Any]:
    """Write the video's page, S_final.glb and S_outer.glb (`out_outer_glb`, by
    default beside S_final.glb) from its results folder. The page is kept under
    `MAX_PAGE_BYTES` (G simplified further and fewer overlays if needed)."""
    d = Path(video_dir)
    out_outer_glb = Path(out_outer_glb or Path(out_glb).with_name("S_outer.glb"))
    need_files = ("qc.json", "eval/metrics.json", "fit/stage2.json", "mesh/G.ply")
    for need in (*need_files, "fit/S_final.ply", "fit/S_outer.ply"):
        if not (d / need).exists():
            raise InputError(d / need, "not found (the page needs it)")
    script = viewer_script()
    qc = atomic.read_json(d / "qc.json")
    metrics = atomic.read_json(d / "eval" / "metrics.json")
    stage2 = atomic.read_json(d / "fit" / "stage2.json")
    tex = d / "texture" if (d / "texture").is_dir() else None
    outer = outer_mesh(d / "fit", tex)
    skin = skin_mesh(d / "fit", "S_final")
    outer_glb, skin_glb = glb_bytes(outer), glb_bytes(skin)
    scalp = scalp_section(tex)
    plots = sorted((d / "plots").glob("*.png")) if (d / "plots").is_dir() else []
    all_overlays = sorted((d / "overlays").glob("*.jpg")) if (d / "overlays").is_dir() else []
    for _ in range(4):
        g = g_in_model_space(d / "mesh" / "G.ply", stage2, outer, g_max_faces)
        glbs = {"S_outer": outer_glb, "S_final": skin_glb, "G": glb_bytes(g)}
        overlays = all_overlays
        if len(overlays) > max_overlays:
            idx = np.linspace(0, len(overlays) - 1, max_overlays).round().astype(int)
            overlays = [overlays[i] for i in idx]
        page = render_html(video or str(d), qc, metrics, glbs, plots, overlays, script, scalp)
        if len(page) <= MAX_PAGE_BYTES:
            break
        g_max_faces, max_overlays = g_max_faces // 2, max_overlays // 2
    else:
        log.warning(
            "%s: the page is %.1f MB; the report may not show it (open it on its own)",
            video or d,
            len(page) / 1e6,
        )
    full = outer_mesh(d / "fit", tex, texture_max_side=4096)
    with atomic.atomic_file(out_outer_glb, ".glb") as tmp:
        tmp.write_bytes(glb_bytes(full))  # the texture at its own size
    with atomic.atomic_file(out_glb, ".glb") as tmp:
        tmp.write_bytes(skin_glb)
    with atomic.atomic_file(out_html, ".html") as tmp:
        tmp.write_text(page)
    log.info(
        "%s: page %s (%.1f MB), verdict %s", video or d, out_html, len(page) / 1e6, qc["verdict"]
    )
    return {
        "html": str(out_html),
        "glb": str(out_glb),
        "outer_glb": str(out_outer_glb),
        "bytes": len(page),
    }
