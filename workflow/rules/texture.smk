# The video's colour on the fitted head, and visits compared.


rule texture:
    """The video's colour on the head's outer surface S_outer (the skin head S_final
    where there is no hair): texture, textured OBJ, vertex colours, scalp map."""
    input:
        S_outer=f"{VIDEO_DIR}/fit/S_outer.ply",
        S_final=f"{VIDEO_DIR}/fit/S_final.ply",
        poses=f"{VIDEO_DIR}/fit/poses.json",
        frames=f"{VIDEO_DIR}/frames",
        G=f"{VIDEO_DIR}/mesh/G.ply",
    output:
        directory(f"{VIDEO_DIR}/texture"),
    log:
        f"{VIDEO_DIR}/logs/texture.log",
    benchmark:
        f"{VIDEO_DIR}/benchmarks/texture.tsv"
    conda:
        "../envs/headfit.yaml"
    threads: config["texture"]["threads"]
    resources:
        mem_mb=3000,
        runtime=10,
    params:
        options=cli_options("texture", exclude=("threads",)),
    message:
        "texture: {wildcards.subject}/{wildcards.video}"
    shell:
        "headfit texture --mesh {input.S_outer:q} --skin-mesh {input.S_final:q}"
        " --poses {input.poses:q}"
        " --frames {input.frames:q} --g-mesh {input.G:q} --out-dir {output:q} --threads {threads}"
        " {params.options} > {log:q} 2>&1"


rule compare:
    """A subject's visits on the common scalp map: difference images, changes."""
    input:
        unpack(compare_inputs),
    output:
        out=report(
            directory(f"{RESULTS}/{{subject}}/compare"),
            patterns=["compare_{label}.png"],
            caption="../report/compare.rst",
            category="Visits",
            subcategory="{subject}",
        ),
        page=report(
            f"{RESULTS}/{{subject}}/visits.html",
            caption="../report/subject.rst",
            category="Visits",
            subcategory="{subject}",
            labels={"subject": "{subject}", "page": "both visits, hair per zone"},
        ),
    log:
        f"{RESULTS}/{{subject}}/logs/compare.log",
    conda:
        "../envs/headfit.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=5,
    params:
        visits=compare_args,
        options=cli_options("compare"),
    message:
        "compare visits: {wildcards.subject}"
    shell:
        "headfit compare {params.visits} --out-dir {output.out:q} --page {output.page:q}"
        " --subject {wildcards.subject:q} {params.options} > {log:q} 2>&1"
