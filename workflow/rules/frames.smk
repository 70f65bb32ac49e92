rule frames:
    """Sample N upright frames from the video (or image folder) of one sample."""
    input:
        video_input,
    output:
        frames=directory(f"{RESULTS}/{{subject}}/{{video}}/frames"),
        meta=f"{RESULTS}/{{subject}}/{{video}}/frames.json",
    log:
        f"{RESULTS}/{{subject}}/{{video}}/logs/frames.log",
    benchmark:
        f"{RESULTS}/{{subject}}/{{video}}/benchmarks/frames.tsv"
    conda:
        "../envs/headfit.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=30,
    params:
        out_dir=f"{RESULTS}/{{subject}}/{{video}}",
        n_frames=config["frames"]["n_frames"],
        min_frames=config["frames"]["min_frames"],
        min_photos=config["frames"]["min_photos"],
        max_side=config["frames"]["max_side"],
        max_photo_side=config["frames"]["max_photo_side"],
        jpeg_quality=config["frames"]["jpeg_quality"],
        truncated="--allow-truncated" if config["frames"]["allow_truncated"] else "",
    message:
        "frames: {wildcards.subject}/{wildcards.video}"
    shell:
        "headfit frames --input {input:q} --out-dir {params.out_dir:q}"
        " --n-frames {params.n_frames} --min-frames {params.min_frames}"
        " --min-photos {params.min_photos}"
        " --max-side {params.max_side} --max-photo-side {params.max_photo_side}"
        " --jpeg-quality {params.jpeg_quality}"
        " {params.truncated} --threads {threads} > {log:q} 2>&1"
