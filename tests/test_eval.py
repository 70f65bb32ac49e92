"""Metric functions on cases computable by hand, and the cohort tables."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from headfit.core.errors import HeadfitError
from headfit.evaluate import distances as metrics
from headfit.evaluate import evaluation, tables
from headfit.models.annotations import ratios
from headfit.models.model import load_model


def _sphere(radius: float, subdivisions: int = 4) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_chamfer_between_concentric_spheres_is_the_gap():
    v_in, _ = _sphere(90.0)
    v_out, f_out = _sphere(100.0)
    # point to surface: exactly the gap, up to the facets' sag (under 0.2 mm here)
    d = metrics.point_to_surface(v_in, v_out, f_out)
    assert d.mean() == pytest.approx(10.0, abs=0.2)
    # vertex to vertex (the paper's): the same meshes' vertices sit on the same rays
    assert metrics.chamfer_to_vertices(v_in, v_out) == pytest.approx(10.0, abs=1e-6)
    assert metrics.chamfer_to_vertices(v_out, v_out) == 0.0


def test_ratios_of_a_box_measured_by_hand():
    # a 160 wide, 220 high face-on box; a 200 long side view
    # the vertex off to one side and the eurions at different heights: an
    # anthropometer still reads 220 high and 160 wide
    portrait = {
        "view": "portrait",
        "points": {"vertex": [130, 10], "menton": [100, 230], "left": [20, 70], "right": [180, 80]},
    }
    lateral = {
        "view": "lateral",
        "points": {
            "vertex": [60, 10],
            "menton": [100, 230],
            "glabella": [200, 90],
            "opisthocranion": [0, 90],
        },
    }
    r = ratios([portrait, lateral])
    assert r["portrait_height_width"] == pytest.approx(220 / 160)
    assert r["lateral_height_length"] == pytest.approx(220 / 200)
    assert evaluation.percent_error(1.1, 1.0) == pytest.approx(10.0)


def test_image_points_of_the_model_seen_face_on_and_from_the_side():
    """The clinician's points on the mean head in an orthographic view: their
    distances are the head's breadth, height and length in mm."""
    from headfit.models.annotations import image_points
    from headfit.models.measures import head_measures

    model = load_model("open")
    hm = head_measures(model)
    front = image_points(model, model.mean, lambda p: np.stack([p[:, 0], -p[:, 1]], 1), "portrait")
    side = image_points(model, model.mean, lambda p: np.stack([p[:, 2], -p[:, 1]], 1), "lateral")
    r = ratios([{"view": "portrait", "points": front}, {"view": "lateral", "points": side}])
    width = front["right"][0] - front["left"][0]
    assert width == pytest.approx(hm["breadth_mm"], rel=0.03)
    # lateral: the vertex-menton height along the vertical (not its forward part)
    vm = np.array(hm["vertex"]) - np.array(hm["menton"])
    assert r["lateral_height_length"] == pytest.approx(abs(vm[1]) / hm["length_mm"], rel=0.03)


def test_lateral_ratio_of_a_flat_top_does_not_jump_with_pitch():
    """A flat-topped head seen from the side: under a tenth of a degree of pitch its
    top-most point runs from the front of the plateau to its back, but the height
    an anthropometer reads (and so the ratio) barely moves."""
    from headfit.models.annotations import image_points

    model = load_model("open")
    v = model.mean.copy()
    cranium = ~model.regions["ears"] & ~model.regions["neck"]
    top = v[cranium, 1].max() - 6.0
    v[:, 1] = np.minimum(v[:, 1], top)  # a plateau 6 mm below the vertex
    out = []
    for deg in (-0.05, 0.05):
        a = np.radians(deg)
        c, s = np.cos(a), np.sin(a)

        def side(p, c=c, s=s):  # pitch about x, then seen from +x (u = z, v = -y)
            y, z = c * p[:, 1] - s * p[:, 2], s * p[:, 1] + c * p[:, 2]
            return np.stack([z, -y], 1)

        pts = image_points(model, v, side, "lateral")
        out.append((pts["vertex"][0], ratios([{"view": "lateral", "points": pts}])))
    (u0, r0), (u1, r1) = out
    assert abs(u1 - u0) > 40  # the vertex moved across the plateau (mm)
    a, b = r0["lateral_height_length"], r1["lateral_height_length"]
    assert abs(a - b) / a < 0.002


def test_reproducibility_of_a_known_displacement():
    model = load_model("open")
    a = model.mean
    # the same head moved rigidly and scaled: a similarity removes it all
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    b = 1.3 * a @ R.T + [5.0, 0.0, 2.0]
    r = tables.reproducibility(model, {"v1": a, "v2": b})
    assert r["head"] == pytest.approx(0.0, abs=1e-9)
    # a 1.6 mm shift of the scalp only: 1% of a 160 mm head on the scalp
    c = a.copy()
    scalp = model.regions["scalp_top"]
    c[scalp] += np.array([0.0, 1.6, 0.0]) * (160.0 / 160.0)
    r = tables.reproducibility(model, {"v1": a, "v2": c})
    width = __import__("headfit.models.measures", fromlist=["x"]).head_measures(model, a)[
        "breadth_mm"
    ]
    # the similarity spreads a little of the shift over the head; the scalp keeps most
    assert r["scalp"] == pytest.approx(100 * 1.6 / width, rel=0.25)
    assert r["face"] < r["scalp"] / 3


def _metrics(chamfer: tuple[float, float, float]) -> dict:
    return {
        "schema_version": 1,
        "model_spec": "open",
        "meshes": {
            m: {
                "chamfer_G_mm": c,
                "chamfer_G_surface_mm": c - 0.1,
                "landmarks_withheld_rms_px": {"all": 5.0, "no_jawline": 4.0, "jawline": 7.0},
            }
            for m, c in zip(("S_mean", "S_front", "S_final"), chamfer, strict=True)
        },
    }


def _three_video_sheet(tmp_path: Path) -> tuple[Path, Path]:
    """A sheet of three videos s0/v1, s1/v1, s2/v1, and the results folder."""
    sheet = tmp_path / "samples.tsv"
    (tmp_path / "a.mp4").write_bytes(b"")
    rows = ["subject\tvideo\tpath"] + [f"s{i}\tv1\t{tmp_path / 'a.mp4'}" for i in range(3)]
    sheet.write_text("\n".join(rows) + "\n")
    return sheet, tmp_path / "results"


def test_tables_trace_to_metrics_and_list_failed_videos(tmp_path: Path):
    sheet, res = _three_video_sheet(tmp_path)
    for i, ch in enumerate([(4.0, 3.0, 2.0), (6.0, 5.0, 3.0)]):
        d = res / f"s{i}" / "v1" / "eval"
        d.mkdir(parents=True)
        (d / "metrics.json").write_text(json.dumps(_metrics(ch)))
        (d.parent / "qc.json").write_text(json.dumps({"verdict": "ok", "reasons": []}))
    logs = res / "s2" / "v1" / "logs"
    logs.mkdir(parents=True)
    (logs / "sfm.log").write_text("INFO x\nheadfit sfm: error: SfM registered 12 of 250 frames\n")
    rec = tables.run(sheet, res, res / "tables")
    t3 = rec["tables"]["table3_chamfer_G"]["vertex to vertex (paper)"]
    assert t3["S_final"]["mean"] == pytest.approx(2.5) and t3["S_final"]["n"] == 2
    assert t3["S_mean"]["std"] == pytest.approx(np.std([4.0, 6.0], ddof=1))
    csv = (res / "tables" / "table3_chamfer_G.csv").read_text().splitlines()
    assert csv[1] == "vertex to vertex (paper),5.00 ± 1.41,4.00 ± 1.41,2.50 ± 0.71"
    tex = (res / "tables" / "table3_chamfer_G.tex").read_text()
    assert r"\toprule" in tex and r"2.50 $\pm$ 0.71" in tex
    fails = (res / "tables" / "failures.csv").read_text()
    assert "s2/v1" in fails and "registered 12 of 250 frames" in fails
    assert "Failed videos (1 of 3)" in (res / "tables" / "tables.md").read_text()
    assert not (res / "tables" / "table4_chamfer_lidar.csv").exists()  # no LiDAR metrics
    verdicts = (res / "tables" / "verdicts.csv").read_text().splitlines()
    assert verdicts[1:] == ["s0/v1,ok,-", "s1/v1,ok,-", f"s2/v1,failed,{fails.splitlines()[1][6:]}"]


def test_tables_give_hair_coverage_by_zone_and_its_change_between_visits(tmp_path: Path):
    from headfit.models.zones import ZONES

    sheet = tmp_path / "samples.tsv"
    (tmp_path / "a.mp4").write_bytes(b"")
    videos = [("p1", "visit2"), ("p1", "visit1"), ("p2", "v1")]  # the sheet's order rules
    sheet.write_text(
        "subject\tvideo\tpath\n" + "".join(f"{s}\t{v}\t{tmp_path / 'a.mp4'}\n" for s, v in videos)
    )
    res = tmp_path / "results"
    crown = {"visit2": 80.0, "visit1": 60.0, "v1": 10.0}
    for s, v in videos:
        d = res / s / v
        (d / "eval").mkdir(parents=True)
        (d / "texture").mkdir()
        (d / "eval" / "metrics.json").write_text(json.dumps(_metrics((4.0, 3.0, 2.0))))
        (d / "qc.json").write_text(json.dumps({"verdict": "ok", "reasons": []}))
        zones = {
            z: {"hair_pct": 50.0, "decided_mm2": 8000.0, "seen_share": 0.9, "undecided_share": 0}
            for z in ZONES
        }
        zones["vertex"]["hair_pct"] = crown[v]
        zones["frontal"] = {"hair_pct": None, "decided_mm2": 0.0, "seen_share": 0.0}
        summary = {"scalp_zones": {"zones": zones}}
        (d / "texture" / "summary.json").write_text(json.dumps(summary))
    rec = tables.run(sheet, res, res / "tables")
    hair = (res / "tables" / "scalp_hair.csv").read_text().splitlines()
    assert hair[0] == "video,verdict," + ",".join(ZONES)
    assert hair[1] == "p1/visit2,ok,-,50 (90),80 (90),50 (90),50 (90),50 (90)"
    change = (res / "tables" / "scalp_hair_change.csv").read_text().splitlines()
    assert len(change) == 2  # p2 has one visit
    row = change[1].split(",")
    assert row[:3] == ["p1/visit1", "p1/visit2", "-"]
    # 80 -> 60% over 80 patches each: a change of -20 beyond its bound (2 x 7.07)
    assert row[4] == "-20.0* (±14.1)"
    assert row[3] == "+0.0 (±15.8)"  # 50% both times
    ch = rec["scalp_hair"]["changes"]["p1/visit1"]
    assert ch["reference"] == "p1/visit2" and ch["zones"]["vertex"]["beyond_bound"]
    assert ch["over"] == "each visit's own"
    # where the visit comparison ran, its figures (over the area both decided) rule
    same = {"change_points": 0.0, "bound_points": 2.0, "beyond_bound": False}
    compared = {z: dict(same) for z in ZONES}
    compared["vertex"] = {"change_points": -12.5, "bound_points": 3.0, "beyond_bound": True}
    (res / "p1" / "compare").mkdir()
    (res / "p1" / "compare" / "summary.json").write_text(
        json.dumps({"visits": [{"visit": "visit1", "hair_by_zone": compared}]})
    )
    rec = tables.run(sheet, res, res / "tables")
    row = (res / "tables" / "scalp_hair_change.csv").read_text().splitlines()[1].split(",")
    assert row[4] == "-12.5* (±3.0)" and row[3] == "+0.0 (±2.0)"
    assert rec["scalp_hair"]["changes"]["p1/visit1"]["over"] == "both visits' decided area"


def test_tables_average_over_the_videos_that_qc_includes(tmp_path: Path):
    sheet, res = _three_video_sheet(tmp_path)
    qc = [
        {"verdict": "ok", "reasons": []},
        {"verdict": "check", "reasons": [{"reason": "S_final's scalp far from G: chamfer_G_mm 9"}]},
        None,  # an older results folder: no qc.json
    ]
    for i, (ch, q) in enumerate(
        zip([(4.0, 3.0, 2.0), (6.0, 5.0, 9.0), (5, 5, 5)], qc, strict=True)
    ):
        d = res / f"s{i}" / "v1"
        (d / "eval").mkdir(parents=True)
        (d / "eval" / "metrics.json").write_text(json.dumps(_metrics(ch)))
        if q is not None:
            (d / "qc.json").write_text(json.dumps(q))
    rec = tables.run(sheet, res, res / "tables")
    t3 = rec["tables"]["table3_chamfer_G"]["vertex to vertex (paper)"]["S_final"]
    assert (t3["mean"], t3["n"]) == (2.0, 1)  # only the ok video
    excluded = (res / "tables" / "excluded.csv").read_text()
    assert "s1/v1,check,S_final's scalp far from G" in excluded
    assert "s2/v1,check,qc.json missing" in excluded
    per_video = (res / "tables" / "table3_chamfer_G_per_video.csv").read_text().splitlines()
    assert per_video[1:] == [
        "s0/v1,ok,4.00,3.00,2.00",
        "s1/v1,check,6.00,5.00,9.00",
        "s2/v1,check,5.00,5.00,5.00",
    ]
    md = (res / "tables" / "tables.md").read_text()
    assert "QC verdicts (1 ok, 2 check, 0 failed of 3)" in md
    rec = tables.run(sheet, res, res / "tables", include="check")
    t3 = rec["tables"]["table3_chamfer_G"]["vertex to vertex (paper)"]["S_final"]
    assert (t3["mean"], t3["n"]) == (pytest.approx(16 / 3), 3)
    with pytest.raises(HeadfitError, match="qc.include='some'"):
        tables.run(sheet, res, res / "tables", include="some")


@pytest.fixture(scope="module")
def lidar_scan(synth_chain):
    """The synthetic chain's LiDAR circle around its head (30 depth frames at 640x480,
    recorded by the synthesiser beside the video) and G_lidar."""
    from headfit.evaluate import lidar

    out = synth_chain / "results" / "synth" / "syn1" / "s1"
    return out, lidar.lidar_surface(out / "truth" / "lidar.db3")


def test_lidar_surface_matches_the_true_head(lidar_scan):
    from headfit.core.meshio import read_mesh

    out, surf = lidar_scan
    truth = json.loads((out / "truth" / "truth.json").read_text())
    tv, tf = read_mesh(out / "truth" / "mesh.ply")
    cw0 = np.array(truth["lidar"]["frames"][0]["cam_from_world"])  # world mm -> camera 0
    g_world = (surf.vertices * 1000.0 - cw0[:3, 3]) @ cw0[:3, :3]
    d = metrics.point_to_surface(g_world, tv, tf)
    head = d < 20.0  # G_lidar holds the neck and shoulders too
    assert np.median(d) < 1.5 and d[head].mean() < 2.0
    assert head.mean() > 0.5
    # the chained ICP poses against the true relative poses
    cwn = np.array(truth["lidar"]["frames"][-1]["cam_from_world"])
    rel = cwn @ np.linalg.inv(cw0)
    assert np.linalg.norm(rel[:3, 3] - surf.cam_from_world[-1][:3, 3] * 1000.0) < 15.0


def test_lidar_chamfer_ranks_the_true_head_above_the_mean(lidar_scan):
    from headfit.core.meshio import read_mesh
    from headfit.evaluate import lidar

    out, surf = lidar_scan
    model = load_model("open")
    tv, _ = read_mesh(out / "truth" / "mesh.ply")
    lm = lidar.lidar_landmarks(surf)
    T_true = lidar.register(model, tv, surf, lm)
    true = lidar.lidar_metrics(model, tv, T_true, surf)
    assert T_true.s == pytest.approx(0.001, rel=0.02)  # mm to metres, found by the ICP
    assert true["chamfer_mm"] < 1.5 and true["surface_mm"] < 1.0
    mean = lidar.lidar_metrics(model, model.mean, lidar.register(model, model.mean, surf, lm), surf)
    assert mean["chamfer_mm"] > true["chamfer_mm"] + 0.5


def test_a_table_is_written_as_csv_markdown_and_booktabs_latex(tmp_path: Path):
    md = tables.write_table(
        tmp_path, "t", ["mesh", "error_mm"], [["S_final", "2.50 ± 0.71"], ["5%", "-"]], "Cap_x"
    )
    assert md.splitlines()[2:] == [
        "| mesh | error_mm |",
        "|---|---|",
        "| S_final | 2.50 ± 0.71 |",
        "| 5% | - |",
    ]
    assert (tmp_path / "t.csv").read_text() == "mesh,error_mm\nS_final,2.50 ± 0.71\n5%,-\n"
    assert (tmp_path / "t.tex").read_text().splitlines() == [
        r"\begin{table}[t]",
        r"\centering",
        r"\caption{Cap\_x}",
        r"\begin{tabular}{lc}",
        r"\toprule",
        r"mesh & error\_mm \\",
        r"\midrule",
        r"S\_final & 2.50 $\pm$ 0.71 \\",
        r"5\% & - \\",
        r"\bottomrule",
        r"\end{tabular}",
        r"\end{table}",
    ]


def test_the_page_escapes_what_it_shows():
    from headfit.evaluate import page

    qc = {"verdict": "check", "reasons": [{"reason": 'a <b> & "c"'}], "figures": {}}
    html = page.render_html("v<1>", qc, {}, {"S_final": b"glb"}, [], [], "var x = 1 < 2;")
    assert "<li>a &lt;b&gt; &amp; &#34;c&#34;</li>" in html
    assert "<h1>v&lt;1&gt;</h1>" in html and "<title>headfit: v&lt;1&gt; (check)</title>" in html
    assert (
        '<script type="application/json" id="meshes">[{"name": "S_final", "glb": "Z2xi"}]' in html
    )
    assert "<script>var x = 1 < 2;</script>" in html  # the viewer's code is not escaped
    assert 'data-toggle="S_final"' in html and "#b36b00" in html and html.endswith("</html>\n")
