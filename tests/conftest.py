from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
BIN = Path(sys.executable).parent
sys.path.insert(0, str(Path(__file__).parent))


def run_cli(
    *args: str, cwd: Path | None = None, check: bool = False
) -> subprocess.CompletedProcess:
    """Run the installed `headfit` command as a user would."""
    return subprocess.run(
        [str(BIN / "headfit"), *args], cwd=cwd, capture_output=True, text=True, check=check
    )


def run_benchmark(script: str, tmp_path: Path, stage: str, *args: str) -> dict:
    """Run `benchmarks/SCRIPT` into `tmp_path` (its records and its cache) as `make
    bench` does; the record it wrote for `stage`."""
    r = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args]
        + ["--out", str(tmp_path / "bench"), "--cache", str(tmp_path / "cache")],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return json.loads((tmp_path / "bench" / f"{stage}.json").read_text())


def run_snakemake(workdir: Path, *args: str) -> subprocess.CompletedProcess:
    """Run the project's workflow with `workdir` as its working directory."""
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    return subprocess.run(
        [
            str(BIN / "snakemake"),
            "-s",
            str(ROOT / "Snakefile"),
            "-d",
            str(workdir),
            "--cores",
            "1",
            *args,
        ],
        capture_output=True,
        text=True,
        env=env,
    )


def demo_config() -> dict:
    """The demo's settings (config/demo/) over config/config.yaml's, as `make run`
    has them, with the sample sheet at config/samples.tsv of the working folder."""
    import yaml

    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    for key, value in yaml.safe_load(
        (ROOT / "config" / "demo" / "config.yaml").read_text()
    ).items():
        if isinstance(value, dict):
            cfg.setdefault(key, {}).update(value)
        else:
            cfg[key] = value
    cfg["samples"] = "config/samples.tsv"
    return cfg


@pytest.fixture
def workdir(tmp_path: Path) -> Path:
    """A project-like working folder with its own config/ (the demo's settings) for
    workflow tests."""
    import yaml

    (tmp_path / "config").mkdir()
    (tmp_path / "config" / "config.yaml").write_text(yaml.safe_dump(demo_config()))
    return tmp_path


def write_synth_chain(workdir: Path) -> Path:
    """A project-like folder for one small synthetic video through every rule: a
    partial orbit over the face (so the landmarks stage finds it) and small
    reconstruction settings (the chain through every rule, not its accuracy)."""
    import yaml

    (workdir / "config").mkdir(parents=True, exist_ok=True)
    rows = [
        "subject\tvideo\tpath\tground_truth\tlidar\tsynth",
        "syn1\ts1\tresults/synth/syn1/s1/video.mp4\tresults/synth/syn1/s1/truth"
        "\tresults/synth/syn1/s1/truth/lidar.db3\tseed=4;session=1",
    ]
    (workdir / "config" / "samples.tsv").write_text("\n".join(rows) + "\n")
    cfg = demo_config()
    cfg["frames"]["n_frames"] = 30
    cfg["synth"].update(n_frames=32, width=800, height=450, azimuth_span=60)
    cfg["sfm"].update(max_image_size=800)
    cfg["dense"].update(work_max_side=320, n_refs=10)
    # QC fails this partial orbit (its scalp is never seen); the tables still take it
    cfg["qc"] = {"include": "all"}
    (workdir / "config" / "config.yaml").write_text(yaml.safe_dump(cfg))
    return workdir


@pytest.fixture(scope="session")
def synth_chain(tmp_path_factory) -> Path:
    """The small synthetic cohort after one uninterrupted workflow run (about 90 s);
    the reference for the rerun and resume tests."""
    workdir = write_synth_chain(tmp_path_factory.mktemp("chain"))
    proc = run_snakemake(workdir)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return workdir


@pytest.fixture(scope="session")
def frontal_synth(tmp_path_factory):
    """(config, folder) of 12 frames of a partial orbit over the face at 1080p (yaw
    about -35..35 degrees), rendered once for the synthesiser's and the landmarks'
    tests."""
    from headfit.synth import synth

    cfg = synth.SynthConfig(seed=4, n_frames=12, azimuth_span_deg=70.0, workers=2)
    out = tmp_path_factory.mktemp("frontal") / "synth"
    synth.run(cfg, out)
    return cfg, out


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
    """Headless Chromium (software WebGL), offline pages; for tests marked browser."""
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
