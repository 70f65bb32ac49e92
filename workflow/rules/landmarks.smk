rule landmarks:
    """The subject's face and 68 landmarks in every frame; frontal frames and their split."""
    input:
        frames=f"{RESULTS}/{{subject}}/{{video}}/frames",
        meta=f"{RESULTS}/{{subject}}/{{video}}/frames.json",
    output:
        f"{RESULTS}/{{subject}}/{{video}}/landmarks.json",
    log:
        f"{RESULTS}/{{subject}}/{{video}}/logs/landmarks.log",
    benchmark:
        f"{RESULTS}/{{subject}}/{{video}}/benchmarks/landmarks.tsv"
    conda:
        "../envs/headfit.yaml"
    threads: 1
    resources:
        mem_mb=1500,
        runtime=30,
    params:
        options=cli_options("landmarks"),
    message:
        "landmarks: {wildcards.subject}/{wildcards.video}"
    shell:
        "headfit landmarks --frames {input.frames:q} --out {output:q}"
        " --video {wildcards.subject}/{wildcards.video} {params.options} > {log:q} 2>&1"
