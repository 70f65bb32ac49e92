"""All-or-nothing outputs: write under a temporary name, then rename into place.

A stage killed half-way must never leave an output that looks complete, so every
file or folder a stage produces goes through these helpers.
"""

from __future__ import annotations

import contextlib
import glob
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def remove_stale(final: Path) -> None:
    """Remove temporaries of `final` that a killed run left behind (a SIGKILL runs no
    cleanup). One job writes one output, so no live writer owns them."""
    if final.parent.is_dir():
        for stale in final.parent.glob(f".{glob.escape(final.name)}.*.tmp*"):
            remove(stale)


def _tmp_sibling(final: Path, suffix: str = "", shared: bool = False) -> Path:
    final.parent.mkdir(parents=True, exist_ok=True)
    if not shared:
        remove_stale(final)
    fd, name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=f".tmp{suffix}", dir=final.parent)
    os.close(fd)
    # mkstemp creates 0600; give the file the mode a plain open() would.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(name, 0o666 & ~umask)
    return Path(name)


def remove(path: Path) -> None:
    """Remove a file or folder if it exists."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


@contextlib.contextmanager
def atomic_file(final: Path | str, suffix: str = "", shared: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside `final`; rename it to `final` on success.

    `suffix` keeps the extension for writers that infer the format from it
    (OpenCV, Open3D, trimesh). `shared`: a cache that concurrent jobs may write at
    once, so other writers' temporaries are not stale and are left alone.
    """
    final = Path(final)
    tmp = _tmp_sibling(final, suffix, shared)
    try:
        yield tmp
        os.replace(tmp, final)
    except BaseException:
        remove(tmp)
        raise


@contextlib.contextmanager
def atomic_dir(final: Path | str) -> Iterator[Path]:
    """Yield an empty temporary folder beside `final`; it replaces `final` on success."""
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(final)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes 0700
    try:
        yield tmp
        remove(final)
        os.replace(tmp, final)
    except BaseException:
        remove(tmp)
        raise


def write_json(final: Path | str, record: dict[str, Any]) -> Path:
    """Write a JSON record atomically (sorted keys, so reruns are byte-identical)."""
    final = Path(final)
    with atomic_file(final, ".json") as tmp:
        tmp.write_text(json.dumps(record, indent=2, sort_keys=True, allow_nan=False) + "\n")
    return final


def read_json(path: Path | str) -> dict[str, Any]:
    """Read a JSON record written by a stage, with an error that names the file."""
    from headfit.core.errors import InputError

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(path, f"not a readable JSON file ({exc})") from exc
