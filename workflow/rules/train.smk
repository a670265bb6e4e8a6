# One behaviour-cloning run per (condition, seed), on the training demos of every task jointly.


rule train:
    input:
        verified=VERIFIED,
        manifest=MANIFEST,
        caches=[cache_file(t) for t in config["study"]["tasks"]],
        visions=[vision_file(t) for t in config["study"]["tasks"]],
    output:
        adapter=directory(f"{RESULTS}/train/{{condition}}/seed{{seed}}/adapter"),
        summary=f"{RESULTS}/train/{{condition}}/seed{{seed}}/summary.json",
        curve=report(
            f"{RESULTS}/train/{{condition}}/seed{{seed}}/curve.tsv",
            caption="../report/curve.rst",
            category="Training",
            subcategory="{condition}",
            labels={"condition": "{condition}", "seed": "{seed}"},
        ),
    params:
        settings=lambda wildcards: as_json(train_settings(wildcards.condition)),
        out=lambda wildcards, output: Path(output.summary).parent,
    log:
        f"{RESULTS}/logs/train/{{condition}}_seed{{seed}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/train/{{condition}}_seed{{seed}}.tsv"
    threads: config["train"]["threads"]
    resources:
        mem_mb=config["resources"]["train_mem_mb"],
        gpu=config["resources"]["gpu"],
    conda:
        "../envs/geocond.yaml"
    shell:
        "geocond train --condition {wildcards.condition} --seed {wildcards.seed} --manifest {input.manifest} "
        "--cache {input.caches} --vision {input.visions} --settings {params.settings} "
        "--out {params.out} > {log} 2>&1"
