# The two-stage fit (headfit.fit), the overlays, and (with a `reference` in the
# sample sheet) the reuse of a head fitted on another video.


rule stage1:
    """The subject's faces checked against G; stage 1: pose and shape from the fit half."""
    input:
        G=f"{VIDEO_DIR}/mesh/G.ply",
        sfm=f"{VIDEO_DIR}/sfm/summary.json",
        landmarks=f"{VIDEO_DIR}/landmarks.json",
    output:
        faces=f"{VIDEO_DIR}/fit/faces.json",
        json=f"{VIDEO_DIR}/fit/stage1.json",
        S_front=f"{VIDEO_DIR}/fit/S_front.ply",
        S_front_sfm=f"{VIDEO_DIR}/fit/S_front_sfm.ply",
        S_mean_sfm=f"{VIDEO_DIR}/fit/S_mean_sfm.ply",
    log:
        f"{VIDEO_DIR}/logs/stage1.log",
    benchmark:
        f"{VIDEO_DIR}/benchmarks/stage1.tsv"
    conda:
        "../envs/headfit.yaml"
    threads: 1
    resources:
        mem_mb=1500,
        runtime=10,
    params:
        sfm_dir=lambda wildcards, input: os.path.dirname(input.sfm),
        out_dir=lambda wildcards, output: os.path.dirname(output.json),
        options=cli_options("fit"),
    message:
        "stage 1: {wildcards.subject}/{wildcards.video}"
    shell:
        "headfit stage1 --mesh {input.G:q} --sfm {params.sfm_dir:q} --landmarks {input.landmarks:q}"
        " --out-dir {params.out_dir:q} --video {wildcards.subject}/{wildcards.video}"
        " {params.options} --threads {threads} > {log:q} 2>&1"


rule allpose:
    """The frames stage 2 fits: every 15 degrees of azimuth (a video) or every photo."""
    input:
        stage1=f"{VIDEO_DIR}/fit/stage1.json",
        sfm=f"{VIDEO_DIR}/sfm/summary.json",
        meta=f"{VIDEO_DIR}/frames.json",
    output:
        f"{VIDEO_DIR}/fit/allpose.json",
    log:
        f"{VIDEO_DIR}/logs/allpose.log",
    conda:
        "../envs/headfit.yaml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    params:
        sfm_dir=lambda wildcards, input: os.path.dirname(input.sfm),
        options=cli_options("fit"),
    message:
        "all-pose sampling: {wildcards.subject}/{wildcards.video}"
    shell:
        "headfit allpose --stage1 {input.stage1:q} --sfm {params.sfm_dir:q} --out {output:q}"
        " --frames-meta {input.meta:q} {params.options} > {log:q} 2>&1"


rule stage2:
    """Stage 2 (all-pose fit with scalp features), or the reuse of a reference head."""
    input:
        unpack(stage2_inputs),
    output:
        json=f"{VIDEO_DIR}/fit/stage2.json",
        S_final=f"{VIDEO_DIR}/fit/S_final.ply",
        S_final_sfm=f"{VIDEO_DIR}/fit/S_final_sfm.ply",
        S_outer=f"{VIDEO_DIR}/fit/S_outer.ply",
        S_outer_sfm=f"{VIDEO_DIR}/fit/S_outer_sfm.ply",
        poses=f"{VIDEO_DIR}/fit/poses.json",
    log:
        f"{VIDEO_DIR}/logs/stage2.log",
    benchmark:
        f"{VIDEO_DIR}/benchmarks/stage2.tsv"
    conda:
        "../envs/headfit.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    params:
        sfm_dir=lambda wildcards, input: os.path.dirname(input.sfm),
        out_dir=lambda wildcards, output: os.path.dirname(output.json),
        sources=stage2_sources,
        options=cli_options("fit"),
    message:
        "stage 2: {wildcards.subject}/{wildcards.video}"
    shell:
        "headfit stage2 --mesh {input.G:q} --sfm {params.sfm_dir:q} --out-dir {params.out_dir:q}"
        " {params.sources} --video {wildcards.subject}/{wildcards.video}"
        " {params.options} --threads {threads} > {log:q} 2>&1"


rule overlays:
    """The fitted mesh drawn over the sampled frames."""
    input:
        S_final_sfm=f"{VIDEO_DIR}/fit/S_final_sfm.ply",
        S_outer=f"{VIDEO_DIR}/fit/S_outer.ply",
        S_outer_sfm=f"{VIDEO_DIR}/fit/S_outer_sfm.ply",
        poses=f"{VIDEO_DIR}/fit/poses.json",
        sfm=f"{VIDEO_DIR}/sfm/summary.json",
        frames=f"{VIDEO_DIR}/frames",
    output:
        report(
            directory(f"{VIDEO_DIR}/overlays"),
            patterns=["{frame}.jpg"],
            caption="../report/overlays.rst",
            category="Overlays",
            subcategory="{subject}/{video}",
        ),
    log:
        f"{VIDEO_DIR}/logs/overlays.log",
    benchmark:
        f"{VIDEO_DIR}/benchmarks/overlays.tsv"
    conda:
        "../envs/headfit.yaml"
    threads: 2
    resources:
        mem_mb=1500,
        runtime=10,
    params:
        sfm_dir=lambda wildcards, input: os.path.dirname(input.sfm),
        max_side=config["fit"]["overlay_max_side"],
    message:
        "overlays: {wildcards.subject}/{wildcards.video}"
    shell:
        "headfit overlays --mesh-sfm {input.S_final_sfm:q} --sfm {params.sfm_dir:q}"
        " --frames {input.frames:q} --poses {input.poses:q} --out-dir {output:q}"
        " --max-side {params.max_side} --threads {threads} > {log:q} 2>&1"
