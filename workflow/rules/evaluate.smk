# Closed-loop rollouts: the main matrix, the layout shift (Sec. 3.4) and the gate knockout.


rule evaluate_main:
    input:
        adapter=f"{RESULTS}/train/{{condition}}/seed{{seed}}/adapter",
        manifest=MANIFEST,
    output:
        f"{RESULTS}/eval/main/{{condition}}/seed{{seed}}/task{{task}}.jsonl",
    params:
        settings=as_json(eval_settings()),
        device=config["device"],
    log:
        f"{RESULTS}/logs/eval/main/{{condition}}_seed{{seed}}_task{{task}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/eval/main/{{condition}}_seed{{seed}}_task{{task}}.tsv"
    threads: config["evaluate"]["threads"]
    resources:
        mem_mb=config["resources"]["evaluate_mem_mb"],
        gpu=config["resources"]["gpu"],
    conda:
        "../envs/geocond.yaml"
    shell:
        "geocond evaluate --experiment main --adapter {input.adapter} --manifest {input.manifest} "
        "--task {wildcards.task} --seed {wildcards.seed} --settings {params.settings} "
        "--device {params.device} --threads {threads} --out {output} > {log} 2>&1"


rule evaluate_layout:
    input:
        adapter=f"{RESULTS}/train/{{condition}}/seed{{seed}}/adapter",
        manifest=MANIFEST,
    output:
        f"{RESULTS}/eval/layout/{{condition}}/seed{{seed}}/task{{task}}.jsonl",
    params:
        settings=as_json(eval_settings()),
        device=config["device"],
        shifts=config["layout"]["shifts_cm"],
    log:
        f"{RESULTS}/logs/eval/layout/{{condition}}_seed{{seed}}_task{{task}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/eval/layout/{{condition}}_seed{{seed}}_task{{task}}.tsv"
    threads: config["evaluate"]["threads"]
    resources:
        mem_mb=config["resources"]["evaluate_mem_mb"],
        gpu=config["resources"]["gpu"],
    conda:
        "../envs/geocond.yaml"
    shell:
        "geocond evaluate --experiment layout --shifts-cm {params.shifts} --adapter {input.adapter} "
        "--manifest {input.manifest} --task {wildcards.task} --seed {wildcards.seed} "
        "--settings {params.settings} --device {params.device} --threads {threads} --out {output} > {log} 2>&1"


rule evaluate_knockout:
    input:
        adapter=f"{RESULTS}/train/{{condition}}/seed{{seed}}/adapter",
        manifest=MANIFEST,
    output:
        f"{RESULTS}/eval/knockout/{{condition}}/seed{{seed}}/task{{task}}.jsonl",
    params:
        settings=as_json(eval_settings()),
        device=config["device"],
        modes=config["knockout"]["modes"],
    log:
        f"{RESULTS}/logs/eval/knockout/{{condition}}_seed{{seed}}_task{{task}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/eval/knockout/{{condition}}_seed{{seed}}_task{{task}}.tsv"
    threads: config["evaluate"]["threads"]
    resources:
        mem_mb=config["resources"]["evaluate_mem_mb"],
        gpu=config["resources"]["gpu"],
    conda:
        "../envs/geocond.yaml"
    shell:
        "geocond evaluate --experiment knockout --knockout {params.modes} --adapter {input.adapter} "
        "--manifest {input.manifest} --task {wildcards.task} --seed {wildcards.seed} "
        "--settings {params.settings} --device {params.device} --threads {threads} --out {output} > {log} 2>&1"
