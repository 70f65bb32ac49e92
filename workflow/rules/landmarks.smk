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
        detector=config["landmarks"]["detector"],
        max_side=config["landmarks"]["detect_max_side"],
        upsample=config["landmarks"]["upsample"],
        min_frontal=config["landmarks"]["min_frontal"],
        backend=config["landmarks"]["backend"],
        onnx=config["landmarks"]["onnx_model"],
        onnx_size=config["landmarks"]["onnx_input_size"],
        onnx_mean=",".join(map(str, config["landmarks"]["onnx_mean"])),
        onnx_std=",".join(map(str, config["landmarks"]["onnx_std"])),
        onnx_crop=config["landmarks"]["onnx_crop_scale"],
    message:
        "landmarks: {wildcards.subject}/{wildcards.video}"
    shell:
        "headfit landmarks --frames {input.frames:q} --out {output:q}"
        " --video {wildcards.subject}/{wildcards.video} --detector {params.detector}"
        " --detect-max-side {params.max_side} --upsample {params.upsample}"
        " --min-frontal {params.min_frontal} --backend {params.backend}"
        " --onnx-model={params.onnx:q} --onnx-input-size {params.onnx_size}"
        " --onnx-mean {params.onnx_mean} --onnx-std {params.onnx_std}"
        " --onnx-crop-scale {params.onnx_crop} > {log:q} 2>&1"
