"""The package as pip builds it: its wheel declares what the code imports (no more,
no less) and carries the data files the stages read."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
import zipfile
from email.parser import Parser
from pathlib import Path

from conftest import ROOT

# import name -> distribution, for the third-party modules the package imports
DISTRIBUTION = {
    "numpy": "numpy",
    "scipy": "scipy",
    "pandas": "pandas",
    "PIL": "pillow",
    "pillow_heif": "pillow-heif",
    "av": "av",
    "cv2": "opencv-python-headless",
    "open3d": "open3d",
    "trimesh": "trimesh",
    "pycolmap": "pycolmap",
    "pymeshlab": "pymeshlab",
    "dlib": "dlib-bin",
    "face_recognition_models": "face-recognition-models",
    "onnxruntime": "onnxruntime",
    "h5py": "h5py",
    "imageio_ffmpeg": "imageio-ffmpeg",
    "matplotlib": "matplotlib",
    "jinja2": "jinja2",
    "xatlas": "xatlas",
    "pyrealsense2": "pyrealsense2",
}
OPTIONAL = {"pyrealsense2": "realsense"}  # imported only by the readers that need them
RUNNER = {"snakemake"}  # not imported: the workflow runs the package's command
DATA = {"face-recognition-models"}  # not imported: its model files are read (dlib_face)


def imported_modules() -> set[str]:
    stdlib = set(sys.stdlib_module_names)
    names = set()
    for path in (ROOT / "headfit").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split(".")[0])
    return {n for n in names if n not in stdlib and n not in ("headfit", "__future__")}


def test_the_wheel_declares_what_the_package_imports(tmp_path: Path):
    # built from a copy: setuptools writes build/ and *.egg-info beside the sources
    src = tmp_path / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "headfit", src / "headfit", ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q"]
        + ["-w", str(tmp_path), str(src)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    (wheel,) = tmp_path.glob("headfit-*.whl")
    with zipfile.ZipFile(wheel) as z:
        files = set(z.namelist())
        meta_name = next(n for n in files if n.endswith(".dist-info/METADATA"))
        meta = Parser().parsestr(z.read(meta_name).decode())
    required, extras = set(), {}
    for req in meta.get_all("Requires-Dist") or []:
        name, _, marker = req.partition(";")
        name = name.strip().split("[")[0].split(" ")[0]
        if "extra ==" in marker:
            extras.setdefault(marker.split("==")[1].strip(" '\""), set()).add(name)
        else:
            required.add(name)
    imported = imported_modules()
    unknown = imported - set(DISTRIBUTION)
    assert not unknown, f"imports without a distribution in this test's table: {unknown}"
    needed = {DISTRIBUTION[m] for m in imported if m not in OPTIONAL}
    assert required == needed | RUNNER | DATA, required ^ (needed | RUNNER | DATA)
    for module, extra in OPTIONAL.items():
        assert DISTRIBUTION[module] in extras.get(extra, set()), (module, extras)
    assert {"pytest", "ruff"} <= extras.get("test", set())  # tools are not runtime needs
    # every module and the data the stages read at run time travel in the wheel
    for path in (ROOT / "headfit").rglob("*.py"):
        assert path.relative_to(ROOT).as_posix() in files, path
    for data in ("open_head.npz", "sensor_widths.csv", "OPEN_MODEL_LICENSE.txt", "page.html.j2"):
        assert f"headfit/data/{data}" in files, data
    if (ROOT / "headfit/data/viewer/viewer.js").is_file():  # built by `make viewer`
        assert "headfit/data/viewer/viewer.js" in files
    assert "headfit = headfit.cli:main" in z_entry_points(wheel)


def z_entry_points(wheel: Path) -> str:
    with zipfile.ZipFile(wheel) as z:
        name = next(n for n in z.namelist() if n.endswith(".dist-info/entry_points.txt"))
        return z.read(name).decode()
