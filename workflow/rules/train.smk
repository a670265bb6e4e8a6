# Behaviour cloning: one run per (condition, seed) on the training demos of every task jointly, and
# one per state-only policy of the frame diagnostic (Sec. 3.3) on the frame task's demos.


rule train:
    input:
        verified=VERIFIED,
        manifest=MANIFEST,
        caches=[cache_file(t) for t in config["study"]["tasks"]],
        visions=[vision_file(t) for t in config["study"]["tasks"]],
    output:
        policy=directory(f"{train_dir('{condition}', '{seed}')}/policy"),
        summary=f"{train_dir('{condition}', '{seed}')}/summary.json",
        curve=report(
            f"{train_dir('{condition}', '{seed}')}/curve.tsv",
            caption="../report/curve.rst",
            category="Training",
            subcategory="{condition}",
            labels={"policy": "{condition}", "seed": "{seed}"},
        ),
    params:
        name=lambda wildcards: wildcards.condition,
        settings=lambda wildcards: as_json(train_settings(wildcards.condition)),
        vision=lambda wildcards, input: shell_words("--vision", *input.visions),
        device=config["device"],
        out=lambda wildcards, output: Path(output.summary).parent,
    log:
        f"{RESULTS}/logs/train/{{condition}}_seed{{seed}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/train/{{condition}}_seed{{seed}}.tsv"
    threads: config["train"]["threads"]
    priority: filmed_training_first
    resources:
        mem_mb=config["resources"]["train_mem_mb"],
        gpu=config["resources"]["gpu"],
    conda:
        "../envs/geocond.yaml"
    shell:
        "geocond train --policy {params.name} --seed {wildcards.seed} --manifest {input.manifest:q} "
        "--cache {input.caches:q} {params.vision} --settings {params.settings} --device {params.device:q} "
        "--threads {threads} --out {params.out:q} > {log:q} 2>&1"


use rule train as train_state_policy with:
    input:
        verified=VERIFIED,
        manifest=MANIFEST,
        caches=[cache_file(config["frame"]["task"])],
    output:
        policy=directory(f"{train_dir('{policy}', '{seed}')}/policy"),
        summary=f"{train_dir('{policy}', '{seed}')}/summary.json",
        curve=report(
            f"{train_dir('{policy}', '{seed}')}/curve.tsv",
            caption="../report/curve.rst",
            category="Training",
            subcategory="frame diagnostic",
            labels={"policy": "{policy}", "seed": "{seed}"},
        ),
    params:
        name=lambda wildcards: wildcards.policy,
        settings=as_json(state_policy_settings()),
        vision="",
        device=config["device"],
        out=lambda wildcards, output: Path(output.summary).parent,
    log:
        f"{RESULTS}/logs/train/{{policy}}_seed{{seed}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/train/{{policy}}_seed{{seed}}.tsv"
    threads: config["frame"]["train"]["threads"]
