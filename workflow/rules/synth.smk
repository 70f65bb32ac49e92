rule synth:
    """Render a synthetic video and its ground truth for a `synth` row."""
    output:
        video=f"{RESULTS}/synth/{{subject}}/{{video}}/video.mp4",
        truth=f"{RESULTS}/synth/{{subject}}/{{video}}/truth/truth.json",
        mesh=f"{RESULTS}/synth/{{subject}}/{{video}}/truth/mesh.ply",
        annotations=f"{RESULTS}/synth/{{subject}}/{{video}}/truth/annotations.json",
    log:
        f"{RESULTS}/synth/{{subject}}/{{video}}.log",
    benchmark:
        f"{RESULTS}/synth/{{subject}}/{{video}}.benchmark.tsv"
    conda:
        "../envs/headfit.yaml"
    threads: 2
    resources:
        mem_mb=3000,
        runtime=30,
    params:
        out_dir=f"{RESULTS}/synth/{{subject}}/{{video}}",
        spec=synth_options,
        n_frames=config["synth"]["n_frames"],
        width=config["synth"]["width"],
        height=config["synth"]["height"],
        fps=config["synth"]["fps"],
        span=config["synth"]["azimuth_span"],
        out_of_span=config["synth"]["out_of_span_mm"],
        top_pass=config["synth"]["top_pass"],
        lidar=synth_lidar_flag,
    message:
        "synth: {wildcards.subject}/{wildcards.video}"
    shell:
        "headfit synth {params.spec} --out {params.out_dir:q}"
        " --frames {params.n_frames} --width {params.width}"
        " --height {params.height} --fps {params.fps} --azimuth-span {params.span}"
        " --out-of-span {params.out_of_span} --top-pass {params.top_pass} {params.lidar}"
        " --workers {threads}"
        " > {log:q} 2>&1"
