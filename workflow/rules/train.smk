# Behaviour cloning: one run per (condition, seed) on the training demos of every task jointly, and
# one per state-only policy of the frame diagnostic (Sec. 3.3) on the frame task's demos.
#
# Two plain rules with one command (TRAIN_COMMAND): they share nothing else. Their inputs (every
# study task's cache and vision features vs. the frame task's cache), wildcards, settings, report
# subcategory and threads all differ, so `use rule train as train_state_policy` restated them all.
# Two rules, not one: the names (`train`, `train_state_policy`) stay in the job list and the DAG.
# The command's text is unchanged (Snakemake's code rerun-trigger compares it).
TRAIN_COMMAND = (
    "geocond train --policy {params.name} --seed {wildcards.seed} --manifest {input.manifest:q} "
    "--cache {input.caches:q} {params.vision} --settings {params.settings} --device {params.device:q} "
    "--threads {threads} --out {params.out:q} > {log:q} 2>&1"
)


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
    log:
        f"{RESULTS}/logs/train/{{condition}}_seed{{seed}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/train/{{condition}}_seed{{seed}}.tsv"
    priority: filmed_training_first
    threads: config["train"]["threads"]
    resources:
        mem_mb=config["resources"]["train_mem_mb"],
        gpu=config["resources"]["gpu"],
    params:
        name=lambda wildcards: wildcards.condition,
        settings=lambda wildcards: shell_json(condition_settings(config, wildcards.condition)),
        vision=lambda wildcards, input: shell_words("--vision", *input.visions),
        device=config["device"],
        out=lambda wildcards, output: Path(output.summary).parent,
    shell:
        TRAIN_COMMAND


rule train_state_policy:
    input:
        verified=VERIFIED,
        manifest=MANIFEST,
        caches=[cache_file(config["frame"]["task"])],
    output:
        policy=directory(f"{train_dir('{state_policy}', '{seed}')}/policy"),
        summary=f"{train_dir('{state_policy}', '{seed}')}/summary.json",
        curve=report(
            f"{train_dir('{state_policy}', '{seed}')}/curve.tsv",
            caption="../report/curve.rst",
            category="Training",
            subcategory="frame diagnostic",
            labels={"policy": "{state_policy}", "seed": "{seed}"},
        ),
    log:
        f"{RESULTS}/logs/train/{{state_policy}}_seed{{seed}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/train/{{state_policy}}_seed{{seed}}.tsv"
    priority: filmed_training_first
    threads: config["frame"]["train"]["threads"]
    resources:
        mem_mb=config["resources"]["train_mem_mb"],
        gpu=config["resources"]["gpu"],
    params:
        name=lambda wildcards: wildcards.state_policy,
        settings=shell_json(state_policy_settings(config)),
        vision="",
        device=config["device"],
        out=lambda wildcards, output: Path(output.summary).parent,
    shell:
        TRAIN_COMMAND
