"""The report's video page in a real browser: Debian's headless Chromium (software
WebGL), driven by Playwright, offline. The verdict shows, the 3D view draws a head,
and the console has no errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

pytestmark = pytest.mark.browser
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


class Page:
    """A page opened offline, with its console messages and uncaught errors."""

    def __init__(self, browser, path: Path):
        self.ctx = browser.new_context(viewport={"width": 1280, "height": 1100}, offline=True)
        self.page = self.ctx.new_page()
        self.messages: list[tuple[str, str]] = []
        self.page.on("console", lambda m: self.messages.append((m.type, m.text)))
        self.page.on("pageerror", lambda e: self.messages.append(("pageerror", str(e))))
        self.page.goto(path.as_uri())

    @property
    def errors(self) -> list[str]:
        return [text for kind, text in self.messages if kind in ("error", "pageerror")]


@pytest.fixture(scope="module")
def browser():
    if CHROMIUM is None:
        pytest.fail("chromium is not installed: `make test-browser` installs it")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=CHROMIUM,
            args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"],
        )
        yield b
        b.close()


@pytest.fixture(scope="module")
def video_page(synth_chain: Path) -> Path:
    p = synth_chain / "results/syn1/s1/page/index.html"
    assert p.is_file()
    return p


def test_the_page_shows_its_verdict_and_draws_the_head(browser, video_page: Path, tmp_path):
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
    img = cv2.imread(str(shot)).astype(int)  # BGR
    b, g, r = img[..., 0], img[..., 1], img[..., 2]
    # head-coloured pixels: red above green above blue, far from the grey background
    skin = (r > g + 12) & (g > b) & (r > 90)
    assert skin.mean() > 0.08, skin.mean()
    # S_final hidden: the head's pixels go (G alone is drawn in translucent blue)
    page.locator("input[data-toggle=S_final]").uncheck()
    page.locator(".headfit-view").screenshot(path=str(shot))
    img = cv2.imread(str(shot)).astype(int)
    b, g, r = img[..., 0], img[..., 1], img[..., 2]
    assert ((r > g + 12) & (g > b) & (r > 90)).mean() < skin.mean() / 4
    assert pg.errors == []


def test_console_errors_are_seen(browser, tmp_path: Path):
    """The console check itself: a page that throws is caught."""
    bad = tmp_path / "bad.html"
    bad.write_text("<!doctype html><body><script>throw new Error('boom')</script></body>")
    pg = Page(browser, bad)
    pg.page.wait_for_timeout(200)
    assert any("boom" in e for e in pg.errors)


def test_the_glb_beside_the_page_is_s_final(video_page: Path):
    import trimesh

    from headfit.meshio import read_mesh

    glb = trimesh.load(video_page.parent / "S_final.glb", force="mesh")
    v, _ = read_mesh(video_page.parents[1] / "fit/S_final.ply")
    lo, hi = glb.bounds
    assert np.allclose(lo, v.min(axis=0), atol=0.5) and np.allclose(hi, v.max(axis=0), atol=0.5)
    assert glb.visual.kind == "texture"
