# Frame relabeling (Sec. 3.3): state-only policies on one task, evaluated at several angles.


rule train_state_policy:
    input:
        verified=VERIFIED,
        cache=cache_file(config["frame"]["task"]),
    output:
        adapter=directory(f"{RESULTS}/frame/{{policy}}/adapter"),
        summary=f"{RESULTS}/frame/{{policy}}/summary.json",
        curve=report(
            f"{RESULTS}/frame/{{policy}}/curve.tsv",
            caption="../report/curve.rst",
            category="Training",
            subcategory="frame diagnostic",
            labels={"policy": "{policy}"},
        ),
    params:
        settings=as_json({"backbone": config["backbone"], "train": {**config["frame"]["train"], "device": config["device"]}}),
        seed=config["frame"]["seed"],
        out=lambda wildcards, output: Path(output.summary).parent,
    log:
        f"{RESULTS}/logs/frame/train_{{policy}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/frame/train_{{policy}}.tsv"
    threads: config["frame"]["train"]["threads"]
    resources:
        mem_mb=config["resources"]["train_mem_mb"],
        gpu=config["resources"]["gpu"],
    conda:
        "../envs/geocond.yaml"
    shell:
        "geocond train-state --policy {wildcards.policy} --cache {input.cache} --seed {params.seed} "
        "--settings {params.settings} --out {params.out} > {log} 2>&1"


rule evaluate_frame:
    input:
        adapter=f"{RESULTS}/frame/{{policy}}/adapter",
        manifest=MANIFEST,
    output:
        f"{RESULTS}/eval/frame/{{policy}}.jsonl",
    params:
        settings=as_json({"backbone": config["backbone"], "sim": {**config["sim"], "cameras": []}}),
        task=config["frame"]["task"],
        angles=config["frame"]["angles"],
        n_states=config["frame"]["n_states"],
    log:
        f"{RESULTS}/logs/frame/evaluate_{{policy}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/frame/evaluate_{{policy}}.tsv"
    threads: config["evaluate"]["threads"]
    resources:
        mem_mb=config["resources"]["evaluate_mem_mb"],
    conda:
        "../envs/geocond.yaml"
    shell:
        "geocond evaluate-frame --policy {wildcards.policy} --adapter {input.adapter} --manifest {input.manifest} "
        "--task {params.task} --angles {params.angles} --n-states {params.n_states} "
        "--settings {params.settings} --out {output} > {log} 2>&1"
