# Closed-loop rollouts, one cell per (experiment, policy, seed, task): the main matrix, the frame
# relabeling (Sec. 3.3), the layout shift (Sec. 3.4) and the gate knockout. Which cells, variants
# and initial states each experiment has comes from geocond.experiments.EXPERIMENTS.


rule evaluate:
    input:
        policy=f"{train_dir('{name}', '{seed}')}/policy",
        manifest=MANIFEST,
    output:
        f"{RESULTS}/eval/{{experiment}}/{{name}}/seed{{seed}}/task{{task}}.jsonl",
    params:
        settings=as_json(eval_settings()),
        experiment=experiment_args,
        device=config["device"],
    log:
        f"{RESULTS}/logs/eval/{{experiment}}/{{name}}_seed{{seed}}_task{{task}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/eval/{{experiment}}/{{name}}_seed{{seed}}_task{{task}}.tsv"
    threads: config["evaluate"]["threads"]
    resources:
        mem_mb=config["resources"]["evaluate_mem_mb"],
        gpu=config["resources"]["gpu"],
    conda:
        "../envs/geocond.yaml"
    shell:
        "geocond evaluate --experiment {wildcards.experiment} --policy {input.policy:q} --manifest {input.manifest:q} "
        "--task {wildcards.task} --seed {wildcards.seed} {params.experiment} --settings {params.settings} "
        "--device {params.device:q} --threads {threads} --out {output:q} > {log:q} 2>&1"
