# Reconstruction: SfM, dense depth + TSDF, G, silhouettes (or an imported
# COLMAP/Meshroom result in the same layout). Checkpoints that make reruns resume
# (sfm/database.db, dense/depth/) are not declared outputs, so Snakemake keeps
# them when a job fails or is killed.
import os


rule sfm:
    """Camera poses of every frame: COLMAP SfM, or the imported reconstruction."""
    input:
        frames=f"{RESULTS}/{{subject}}/{{video}}/frames",
        meta=f"{RESULTS}/{{subject}}/{{video}}/frames.json",
        truth=truth_json,
    output:
        model=directory(f"{RESULTS}/{{subject}}/{{video}}/sfm/model"),
        summary=f"{RESULTS}/{{subject}}/{{video}}/sfm/summary.json",
    log:
        f"{RESULTS}/{{subject}}/{{video}}/logs/sfm.log",
    benchmark:
        f"{RESULTS}/{{subject}}/{{video}}/benchmarks/sfm.tsv"
    conda:
        "../envs/headfit.yaml"
    threads: 2
    resources:
        mem_mb=4000,
        runtime=60,
    params:
        out_dir=f"{RESULTS}/{{subject}}/{{video}}/sfm",
        recon=reconstruction,
        truth=ground_truth,
        options=cli_options("sfm"),
    message:
        "sfm: {wildcards.subject}/{wildcards.video}"
    shell:
        "if [ {params.recon:q} = compute ]; then"
        " headfit sfm --frames {input.frames:q} --out-dir {params.out_dir:q}"
        " --video {wildcards.subject}/{wildcards.video} --ground-truth={params.truth:q}"
        " {params.options} --threads {threads} > {log:q} 2>&1;"
        " else headfit import --reconstruction {params.recon:q} --frames-meta {input.meta:q}"
        " --sfm-out {params.out_dir:q} --ground-truth={params.truth:q} > {log:q} 2>&1; fi"


rule dense:
    """Depth maps and their TSDF fusion: dense/mesh_raw.ply (or the imported mesh)."""
    input:
        frames=f"{RESULTS}/{{subject}}/{{video}}/frames",
        meta=f"{RESULTS}/{{subject}}/{{video}}/frames.json",
        sfm=f"{RESULTS}/{{subject}}/{{video}}/sfm/summary.json",
    output:
        mesh_raw=f"{RESULTS}/{{subject}}/{{video}}/dense/mesh_raw.ply",
        fused=f"{RESULTS}/{{subject}}/{{video}}/dense/fused.ply",
        hull=f"{RESULTS}/{{subject}}/{{video}}/dense/hull.ply",
        summary=f"{RESULTS}/{{subject}}/{{video}}/dense/summary.json",
    log:
        f"{RESULTS}/{{subject}}/{{video}}/logs/dense.log",
    benchmark:
        f"{RESULTS}/{{subject}}/{{video}}/benchmarks/dense.tsv"
    conda:
        "../envs/headfit.yaml"
    threads: 2
    resources:
        mem_mb=4000,
        runtime=60,
    params:
        sfm_dir=lambda wildcards, input: os.path.dirname(input.sfm),
        out_dir=f"{RESULTS}/{{subject}}/{{video}}/dense",
        imported=lambda wc: reconstruction(wc) if imports_mesh(wc) else "",
        truth=ground_truth,
        options=cli_options("dense"),
    message:
        "dense: {wildcards.subject}/{wildcards.video}"
    shell:
        "if [ -z {params.imported:q} ]; then"
        " headfit dense --frames {input.frames:q} --sfm {params.sfm_dir:q}"
        " --out-dir {params.out_dir:q} --ground-truth={params.truth:q} {params.options}"
        " --threads {threads} > {log:q} 2>&1;"
        " else headfit import --reconstruction {params.imported:q} --frames-meta {input.meta:q}"
        " --dense-out {params.out_dir:q} > {log:q} 2>&1; fi"


rule mesh:
    """G: the largest component of mesh_raw, long edges removed, smoothed."""
    input:
        mesh_raw=f"{RESULTS}/{{subject}}/{{video}}/dense/mesh_raw.ply",
        sfm=f"{RESULTS}/{{subject}}/{{video}}/sfm/summary.json",
        meta=f"{RESULTS}/{{subject}}/{{video}}/frames.json",
    output:
        G=f"{RESULTS}/{{subject}}/{{video}}/mesh/G.ply",
        summary=f"{RESULTS}/{{subject}}/{{video}}/mesh/summary.json",
    log:
        f"{RESULTS}/{{subject}}/{{video}}/logs/mesh.log",
    benchmark:
        f"{RESULTS}/{{subject}}/{{video}}/benchmarks/mesh.tsv"
    conda:
        "../envs/headfit.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=15,
    params:
        sfm_dir=lambda wildcards, input: os.path.dirname(input.sfm),
        truth=ground_truth,
        options=cli_options("mesh"),
    message:
        "mesh: {wildcards.subject}/{wildcards.video}"
    shell:
        "headfit mesh --mesh-raw {input.mesh_raw:q} --out {output.G:q} --sfm {params.sfm_dir:q}"
        " --frames-meta {input.meta:q} --ground-truth={params.truth:q} {params.options}"
        " > {log:q} 2>&1"


rule silhouettes:
    """The mask of G in the frames stage 2 fits (the all-pose sample)."""
    input:
        G=f"{RESULTS}/{{subject}}/{{video}}/mesh/G.ply",
        sfm=f"{RESULTS}/{{subject}}/{{video}}/sfm/summary.json",
        allpose=f"{RESULTS}/{{subject}}/{{video}}/fit/allpose.json",
        frames=f"{RESULTS}/{{subject}}/{{video}}/frames",
        hull=f"{RESULTS}/{{subject}}/{{video}}/dense/hull.ply",
    output:
        directory(f"{RESULTS}/{{subject}}/{{video}}/silhouettes"),
    log:
        f"{RESULTS}/{{subject}}/{{video}}/logs/silhouettes.log",
    benchmark:
        f"{RESULTS}/{{subject}}/{{video}}/benchmarks/silhouettes.tsv"
    conda:
        "../envs/headfit.yaml"
    threads: 2
    resources:
        mem_mb=2000,
        runtime=30,
    params:
        sfm_dir=lambda wildcards, input: os.path.dirname(input.sfm),
        options=cli_options("silhouettes"),
    message:
        "silhouettes: {wildcards.subject}/{wildcards.video}"
    shell:
        "headfit silhouettes --mesh {input.G:q} --sfm {params.sfm_dir:q} --allpose {input.allpose:q}"
        " --frames {input.frames:q} --hull {input.hull:q} --out-dir {output:q}"
        " --threads {threads} {params.options}"
        " > {log:q} 2>&1"
