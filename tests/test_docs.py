"""The Markdown files name only what exists: module paths and other files of the
project, config keys of the schema, make targets, and links between documents."""

from __future__ import annotations

import re
from pathlib import Path

import yaml
from conftest import ROOT

TOP = ("headfit", "benchmarks", "tests", "workflow", "config", "docs", "scripts", "profiles")
FILE_LIKE = re.compile(r"\.(json|jsonl|ply|obj|png|npz|tsv|csv|md|py|yaml|glb|txt|mp4)$")


def markdown_files() -> list[Path]:
    skip = {".venv", "node_modules", "results", ".git", ".pytest_cache"}
    return sorted(p for p in ROOT.rglob("*.md") if not skip & set(p.relative_to(ROOT).parts))


def config_keys() -> tuple[set[str], set[str]]:
    schema = yaml.safe_load((ROOT / "workflow/schemas/config.schema.yaml").read_text())
    sections = set(schema["properties"])
    keys = set(sections)
    for name, spec in schema["properties"].items():
        keys |= {f"{name}.{k}" for k in (spec.get("properties") or {})}
    return sections, keys


def make_targets() -> set[str]:
    return set(re.findall(r"^([a-zA-Z][\w-]*):", (ROOT / "Makefile").read_text(), re.M))


def stale_references(md: Path) -> list[str]:
    sections, keys = config_keys()
    targets = make_targets()
    text = md.read_text()
    bad = []
    for m in re.finditer(r"`([^`\n]+)`", text):
        token = m.group(1).strip()
        path = re.match(rf"^((?:{'|'.join(TOP)})/[\w./-]*[\w/])", token)
        if path:
            if not re.search(r"[*{}<>]|NNNN", token) and not (ROOT / path.group(1)).exists():
                bad.append(f"path {path.group(1)}")
            continue
        key = re.match(r"^([a-z_]+)\.([a-z_0-9]+)(?:: .*)?$", token)
        if key and key.group(1) in sections and not FILE_LIKE.search(token.split(":")[0]):
            if f"{key.group(1)}.{key.group(2)}" not in keys:
                bad.append(f"config key {token}")
            continue
        target = re.match(r"^make ([a-z][\w-]*)$", token)
        if target and target.group(1) not in targets:
            bad.append(f"make target {token}")
    for m in re.finditer(r"\]\(([^)#\s]+)", text):
        link = m.group(1)
        if not re.match(r"^[a-z]+:", link) and not (md.parent / link).exists():
            bad.append(f"link {link}")
    return bad


def test_every_markdown_file_names_only_what_exists():
    found = {md.relative_to(ROOT).as_posix(): stale_references(md) for md in markdown_files()}
    found = {k: v for k, v in found.items() if v}
    assert not found, found
    assert len(markdown_files()) >= 10


def test_the_check_finds_a_stale_reference(tmp_path: Path, monkeypatch):
    md = tmp_path / "x.md"
    md.write_text(
        "See `headfit/sfm.py`, `frames.max_side`, `frames.no_such_key`, `make bench`,"
        " `make nothing`, `frames.json` and [a](missing.md).\n"
    )
    assert stale_references(md) == [
        "path headfit/sfm.py",
        "config key frames.no_such_key",
        "make target make nothing",
        "link missing.md",
    ]
