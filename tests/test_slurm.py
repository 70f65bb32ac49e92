"""The workflow on a real SLURM cluster through Snakemake's SLURM executor plugin.

Run by `make test-slurm`, which starts a single-node cluster on this machine
(scripts/slurm-local.sh) and stops it afterwards. The small synthetic cohort goes
through every rule as SLURM jobs with the profile in profiles/slurm/, and must give
the same outputs as a local run with the same thread counts.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from conftest import BIN, ROOT, run_snakemake, write_synth_chain

from headfit.core.reruns import compare

pytestmark = pytest.mark.slurm

# the cluster this test runs on has no accounting database (see the profile)
LOCAL_CLUSTER = [
    "--slurm-no-account",
    "--slurm-status-command",
    "squeue",
    "--slurm-keep-successful-logs",
    "--slurm-init-seconds-before-status-checks",
    "2",
    "--seconds-between-status-checks",
    "2",
]


def _cluster_up() -> None:
    if shutil.which("sinfo") is None:
        pytest.fail("no SLURM here: run `make test-slurm` (it installs and starts one)")
    proc = subprocess.run(["sinfo", "-h", "-o", "%T"], capture_output=True, text=True)
    if proc.returncode != 0 or not re.search(r"idle|mixed|allocated", proc.stdout):
        pytest.fail(f"SLURM is not up ({proc.stderr.strip()}): scripts/slurm-local.sh start")


def _job(jobid: str) -> dict[str, str]:
    out = subprocess.run(
        ["scontrol", "show", "job", jobid], capture_output=True, text=True, check=True
    ).stdout
    return dict(re.findall(r"(\w+)=(\S+)", out))


def test_the_cohort_runs_as_slurm_jobs_and_matches_a_local_run(tmp_path: Path):
    _cluster_up()
    local = write_synth_chain(tmp_path / "local")
    # the rules' own thread counts, as the cluster gives them (sfm, dense: 2)
    proc = run_snakemake(local, "--cores", "2")
    assert proc.returncode == 0, proc.stdout + proc.stderr

    cluster = write_synth_chain(tmp_path / "cluster")
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    proc = subprocess.run(
        [
            str(BIN / "snakemake"),
            "-s",
            str(ROOT / "Snakefile"),
            "-d",
            str(cluster),
            "--profile",
            str(ROOT / "profiles/slurm"),
            *LOCAL_CLUSTER,
        ],
        capture_output=True,
        text=True,
        env=env,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    # every rule ran as its own SLURM job, with the rule's threads, memory and time
    root = cluster / ".snakemake/slurm_logs"  # rule_<name>[/<wildcards>]/<jobid>.log
    logs = {p.relative_to(root).parts[0]: p for p in root.rglob("*.log")}
    assert set(logs) == {
        f"rule_{r}"
        for r in (
            "synth frames sfm dense mesh silhouettes landmarks stage1 allpose stage2"
            " overlays texture evaluate qc page plots tables"
        ).split()
    }
    sfm = _job(logs["rule_sfm"].stem)
    assert (sfm["JobState"], sfm["NumCPUs"], sfm["TimeLimit"]) == ("COMPLETED", "2", "01:00:00")
    assert "mem=4000M" in sfm["TRES"]
    tables = _job(logs["rule_tables"].stem)
    assert (tables["NumCPUs"], tables["TimeLimit"]) == ("1", "00:05:00")
    assert "mem=1000M" in tables["TRES"]
    # and the cluster's outputs are the local run's
    assert compare(local / "results", cluster / "results") == []
