# Evaluation per video (headfit.evaluate) and the cohort's tables (headfit.tables).


rule evaluate:
    """The paper's metrics for S_mean, S_front and S_final of one video."""
    input:
        stage2=f"{RESULTS}/{{subject}}/{{video}}/fit/stage2.json",
        G=f"{RESULTS}/{{subject}}/{{video}}/mesh/G.ply",
        sfm=f"{RESULTS}/{{subject}}/{{video}}/sfm/summary.json",
        landmarks=f"{RESULTS}/{{subject}}/{{video}}/landmarks.json",
        meta=f"{RESULTS}/{{subject}}/{{video}}/frames.json",
        truth=truth_json,
        lidar=lidar_input,
    output:
        f"{RESULTS}/{{subject}}/{{video}}/eval/metrics.json",
    log:
        f"{RESULTS}/{{subject}}/{{video}}/logs/evaluate.log",
    benchmark:
        f"{RESULTS}/{{subject}}/{{video}}/benchmarks/evaluate.tsv"
    conda:
        "../envs/headfit.yaml"
    threads: 1
    resources:
        mem_mb=1500,
        runtime=10,
    params:
        fit_dir=lambda wildcards, input: os.path.dirname(input.stage2),
        sfm_dir=lambda wildcards, input: os.path.dirname(input.sfm),
        truth=ground_truth,
        annotations=annotations,
        lidar=lidar,
        masks=masks,
        masks_orientation=masks_orientation,
        model=config["fit"]["model"],
    message:
        "evaluate: {wildcards.subject}/{wildcards.video}"
    shell:
        "headfit evaluate --fit-dir {params.fit_dir:q} --mesh {input.G:q} --sfm {params.sfm_dir:q}"
        " --landmarks {input.landmarks:q} --frames-meta {input.meta:q} --out {output:q}"
        " --annotations={params.annotations:q} --ground-truth={params.truth:q}"
        " --lidar={params.lidar:q} --masks={params.masks:q}"
        " --masks-orientation {params.masks_orientation}"
        " --model {params.model:q} --video {wildcards.subject}/{wildcards.video} > {log:q} 2>&1"


rule qc:
    """The video's verdict (ok, check, failed) and its reasons, from the stages' figures."""
    input:
        metrics=f"{RESULTS}/{{subject}}/{{video}}/eval/metrics.json",
        stage2=f"{RESULTS}/{{subject}}/{{video}}/fit/stage2.json",
        G=f"{RESULTS}/{{subject}}/{{video}}/mesh/G.ply",
        sfm=f"{RESULTS}/{{subject}}/{{video}}/sfm/summary.json",
        meta=f"{RESULTS}/{{subject}}/{{video}}/frames.json",
    output:
        f"{RESULTS}/{{subject}}/{{video}}/qc.json",
    log:
        f"{RESULTS}/{{subject}}/{{video}}/logs/qc.log",
    benchmark:
        f"{RESULTS}/{{subject}}/{{video}}/benchmarks/qc.tsv"
    conda:
        "../envs/headfit.yaml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    params:
        video_dir=lambda wildcards, output: os.path.dirname(output[0]),
        options=cli_options("qc"),
        model=config["fit"]["model"],
    message:
        "qc: {wildcards.subject}/{wildcards.video}"
    shell:
        "headfit qc --video-dir {params.video_dir:q} --out {output:q} --model {params.model:q}"
        " --video {wildcards.subject}/{wildcards.video} {params.options} > {log:q} 2>&1"


rule page:
    """The video's report page: verdict and reasons first, figures, S_outer (textured),
    S_final and G in 3D (three.js, inlined), the scalp map with its zones and the hair
    coverage per zone, plots and overlays; both surfaces as GLB.
    """
    input:
        qc=f"{RESULTS}/{{subject}}/{{video}}/qc.json",
        metrics=f"{RESULTS}/{{subject}}/{{video}}/eval/metrics.json",
        stage2=f"{RESULTS}/{{subject}}/{{video}}/fit/stage2.json",
        G=f"{RESULTS}/{{subject}}/{{video}}/mesh/G.ply",
        plots=f"{RESULTS}/{{subject}}/{{video}}/plots",
        overlays=f"{RESULTS}/{{subject}}/{{video}}/overlays",
        texture=f"{RESULTS}/{{subject}}/{{video}}/texture",
        S_final=f"{RESULTS}/{{subject}}/{{video}}/fit/S_final.ply",
        S_outer=f"{RESULTS}/{{subject}}/{{video}}/fit/S_outer.ply",
    output:
        page=report(
            f"{RESULTS}/{{subject}}/{{video}}/page/index.html",
            caption="../report/page.rst",
            category="Videos",
            subcategory="{subject}/{video}",
            labels={"video": "{subject}/{video}", "page": "verdict, figures, 3D view"},
        ),
        glb=f"{RESULTS}/{{subject}}/{{video}}/page/S_final.glb",
        outer_glb=f"{RESULTS}/{{subject}}/{{video}}/page/S_outer.glb",
    log:
        f"{RESULTS}/{{subject}}/{{video}}/logs/page.log",
    benchmark:
        f"{RESULTS}/{{subject}}/{{video}}/benchmarks/page.tsv"
    conda:
        "../envs/headfit.yaml"
    threads: 1
    resources:
        mem_mb=1500,
        runtime=5,
    params:
        video_dir=lambda wildcards, input: os.path.dirname(input.qc),
    message:
        "page: {wildcards.subject}/{wildcards.video}"
    shell:
        "headfit page --video-dir {params.video_dir:q} --out {output.page:q} --glb {output.glb:q}"
        " --outer-glb {output.outer_glb:q}"
        " --video {wildcards.subject}/{wildcards.video} > {log:q} 2>&1"


rule plots:
    """The report's plots of one video: residuals per iteration, Chamfer distances."""
    input:
        metrics=f"{RESULTS}/{{subject}}/{{video}}/eval/metrics.json",
        stage2=f"{RESULTS}/{{subject}}/{{video}}/fit/stage2.json",
    output:
        report(
            directory(f"{RESULTS}/{{subject}}/{{video}}/plots"),
            patterns=["{plot}.png"],
            caption="../report/plots.rst",
            category="Fit",
            subcategory="{subject}/{video}",
        ),
    log:
        f"{RESULTS}/{{subject}}/{{video}}/logs/plots.log",
    conda:
        "../envs/headfit.yaml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    params:
        fit_dir=lambda wildcards, input: os.path.dirname(input.stage2),
    message:
        "plots: {wildcards.subject}/{wildcards.video}"
    shell:
        "headfit plots --fit-dir {params.fit_dir:q} --metrics {input.metrics:q} --out-dir {output:q}"
        " --title {wildcards.subject}/{wildcards.video} > {log:q} 2>&1"


rule tables:
    """The paper's tables over the cohort, from every metrics.json, and the hair
    coverage per zone from every texture stage."""
    input:
        per_video("{results}/{subject}/{video}/eval/metrics.json"),
        per_video("{results}/{subject}/{video}/qc.json"),
        per_video("{results}/{subject}/{video}/texture"),
        [f"{RESULTS}/{s}/compare" for s in compared_subjects()],
    output:
        report(
            directory(f"{RESULTS}/tables"),
            patterns=["{table}.csv"],
            caption="../report/tables.rst",
            category="Tables",
        ),
    log:
        f"{RESULTS}/logs/tables.log",
    conda:
        "../envs/headfit.yaml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    params:
        samples=config["samples"],
        results=lambda wildcards, output: os.path.dirname(output[0]),
        include=config["qc"]["include"],
    message:
        "tables"
    shell:
        "headfit tables --samples {params.samples:q} --results {params.results:q} --out-dir {output:q}"
        " --include {params.include} > {log:q} 2>&1"


# With --keep-going, a failed video stops only its own chain; the tables are
# then built from the videos that finished, the failed ones listed with the
# error line of their log.
onerror:
    shell(
        f"mkdir -p {RESULTS}/logs; headfit tables --samples {config['samples']}"
        f" --results {RESULTS} --out-dir {RESULTS}/tables"
        f" --finished-sheet {RESULTS}/tables/finished_samples.tsv"
        f" --include {config['qc']['include']}"
        f" > {RESULTS}/logs/tables.log 2>&1"
        " || true"
    )
