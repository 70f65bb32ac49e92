"""Resume after a kill, and identical reruns.

One workflow run of the small synthetic cohort is killed (SIGKILL, the whole
process tree, as a power cut or the OOM killer would) part-way through every stage
in turn, each time resumed with `--unlock` and `--rerun-incomplete`. Finished work
inside a stage must be reused (COLMAP's database, depth maps, per-frame
detections), and the final outputs must equal an uninterrupted run's. (A second
uninterrupted run of the same video is compared in test_workflow.py.)
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import psutil
import pytest
from conftest import BIN, ROOT, run_snakemake, write_synth_chain

from headfit.core.reruns import compare

VIDEO = "results/syn1/s1"
# every rule with a job of its own, and where its log goes
LOGS = {
    "synth": "results/synth/syn1/s1.log",
    **{
        s: f"{VIDEO}/logs/{s}.log"
        for s in (
            "frames",
            "sfm",
            "dense",
            "mesh",
            "silhouettes",
            "landmarks",
            "stage1",
            "allpose",
            "stage2",
            "overlays",
            "texture",
            "evaluate",
            "plots",
        )
    },
    "tables": "results/logs/tables.log",
}
# an output each stage writes last: absent while the stage runs
DONE = {
    "synth": "results/synth/syn1/s1/truth/truth.json",
    "frames": f"{VIDEO}/frames.json",
    "sfm": f"{VIDEO}/sfm/summary.json",
    "dense": f"{VIDEO}/dense/summary.json",
    "mesh": f"{VIDEO}/mesh/summary.json",
    "silhouettes": f"{VIDEO}/silhouettes",
    "landmarks": f"{VIDEO}/landmarks.json",
    "stage1": f"{VIDEO}/fit/stage1.json",
    "allpose": f"{VIDEO}/fit/allpose.json",
    "stage2": f"{VIDEO}/fit/stage2.json",
    "overlays": f"{VIDEO}/overlays",
    "texture": f"{VIDEO}/texture",
    "evaluate": f"{VIDEO}/eval/metrics.json",
    "plots": f"{VIDEO}/plots",
    "tables": "results/tables",
}


def _depth_maps(w: Path) -> dict[str, int]:
    maps = (w / VIDEO / "dense/depth").glob("[!.]*.npz")  # not a write in progress
    return {p.name: p.stat().st_mtime_ns for p in maps}


def _cache_lines(w: Path) -> list[str]:
    p = w / VIDEO / "landmarks_cache.jsonl"
    return p.read_text().splitlines() if p.is_file() else []


def _ready_to_kill(stage: str, w: Path, seen_for: float) -> bool:
    """Part-way through `stage`: for stages with resume points, after some of them."""
    log = w / LOGS[stage]
    if stage == "sfm":  # features extracted, matching done, mapping running
        return log.is_file() and "matching:" in log.read_text()
    if stage == "dense":
        return len(_depth_maps(w)) >= 3
    if stage == "landmarks":
        return len(_cache_lines(w)) >= 6  # the header and 5 frames
    return seen_for >= 0.4  # the job is running (loading its inputs)


def _kill_tree(proc: subprocess.Popen) -> None:
    tree = [proc.pid]
    try:
        tree += [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        pass
    for pid in tree:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait()


@dataclass
class Kill:
    stage: str
    done_before: bool  # the stage's final output existed at the kill (must be False)
    depth_maps: dict[str, int] = field(default_factory=dict)
    cache_lines: list[str] = field(default_factory=list)


@dataclass
class Resumed:
    workdir: Path
    kills: dict[str, Kill]
    final_rc: int
    final_output: str


def _snakemake(w: Path, *args: str) -> subprocess.Popen:
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    cmd = [str(BIN / "snakemake"), "-s", str(ROOT / "Snakefile"), "-d", str(w), "--cores", "1"]
    return subprocess.Popen(
        [*cmd, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        start_new_session=True,
    )


@pytest.fixture(scope="module")
def resumed(tmp_path_factory) -> Resumed:
    w = write_synth_chain(tmp_path_factory.mktemp("killed"))
    kills: dict[str, Kill] = {}
    for _ in range(len(LOGS) + 2):
        if len(kills) == len(LOGS):
            break
        run_snakemake(w, "--unlock")  # a SIGKILLed Snakemake leaves its lock
        proc = _snakemake(w, "--rerun-incomplete")
        first_seen: dict[str, float] = {}
        killed = None
        while proc.poll() is None and killed is None:
            now = time.monotonic()
            for stage, log in LOGS.items():
                if stage in kills or not (w / log).is_file():
                    continue
                first_seen.setdefault(stage, now)
                if _ready_to_kill(stage, w, now - first_seen[stage]):
                    _kill_tree(proc)
                    killed = Kill(
                        stage,
                        (w / DONE[stage]).exists(),
                        _depth_maps(w),
                        _cache_lines(w),
                    )
                    break
            time.sleep(0.02)
        if killed is None:  # the run ended on its own: every remaining stage raced past
            out = proc.stdout.read() if proc.stdout else ""
            pytest.fail(f"no kill in this round (killed so far: {sorted(kills)}):\n{out}")
        kills[killed.stage] = killed
    run_snakemake(w, "--unlock")
    final = _snakemake(w, "--rerun-incomplete")
    out, _ = final.communicate()
    return Resumed(w, kills, final.returncode, out)


# A chain killed once in every stage (about 4.5 minutes): `make test-slow`, so that
# `make test` stays under 20 minutes on 2 cores.
@pytest.mark.slow
@pytest.mark.parametrize("stage", list(LOGS))
def test_a_kill_part_way_through_the_stage_resumes(resumed: Resumed, stage: str):
    assert resumed.final_rc == 0, resumed.final_output
    kill = resumed.kills[stage]
    assert not kill.done_before, f"{stage} had finished before the kill"
    w = resumed.workdir
    # the resumed job ran from its start: its log is the rerun's, complete
    assert (w / DONE[stage]).exists()
    log = (w / LOGS[stage]).read_text()
    if stage == "sfm":
        assert "features: all 30 frames already in" in log  # not extracted again
    if stage == "dense":
        n = len(kill.depth_maps)
        assert 3 <= n < 10
        assert f"10 reference frames ({10 - n} to compute)" in log
        after = _depth_maps(w)
        assert all(after[k] == t for k, t in kill.depth_maps.items())  # not rewritten
    if stage == "landmarks":
        kept = []  # the whole lines: a kill may cut the last one
        for line in kill.cache_lines[1:]:
            try:
                kept.append(json.loads(line))
            except ValueError:
                break
        assert f"landmarks: {len(kept)} frames' detections from an earlier run" in log
        assert _cache_lines(w)[: len(kept) + 1] == kill.cache_lines[: len(kept) + 1]
        assert len(_cache_lines(w)) == 31  # every frame once: none detected twice


@pytest.mark.slow
def test_resumed_outputs_equal_an_uninterrupted_run(resumed: Resumed, synth_chain: Path):
    assert resumed.final_rc == 0, resumed.final_output
    diffs = compare(synth_chain / "results", resumed.workdir / "results")
    assert diffs == []
    # the temporaries of the killed writes are gone: each rewrite removed its own
    assert list((resumed.workdir / "results").rglob(".*.tmp*")) == []


def test_rerun_comparison_rules(tmp_path: Path):
    """What `headfit diff-results` ignores, and what it does not."""
    for run, (secs, value) in {"a": (1.5, 2.0), "b": (9.0, 2.0 * (1 + 1e-12))}.items():
        res = tmp_path / run / "results"
        (res / "v/logs").mkdir(parents=True)
        (res / "v/logs/x.log").write_text(f"took {secs} s")  # logs: not compared
        record = {"seconds": secs, "value": value, "source": f"{tmp_path / run}/in.mp4"}
        (res / "v/m.json").write_text(json.dumps(record))
        (res / "v/t.csv").write_text("a,b\n1,2\n")
    a, b = tmp_path / "a/results", tmp_path / "b/results"
    assert [d.path for d in compare(a, b)] == ["v/m.json"]  # exact by default
    assert compare(a, b, rel_tol=1e-9) == []  # wall time, run folder, a 1e-12 change
    (b / "v/m.json").write_text((b / "v/m.json").read_text().replace("2.0000", "2.0001"))
    (b / "v/t.csv").write_text("a,b\n1,3\n")
    (b / "v/new.png").write_bytes(b"x")
    diffs = {d.path: d.what for d in compare(a, b, rel_tol=1e-9)}
    assert diffs.keys() == {"v/m.json", "v/t.csv", "v/new.png"}
    assert diffs["v/m.json"].startswith("/value: 2.0 vs 2.0001")
    assert diffs["v/new.png"] == "only in the second"
