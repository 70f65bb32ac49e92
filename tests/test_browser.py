"""The report's video page in a real browser: Debian's headless Chromium (software
WebGL), driven by Playwright, offline. The verdict shows, the 3D view draws a head,
and the console has no errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import Page

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def video_page(synth_chain: Path) -> Path:
    p = synth_chain / "results/syn1/s1/page/index.html"
    assert p.is_file()
    return p


@pytest.fixture(scope="module")
def report(synth_chain: Path) -> Path:
    from conftest import run_snakemake

    proc = run_snakemake(synth_chain, "--report", "results/browser_report.html")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return synth_chain / "results/browser_report.html"


# S_outer's pixels in the view: how many lie in front of G's translucent surface
# moves with the fit (0.079 of the view on this capture),
# so the bound only says that the textured head is drawn; hiding S_outer must take
# most of them away (test below).
MIN_SKIN = 0.05


def skin_share(png: Path) -> float:
    """Share of head-coloured pixels: red above green above blue, far from the grey
    background and from G's translucent blue."""
    img = cv2.imread(str(png)).astype(int)  # BGR
    b, g, r = img[..., 0], img[..., 1], img[..., 2]
    return float(((r > g + 12) & (g > b) & (r > 90)).mean())


def open_video_page(page, video: str) -> None:
    """Results > Videos > (the video's subcategory, listed when there are several) >
    the eye button of its page."""
    page.get_by_text("Videos", exact=True).first.click()
    eye = page.locator("tr", has_text=video).locator("a[iconname=eye]")
    if not eye.count():
        page.get_by_text(video, exact=True).first.click()
    eye.first.click()


def test_each_video_page_of_the_report_shows_its_verdict_and_head(browser, report, tmp_path):
    """The Snakemake report, opened from its file offline: the Videos category lists
    the video; its page (an iframe) shows the verdict and draws the head."""
    pg = Page(browser, report)
    page = pg.page
    open_video_page(page, "syn1/s1")
    frame = page.frame_locator("iframe")
    assert frame.locator("#verdict").get_attribute("data-verdict") == "failed"
    assert "only part of the orbit" in frame.locator("#reasons").inner_text()
    frame.locator(".headfit-view[data-ready]").wait_for(timeout=60_000)
    assert frame.locator(".headfit-view").get_attribute("data-ready") == "1"
    shot = tmp_path / "report_view.png"
    frame.locator(".headfit-view").screenshot(path=str(shot))
    assert skin_share(shot) > MIN_SKIN
    assert pg.errors == []


def test_the_page_opens_on_its_own_and_draws_the_head(browser, video_page: Path, tmp_path):
    pg = Page(browser, video_page)
    page = pg.page
    verdict = page.locator("#verdict")
    assert verdict.get_attribute("data-verdict") == "failed"
    assert verdict.inner_text() == "QC verdict: failed"
    assert "only part of the orbit" in page.locator("#reasons").inner_text()
    page.wait_for_selector(".headfit-view[data-ready]", timeout=60_000)
    assert page.get_attribute(".headfit-view", "data-ready") == "1"
    shot = tmp_path / "view.png"
    page.locator(".headfit-view").screenshot(path=str(shot))
    skin = skin_share(shot)
    assert skin > MIN_SKIN, skin
    # S_outer hidden: the head's pixels go (S_final is hidden until ticked, G is drawn
    # in translucent blue); S_final ticked: the skin head under it shows
    page.locator("input[data-toggle=S_outer]").uncheck()
    page.locator(".headfit-view").screenshot(path=str(shot))
    assert skin_share(shot) < skin / 4
    page.locator("input[data-toggle=S_final]").check()
    page.locator(".headfit-view").screenshot(path=str(shot))
    assert skin_share(shot) > MIN_SKIN
    # the scalp: both maps drawn, a row per zone with its hair coverage
    for alt in ("scalp map", "hair map"):
        img = page.locator(f"#scalp img[alt='{alt}']")
        assert img.evaluate("i => i.complete && i.naturalWidth") == 380
    rows = page.locator("#zones tr[data-zone]")
    assert rows.count() == 6
    assert rows.first.inner_text().startswith("frontal")
    assert pg.errors == []
    assert video_page.stat().st_size < 1_500_000  # the report's iframe takes it


def test_console_errors_are_seen(browser, tmp_path: Path):
    """The console check itself: a page that throws is caught."""
    bad = tmp_path / "bad.html"
    bad.write_text("<!doctype html><body><script>throw new Error('boom')</script></body>")
    pg = Page(browser, bad)
    pg.page.wait_for_timeout(200)
    assert any("boom" in e for e in pg.errors)


def test_the_glbs_beside_the_page_are_s_outer_textured_and_s_final(video_page: Path):
    import trimesh

    from headfit.core.meshio import read_mesh

    for name, kind in (("S_outer", "texture"), ("S_final", "vertex")):
        glb = trimesh.load(video_page.parent / f"{name}.glb", force="mesh")
        v, _ = read_mesh(video_page.parents[1] / f"fit/{name}.ply")
        lo, hi = glb.bounds
        assert np.allclose(lo, v.min(axis=0), atol=0.5), name
        assert np.allclose(hi, v.max(axis=0), atol=0.5), name
        assert glb.visual.kind == kind, name
